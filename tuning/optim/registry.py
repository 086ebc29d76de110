"""The estimators ``lae-tune`` can tune and compare, each with its tunables and their bounds.

An entry maps a vector of its tunables (already inside their bounds) to acceleration estimates of
an :class:`~tuning.optim.objectives.EstimationSet`, so the same search, gradient and evaluation code
serves every estimator with the same budget.  ``smooth`` entries accept a switching temperature
(for gradients); the others are evaluated as they are.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from tuning.optim import objectives as obj
from tuning.optim.space import PAPER, squash, unsquash


class Entry(NamedTuple):
    """One estimator in the registry.

    Attributes
    ----------
    name : str
        Name used on the command line.
    params : tuple of str
        Tunables, in the order of the vector the estimator takes.
    bounds : dict
        ``name -> (lo, hi, log)``.
    start : dict
        The untuned design (the paper's for the LAE and the combined estimator).
    estimate : callable
        ``(values [n_params], data, spec, temperature) -> a [K, B]``.
    smooth : bool
        Whether ``estimate`` is differentiable in the tunables (through a temperature).
    description : str
        One line for tables.
    choices : tuple of dict
        For estimators whose settings are discrete (static sizes): the settings tried; then
        ``params`` is empty and ``estimate`` takes one of these dictionaries as ``values``.
    """

    name: str
    params: tuple
    bounds: dict
    start: dict
    estimate: Callable
    smooth: bool
    description: str
    choices: tuple = ()


def _lae_like(estimator):
    def estimate(values, data, spec, temperature=None):
        g = PAPER._replace(**dict(zip(ESTIMATOR_TUNABLES[estimator], values)))
        rule = "hard" if temperature is None else "smooth"
        return obj.estimate(g, data, spec, estimator, rule, 0.1 if temperature is None else temperature)[0]

    return estimate


ESTIMATOR_TUNABLES = {"lae": ("wb_hz", "zeta"), "combined": ("wb_hz", "zeta", "vmin", "C")}
_LAE_BOUNDS = {"wb_hz": (5.0, 400.0, True), "zeta": (0.3, 2.0, False), "vmin": (1e-4, 0.05, True), "C": (1e-3, 1.0, True)}

REGISTRY: dict = {
    "nd": Entry("nd", (), {}, {}, lambda values, data, spec, temperature=None: data.a_nd, False,
                "numerical differentiation of the M/T velocity (paper eq. 5)"),
    "lae": Entry("lae", ESTIMATOR_TUNABLES["lae"], {k: _LAE_BOUNDS[k] for k in ESTIMATOR_TUNABLES["lae"]},
                 {"wb_hz": PAPER.wb_hz, "zeta": PAPER.zeta}, _lae_like("lae"), True,
                 "low-acceleration estimator (paper Sec. III-A)"),
    "combined": Entry("combined", ESTIMATOR_TUNABLES["combined"], dict(_LAE_BOUNDS),
                      {k: getattr(PAPER, k) for k in ESTIMATOR_TUNABLES["combined"]}, _lae_like("combined"), True,
                      "LAE or ND by the paper's rule (Sec. III-B)"),
}


def get(name: str) -> Entry:
    """Look an estimator up by name.

    Parameters
    ----------
    name : str
        Registered name.

    Returns
    -------
    Entry
    """
    if name not in REGISTRY:
        raise ValueError(f"estimator must be one of {sorted(REGISTRY)}, got {name!r}")
    return REGISTRY[name]


def register(entry: Entry) -> Entry:
    """Add an estimator to the registry (peers register themselves on import).

    Parameters
    ----------
    entry : Entry
        The estimator.

    Returns
    -------
    Entry
    """
    REGISTRY[entry.name] = entry
    return entry


def to_values(entry: Entry, theta):
    """Map an unconstrained vector to the entry's tunables inside their bounds.

    Parameters
    ----------
    entry : Entry
        Estimator.
    theta : array [n_params]
        Unconstrained reals.

    Returns
    -------
    jax.Array
        Tunables, in ``entry.params`` order.
    """
    out = [squash(theta[..., i], *entry.bounds[name]) for i, name in enumerate(entry.params)]
    return jnp.stack(out, axis=-1) if out else jnp.zeros(jnp.shape(theta)[:-1] + (0,))


def from_values(entry: Entry, values: dict):
    """Inverse of :func:`to_values` for a dictionary of tunables.

    Parameters
    ----------
    entry : Entry
        Estimator.
    values : dict
        Tunables by name, inside the bounds.

    Returns
    -------
    jax.Array
        Unconstrained vector.
    """
    return jnp.asarray([unsquash(name, values[name], *entry.bounds[name]) for name in entry.params], dtype=float)


# -- peers ----------------------------------------------------------------------------------


def _columns(kernel):
    """Apply a one-trajectory kernel ``(readings, spec) -> PeerResult`` to every column."""

    def run(data, spec):
        return jax.vmap(lambda r: kernel(r, spec).a, in_axes=1, out_axes=1)(data.readings)

    return run


def _peer(name, params, bounds, start, make, smooth, description):
    def estimate(values, data, spec, temperature=None):
        del temperature  # peers have no switching rule
        return _columns(lambda r, s: make(values, r, s))(data, spec)

    return register(Entry(name, params, bounds, start, estimate, smooth, description))


def _register_peers():
    from lae_jax.estimators.gains import lae_gains
    from lae_jax.peers import foaw, kalman, lae_edge, levant, pll

    _peer("kalman", ("q",), {"q": (1e-2, 1e9, True)}, {"q": 1e4},
          lambda v, r, s: kalman.kalman(r, kalman.KalmanParams(v[0], 0.0), s), True,
          "Kalman filter, constant-acceleration model, quantisation noise R^2/12")
    _peer("kalman_edges", ("q",), {"q": (1e-2, 1e9, True)}, {"q": 1e4},
          lambda v, r, s: kalman.kalman_edges(r, kalman.KalmanParams(v[0], 0.0), s), True,
          "the same Kalman filter measuring latched edge times (Belanger et al. 1998)")
    _peer("pll", ("bw_hz",), {"bw_hz": (2.0, 700.0, True)}, {"bw_hz": 50.0},
          lambda v, r, s: pll.pll(r, pll.PLLParams(v[0]), s), True,
          "third-order tracking loop (type-2 encoder PLL plus one integrator)")
    # Levant's gradient in L is exact but only local (it grows geometrically while the filter is
    # out of its sliding set), so it is tuned by the batched searches alone
    _peer("levant", ("L",), {"L": (1.0, 1e5, True)}, {"L": 1e3},
          lambda v, r, s: levant.levant(r, levant.LevantParams(v[0]), s), False,
          "Levant's robust exact differentiator, second order")
    # the band must be about R: the line through two samples may miss a third by R on a straight motion
    _peer("foaw", ("d",), {"d": (1.25e-7, 2e-6, True)}, {"d": 5e-7},
          lambda v, r, s: foaw.foaw(r, foaw.FOAWParams(v[0]), s), False,
          "first-order adaptive windowing, then a difference (Janabi-Sharifi et al. 2000)")
    _peer("lae_edge", ("wb_hz", "zeta"), {"wb_hz": (5.0, 400.0, True), "zeta": (0.3, 2.0, False)},
          {"wb_hz": PAPER.wb_hz, "zeta": PAPER.zeta},
          lambda v, r, s: lae_edge.lae_edge(r, lae_gains(v[0], v[1], s.Ts), s), True,
          "LAE on the edge-interpolated position (new: time stamps + LAE)")


_STREAMS: dict = {}
#: Edges per period the time-stamping stream holds: 0.1 m/s is 80 edges per Ts on the paper's encoder.
STREAM_SLOTS = 128


def _stream(data, spec):
    """The time-stamping edge stream of a batch, computed once per batch (it does not depend on gains)."""
    from lae_jax.peers.timestamp import _edge_stream

    key = (id(data), spec)
    if key not in _STREAMS:
        one = lambda x, v, off: _edge_stream(x, v, off, spec, STREAM_SLOTS)  # noqa: E731
        _STREAMS.clear()  # hold one batch at a time
        stream, most = jax.vmap(one, in_axes=(1, 1, 0), out_axes=1)(data.path_x, data.path_v, data.offsets)
        if int(jnp.max(most)) > STREAM_SLOTS:
            raise ValueError(f"a period holds {int(jnp.max(most))} edges, more than the {STREAM_SLOTS} slots of the "
                             f"time-stamping stream; lower the profiles' peak speed")
        _STREAMS[key] = (data, stream)
    return _STREAMS[key][1]


def _register_timestamp():
    from lae_jax.peers.timestamp import TimestampParams, _timestamp

    def estimate(values, data, spec, temperature=None):
        del temperature
        params = TimestampParams(int(values["n_edges"]), int(values["order"]), int(values["skip"]))
        stream = _stream(data, spec)
        return jax.vmap(lambda s: _timestamp(s, spec, params).a, in_axes=1, out_axes=1)(stream)

    choices = tuple({"n_edges": n, "order": o, "skip": k} for n in (4, 8, 16, 32) for o in (2, 3) for k in (1, 4, 16)
                    if n > o)
    register(Entry("timestamp", (), {}, {"n_edges": 8, "order": 2, "skip": 1}, estimate, False,
                   "least-squares polynomial through the last latched edges (Merry et al. 2010)", choices))


_register_peers()
_register_timestamp()
