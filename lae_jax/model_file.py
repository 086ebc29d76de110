"""The nominal model of a rig as a TOML file (DESIGN.md section 5), read and checked.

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
