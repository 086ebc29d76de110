"""Small file helpers: every file is written atomically (temporary file, then rename)."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def _atomic_target(path) -> tuple[Path, int, str]:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)  # mkstemp makes the file private; give it the permissions open() would
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return path, fd, tmp


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` to ``path`` so readers never see a partial file.

    Parameters
    ----------
    path : str or Path
        Destination; parent folders are created.
    text : str
        Content.

    Returns
    -------
    Path
        The destination.
    """
    path, fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json_atomic(path, obj) -> Path:
    """Write ``obj`` as indented JSON, atomically.

    Parameters
    ----------
    path : str or Path
        Destination.
    obj : object
        JSON-serialisable data (NaN is refused: it is not JSON).

    Returns
    -------
    Path
        The destination.
    """
    return write_text_atomic(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def save_figure_atomic(fig, path, dpi: int = 110) -> Path:
    """Save a matplotlib figure atomically and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Figure to save.
    path : str or Path
        Destination (format from the suffix).
    dpi : int
        Resolution.

    Returns
    -------
    Path
        The destination.
    """
    import matplotlib.pyplot as plt

    path, fd, tmp = _atomic_target(path)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        plt.close(fig)
    return path
