"""The rig model as a TOML model file: one versioned schema to and from :class:`RigModel`.

The schema (docs/rig_model.md) is :data:`SCHEMA`: per table, its keys and what each holds.
``schema_version`` (top level, an integer) names the version; a file without it is version 1 (the
key set before the version key: no back-EMF, amplifier, friction law, count or controller
velocity keys), read with the later keys at their defaults.  Version 2::

    schema_version = 2
    [plant]      mass, force_constant (N per unit of u), viscous (N s/m), coulomb, offset (N);
                 back_emf (N s/m), amplifier_hz (Hz), back_emf_law ("explicit" | "lumped"),
                 input_law ("lag" | "delay")
    [friction]   static, stribeck_velocity; law ("static" | "lugre"), sigma0, sigma1
    [encoder]    resolution (m); count ("floor" | "round")
    [sampling]   Ts (s)
    [controller] kind ("pi_velocity": Kp, Ki, Ka | "pd_position": kp, kv, Ka), u_max;
                 velocity ("mt" | "central" | "backward"), ka ("reference" | "measured")
    [effects.NAME] one table per effect of lae_jax.plant.effects.VOCABULARY
                 (position_force: coefficients = [c1, .., c4] (1 to 4 numbers), center, half_range;
                 input_disturbance: bias, amplitude, frequency, phase; waveform ("sine" | "square" |
                 "harmonics"), duty (square), s2, c2 .. s5, c5 (harmonics))

A key the schema does not know is refused, naming the nearest known key.  A file of the diagnosis
lumps the back-EMF into ``viscous`` (its defaults: ``back_emf_law = "lumped"``, ``input_law =
"delay"``, ``count = "round"``, the :data:`lae_jax.plant.axis.DIAGNOSIS_OPTIONS`).

Version 3 (:data:`SCHEMA_VERSION`) adds what tuning needs (:mod:`lae_jax.rig_setup` checks their consistency)::

    [encoder]    clock_period (s; default Ts/1000, a stated choice for rigs without a capture clock)
    [sampling]   substeps (an integer, default 10)
    [controller] velocity_filter_hz (Hz, >= 0, below 1/(2 Ts); 0: none): first-order low-pass on the
                 difference velocity (:class:`lae_jax.control.law.ControllerLaw`)
    [tuning]     ripple_window_s (s), ripple_fraction (of u_max), saturation_fraction,
                 gain_margin_db, phase_margin_deg, spread (relative plant spread of the draws),
                 vmax (m/s, peak speed of the profile family), wb_max_hz (upper search bound)
"""
from __future__ import annotations

import difflib
import math
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from lae_jax.validation import nearest_key_hint

#: The version :func:`model_tables` writes.
SCHEMA_VERSION = 3
PLANT_KEYS = ("mass", "force_constant", "viscous", "coulomb", "offset")
CONTROLLERS = {"pi_velocity": ("Kp", "Ki", "Ka"), "pd_position": ("kp", "kv")}
#: Controller gains that must be positive (the proportional gains and the command limit) or non-negative.
CONTROLLER_POSITIVE = ("Kp", "kp", "kv", "u_max")
CONTROLLER_NONNEGATIVE = ("Ki", "Ka")
#: Choice keys: ``(table, key) -> (allowed values, default)`` (the first of a RigOptions/ControllerLaw field).
CHOICES = {
    ("plant", "back_emf_law"): (("explicit", "lumped"), "lumped"),
    ("plant", "input_law"): (("lag", "delay"), "delay"),
    ("friction", "law"): (("static", "lugre"), "static"),
    ("encoder", "count"): (("floor", "round"), "round"),
    ("controller", "velocity"): (("mt", "central", "backward"), None),
    ("controller", "ka"): (("reference", "measured"), "measured"),
}
#: Keys per table and version; ``effects`` tables are checked per effect (:data:`EFFECT_TABLES`).
SCHEMA = {
    1: {
        "plant": PLANT_KEYS,
        "friction": ("static", "stribeck_velocity"),
        "encoder": ("resolution",),
        "sampling": ("Ts",),
        "controller": ("kind", "u_max", "Kp", "Ki", "Ka", "kp", "kv"),
    },
}
SCHEMA[2] = {
    "plant": SCHEMA[1]["plant"] + ("back_emf", "amplifier_hz", "back_emf_law", "input_law"),
    "friction": SCHEMA[1]["friction"] + ("law", "sigma0", "sigma1"),
    "encoder": SCHEMA[1]["encoder"] + ("count",),
    "sampling": SCHEMA[1]["sampling"],
    "controller": SCHEMA[1]["controller"] + ("velocity", "ka"),
}
#: The keys of version 3's ``[tuning]`` table (all optional; defaults in :mod:`lae_jax.rig_setup`).
TUNING_KEYS = ("ripple_window_s", "ripple_fraction", "saturation_fraction", "gain_margin_db", "phase_margin_deg",
               "spread", "vmax", "wb_max_hz")
