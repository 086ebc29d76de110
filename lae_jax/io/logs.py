"""Measured logs: reading ``.npz``, ``.csv`` and EMPS-layout ``.mat`` files (docs/design.md section 5).

A log holds ``t`` (s, uniform within 0.1 % of its mean step), ``x`` (m, the encoder position),
``u`` (the controller output) and optionally ``v_ref`` or ``x_ref``.  Every problem is a
``ValueError`` that names it: an unknown format, a missing column, NaN, non-increasing or
non-uniform time, a position off the stated encoder grid.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

from lae_jax.validation import check_finite_array, check_positive, check_uniform_time

REQUIRED = ("t", "x", "u")
OPTIONAL = ("v_ref", "x_ref")
FORMATS = (".npz", ".csv", ".mat")
EMPS_KEYS = ("t", "qm", "vir", "gtau", "qg", "kp", "kv")
TIME_TOLERANCE = 1e-3  # relative deviation of any time step from the mean step
GRID_TOLERANCE = 1e-6  # counts: how far a position may sit from the encoder grid


class Log(NamedTuple):
    """A measured record.

    Attributes
    ----------
    t : numpy.ndarray [K]
        Time in s.
    x : numpy.ndarray [K]
        Encoder position in m.
    u : numpy.ndarray [K]
        Controller output (V for the EMPS drive).
    v_ref, x_ref : numpy.ndarray [K] or None
        Reference velocity (m/s) or position (m), when the log has one.
    Ts : float
        Mean sampling period in s.
    meta : dict
        What the file says beyond the columns (the EMPS drive and loop gains).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    v_ref: object
    x_ref: object
    Ts: float
    meta: dict


def emps_path() -> Path:
    """Path of the EMPS estimation record shipped with the package.

    Returns
    -------
    pathlib.Path
        ``lae_jax/data/emps/DATA_EMPS.mat`` (see the README beside it for its citation).
    """
    return Path(str(resources.files("lae_jax") / "data" / "emps" / "DATA_EMPS.mat"))


def emps_model_path() -> Path:
    """Path of the nominal EMPS model shipped beside the record (mass and viscous friction only).

    Returns
    -------
    pathlib.Path
        ``lae_jax/data/emps/nominal_model.toml``.
    """
    return emps_path().with_name("nominal_model.toml")


def _columns_npz(path):
    import zipfile

    try:
        data = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:  # truncated or not an archive at all
        raise ValueError(f"{path.name}: not a readable .npz archive ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{path.name}: a .npz log must be an archive of named columns (np.savez), not a "
                         "single array")
    try:
        with data:
            return {k: np.asarray(data[k]) for k in data.files}, {}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:  # a member cut short
        raise ValueError(f"{path.name}: not a readable .npz archive ({type(exc).__name__}: {exc})") from None


#: Column separators a CSV log may use; the header row says which.
DELIMITERS = (",", ";", "\t")


def _columns_csv(path):
    try:
        with open(path, encoding="utf-8-sig") as f:  # a byte-order mark is no part of the first name
            text = f.read()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path.name}: not UTF-8 text (byte {exc.start}); save the CSV as UTF-8") from None
    if not text.strip():
        raise ValueError(f"{path.name}: the log file is empty")
    header = text.split("\n", 1)[0]
    found = [d for d in DELIMITERS if d in header]
    if len(found) > 1:
        raise ValueError(f"{path.name}: the header row mixes separators {found}; use one of {list(DELIMITERS)}")
    import io

    try:
        table = np.genfromtxt(io.StringIO(text), delimiter=found[0] if found else ",", names=True, dtype=float,
                              deletechars="", autostrip=True)
    except ValueError as exc:
        raise ValueError(f"{path.name}: not a numeric CSV with a header row ({exc})") from None
    if table.dtype.names is None:
        raise ValueError(f"{path.name}: the CSV needs a header row naming the columns t, x, u")
    return {name: np.atleast_1d(table[name]) for name in table.dtype.names}, {}


