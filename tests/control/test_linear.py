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


@pytest.mark.parametrize("wb_hz, zeta, Ts", [(50.0, 0.707, 400e-6), (150.0, 0.3, 400e-6), (20.0, 1.5, 1e-3)])
def test_lae_transfer_is_the_state_space_solve_at_every_frequency(wb_hz, zeta, Ts):
    """The written-out 2 x 2 inverse equals a linear solve of the LAE's state space point by point."""
    from lae_jax.control.linear import _lae_x_to_a

    g = lae_gains(wb_hz, zeta, Ts)
    KD1, KD2 = float(g.KD1), float(g.KD2)
    b, k = np.array([Ts * Ts / 2.0, Ts]), np.array([KD1, KD2])
    A = np.array([[1.0, Ts], [0.0, 1.0]]) - np.outer(b, k)
    z = np.exp(2j * np.pi * np.geomspace(0.01, 0.5 / Ts * 0.999, 300) * Ts)
    want = np.array([KD1 - k @ np.linalg.solve(zi * np.eye(2) - A, b * KD1) for zi in z])
    # both forms compute KD1 minus a number close to KD1 at low frequency: rounding of KD1 apart
    np.testing.assert_allclose(_lae_x_to_a(z, KD1, KD2, Ts), want, rtol=1e-10, atol=1e-13 * KD1)
    # at z = 1 (constant position) the estimated acceleration is zero
    assert abs(_lae_x_to_a(np.array([1.0 + 0j]), KD1, KD2, Ts)[0]) < 1e-9 * KD1
