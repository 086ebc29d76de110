"""Force-residual machinery of the diagnosis: the filter, the columns, gradients, compilation, errors."""
import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from lae_jax.plant import effects as ef
from lae_jax.diagnosis import identify as idf

TS = 1e-3


def test_lowpass_matches_a_forward_backward_butterworth_inside_the_record():
    rng = np.random.default_rng(0)
    t = np.arange(6000) * TS
    x = np.cumsum(rng.normal(size=t.size)) * 1e-3 + np.sin(2 * math.pi * 0.7 * t)
    b, a = butter(4, 20.0, fs=1 / TS)
    want = filtfilt(b, a, x)
    got = np.asarray(idf.lowpass(x, TS, 20.0))
    inner = slice(500, -500)
    assert np.max(np.abs(got - want)[inner]) < 2e-3 * np.max(np.abs(want))


def test_lowpass_gain_and_delay():
    t = np.arange(8000) * TS
    for f in (2.0, 20.0, 60.0):
        y = np.asarray(idf.lowpass(np.sin(2 * math.pi * f * t), TS, 20.0))
        gain = np.sqrt(2 * np.mean(y[1000:-1000] ** 2))
        assert gain == pytest.approx(1 / (1 + (f / 20.0) ** 8), rel=0.02, abs=1e-4)
    d = 3.3e-3
    y = np.asarray(idf.lowpass(np.sin(2 * math.pi * 2.0 * t), TS, 20.0, delay=d))
    assert np.max(np.abs(y - np.sin(2 * math.pi * 2.0 * (t - d)))[1000:-1000]) < 1e-6


def _numpy_columns(x, v, a, term, phi, mass, viscous):
    """Per-sample columns of each term, written out with math."""
    cols = []
    for xi, vi, ai in zip(x, v, a):
        th = 2 * math.pi * xi / phi if isinstance(phi, float) else 0.0
        if term == "mass":
            row = [ai]
        elif term == "viscous":
            row = [vi]
        elif term == "coulomb":
            row = [math.copysign(1.0, vi) if vi != 0 else 0.0]
        elif term == "offset":
            row = [1.0]
        elif term == "stribeck":
            row = [(math.copysign(1.0, vi) if vi != 0 else 0.0) * math.exp(-(vi / phi) ** 2)]
        elif term == "cogging":
            row = [-math.sin(th), -math.cos(th)]
        elif term == "position_force":  # phi = (center, half_range); P_1..P_4 written out, clipped
            s = min(max((xi - phi[0]) / phi[1], -1.0), 1.0)
            row = [-s, -(3 * s * s - 1) / 2, -(5 * s ** 3 - 3 * s) / 2, -(35 * s ** 4 - 30 * s * s + 3) / 8]
        else:  # encoder cyclic: e = sin(th) and cos(th); de/dt and d2e/dt2 along (v, a)
            w = 2 * math.pi / phi
            de_s, de_c = math.cos(th) * w * vi, -math.sin(th) * w * vi
            d2_s = -math.sin(th) * w * w * vi * vi + math.cos(th) * w * ai
            d2_c = -math.cos(th) * w * w * vi * vi - math.sin(th) * w * ai
            row = [-(mass * d2_s + viscous * de_s), -(mass * d2_c + viscous * de_c)]
        cols.append(row)
    return np.asarray(cols)


@pytest.mark.parametrize("term,phi", [("mass", None), ("viscous", None), ("coulomb", None), ("offset", None),
                                      ("stribeck", 3e-3), ("cogging", 7e-3), ("encoder_cyclic", 21e-3),
                                      ("position_force", (0.01, 0.03))])
def test_columns_match_a_per_sample_reference(term, phi):
    rng = np.random.default_rng(1)
    x, v, a = rng.uniform(-0.05, 0.05, 200), rng.uniform(-0.1, 0.1, 200), rng.normal(size=200)
    got = np.stack(idf._columns(jnp.asarray(x), jnp.asarray(v), jnp.asarray(a), term, phi, (4.0, 20.0)), 1)
    np.testing.assert_allclose(got, _numpy_columns(x, v, a, term, phi, 4.0, 20.0), rtol=1e-12, atol=1e-12)


