import jax.numpy as jnp
import numpy as np
import pytest

from lae_jax.estimators.gains import lae_gains
from lae_jax.control.linear import loop_transfer, margins
from lae_jax.control.loop import EstimatorGains, closed_loop
from lae_jax.plant.axis import plant_params
from lae_jax.plant.rig import paper_controller, paper_rig

TS = 400e-6


def test_pi_loop_has_comfortable_margins_and_ka_erodes_them():
    g = lae_gains(50.0, 0.707, TS)
    m = [margins(paper_rig(), paper_controller(Ka), float(g.KD1), float(g.KD2), TS) for Ka in (0.0, 25.0, 100.0)]
    assert m[0].stable and m[0].phase_margin_deg > 30 and m[0].gain_margin_db > 20
    assert m[1].stable and m[1].gain_margin_db < m[0].gain_margin_db
    assert not m[2].stable


def test_proportional_loop_transfer_is_the_measured_velocity_response():
    """With Kp = 1 and Ki = Ka = 0, L(z) is the ZOH mover read by the one-period-late M/T."""
    plant = plant_params(5.0, 2.0, 20.0)
    z = np.exp(2j * np.pi * 7.0 * TS)
    L = loop_transfer(np.array([z]), plant, paper_controller()._replace(Kp=1.0, Ki=0.0), 1.0, 1.0, TS)[0]
    alpha = 20.0 / 5.0
    p = np.exp(-alpha * TS)
    v_u = (1 - p) * 2.0 / 20.0 / (z - p)
    x_u = ((1 - p) / alpha * v_u + 2.0 / 20.0 * (TS - (1 - p) / alpha)) / (z - 1)
    assert L == pytest.approx((z - 1) / (z * z * TS) * x_u, rel=1e-12)


def test_unstable_margin_predicts_a_saturating_simulation(spec):
    g = lae_gains(50.0, 0.707, TS)
    plant = plant_params(5.0, 2.0, 20.0)
    for Ka, expect_stable in ((10.0, True), (100.0, False)):
        m = margins(plant, paper_controller(Ka), float(g.KD1), float(g.KD2), TS)
        assert m.stable == expect_stable
        r = closed_loop(jnp.full(2500, 0.01), jnp.zeros(2500), plant, paper_controller(Ka), EstimatorGains(g), spec)
        saturating = float(jnp.mean(r.saturated[-1000:])) > 0.05
        assert saturating == (not expect_stable)
