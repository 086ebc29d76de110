"""``gains.json`` (schema version 2, docs/design.md section 5): writing, reading and checking.

``KD1`` and ``KD2`` are authoritative; ``wb_hz`` and ``zeta`` must agree with them through
``mapping`` to 1e-9 relative, and the gains must lie in the Jury region, else the file is refused.

Version 2 carries the rig's own spec: ``substeps`` beside ``Ts``, ``resolution`` and
``clock_period``, and a ``controller`` block ``{"kind", "Kp", "Ki" | "kp", "kv", "velocity", "ka"}``
(the controller's gains; ``u_max`` and the tuned ``Ka`` stay at the top level).  Estimator
``"lae_edge_blend"`` adds a ``blend`` block (the seven values of
:data:`tuning.optim.blend_rule.PARAMS`): the reported acceleration is that blend, the top-level LAE
stays the M/T LAE (and Ka's, without a ``loop`` block).  Version 1 files
(top-level ``Kp``, ``Ki``; the paper loop's law; 10 sub-steps) are still read
(:func:`controller_block`, :func:`gains_spec`).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from lae_jax.estimators.gains import MAPPINGS, check_jury, lae_gains
from lae_jax.io.atomic import write_json_atomic
from lae_jax.params import LAEGains
from lae_jax.validation import nearest_key_hint

SCHEMA_VERSION = 2
#: Versions this module reads.
READS = (1, 2)
ESTIMATORS = ("lae", "combined")
#: The estimator a loop file may report instead (its ``blend`` block, :func:`is_loop_file`).
BLEND = "lae_edge_blend"
#: Keys of a peer estimator's gains file (an extension of schema 1: the peer's tunables in ``params``).
PEER_REQUIRED = ("schema_version", "estimator", "Ts", "resolution", "clock_period", "params", "provenance")
REQUIRED = ("schema_version", "estimator", "Ts", "resolution", "clock_period", "wb_hz", "zeta", "mapping",
            "KD1", "KD2", "vmin", "C", "Ka", "Kp", "Ki", "u_max", "provenance")
#: Version 2: the controller's gains move into ``controller``; ``substeps`` is added.
REQUIRED_V2 = ("schema_version", "estimator", "Ts", "resolution", "clock_period", "substeps", "wb_hz", "zeta",
               "mapping", "KD1", "KD2", "vmin", "C", "Ka", "u_max", "controller", "provenance")
#: Gains of each controller kind in the ``controller`` block.
CONTROLLER_GAINS = {"pi_velocity": ("Kp", "Ki"), "pd_position": ("kp", "kv")}
#: Keys of the optional ``loop`` block: the LAE whose output Ka multiplies.
LOOP_KEYS = ("wb_hz", "zeta", "KD1", "KD2")
_AGREE = 1e-9


def make_gains(estimator, spec, wb_hz, zeta, vmin, C, Ka, Kp=60.0, Ki=2000.0, u_max=10.0,
               mapping="pole_matched", provenance=None, loop_wb_hz=None, loop_zeta=None, controller=None,
               law=None, blend=None) -> dict:
    """Assemble a gains dictionary with ``KD1``/``KD2`` computed from ``wb_hz``/``zeta``.

    Parameters
    ----------
    estimator : {"lae", "combined", "lae_edge_blend"}
        Estimator whose output is reported (``"lae_edge_blend"``: ``blend``; the LAE gains are then
        the M/T LAE's).
    spec : EncoderSpec
        Encoder and sampling they were tuned for.
    wb_hz, zeta : float
        LAE bandwidth and damping.
    vmin, C : float
        Switching thresholds.
    Ka, Kp, Ki, u_max : float
        Controller gains and saturation.
    mapping : str
        Gain mapping.
    provenance : dict, optional
        Seed, profile family, objective and metrics.
    loop_wb_hz, loop_zeta : float, optional
        Bandwidth and damping of the loop LAE (the one Ka multiplies); both or neither.  Given,
        they fill the ``loop`` block; absent, Ka acts on the main LAE.
    controller : PIVelocity or PDPosition, optional
        The rig's controller; given, its gains and ``u_max`` replace ``Kp``, ``Ki``, ``u_max``
        (its Ka is not written: ``Ka`` is the tuned one).
    law : lae_jax.control.law.ControllerLaw, optional
        Its fed-back velocity and Ka convention (default: the paper loop's).
    blend : dict, optional
        The blend's seven values (:data:`tuning.optim.blend_rule.PARAMS`); given exactly when
        ``estimator`` is ``"lae_edge_blend"``.

    Returns
    -------
    dict
        Validated content of ``gains.json``.
    """
    if (loop_wb_hz is None) != (loop_zeta is None):
        raise ValueError("loop_wb_hz and loop_zeta go together: give both or neither")
    from lae_jax.control.law import PAPER_LAW, PIVelocity
    from lae_jax.rig_setup import controller_kind

    g = lae_gains(float(wb_hz), float(zeta), spec.Ts, mapping)
    controller = controller if controller is not None else PIVelocity(Kp, Ki, 0.0, u_max)
    law = law or PAPER_LAW
    kind = controller_kind(controller)
    block = {"kind": kind, **{k: float(getattr(controller, k)) for k in CONTROLLER_GAINS[kind]},
             "velocity": law.velocity, "ka": law.ka}
    gains = {
        "schema_version": SCHEMA_VERSION, "estimator": estimator, "Ts": spec.Ts, "resolution": spec.resolution,
        "clock_period": spec.clock_period, "substeps": int(spec.substeps), "wb_hz": float(wb_hz),
        "zeta": float(zeta), "mapping": mapping, "KD1": float(g.KD1), "KD2": float(g.KD2), "vmin": float(vmin),
        "C": float(C), "Ka": float(Ka), "u_max": float(controller.u_max), "controller": block,
        "provenance": provenance or {},
    }
    if loop_wb_hz is not None:
        gl = lae_gains(float(loop_wb_hz), float(loop_zeta), spec.Ts, mapping)
        gains["loop"] = {"wb_hz": float(loop_wb_hz), "zeta": float(loop_zeta), "KD1": float(gl.KD1),
                         "KD2": float(gl.KD2)}
    if blend is not None:
        gains["blend"] = {k: float(v) for k, v in blend.items()}
    validate(gains)
    return gains


def _refuse_unknown(gains: dict, known) -> None:
    """A key the file's version does not write is a misspelling or another file: refuse it by name."""
    for key in gains:
        if key not in known:
            raise ValueError(f"gains file has an unknown key {key!r}{nearest_key_hint(key, known)}")


def validate(gains: dict) -> dict:
    """Check a gains dictionary; raise ValueError naming what is wrong.

    Parameters
    ----------
    gains : dict
        Parsed ``gains.json``.

    Returns
    -------
    dict
        The same dictionary.
    """
    if not isinstance(gains, dict):
        raise ValueError(f"gains file must hold a JSON object, got {type(gains).__name__}")
    if "estimator" in gains and not is_loop_file(gains):
        return _validate_peer(gains)
    version = gains.get("schema_version")
    if version not in READS:
        raise ValueError(f"gains file has schema_version {version!r}; this version reads {READS}")
    required = REQUIRED if version == 1 else REQUIRED_V2
    _refuse_unknown(gains, required + ("loop", "blend"))
    missing = [k for k in required if k not in gains]
    if missing:
        raise ValueError(f"gains file is missing key(s): {', '.join(missing)}")
    if gains["estimator"] not in ESTIMATORS + (BLEND,):
        raise ValueError(f"estimator must be one of {ESTIMATORS + (BLEND,)}, got {gains['estimator']!r}")
    if (gains["estimator"] == BLEND) != ("blend" in gains):
        raise ValueError(f"a blend block goes with estimator {BLEND!r} and it needs one: got estimator "
                         f"{gains['estimator']!r} {'with' if 'blend' in gains else 'without'} a blend block")
    if gains["mapping"] not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {gains['mapping']!r}")
    for key in required[2:-1]:
        if key in ("mapping", "estimator", "controller", "substeps"):
            continue
        val = gains[key]
        if not _finite(val):
            raise ValueError(f"{key} must be a finite number, got {val!r}")
    for key in ("Ts", "resolution", "clock_period", "wb_hz", "zeta", "vmin", "C", "u_max"):
        if gains[key] <= 0:
            raise ValueError(f"{key} must be > 0, got {gains[key]!r}")
    for key in ("Ka", "Kp", "Ki") if version == 1 else ("Ka",):
        if gains[key] < 0:
            raise ValueError(f"{key} must be >= 0, got {gains[key]!r}")
    if version > 1:
        gains_spec(gains)
        controller_block(gains)
    _check_lae(gains, gains["Ts"], gains["mapping"], "")
    if "loop" in gains:
        validate_loop(gains["loop"], gains["Ts"], gains["mapping"])
    if "blend" in gains:
        check_params(BLEND, gains["blend"], "blend")
    return gains


def is_loop_file(gains: dict) -> bool:
    """Whether a gains dictionary is a loop file (LAE, Ka, controller) rather than a peer's.

    Parameters
    ----------
    gains : dict
        Parsed ``gains.json``.

    Returns
    -------
    bool
        True for ``"lae"`` and ``"combined"``, and for ``"lae_edge_blend"`` with a ``blend``
        block or a ``Ka`` (a loop file reporting its blend; a peer file has ``params``).
    """
    name = gains.get("estimator")
    return name in ESTIMATORS or (name == BLEND and ("blend" in gains or "Ka" in gains))


def validate_loop(loop: dict, Ts: float, mapping: str) -> dict:
    """Check the ``loop`` block of a gains file; raise ValueError naming the key (``loop.KD1``...).

    Parameters
    ----------
    loop : dict
        ``{"wb_hz", "zeta", "KD1", "KD2"}`` of the LAE that Ka multiplies.
    Ts : float
        Sampling period of the file in seconds.
    mapping : str
        Gain mapping of the file (one of :data:`lae_jax.estimators.gains.MAPPINGS`).

    Returns
    -------
    dict
        The same block.
    """
    if not isinstance(loop, dict):
        raise ValueError(f"loop must be a JSON object with keys {', '.join(LOOP_KEYS)}, got {type(loop).__name__}")
    missing = [f"loop.{k}" for k in LOOP_KEYS if k not in loop]
    if missing:
        raise ValueError(f"gains file is missing key(s): {', '.join(missing)}")
    for key in LOOP_KEYS:
        val = loop[key]
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            raise ValueError(f"loop.{key} must be a finite number, got {val!r}")
        if val <= 0:
            raise ValueError(f"loop.{key} must be > 0, got {val!r}")
    _check_lae(loop, Ts, mapping, "loop.")
    return loop


def _check_lae(block: dict, Ts: float, mapping: str, prefix: str) -> None:
    """Jury region, then KD1/KD2 against wb_hz/zeta through ``mapping``; keys named with ``prefix``."""
    try:
        check_jury(LAEGains(block["KD1"], block["KD2"]), Ts)
    except ValueError as exc:
        raise ValueError(f"{prefix}{exc}") from None
    try:
        g = lae_gains(block["wb_hz"], block["zeta"], Ts, mapping)
    except ValueError as exc:
        raise ValueError(f"{prefix}{exc}") from None
    for key, want in (("KD1", float(g.KD1)), ("KD2", float(g.KD2))):
        if abs(block[key] - want) > _AGREE * abs(want):
            raise ValueError(
                f"{prefix}{key} = {block[key]!r} disagrees with {prefix}wb_hz = {block['wb_hz']!r}, "
                f"{prefix}zeta = {block['zeta']!r} through mapping {mapping!r} (gives {want!r}); KD1 and KD2 "
                f"are authoritative: fix {prefix}wb_hz and {prefix}zeta"
            )


def _validate_peer(gains: dict) -> dict:
    from tuning.optim.registry import REGISTRY

    name = gains["estimator"]
    if name not in REGISTRY or name in ESTIMATORS:
        raise ValueError(f"estimator must be one of {sorted(REGISTRY)}, got {name!r}")
    _refuse_unknown(gains, PEER_REQUIRED + ("substeps",))
    missing = [k for k in PEER_REQUIRED if k not in gains]
    if missing:
        raise ValueError(f"gains file is missing key(s): {', '.join(missing)}")
    if gains["schema_version"] not in READS:
        raise ValueError(f"gains file has schema_version {gains['schema_version']!r}; this version reads {READS}")
    for key in ("Ts", "resolution", "clock_period"):  # the rig the peer was tuned for, as for the LAE
        val = gains[key]
        if not _finite(val) or val <= 0:
            raise ValueError(f"{key} must be a finite number > 0, got {val!r}")
    check_params(name, gains["params"])
    return gains


def check_params(name: str, params, key: str = "params") -> dict:
    """Check a peer's values (a peer file's ``params``, a loop file's ``blend``) against its bounds.

    Parameters
    ----------
    name : str
        Registered peer.
    params : dict
        Its values by name.
    key : str
        The block's key in the file, for the messages.

    Returns
    -------
    dict
        ``params``.

    Raises
    ------
    ValueError
        Naming a missing, unknown or out-of-bounds value.
    """
    from tuning.optim.registry import REGISTRY

    entry = REGISTRY[name]
    if not isinstance(params, dict):
        raise ValueError(f"{key} must be a JSON object of {name}'s parameters {list(entry.params)}, got "
                         f"{type(params).__name__}")
    if entry.choices:  # discrete settings (static sizes): the params must be one of them
        if params not in [dict(c) for c in entry.choices]:
            raise ValueError(f"{key} of {name} must be one of its settings {[dict(c) for c in entry.choices]}, "
                             f"got {params!r}")
        return params
    unknown = sorted(set(params) - set(entry.params))
    if unknown:
        raise ValueError(f"{key} of {name} has unknown key(s) {unknown}; it has {list(entry.params)}")
    for name_ in entry.params:
        if name_ not in params:
            raise ValueError(f"{key} of {name} is missing {name_!r}")
        lo, hi, _ = entry.bounds[name_]
        val = params[name_]
        if not _finite(val) or not lo <= val <= hi:
            raise ValueError(f"{name} parameter {name_} must lie in [{lo:g}, {hi:g}], got {val!r}")
    return params


def _finite(val) -> bool:
    return isinstance(val, (int, float)) and not isinstance(val, bool) and math.isfinite(val)


def controller_block(gains: dict) -> dict:
    """The controller of a gains dictionary as a version-2 block (version 1: PI, the paper loop's law).

    Parameters
    ----------
    gains : dict
        Content of ``gains.json`` (either version), or a dictionary with top-level ``Kp``, ``Ki``.

    Returns
    -------
    dict
        ``{"kind", the kind's gains, "velocity", "ka"}``, numbers as floats.
    """
    from lae_jax.control.law import KA_TERMS, VELOCITIES

    if "controller" not in gains:
        missing = [k for k in ("Kp", "Ki") if k not in gains]
        if missing:
            raise ValueError(f"gains is missing the key {missing[0]!r} (or a controller block)")
        return {"kind": "pi_velocity", "Kp": float(gains["Kp"]), "Ki": float(gains["Ki"]), "velocity": "mt",
                "ka": "reference"}
    block = gains["controller"]
    if not isinstance(block, dict):
        raise ValueError(f"controller must be a JSON object, got {type(block).__name__}")
    kind = block.get("kind")
    if kind not in CONTROLLER_GAINS:
        raise ValueError(f"controller.kind must be one of {tuple(CONTROLLER_GAINS)}, got {kind!r}")
    out = {"kind": kind}
    for key in CONTROLLER_GAINS[kind]:
        val = block.get(key)
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val < 0:
            raise ValueError(f"controller.{key} must be a finite number >= 0, got {val!r}")
        out[key] = float(val)
    for key, allowed, default in (("velocity", VELOCITIES, "mt"), ("ka", KA_TERMS, "reference")):
        val = block.get(key, default)
        if val not in allowed:
            raise ValueError(f"controller.{key} must be one of {allowed}, got {val!r}")
        out[key] = val
    unknown = sorted(set(block) - set(out))
    if unknown:
        raise ValueError(f"controller has unknown key(s) {unknown}; a {kind} block has {sorted(out)}")
    return out


def gains_spec(gains: dict):
    """The :class:`lae_jax.params.EncoderSpec` a gains file was tuned for (version 1: 10 sub-steps).

    Parameters
    ----------
    gains : dict
        Content of ``gains.json``.

    Returns
    -------
    lae_jax.params.EncoderSpec
    """
    from lae_jax.params import encoder_spec

    substeps = gains.get("substeps", 10)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    return encoder_spec(gains["resolution"], gains["Ts"], gains["clock_period"], substeps)


def gains_controller(gains: dict, Ka: float = 0.0):
    """The controller gains and law a gains file describes, with ``Ka`` (default 0) as its own Ka.

    Parameters
    ----------
    gains : dict
        Content of ``gains.json``.
    Ka : float
        The Ka to put in the controller (the tuned one is ``gains["Ka"]``).

    Returns
    -------
    tuple
        ``(PIVelocity or PDPosition, ControllerLaw)``.
    """
    from lae_jax.control.law import ControllerLaw, PDPosition, PIVelocity

    block = controller_block(gains)
    law = ControllerLaw(block["velocity"], block["ka"])
    if block["kind"] == "pd_position":
        return PDPosition(block["kp"], block["kv"], Ka, float(gains["u_max"])), law
    return PIVelocity(block["Kp"], block["Ki"], Ka, float(gains["u_max"])), law


def gains_setup(gains: dict, setup=None):
    """The rig a gains file describes: ``setup`` (default the paper's) with the file's spec and controller.

    Without a ``setup`` the file's encoder, sampling, controller gains, law and ``u_max`` replace
    the paper's on the paper-like rig.  With one (a model file's) every one of them must agree
    with it; a disagreement is a ValueError naming the key.

    Parameters
    ----------
    gains : dict
        Checked content of ``gains.json``.
    setup : lae_jax.rig_setup.RigSetup, optional
        The rig of ``--model``.

    Returns
    -------
    lae_jax.rig_setup.RigSetup
        The setup; its controller keeps the rig's own Ka (the baseline's).
    """
    from lae_jax.rig_setup import controller_kind, paper_setup

    spec = gains_spec(gains)
    if setup is None:
        base = paper_setup(spec)
        ctrl, law = gains_controller(gains, float(base.controller.Ka))
        return paper_setup(spec, ctrl, law)
    ctrl, law = gains_controller(gains, float(setup.controller.Ka))
    pairs = [(k, getattr(spec, k), getattr(setup.spec, k)) for k in ("Ts", "resolution", "clock_period", "substeps")]
    pairs.append(("controller.kind", controller_kind(ctrl), controller_kind(setup.controller)))
    if controller_kind(ctrl) == controller_kind(setup.controller):
        pairs += [(f"controller.{k}", float(getattr(ctrl, k)), float(getattr(setup.controller, k)))
                  for k in CONTROLLER_GAINS[controller_kind(ctrl)]]
    pairs += [("u_max", float(ctrl.u_max), setup.u_max), ("controller.velocity", law.velocity, setup.law.velocity),
              ("controller.ka", law.ka, setup.law.ka)]
    check_agrees(pairs, setup.name)
    return setup


def check_agrees(pairs, model_name: str) -> None:
    """Refuse a gains file whose values disagree with a model's (numbers to 1e-9 relative).

    Parameters
    ----------
    pairs : iterable of tuple
        ``(key, value in the file, value in the model)``; strings must be equal.
    model_name : str
        The model, for the message.

    Raises
    ------
    ValueError
        Naming the first key that disagrees.
    """
    for key, mine, theirs in pairs:
        same = mine == theirs if isinstance(mine, str) else abs(mine - theirs) <= 1e-9 * max(abs(theirs), 1e-300)
        if not same:
            raise ValueError(f"gains file {key} = {mine!r} disagrees with the model {model_name!r} ({theirs!r}): "
                             f"the gains were tuned for another rig")


def write_gains(path, gains: dict) -> Path:
    """Validate and write ``gains.json`` atomically.

    Parameters
    ----------
    path : str or Path
        Destination.
    gains : dict
        Content.

    Returns
    -------
    Path
    """
    validate(gains)
    return write_json_atomic(path, gains)


def read_gains(path) -> dict:
    """Read and validate a gains file.

    Parameters
    ----------
    path : str or Path
        A ``gains.json``.

    Returns
    -------
    dict
    """
    path = Path(path)
    if path.suffix.lower() != ".json":
        raise ValueError(f"gains file must be a .json file (schema version {READS}), got {path.name!r}")
    if path.is_dir():
        raise ValueError(f"gains file {str(path)!r} is a folder, not a file")
    if not path.is_file():
        raise ValueError(f"gains file {str(path)!r} does not exist")
    try:
        gains = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"gains file {str(path)!r} is not UTF-8 text (byte {exc.start}): not a gains.json") from None
    except json.JSONDecodeError as exc:
        what = "empty" if not path.read_bytes().strip() else f"not valid JSON: {exc}"
        raise ValueError(f"gains file {str(path)!r} is {what}") from None
    try:
        return validate(gains)
    except ValueError as exc:  # name the file: a user may hold several
        raise ValueError(f"{path.name}: {exc}") from None