SCHEMA[3] = {
    **SCHEMA[2],
    "encoder": SCHEMA[2]["encoder"] + ("clock_period",),
    "sampling": SCHEMA[2]["sampling"] + ("substeps",),
    "controller": SCHEMA[2]["controller"] + ("velocity_filter_hz",),
    "tuning": TUNING_KEYS,
}
POSITIVE = {("plant", "mass"), ("plant", "force_constant"), ("encoder", "resolution"), ("sampling", "Ts"),
            ("friction", "stribeck_velocity"),
            ("friction", "sigma0"), ("encoder", "clock_period"), ("tuning", "ripple_window_s"),
            ("tuning", "ripple_fraction"), ("tuning", "gain_margin_db"), ("tuning", "phase_margin_deg"),
            ("tuning", "spread"), ("tuning", "vmax"), ("tuning", "wb_max_hz")}
NONNEGATIVE = {("plant", "viscous"), ("plant", "coulomb"), ("friction", "static"),
               ("plant", "back_emf"), ("plant", "amplifier_hz"), ("friction", "sigma1"),
               ("tuning", "saturation_fraction"), ("controller", "velocity_filter_hz")}


def _refuse_unknown(where: str, keys, known, name: str, tables=None) -> None:
    """Refuse the first key not in ``known``, naming the nearest known one (of another table when
    ``tables``, ``{section: keys}``, holds it or a close match and ``known`` holds none)."""
    for key in keys:
        if key not in known:
            hint = nearest_key_hint(key, known)
            close_here = hint.startswith("; did you mean")
            for section, keys_there in (tables or {}).items():
                if key in keys_there:
                    hint = f"; it belongs in [{section}]"
                    break
                there = difflib.get_close_matches(str(key), [str(k) for k in keys_there], n=1, cutoff=0.8)
                if there and not close_here:
                    hint = f"; did you mean {there[0]!r} in [{section}]?"
            raise ValueError(f"{name}: unknown key {key!r} in {where}{hint}")


def schema_version(model: dict, name: str = "model") -> int:
    """The schema version of parsed model tables (1 when ``schema_version`` is absent).

    Parameters
    ----------
    model : dict
        Parsed TOML.
    name : str
        Used in messages.

    Returns
    -------
    int
    """
    version = model.get("schema_version", 1)
    if isinstance(version, bool) or not isinstance(version, int) or version not in SCHEMA:
        raise ValueError(f"{name}: schema_version must be one of {sorted(SCHEMA)}, got {version!r}")
    return version


def _number(section, key, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"[{section}] {key} must be a finite number, got {value!r}")
    return float(value)


def read_model(path) -> dict:
    """Read and check a model file.

    Parameters
    ----------
    path : str or Path
        A ``.toml`` model file.

    Returns
    -------
    dict
        The tables, numbers as floats.
    """
    path = Path(path)
    if path.suffix.lower() != ".toml":
        raise ValueError(f"model file must be a .toml file, got {path.name!r}")
    if path.is_dir():
        raise ValueError(f"model file {str(path)!r} is a folder, not a file")
    if not path.is_file():
        raise ValueError(f"model file {str(path)!r} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path.name}: not UTF-8 text (byte {exc.start}): a binary file is no model file") from None
    if not text.strip():
        raise ValueError(f"{path.name}: the model file is empty")
    try:
        model = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path.name}: not valid TOML ({exc})") from None
    return check_model(model, path.name)


