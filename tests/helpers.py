"""Motions shared by the tests."""
import jax
import jax.numpy as jnp

from lae_jax import profiles
from lae_jax.encoder.edges import substep_times


def random_motion(seed: int, n_periods: int, spec, vmax: float = 0.1):
    """One profile of the default family on the sub-step grid."""
    t = substep_times(n_periods, spec)
    return profiles.random_profile(jax.random.PRNGKey(seed), t, vmax=vmax)


def sine_motion(freq_hz: float, n_periods: int, spec, amplitude: float = 0.04, x0: float = 0.0):
    """The paper's eq. (3) sine on the sub-step grid."""
    return profiles.sine(substep_times(n_periods, spec), amplitude=amplitude, freq_hz=freq_hz, x0=x0)


def ramp(speed: float, n_periods: int, spec, x0: float = 0.0):
    """Constant-velocity motion."""
    t = substep_times(n_periods, spec)
    return x0 + speed * t, jnp.full_like(t, speed)
