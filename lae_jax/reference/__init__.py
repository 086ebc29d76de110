"""Plain-NumPy per-sample references: the slow, obvious oracles the JAX kernels are tested against.

:mod:`lae_jax.reference.core` holds the encoder, M/T, ND, LAE, combined estimator and the closed
loop; further modules hold the peer estimators.  Everything public is re-exported here, so
``lae_jax.reference.closed_loop`` and friends keep working.
"""
from .core import *  # noqa: F401,F403
from .core import __all__ as _core_all

__all__ = list(_core_all)
