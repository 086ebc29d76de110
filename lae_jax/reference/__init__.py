"""Plain-NumPy per-sample references: the slow, obvious oracles the JAX kernels are tested against.

:mod:`lae_jax.reference.core` holds the encoder, M/T, ND, LAE, combined estimator and the closed
loop, re-exported here (``lae_jax.reference.closed_loop`` ...).  The peer estimators' references
are the submodules ``kalman``, ``pll``, ``levant``, ``foaw``, ``timestamp`` and ``lae_edge``, each
with a function of the module's name (``lae_jax.reference.pll.pll``; ``lae_edge`` also has
``lae_edge_blend``).
"""
from lae_jax.reference import foaw, kalman, lae_edge, levant, pll, rigsim  # noqa: F401
from lae_jax.reference.core import *  # noqa: F401,F403
from lae_jax.reference.core import __all__ as _core_all

__all__ = list(_core_all)