def check_model(model: dict, name: str = "model") -> dict:
    """Check the tables of a model (see the module docstring).

    Parameters
    ----------
    model : dict
        Parsed TOML.
    name : str
        Used in messages.

    Returns
    -------
    dict
        The model, numbers as floats.
    """
    version = schema_version(model, name)
    schema = SCHEMA[version]
    _refuse_unknown("the top level", model, ("schema_version", "effects", *schema), name)
    for section in ("plant", "encoder", "sampling"):
        if section not in model:
            raise ValueError(f"{name}: missing table [{section}]")
    for section in (*schema, "effects"):
        if section in model and not isinstance(model[section], dict):
            raise ValueError(f"{name}: [{section}] must be a table, got {model[section]!r}")
    for effect, table in model.get("effects", {}).items():
        if not isinstance(table, dict):
            raise ValueError(f"{name}: [effects.{effect}] must be a table, got {table!r}")
    for section, known in schema.items():
        table = model.get(section, {})
        _refuse_unknown(f"[{section}]", table, known, name, {s: k for s, k in schema.items() if s != section})
        for key in list(table):
            if (section, key) in CHOICES and section != "controller":
                table[key] = _choice(section, key, table[key], name)
    missing = [k for k in PLANT_KEYS if k not in model["plant"]]
    if missing:
        raise ValueError(f"{name}: [plant] is missing {missing}")
    for section, key in (("encoder", "resolution"), ("sampling", "Ts")):
        if key not in model[section]:
            raise ValueError(f"{name}: [{section}] is missing {key!r}")
    substeps = model["sampling"].get("substeps")
    if substeps is not None and (isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1):
        raise ValueError(f"{name}: [sampling] substeps must be an integer >= 1, got {substeps!r}")
    for section in ("plant", "friction", "encoder", "sampling", "tuning"):
        for key, value in model.get(section, {}).items():
            if (section, key) in CHOICES or (section, key) == ("sampling", "substeps"):
                continue
            model[section][key] = val = _number(section, key, value)
            if (section, key) in POSITIVE and not val > 0:
                raise ValueError(f"{name}: [{section}] {key} must be > 0, got {val!r}")
            if (section, key) in NONNEGATIVE and val < 0:
                raise ValueError(f"{name}: [{section}] {key} must be >= 0, got {val!r}")
    friction = model.get("friction", {})
    if "static" in friction and friction["static"] < model["plant"]["coulomb"]:
        raise ValueError(f"{name}: [friction] static ({friction['static']!r}) must not be below [plant] coulomb "
                         f"({model['plant']['coulomb']!r}): Fs < Fc")
    if "controller" in model:
        ctrl = model["controller"]
        kind = ctrl.get("kind")
        if kind not in CONTROLLERS:
            raise ValueError(f"{name}: [controller] kind must be one of {sorted(CONTROLLERS)}, got {kind!r}")
        for key in CONTROLLERS[kind] + ("u_max",):
            if key not in ctrl:
                raise ValueError(f"{name}: [controller] {kind} needs {key!r}")
            ctrl[key] = _number("controller", key, ctrl[key])
        for key in ("Ka",) if kind == "pd_position" and "Ka" in ctrl else ():
            ctrl[key] = _number("controller", key, ctrl[key])
        for key, value in ctrl.items():  # a negative gain is a sign convention the laws do not have
            if key in CONTROLLER_POSITIVE and not value > 0:
                raise ValueError(f"{name}: [controller] {key} must be > 0, got {value!r}")
            if key in CONTROLLER_NONNEGATIVE and value < 0:
                raise ValueError(f"{name}: [controller] {key} must be >= 0, got {value!r}")
        for key in ("velocity", "ka"):
            if key in ctrl:
                ctrl[key] = _choice("controller", key, ctrl[key], name)
        if "velocity_filter_hz" in ctrl:
            ctrl["velocity_filter_hz"] = f = _number("controller", "velocity_filter_hz", ctrl["velocity_filter_hz"])
            if f < 0:  # NONNEGATIVE, checked here with the other controller keys
                raise ValueError(f"{name}: [controller] velocity_filter_hz must be >= 0 (0: no filter), got {f!r}")
            nyquist = 0.5 / model["sampling"]["Ts"]
            if f > 0 and not f < nyquist:
                raise ValueError(f"{name}: [controller] velocity_filter_hz = {f!r} Hz must lie below the Nyquist "
                                 f"frequency 1/(2 Ts) = {nyquist!r} Hz")
            if f > 0 and ctrl.get("velocity") == "mt":
                raise ValueError(f"{name}: [controller] velocity_filter_hz filters a difference velocity: it needs "
                                 "velocity = 'central' or 'backward', not 'mt'")
    clock_and_substeps(model, name)  # every reader gets a consistent clock, whether it uses it or not
    return model


