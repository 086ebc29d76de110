"""One run, one output set: every command writes into a staging folder and swaps it in at the end.

A run writes its files into ``<out>.tmp-<pid>`` beside ``--out``; when it succeeds, a manifest
(:data:`MANIFEST`: the command, its arguments, the files) is added and the folder replaces
``--out``. A failed or interrupted run leaves ``--out`` as it was and removes its staging folder, so
a folder never mixes the files of two runs (new gains beside old plots) and never keeps half a run.
``--out`` may be a new folder, an empty one, or one a previous run wrote (it has the manifest);
any other non-empty folder is refused before work starts, so a user's own files are never deleted.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from contextlib import contextmanager
from pathlib import Path

#: The file that marks a folder as one run's output set.
MANIFEST = "lae-tune-run.json"


def problem(out, inputs=()) -> str | None:
    """Why ``out`` cannot take a run's files (None: it can), checked before any work.

    Parameters
    ----------
    out : str or Path
    inputs : sequence of str or Path
        Files the run reads: none may lie inside ``out``, which the run replaces.

    Returns
    -------
    str or None
    """
    path = Path(out)
    for given in inputs:
        if path.resolve() in Path(given).resolve().parents:
            return f"holds the input {given}, which the run's output set would replace; write elsewhere"
    if path.exists() and not path.is_dir():
        return "is a file, not a folder"
    beside = path.parent  # the staging folder is made here, and swapped in by a rename
    while not beside.exists():
        beside = beside.parent
    if not beside.is_dir():
        return f"{beside} is a file, not a folder"
    if not os.access(beside, os.W_OK | os.X_OK):
        return f"{beside} is not writable"
    if path.is_dir() and any(path.iterdir()) and not (path / MANIFEST).is_file():
        return (f"holds files that no lae-tune run wrote (no {MANIFEST}); give an empty or new folder, so that "
                "nothing of yours is replaced")
    return None


@contextmanager
def staged(out, command: str, argv):
    """Stage a run's files and swap them in as ``out`` when the block ends without an exception.

    Parameters
    ----------
    out : str or Path
        The folder the user asked for (checked by :func:`problem`).
    command : str
        The subcommand, recorded in the manifest.
    argv : sequence of str
        Its arguments, recorded in the manifest.

    Yields
    ------
    pathlib.Path
        The staging folder to write into.
    """
    out = Path(out)
    stage = out.parent / f"{out.name}.tmp-{os.getpid()}"
    if stage.exists():  # left by a process of the same id that was killed
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    files = sorted(str(p.relative_to(stage)) for p in stage.rglob("*") if p.is_file())
    manifest = {"command": command, "argv": list(argv), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "files": files}
    (stage / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    if out.exists():
        old = out.parent / f"{out.name}.old-{os.getpid()}"
        out.rename(old)
        stage.rename(out)
        shutil.rmtree(old)
    else:
        stage.rename(out)
