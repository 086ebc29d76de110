"""The closed loop over a batch of plant draws: one controller and one estimator, every draw vmapped."""
from __future__ import annotations

from functools import partial

import jax

from lae_jax.control.loop import EstimatorGains, LoopConfig, LoopResult, check_edge_slots, closed_loop
from lae_jax.devices import over_devices
from lae_jax.params import EncoderSpec
from lae_jax.plant.draws import PlantDraws
from lae_jax.plant.effects import check_absent, without_forces


def loop_batch(controller, estimator: EstimatorGains, draws: PlantDraws, v_ref, a_ref, spec: EncoderSpec,
               config: LoopConfig = LoopConfig(), fields: tuple | None = None, absent: tuple | None = None):
    """Closed loop over every plant draw for one controller and one estimator (time-major ``[K, D]``).

    Parameters
    ----------
    controller : lae_jax.control.law.PIVelocity
        Kp, Ki, Ka and the saturation (e.g. :func:`lae_jax.plant.rig.paper_controller`).
    estimator : lae_jax.control.loop.EstimatorGains
        LAE gains, switching thresholds and the parameters of a peer estimator in the loop.
    draws : lae_jax.plant.draws.PlantDraws
        Plants and encoder phases, leading axis ``D``.
    v_ref, a_ref : array [K]
        Reference velocity (m/s) and acceleration (m/s^2).
    spec : EncoderSpec
        Encoder and sampling.
    config : LoopConfig
        Loop choices (estimator, surrogates).
    fields : tuple of str, optional
        The :class:`~lae_jax.control.loop.LoopResult` fields wanted (e.g.
        :data:`lae_jax.control.scores.SCORED_FIELDS`); the others come back as None, and what only
        they need is neither computed nor written (a quarter to a third of a scored loop's time).
        ``edge_overflow`` is always kept (checked here). Default: every field.
    absent : tuple of str, optional
        The forces zero in every draw, which the sub-steps skip
        (:func:`lae_jax.plant.effects.absent_forces`); default: those of ``draws``. A caller
        whose draws are traced (inside its own ``jit``) passes those of the concrete draws.

    Returns
    -------
    lae_jax.control.loop.LoopResult
        Fields of shape [K, D], one column per draw.

    Raises
    ------
    ValueError
        When a name in ``fields`` is not a field of the result; outside a trace, when a period
        held more edges than the estimator's edge slots; when ``absent`` names a force that a
        concrete draw has.
    """
    fields = result_fields(fields)
    absent = check_absent(draws.plants, absent)
    res = _loop_batch(controller, estimator, draws, v_ref, a_ref, spec, config, fields, absent)
    check_edge_slots(res, config)
    return res


def result_fields(fields) -> tuple | None:
    """``fields`` as a checked tuple of :class:`~lae_jax.control.loop.LoopResult` names (None: all).

    Parameters
    ----------
    fields : str, sequence of str or None
        Names of result fields.

    Returns
    -------
    tuple of str or None
        The names in order (hashable: a static argument), or None for every field.

    Raises
    ------
    ValueError
        When a name is not a field of the result.
    """
    if fields is None:
        return None
    fields = (fields,) if isinstance(fields, str) else tuple(fields)
    unknown = [f for f in fields if f not in LoopResult._fields]
    if unknown:
        raise ValueError(f"fields {unknown} are not loop results; choose among {list(LoopResult._fields)}")
    return fields


def _only(res: LoopResult, fields) -> LoopResult:
    """``res`` with the fields not in ``fields`` (and not ``edge_overflow``) replaced by None."""
    if fields is None:
        return res
    return res._replace(**{f: None for f in res._fields if f not in fields and f != "edge_overflow"})


@partial(jax.jit, static_argnames=("spec", "config", "fields", "absent"))
def _loop_batch(controller, estimator, draws, v_ref, a_ref, spec, config, fields=None, absent=()):
    # a force zero in every draw is put back as a known zero, so the sub-steps skip it
    run = lambda plant, offset: _only(closed_loop(v_ref, a_ref, without_forces(plant, absent), controller,  # noqa: E731
                                                  estimator, spec, config=config, offset=offset), fields)
    # the draws are split over every device (one code path for one or many)
    return over_devices(jax.vmap(run, out_axes=1), (draws.plants, draws.offsets), (0, 0), out_axis=1)