#: Capture clock of a model file without ``[encoder] clock_period``: Ts / this many ticks.
DEFAULT_TICKS = 1000
#: Sub-steps per period of a model file without ``[sampling] substeps``.
DEFAULT_SUBSTEPS = 10


def is_whole(ratio: float) -> bool:
    """Whether ``ratio`` is a whole number to a relative 1e-6 (periods and ticks of float times).

    Parameters
    ----------
    ratio : float

    Returns
    -------
    bool
    """
    return abs(ratio - round(ratio)) <= 1e-6 * max(1.0, abs(ratio))


def clock_and_substeps(model: dict, name: str = "model") -> tuple:
    """The capture clock and sub-steps of a model, defaults filled in, checked against ``Ts``.

    Parameters
    ----------
    model : dict
        Tables with ``[sampling] Ts``.
    name : str
        Used in messages.

    Returns
    -------
    (float, str, int)
        ``clock_period`` in s, where it came from (``"model file"`` or the stated default
        ``Ts/1000`` for rigs without a capture clock in their data), and ``substeps``.
    """
    enc, sampling = model.get("encoder", {}), model["sampling"]
    Ts = float(sampling["Ts"])
    if "clock_period" in enc:
        clock, source = float(enc["clock_period"]), "model file"
    else:  # no capture clock in the data: a stated choice (docs/tuning.md)
        clock, source = Ts / DEFAULT_TICKS, f"default: Ts/{DEFAULT_TICKS}"
    if not clock < Ts or not is_whole(Ts / clock):
        raise ValueError(f"{name}: [encoder] clock_period = {clock!r} s: [sampling] Ts = {Ts!r} s must be a whole "
                         f"number (> 1) of clock ticks, got {Ts / clock!r}")
    ticks = int(round(Ts / clock))
    substeps = sampling.get("substeps", DEFAULT_SUBSTEPS)
    if ticks % substeps:
        raise ValueError(f"{name}: [sampling] substeps = {substeps}: a sub-step must be a whole number of clock "
                         f"ticks, but {ticks} ticks per period / {substeps} = {ticks / substeps!r}")
    return clock, source, int(substeps)


def _choice(section, key, value, name):
    allowed = CHOICES[(section, key)][0]
    if value not in allowed:
        raise ValueError(f"{name}: [{section}] {key} must be one of {allowed}, got {value!r}")
    return value


#: ``[effects.NAME]`` tables that define an effect (the others only record what a diagnosis added:
#: ``[plant]`` and ``[friction]`` hold those values).
EFFECT_TABLES = {
    "cogging": ("amplitude", "period", "phase"),
    "encoder_cyclic": ("amplitude", "period", "phase"),
    "input_delay": ("delay",),
    "input_disturbance": ("bias", "amplitude", "frequency", "phase"),
    "position_force": ("coefficients", "center", "half_range"),
}
#: Sine and cosine coefficients of harmonics 2..5 of a ``waveform = "harmonics"`` disturbance (the
#: fields of :class:`lae_jax.plant.effects.Harmonics`, named here so that reading a file needs no JAX).
HARMONIC_KEYS = ("s2", "c2", "s3", "c3", "s4", "c4", "s5", "c5")
#: Optional keys of a defining ``[effects.NAME]`` table: the disturbance's waveform
#: (``"sine"``, the default, ``"square"`` or ``"harmonics"``), the square wave's duty cycle in
#: (0, 1) (default 0.5) and the harmonics' coefficients in units of u (default 0).
EFFECT_OPTIONAL = {"input_disturbance": ("waveform", "duty", *HARMONIC_KEYS)}
WAVEFORMS = ("sine", "square", "harmonics")
#: ``[effects.NAME]`` tables that only record a fitted value, and their keys.
RECORDS = {"coulomb": ("coulomb",), "viscous": ("viscous",), "offset": ("offset",), "mass": ("mass",),
           "stribeck": ("static", "velocity")}


