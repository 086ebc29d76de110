"""``gains.json`` (schema version 1, docs/design.md section 5): writing, reading and checking.

``KD1`` and ``KD2`` are authoritative; ``wb_hz`` and ``zeta`` must agree with them through
``mapping`` to 1e-9 relative, and the gains must lie in the Jury region, else the file is refused.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from lae_jax.estimators.gains import MAPPINGS, check_jury, lae_gains
from lae_jax.io.atomic import write_json_atomic
from lae_jax.params import LAEGains

SCHEMA_VERSION = 1
ESTIMATORS = ("lae", "combined")
#: Keys of a peer estimator's gains file (an extension of schema 1: the peer's tunables in ``params``).
PEER_REQUIRED = ("schema_version", "estimator", "Ts", "resolution", "clock_period", "params", "provenance")
REQUIRED = ("schema_version", "estimator", "Ts", "resolution", "clock_period", "wb_hz", "zeta", "mapping",
            "KD1", "KD2", "vmin", "C", "Ka", "Kp", "Ki", "u_max", "provenance")
#: Keys of the optional ``loop`` block: the LAE whose output Ka multiplies.
LOOP_KEYS = ("wb_hz", "zeta", "KD1", "KD2")
_AGREE = 1e-9


def make_gains(estimator, spec, wb_hz, zeta, vmin, C, Ka, Kp=60.0, Ki=2000.0, u_max=10.0,
               mapping="pole_matched", provenance=None, loop_wb_hz=None, loop_zeta=None) -> dict:
    """Assemble a gains dictionary with ``KD1``/``KD2`` computed from ``wb_hz``/``zeta``.

    Parameters
    ----------
    estimator : {"lae", "combined"}
        Estimator the gains belong to.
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

    Returns
    -------
    dict
        Validated content of ``gains.json``.
    """
    if (loop_wb_hz is None) != (loop_zeta is None):
        raise ValueError("loop_wb_hz and loop_zeta go together: give both or neither")
    g = lae_gains(float(wb_hz), float(zeta), spec.Ts, mapping)
    gains = {
        "schema_version": SCHEMA_VERSION, "estimator": estimator, "Ts": spec.Ts, "resolution": spec.resolution,
        "clock_period": spec.clock_period, "wb_hz": float(wb_hz), "zeta": float(zeta), "mapping": mapping,
        "KD1": float(g.KD1), "KD2": float(g.KD2), "vmin": float(vmin), "C": float(C), "Ka": float(Ka),
        "Kp": float(Kp), "Ki": float(Ki), "u_max": float(u_max), "provenance": provenance or {},
    }
    if loop_wb_hz is not None:
        gl = lae_gains(float(loop_wb_hz), float(loop_zeta), spec.Ts, mapping)
        gains["loop"] = {"wb_hz": float(loop_wb_hz), "zeta": float(loop_zeta), "KD1": float(gl.KD1),
                         "KD2": float(gl.KD2)}
    validate(gains)
    return gains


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
    if gains.get("estimator") not in ESTIMATORS and "estimator" in gains:
        return _validate_peer(gains)
    missing = [k for k in REQUIRED if k not in gains]
    if missing:
        raise ValueError(f"gains file is missing key(s): {', '.join(missing)}")
    if gains["schema_version"] != SCHEMA_VERSION:
        raise ValueError(f"gains file has schema_version {gains['schema_version']!r}; this version reads {SCHEMA_VERSION}")
    if gains["estimator"] not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {gains['estimator']!r}")
    if gains["mapping"] not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {gains['mapping']!r}")
    for key in REQUIRED[2:-1]:
        if key in ("mapping", "estimator"):
            continue
        val = gains[key]
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            raise ValueError(f"{key} must be a finite number, got {val!r}")
    for key in ("Ts", "resolution", "clock_period", "wb_hz", "zeta", "vmin", "C", "u_max"):
        if gains[key] <= 0:
            raise ValueError(f"{key} must be > 0, got {gains[key]!r}")
    for key in ("Ka", "Kp", "Ki"):
        if gains[key] < 0:
            raise ValueError(f"{key} must be >= 0, got {gains[key]!r}")
    _check_lae(gains, gains["Ts"], gains["mapping"], "")
    if "loop" in gains:
        validate_loop(gains["loop"], gains["Ts"], gains["mapping"])
    return gains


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
    missing = [k for k in PEER_REQUIRED if k not in gains]
    if missing:
        raise ValueError(f"gains file is missing key(s): {', '.join(missing)}")
    if gains["schema_version"] != SCHEMA_VERSION:
        raise ValueError(f"gains file has schema_version {gains['schema_version']!r}; this version reads {SCHEMA_VERSION}")
    entry = REGISTRY[name]
    params = gains["params"]
    for key in entry.params:
        if key not in params:
            raise ValueError(f"params of {name} is missing {key!r}")
        lo, hi, _ = entry.bounds[key]
        val = params[key]
        if not isinstance(val, (int, float)) or not lo <= val <= hi:
            raise ValueError(f"{name} parameter {key} must lie in [{lo:g}, {hi:g}], got {val!r}")
    return gains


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
        raise ValueError(f"gains file must be a .json file (schema version {SCHEMA_VERSION}), got {path.name!r}")
    if not path.is_file():
        raise ValueError(f"gains file {str(path)!r} does not exist")
    try:
        gains = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"gains file {str(path)!r} is not valid JSON: {exc}") from None
    return validate(gains)
