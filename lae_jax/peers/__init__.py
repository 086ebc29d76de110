"""Peer acceleration estimators: what a user would pick instead of the LAE.

Each peer is a ``lax.scan`` kernel with the LAE's call shape,
``estimate(readings, params, spec) -> PeerResult``, on the encoder readings of
:func:`lae_jax.encoder.edges.read_encoder` (counts at the sampling instants and the first latched edge
of each period), and has its own NumPy per-sample reference in :mod:`lae_jax.reference`.
"""
from typing import NamedTuple


class PeerResult(NamedTuple):
    """Output of a peer estimator at each sampling instant.

    Attributes
    ----------
    a : array [K]
        Acceleration estimate in m/s^2.
    v : array [K]
        Velocity estimate in m/s.
    """

    a: object
    v: object