def _effect_table(model: dict, name: str, name_of_file: str) -> dict:
    table = model.get("effects", {}).get(name)
    if table is None:
        return {}
    if not isinstance(table, dict):
        raise ValueError(f"{name_of_file}: [effects.{name}] must be a table")
    keys = EFFECT_TABLES[name]
    _refuse_unknown(f"[effects.{name}]", table, keys + EFFECT_OPTIONAL.get(name, ()), name_of_file)
    missing = [k for k in keys if k not in table]
    if missing:
        raise ValueError(f"{name_of_file}: [effects.{name}] is missing {missing}")
    out = {k: _coefficients(name_of_file, table[k]) if k == "coefficients" else _number(f"effects.{name}", k, table[k])
           for k in keys}
    if out.get("half_range", 1.0) <= 0:
        raise ValueError(f"{name_of_file}: [effects.{name}] half_range must be > 0, got {out['half_range']!r}")
    for key in ("period", "frequency"):
        if key in out and not out[key] > 0:
            raise ValueError(f"{name_of_file}: [effects.{name}] {key} must be > 0, got {out[key]!r}")
    if out.get("delay", 0.0) < 0:
        raise ValueError(f"{name_of_file}: [effects.{name}] delay must be >= 0, got {out['delay']!r}")
    if name == "input_disturbance":
        out.update(_waveform(table, name_of_file))
    return out


def _waveform(table: dict, name_of_file: str) -> dict:
    """``square``, ``duty`` and ``harmonics`` of :class:`lae_jax.plant.effects.Disturbance` from
    ``waveform``, ``duty`` and the harmonic keys."""
    waveform = table.get("waveform", "sine")
    if waveform not in WAVEFORMS:
        raise ValueError(f"{name_of_file}: [effects.input_disturbance] waveform must be one of {WAVEFORMS}, "
                         f"got {waveform!r}")
    given = [k for k in HARMONIC_KEYS if k in table]
    if given and waveform != "harmonics":
        raise ValueError(f"{name_of_file}: [effects.input_disturbance] {given} are the harmonics' coefficients: "
                         "they need waveform = 'harmonics'")
    if waveform == "harmonics":
        from lae_jax.plant.effects import Harmonics

        if "duty" in table:
            raise ValueError(f"{name_of_file}: [effects.input_disturbance] duty is the square wave's: it needs "
                             "waveform = 'square'")
        values = {k: _number("effects.input_disturbance", k, table[k]) for k in given}
        return {"square": 0.0, "harmonics": Harmonics(**values)}
    if "duty" not in table:
        return {"square": float(waveform == "square")}
    if waveform != "square":
        raise ValueError(f"{name_of_file}: [effects.input_disturbance] duty is the square wave's: it needs "
                         "waveform = 'square'")
    duty = _number("effects.input_disturbance", "duty", table["duty"])
    if not 0 < duty < 1:
        raise ValueError(f"{name_of_file}: [effects.input_disturbance] duty must lie in (0, 1), got {duty!r}")
    return {"square": 1.0, "duty": duty}


def _coefficients(name_of_file: str, value) -> list:
    """The Legendre coefficients of ``[effects.position_force]``: a list of 1 to 4 finite numbers."""
    from lae_jax.plant.effects import POSITION_DEGREE

    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= POSITION_DEGREE:
        raise ValueError(f"{name_of_file}: [effects.position_force] coefficients must be a list of 1 to "
                         f"{POSITION_DEGREE} numbers (degrees 1..{POSITION_DEGREE}), got {value!r}")
    return [_number("effects.position_force", f"coefficients[{i}]", c) for i, c in enumerate(value)]


