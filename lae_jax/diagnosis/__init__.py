"""Diagnosis from measured data: what a rig model gets wrong on a log, why, and the gain of fixing it.

Modules: :mod:`~lae_jax.diagnosis.identify` (force residual and the fit of every effect),
:mod:`~lae_jax.diagnosis.checks` (log against model), :mod:`~lae_jax.diagnosis.significance`
(block bootstrap), :mod:`~lae_jax.diagnosis.floor` (noise floor and verdict),
:mod:`~lae_jax.diagnosis.search` (greedy effect search),
:mod:`~lae_jax.diagnosis.resimulate` (re-simulation with the model's controller),
:mod:`~lae_jax.diagnosis.recovery` (recovered parameters against a known truth),
:mod:`~lae_jax.diagnosis.summary` and :mod:`~lae_jax.diagnosis.api` (:func:`diagnose`);
:mod:`~lae_jax.diagnosis.synthetic` generates synthetic logs with one hidden effect to test it on.
"""
from lae_jax.diagnosis.api import Diagnosis, diagnose, plant_summary, progress_steps, run_diagnosis
from lae_jax.diagnosis.checks import check_log_against_model
from lae_jax.diagnosis.floor import noise_floor, verdict
from lae_jax.diagnosis.recovery import TOLERANCE, parameter_errors
from lae_jax.diagnosis.resimulate import controller_of, controller_output, reference_of, resimulate
from lae_jax.diagnosis.search import (EFFECT_PARAMS, MAX_EFFECTS, MIN_GAIN, PARAMETER_TOLERANCE, candidates, cause_params,
                                      changed_parameters, effect_params, search)
from lae_jax.diagnosis.significance import BLOCK_S, BOOTSTRAP, bootstrap_ratio, held_out_blocks
from lae_jax.diagnosis.summary import summary_text

__all__ = ["Diagnosis", "diagnose", "run_diagnosis", "plant_summary", "check_log_against_model", "TOLERANCE",
           "parameter_errors", "controller_of", "controller_output", "reference_of", "resimulate", "EFFECT_PARAMS",
           "MAX_EFFECTS", "progress_steps", "MIN_GAIN", "candidates", "effect_params", "PARAMETER_TOLERANCE", "cause_params",
           "changed_parameters", "search", "BLOCK_S", "BOOTSTRAP",
           "bootstrap_ratio", "held_out_blocks", "summary_text", "noise_floor", "verdict"]
