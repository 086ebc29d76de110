"""``lae-tune diagnose``: the diagnosis of :mod:`lae_jax.diagnosis` with its report files and plots.

The numerics (checks, force residual, greedy effect search, block bootstrap, re-simulation and
the report) are :func:`lae_jax.diagnosis.run_diagnosis`; this module writes ``diagnosis.json``,
``residual.csv``, ``extended_model.toml``, ``summary.txt`` and the PNGs.
"""
from __future__ import annotations

import csv
import io as _io
from pathlib import Path

import numpy as np

from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis.api import progress_steps, run_diagnosis
from lae_jax.diagnosis.search import MAX_EFFECTS, MIN_GAIN, PARAMETER_TOLERANCE, STAGE_STEPS
from lae_jax.io.atomic import write_json_atomic, write_text_atomic
from lae_jax.io.model_file import write_model


def total_steps(max_effects: int = MAX_EFFECTS, validation: bool = False, files: bool = True) -> int:
    """Steps :func:`diagnose` reports to ``progress``: the diagnosis's, and the files' and plots' when written.

    Parameters
    ----------
    max_effects : int
    validation : bool
        Whether a validation log is given.
    files : bool
        Whether ``out_dir`` is given.

    Returns
    -------
    int
    """
    return progress_steps(max_effects, validation) + STAGE_STEPS * bool(files)


def diagnose(log, model: dict, out_dir=None, cutoff_hz: float = idf.CUTOFF_HZ, min_gain: float = MIN_GAIN,
             max_effects: int = MAX_EFFECTS, seed: int = 0, plots: bool = True, progress=None,
             parameter_tolerance: float = PARAMETER_TOLERANCE, validation_log=None) -> dict:
    """Diagnose a log against a model; write the report files when ``out_dir`` is given.

    Parameters
    ----------
    log : lae_jax.io.logs.Log
        Measured record.
    model : dict
        Checked model tables (:func:`lae_jax.io.model_file.read_model`).
    out_dir : str or Path, optional
        Writes ``diagnosis.json``, ``residual.csv``, ``extended_model.toml``, ``summary.txt`` and
        PNGs there.
    cutoff_hz, min_gain, max_effects, seed, progress, parameter_tolerance, validation_log
        As in :func:`lae_jax.diagnosis.diagnose`.
    plots : bool
        Write the PNGs.

    Returns
    -------
    dict
        Content of ``diagnosis.json``.
    """
    d = run_diagnosis(log, model, cutoff_hz, min_gain, max_effects, seed, progress, parameter_tolerance,
                      validation_log)
    if out_dir is not None:
        if progress:
            progress("files and plots", 0)
        out = Path(out_dir)
        write_json_atomic(out / "diagnosis.json", d.report)
        write_text_atomic(out / "residual.csv", _residual_csv(log, d.prep, d.before, d.after))
        write_model(out / "extended_model.toml", d.extended)
        write_text_atomic(out / "summary.txt", d.report["summary"])
        if plots:
            from tuning.diagnose.plots import write_plots

            write_plots(out, log, d.prep, d.before, d.after, d.x_before, d.x_after, d.report)
        if progress:
            progress("written", STAGE_STEPS)
    return d.report


def _residual_csv(log, prep, before: idf.Fit, after: idf.Fit) -> str:
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", "residual_before", "residual_after", "used"])
    used = (np.asarray(prep.train) | np.asarray(prep.held)).astype(int)
    for row in zip(log.t, before.residual, after.residual, used):
        w.writerow([f"{row[0]:.9g}", f"{row[1]:.9g}", f"{row[2]:.9g}", row[3]])
    return buf.getvalue()
