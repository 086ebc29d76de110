"""The nominal model of a rig as a TOML file (docs/design.md section 5), read and checked.

``[plant]`` mass, force_constant (N per unit of u), viscous (N s/m, back-EMF included), coulomb,
offset; ``[friction]`` static, stribeck_velocity (optional); ``[encoder]`` resolution;
``[sampling]`` Ts; ``[controller]`` (when the log is closed-loop) with ``kind = "pi_velocity"``
(Kp, Ki, Ka) or ``kind = "pd_position"`` (kp, kv), and u_max; ``[effects.NAME]`` tables for
fitted extensions.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

PLANT_KEYS = ("mass", "force_constant", "viscous", "coulomb", "offset")
CONTROLLERS = {"pi_velocity": ("Kp", "Ki", "Ka"), "pd_position": ("kp", "kv")}
POSITIVE = {("plant", "mass"), ("plant", "force_constant"), ("encoder", "resolution"), ("sampling", "Ts")}
NONNEGATIVE = {("plant", "viscous"), ("plant", "coulomb"), ("friction", "static"), ("friction", "stribeck_velocity")}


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
    if not path.is_file():
        raise ValueError(f"model file {str(path)!r} does not exist")
    try:
        model = tomllib.loads(path.read_text(encoding="utf-8"))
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
    for section in ("plant", "encoder", "sampling"):
        if not isinstance(model.get(section), dict):
            raise ValueError(f"{name}: missing table [{section}]")
    missing = [k for k in PLANT_KEYS if k not in model["plant"]]
    if missing:
        raise ValueError(f"{name}: [plant] is missing {missing}")
    for section, key in (("encoder", "resolution"), ("sampling", "Ts")):
        if key not in model[section]:
            raise ValueError(f"{name}: [{section}] is missing {key!r}")
    for section in ("plant", "friction", "encoder", "sampling"):
        for key, value in model.get(section, {}).items():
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
    return model


#: ``[effects.NAME]`` tables that define an effect (the others only record what a diagnosis added:
#: ``[plant]`` and ``[friction]`` hold those values).
EFFECT_TABLES = {
    "cogging": ("amplitude", "period", "phase"),
    "encoder_cyclic": ("amplitude", "period", "phase"),
    "input_delay": ("delay",),
    "input_disturbance": ("bias", "amplitude", "frequency", "phase"),
}


def _effect_table(model: dict, name: str, name_of_file: str) -> dict:
    table = model.get("effects", {}).get(name)
    if table is None:
        return {}
    if not isinstance(table, dict):
        raise ValueError(f"{name_of_file}: [effects.{name}] must be a table")
    keys = EFFECT_TABLES[name]
    missing = [k for k in keys if k not in table]
    if missing:
        raise ValueError(f"{name_of_file}: [effects.{name}] is missing {missing}")
    out = {k: _number(f"effects.{name}", k, table[k]) for k in keys}
    for key in ("period", "frequency"):
        if key in out and not out[key] > 0:
            raise ValueError(f"{name_of_file}: [effects.{name}] {key} must be > 0, got {out[key]!r}")
    if out.get("delay", 0.0) < 0:
        raise ValueError(f"{name_of_file}: [effects.{name}] delay must be >= 0, got {out['delay']!r}")
    return out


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
        raise ValueError(f"{name}: unknown effect table(s) {unknown}; the vocabulary is {ef.VOCABULARY}")
    plant, friction = model["plant"], model.get("friction", {})
    parts = {k: _effect_table(model, k, name) for k in EFFECT_TABLES}
    return ef.RigModel(
        mass=plant["mass"], force_constant=plant["force_constant"], viscous=plant["viscous"],
        coulomb=plant["coulomb"], offset=plant["offset"],
        stribeck=ef.Stribeck(friction.get("static", 0.0), friction.get("stribeck_velocity", 1e-3) or 1e-3),
        cogging=ef.Periodic(**parts["cogging"]) if parts["cogging"] else ef.Periodic(),
        encoder_cyclic=ef.Periodic(**parts["encoder_cyclic"]) if parts["encoder_cyclic"] else ef.Periodic(),
        input_delay=parts["input_delay"].get("delay", 0.0),
        input_disturbance=ef.Disturbance(**parts["input_disturbance"]) if parts["input_disturbance"] else ef.Disturbance(),
    )


def model_tables(rig, base: dict, added=()) -> dict:
    """Model-file tables for ``rig``, keeping ``base``'s encoder, sampling and controller.

    Parameters
    ----------
    rig : lae_jax.plant.effects.RigModel
        Model to write.
    base : dict
        The nominal model file it extends.
    added : sequence of str
        Effects a diagnosis added, each written as an ``[effects.NAME]`` table (the defining
        table for cogging, encoder_cyclic, input_delay, input_disturbance; a record of the
        fitted value for the others, whose values live in ``[plant]``/``[friction]``).

    Returns
    -------
    dict
        Tables ready for :func:`write_model`.
    """
    f = lambda v: float(v)  # noqa: E731  (numpy and JAX scalars to plain floats)
    out = {k: dict(v) for k, v in base.items() if isinstance(v, dict) and k != "effects"}
    out["plant"] = {**out["plant"], "mass": f(rig.mass), "force_constant": f(rig.force_constant),
                    "viscous": f(rig.viscous), "coulomb": f(rig.coulomb), "offset": f(rig.offset)}
    if f(rig.stribeck.static) > f(rig.coulomb) or "friction" in out:
        out["friction"] = {"static": max(f(rig.stribeck.static), f(rig.coulomb)),
                           "stribeck_velocity": f(rig.stribeck.velocity)}
    effects = {}
    for name in list(base.get("effects", {})) + [n for n in added if n not in base.get("effects", {})]:
        if name in EFFECT_TABLES:
            part = getattr(rig, name)
            effects[name] = {"delay": f(part)} if name == "input_delay" else {k: f(getattr(part, k)) for k in EFFECT_TABLES[name]}
        elif name == "stribeck":
            effects[name] = {"static": f(rig.stribeck.static), "velocity": f(rig.stribeck.velocity)}
        else:
            effects[name] = {name: f(getattr(rig, name))}
    if effects:
        out["effects"] = effects
    return out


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
