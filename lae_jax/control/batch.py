"""The closed loop over a batch of plant draws: one controller and one estimator, every draw vmapped."""
from __future__ import annotations

from functools import partial

import jax

from lae_jax.control.loop import EstimatorGains, LoopConfig, check_edge_slots, closed_loop
from lae_jax.devices import over_devices
from lae_jax.params import EncoderSpec
from lae_jax.plant.draws import PlantDraws


def loop_batch(controller, estimator: EstimatorGains, draws: PlantDraws, v_ref, a_ref, spec: EncoderSpec,
               config: LoopConfig = LoopConfig()):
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

    Returns
    -------
    lae_jax.control.loop.LoopResult
        Fields of shape [K, D], one column per draw.

    Raises
    ------
    ValueError
        Outside a trace, when a period held more edges than the estimator's edge slots.
    """
    res = _loop_batch(controller, estimator, draws, v_ref, a_ref, spec, config)
    check_edge_slots(res, config)
    return res


@partial(jax.jit, static_argnames=("spec", "config"))
def _loop_batch(controller, estimator, draws, v_ref, a_ref, spec, config):
    run = lambda plant, offset: closed_loop(v_ref, a_ref, plant, controller, estimator, spec,  # noqa: E731
                                            config=config, offset=offset)
    # the draws are split over every device (one code path for one or many)
    return over_devices(jax.vmap(run, out_axes=1), (draws.plants, draws.offsets), (0, 0), out_axis=1)