def rig_model(model: dict, name: str = "model"):
    """The :class:`lae_jax.plant.effects.RigModel` a checked model file describes.

    Parameters
    ----------
    model : dict
        Output of :func:`read_model` or :func:`check_model`.
    name : str
        Used in messages.

    Returns
    -------
    lae_jax.plant.effects.RigModel
    """
    from lae_jax.plant import effects as ef

    unknown = sorted(set(model.get("effects", {})) - set(ef.VOCABULARY))
    if unknown:
        near = difflib.get_close_matches(unknown[0], ef.VOCABULARY, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ValueError(f"{name}: unknown effect table(s) {unknown}; the vocabulary is {ef.VOCABULARY}{hint}")
    for record, keys in RECORDS.items():
        table = model.get("effects", {}).get(record)
        if isinstance(table, dict):
            _refuse_unknown(f"[effects.{record}]", table, keys, name)
            for key, value in table.items():
                if _number(f"effects.{record}", key, value) <= 0 and (record, key) == ("stribeck", "velocity"):
                    raise ValueError(f"{name}: [effects.stribeck] velocity must be > 0, got {value!r}")
    plant, friction = model["plant"], model.get("friction", {})
    parts = {k: _effect_table(model, k, name) for k in EFFECT_TABLES}
    return ef.RigModel(
        mass=plant["mass"], force_constant=plant["force_constant"], viscous=plant["viscous"],
        coulomb=plant["coulomb"], offset=plant["offset"],
        stribeck=ef.Stribeck(friction.get("static", 0.0), friction.get("stribeck_velocity", ef.Stribeck().velocity)),
        cogging=ef.Periodic(**parts["cogging"]) if parts["cogging"] else ef.Periodic(),
        encoder_cyclic=ef.Periodic(**parts["encoder_cyclic"]) if parts["encoder_cyclic"] else ef.Periodic(),
        input_delay=parts["input_delay"].get("delay", 0.0),
        input_disturbance=ef.Disturbance(**parts["input_disturbance"]) if parts["input_disturbance"] else ef.Disturbance(),
        back_emf=plant.get("back_emf", 0.0), amplifier_hz=plant.get("amplifier_hz", 0.0),
        lugre=ef.LuGre(friction.get("sigma0", ef.LuGre().sigma0), friction.get("sigma1", ef.LuGre().sigma1)),
        position_force=ef.position_force_params(**parts["position_force"]) if parts["position_force"] else ef.PositionForce(),
    )


def _choice_of(model: dict, section: str, key: str):
    return model.get(section, {}).get(key, CHOICES[(section, key)][1])


def rig_options(model: dict):
    """The static plant and count choices of a checked model file.

    Parameters
    ----------
    model : dict
        Output of :func:`read_model` or :func:`check_model`.

    Returns
    -------
    lae_jax.plant.axis.RigOptions
        The file's choices; absent keys take the diagnosis's defaults.
    """
    from lae_jax.plant.axis import RigOptions

    return RigOptions(friction_law=_choice_of(model, "friction", "law"),
                      back_emf_law=_choice_of(model, "plant", "back_emf_law"),
                      input_law=_choice_of(model, "plant", "input_law"), count=_choice_of(model, "encoder", "count"))


def controller(model: dict):
    """The controller gains and law of a checked model file's ``[controller]``, or None.

    Parameters
    ----------
    model : dict
        Output of :func:`read_model` or :func:`check_model`.

    Returns
    -------
    tuple or None
        ``(gains, law)``: :class:`lae_jax.control.law.PIVelocity` or
        :class:`lae_jax.control.law.PDPosition` with ``u_max``, and its
        :class:`lae_jax.control.law.ControllerLaw` (absent keys: the rig simulation's default,
        :func:`lae_jax.control.law.default_law`).
    """
    from lae_jax.control import law as cl

    ctrl = model.get("controller")
    if ctrl is None:
        return None
    if ctrl["kind"] == "pd_position":
        gains = cl.PDPosition(ctrl["kp"], ctrl["kv"], ctrl.get("Ka", 0.0), ctrl["u_max"])
    else:
        gains = cl.PIVelocity(ctrl["Kp"], ctrl["Ki"], ctrl["Ka"], ctrl["u_max"])
    default = cl.default_law(gains)
    return gains, cl.ControllerLaw(ctrl.get("velocity", default.velocity), ctrl.get("ka", default.ka),
                                   float(ctrl.get("velocity_filter_hz", 0.0)))


def model_tables(rig, base: dict, added=()) -> dict:
    """Model-file tables for ``rig``, keeping ``base``'s encoder, sampling and controller.

    Parameters
    ----------
    rig : lae_jax.plant.effects.RigModel
        Model to write.
    base : dict
        The nominal model file it extends (its choice keys are kept; the tables are written at
        :data:`SCHEMA_VERSION`).
    added : sequence of str
        Effects a diagnosis added, each written as an ``[effects.NAME]`` table (the defining
        table for cogging, encoder_cyclic, position_force, input_delay, input_disturbance; a record of the
        fitted value for the others, whose values live in ``[plant]``/``[friction]``).

    Returns
    -------
    dict
        Tables ready for :func:`write_model`.
    """
    from lae_jax.plant import effects as ef

    f = lambda v: float(v)  # noqa: E731  (numpy and JAX scalars to plain floats)
    out = {k: dict(v) for k, v in base.items() if isinstance(v, dict) and k != "effects"}
    out = {"schema_version": SCHEMA_VERSION, **out}
    out["plant"] = {**out["plant"], "mass": f(rig.mass), "force_constant": f(rig.force_constant),
                    "viscous": f(rig.viscous), "coulomb": f(rig.coulomb), "offset": f(rig.offset)}
    for key in ("back_emf", "amplifier_hz"):  # written when present, so version-1 bases stay lean
        if f(getattr(rig, key)) != 0.0 or key in out["plant"]:
            out["plant"][key] = f(getattr(rig, key))
    if f(rig.stribeck.static) > f(rig.coulomb) or "friction" in out:
        out["friction"] = {**out.get("friction", {}), "static": max(f(rig.stribeck.static), f(rig.coulomb)),
                           "stribeck_velocity": f(rig.stribeck.velocity)}
    if tuple(map(f, rig.lugre)) != tuple(ef.LuGre()) or "sigma0" in out.get("friction", {}):
        out.setdefault("friction", {}).update(sigma0=f(rig.lugre.sigma0), sigma1=f(rig.lugre.sigma1))
    effects = {}
    for name in list(base.get("effects", {})) + [n for n in added if n not in base.get("effects", {})]:
        if name in EFFECT_TABLES:
            part = getattr(rig, name)
            if name == "input_delay":
                effects[name] = {"delay": f(part)}
            elif name == "position_force":
                effects[name] = {"coefficients": [f(c) for c in part.coefficients], "center": f(part.center),
                                 "half_range": f(part.half_range)}
            else:
                effects[name] = {k: f(getattr(part, k)) for k in EFFECT_TABLES[name]}
            if name == "input_disturbance":
                effects[name].update(_waveform_keys(part))
        elif name == "stribeck":
            effects[name] = {"static": f(rig.stribeck.static), "velocity": f(rig.stribeck.velocity)}
        else:
            effects[name] = {name: f(getattr(rig, name))}
    if effects:
        out["effects"] = effects
    return out


def _waveform_keys(d) -> dict:
    """``waveform``/``duty`` or harmonic keys of a disturbance (none for a sine, the default)."""
    square = float(d.square)
    if square not in (0.0, 1.0):
        raise ValueError(f"input_disturbance.square = {square!r}: a model file holds a sine (0) or a square wave (1)")
    harmonics = {k: float(c) for k, c in zip(HARMONIC_KEYS, d.harmonics)}
    if any(c != 0.0 for c in harmonics.values()):
        if square == 1.0:
            raise ValueError("input_disturbance: a model file holds harmonics on a sine fundamental, "
                             "not on a square wave")
        return {"waveform": "harmonics", **harmonics}
    return {"waveform": "square", "duty": float(d.duty)} if square == 1.0 else {}


def write_model(path, tables: dict):
    """Check ``tables`` as a model and write them as TOML atomically.

    Parameters
    ----------
    path : str or Path
        Destination ``.toml``.
    tables : dict
        Model tables (see :func:`model_tables`).

    Returns
    -------
    Path
    """
    import copy

    import tomli_w

    from lae_jax.io.atomic import write_text_atomic

    path = Path(path)
    if path.suffix.lower() != ".toml":
        raise ValueError(f"model file must be a .toml file, got {path.name!r}")
    checked = check_model(copy.deepcopy(tables), path.name)
    rig_model(checked, path.name)
    return write_text_atomic(path, tomli_w.dumps(tables))