def _prepared(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * TS
    x = 0.03 * np.sin(2 * math.pi * 0.4 * t) + 0.01 * np.sin(2 * math.pi * 1.3 * t + 1)
    x = np.round(x / 5e-8) * 5e-8
    u = np.gradient(np.gradient(x, TS), TS) + rng.normal(size=n) * 0.01
    return idf.prepare(t, x, u, TS, cutoff_hz=20.0)


@pytest.mark.parametrize("term,value", [("cogging", 7e-3), ("input_delay", 2e-3), ("stribeck", 5e-3),
                                        ("encoder_cyclic", 20e-3)])
def test_projected_objective_gradient_matches_finite_differences(term, value):
    prep = _prepared()
    rig = ef.RigModel(mass=1.0, force_constant=1.0, viscous=0.5, coulomb=0.1)
    terms = idf.design_of(rig).terms + (term,)
    kw = dict(arrays=idf._arrays(prep), mass=jnp.asarray(1.0), viscous=jnp.asarray(0.5), force_constant=jnp.asarray(1.0),
              phi=idf._phi(idf.design_of(rig).phi), w=jnp.asarray(prep.train, float), terms=terms, term=term,
              Ts=prep.Ts, cutoff_hz=prep.cutoff_hz)
    _, g = idf._projected_grad(jnp.asarray(value), **kw)
    h = 1e-4 * value
    fd = (float(idf._projected(jnp.asarray(value + h), **kw)) - float(idf._projected(jnp.asarray(value - h), **kw))) / (2 * h)
    assert float(g) == pytest.approx(fd, rel=1e-4, abs=1e-12 * abs(fd) + 1e-14)


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_a_second_log_of_the_same_length_does_not_recompile():
    rig = ef.RigModel(mass=1.0, force_constant=1.0, viscous=0.5)
    idf.fit(_prepared(seed=0), rig, "cogging")
    sizes = (idf._system._cache_size(), idf._projected._cache_size(), idf._projected_grad._cache_size())
    idf.fit(_prepared(seed=1), rig._replace(mass=2.0), "cogging")
    assert (idf._system._cache_size(), idf._projected._cache_size(), idf._projected_grad._cache_size()) == sizes


def test_linear_parameters_are_recovered_from_an_exact_inverse_dynamics():
    n = 6000
    t = np.arange(n) * TS
    x = 0.04 * np.sin(2 * math.pi * 0.3 * t) + 0.005 * np.sin(2 * math.pi * 1.1 * t)
    prep0 = idf.prepare(t, x, np.zeros(n), TS, cutoff_hz=20.0)
    truth = ef.RigModel(mass=3.0, force_constant=2.0, viscous=15.0, coulomb=0.4, offset=-0.2)
    # u such that the filtered equation holds exactly for the estimates the fit will see
    force = truth.mass * prep0.a + truth.viscous * prep0.v + truth.coulomb * np.sign(prep0.v) + truth.offset
    u = np.asarray(idf.lowpass(force, TS, 20.0, delay=-0.5 * TS)) / truth.force_constant
    prep = prep0._replace(u=u)
    start = ef.RigModel(mass=2.0, force_constant=2.0, viscous=10.0, coulomb=0.1, offset=0.1)
    got = idf.fit(prep, start).rig
    for key in ("mass", "viscous", "coulomb", "offset"):
        assert float(getattr(got, key)) == pytest.approx(float(getattr(truth, key)), rel=2e-2), key


def test_prepare_refuses_bad_settings():
    t = np.arange(3000) * TS
    x = 0.01 * np.sin(t)
    with pytest.raises(ValueError, match="cutoff_hz"):
        idf.prepare(t, x, x, TS, cutoff_hz=600.0)
    with pytest.raises(ValueError, match="train_fraction"):
        idf.prepare(t, x, x, TS, train_fraction=1.0)
    with pytest.raises(ValueError, match="too short"):
        idf.prepare(t[:300], x[:300], x[:300], TS)


def test_fit_refuses_unknown_effects_and_a_disturbance_without_a_controller():
    prep = _prepared()
    rig = ef.RigModel(mass=1.0, force_constant=1.0)
    with pytest.raises(ValueError, match="unknown effect"):
        idf.fit(prep, rig, "backlash")
    with pytest.raises(ValueError, match="closed-loop"):
        idf.fit(prep, rig, "input_disturbance")