def _columns_mat(path):
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        raw = loadmat(path)
    except (MatReadError, ValueError, OSError, NotImplementedError) as exc:
        raise ValueError(f"{path.name}: not a readable MATLAB file ({exc})") from None
    missing = [k for k in EMPS_KEYS if k not in raw]
    if missing:
        raise ValueError(f"{path.name}: a .mat log must have the EMPS layout {EMPS_KEYS}; missing {missing}")
    col = lambda k: np.asarray(raw[k], float).ravel()  # noqa: E731
    scalar = lambda k: float(np.asarray(raw[k]).ravel()[0])  # noqa: E731
    meta = {"layout": "EMPS", "gtau": scalar("gtau"), "kp": scalar("kp"), "kv": scalar("kv")}
    return {"t": col("t"), "x": col("qm"), "u": col("vir"), "x_ref": col("qg")}, meta


def check_on_grid(name: str, x, resolution: float) -> None:
    """Refuse positions that are not on the encoder grid.

    Parameters
    ----------
    name : str
        Used in messages.
    x : array
        Positions in m.
    resolution : float
        Encoder resolution in m, > 0.
    """
    check_positive("resolution", resolution, "m")
    x = np.asarray(x, float)
    # a grid step of exactly 1 on a sub-metre encoder: counts given as positions (x would move by metres)
    if resolution < 0.5 and np.ptp(x) >= 1 and np.all(x == np.round(x)):
        raise ValueError(f"{name}: every position is a whole number (a grid step of 1): encoder counts, not m; "
                         f"give x in m (counts x the resolution {resolution!r} m)")
    off = np.abs(x / resolution - np.round(x / resolution))
    if off.max() > GRID_TOLERANCE:
        i = int(np.argmax(off))
        raise ValueError(
            f"{name}: position x[{i}] = {float(x[i])!r} m is not on the encoder grid of {resolution!r} m "
            f"(off by {off[i]:.3g} count); wrong resolution or units (mm instead of m?)"
        )


def read_log(path, resolution: float | None = None) -> Log:
    """Read a measured log and check it.

    Parameters
    ----------
    path : str or Path
        A ``.npz``, ``.csv`` (header row) or EMPS-layout ``.mat`` file.
    resolution : float, optional
        Encoder resolution in m; when given, every position must sit on its grid.

    Returns
    -------
    Log
    """
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"log format must be one of {FORMATS}, got {path.suffix or 'no extension'!r} ({path.name})")
    if path.is_dir():
        raise ValueError(f"log file {str(path)!r} is a folder, not a file")
    if not path.is_file():
        raise ValueError(f"log file {str(path)!r} does not exist")
    reader = {".npz": _columns_npz, ".csv": _columns_csv, ".mat": _columns_mat}[path.suffix.lower()]
    cols, meta = reader(path)
    missing = [k for k in REQUIRED if k not in cols]
    if missing:
        raise ValueError(f"{path.name}: missing column(s) {missing}; a log needs {REQUIRED} and may have {OPTIONAL}")
    if "x" in cols and cols["x"].dtype.kind in "iub":
        raise ValueError(f"{path.name}: column x holds {cols['x'].dtype} values: encoder counts? A log's x is the "
                         "position in m (counts x the resolution), as floats")
    n = cols["t"].shape
    for key in REQUIRED + OPTIONAL:
        if key in cols:
            if cols[key].ndim != 1 or cols[key].shape != n:
                raise ValueError(f"{path.name}: column {key} must be 1-D with the length of t {n}, got {cols[key].shape}")
            if cols[key].dtype.kind not in "fiu":
                raise ValueError(f"{path.name}: column {key} must hold numbers, got dtype {cols[key].dtype}")
            cols[key] = cols[key].astype(float)
            check_finite_array(f"{path.name}: column {key}", cols[key])
    Ts = check_uniform_time(f"{path.name}: column t", cols["t"], rtol=TIME_TOLERANCE)
    if resolution is not None:
        check_on_grid(path.name, cols["x"], resolution)
    return Log(cols["t"], cols["x"], cols["u"], cols.get("v_ref"), cols.get("x_ref"), Ts, meta)
