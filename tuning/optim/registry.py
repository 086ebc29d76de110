"""The estimators ``lae-tune`` can tune and compare, each with its tunables and their bounds.

An entry maps a vector of its tunables (already inside their bounds) to an estimator of
:mod:`lae_jax.estimators.interface` and its params, run over an
:class:`~tuning.optim.objectives.EstimationSet` by the open-loop scan, so the same search, gradient and evaluation code
serves every estimator with the same budget.  ``smooth`` entries accept a switching temperature
(for gradients); the others are evaluated as they are.
"""
from __future__ import annotations

from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from lae_jax.encoder.mt import mt_velocity
from lae_jax.estimators.interface import readings_of, run
from lae_jax.estimation_set import with_edge_slots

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
    edge_slots : int
        Edge slots per period the estimator reads (0: none); :func:`prepare` attaches them.
    held : tuple of str
        Tunables the training search holds at ``start``: ``choose`` sets them on validation motion.
    choose : callable, optional
        ``(values, spec, seed, vmax) -> (values, report)``: after the search, sets the ``held``
        tunables on validation motion (:mod:`tuning.optim.blend_rule`).
    """

    name: str
    params: tuple
    bounds: dict
    start: dict
    estimate: Callable
    smooth: bool
    description: str
    choices: tuple = ()
    edge_slots: int = 0
    held: tuple = ()
    choose: Callable | None = None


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


def estimate_values(entry: Entry, values: dict):
    """Tuned values as ``entry.estimate`` takes them: the setting itself, or the vector in ``params`` order.

    Parameters
    ----------
    entry : Entry
        Estimator.
    values : dict
        Tunables (or, for an entry of discrete ``choices``, the setting) by name.

    Returns
    -------
    dict or jax.Array
    """
    return dict(values) if entry.choices else jnp.asarray([values[name] for name in entry.params])


def estimate_set(entry: Entry, values: dict, data, spec):
    """``entry``'s acceleration with tuned ``values`` on a set not yet prepared for it (hard rule).

    Parameters
    ----------
    entry : Entry
        Estimator.
    values : dict
        Tuned values by name (as a gains file's ``params``).
    data : EstimationSet
        Readings and truth (:func:`prepare` is applied here).
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    jax.Array
        ``a`` [K, B].
    """
    return entry.estimate(estimate_values(entry, values), prepare(entry, data, spec), spec, None)


# -- peers ----------------------------------------------------------------------------------

#: Edges per period the time-stamping estimator holds: 0.1 m/s is 80 edges per Ts on the paper's encoder.
STREAM_SLOTS = 128


@partial(jax.jit, static_argnums=(0, 3))
def _columns(estimator, params, data, spec):
    """The open-loop scan of ``estimator`` over every column of the batch."""

    def one(readings, edges):
        mt = mt_velocity(readings, spec, stale_bound=True)
        return run(estimator, params, readings_of(readings, mt, edges)).a

    if estimator.needs_edge_slots:
        return jax.vmap(one, in_axes=(1, -1), out_axes=1)(data.readings, data.edges)
    return jax.vmap(lambda r: one(r, None), in_axes=1, out_axes=1)(data.readings)


def prepare(entry: Entry, data, spec):
    """The estimation set as ``entry`` needs it: with the edge slots attached when it uses them.

    Call it once per set (the slots do not depend on the gains), before ``entry.estimate``.

    Parameters
    ----------
    entry : Entry
        Estimator.
    data : EstimationSet
        Readings and truth.
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    EstimationSet
    """
    return with_edge_slots(data, spec, entry.edge_slots) if entry.edge_slots else data


def batch_estimate(estimator, params, data, spec):
    """Acceleration of an estimator of the interface over an estimation set.

    Parameters
    ----------
    estimator : configuration
        Any estimator of :mod:`lae_jax.estimators.interface` (its M/T reading has the stale
        bound on).
    params : pytree
        Its params.
    data : EstimationSet
        Readings; with ``edges`` of the estimator's slot count when it asks for edge slots
        (:func:`prepare`, :func:`lae_jax.estimation_set.with_edge_slots`).
    spec : EncoderSpec
        Encoder and sampling.

    Returns
    -------
    jax.Array
        ``a`` [K, B].
    """
    slots = estimator.needs_edge_slots
    if slots and (data.edges is None or data.edges.tick.shape[1] != slots):
        raise ValueError(f"this estimator needs {slots} edge slots per period in the estimation set; "
                         "attach them once with registry.prepare (lae_jax.estimation_set.with_edge_slots)")
    return _columns(estimator, params, data, spec)


def _peer(name, params, bounds, start, make, smooth, description, **extra):
    def estimate(values, data, spec, temperature=None):
        del temperature  # peers have no switching rule
        return batch_estimate(*make(values, spec), data, spec)

    return register(Entry(name, params, bounds, start, estimate, smooth, description, **extra))


def _register_peers():
    from lae_jax.estimators.gains import lae_gains
    from lae_jax.peers import foaw, kalman, lae_edge, lae_edge_blend, levant, pll

    _peer("kalman", ("q",), {"q": (1e-2, 1e9, True)}, {"q": 1e4},
          lambda v, s: (kalman.Kalman(s), kalman.KalmanParams(v[0], 0.0)), True,
          "Kalman filter, constant-acceleration model, quantisation noise R^2/12")
    _peer("kalman_edges", ("q",), {"q": (1e-2, 1e9, True)}, {"q": 1e4},
          lambda v, s: (kalman.KalmanEdges(s), kalman.KalmanParams(v[0], 0.0)), True,
          "the same Kalman filter measuring latched edge times (Belanger et al. 1998)")
    _peer("pll", ("bw_hz",), {"bw_hz": (2.0, 700.0, True)}, {"bw_hz": 50.0},
          lambda v, s: (pll.PLL(s), pll.PLLParams(v[0])), True,
          "third-order tracking loop (type-2 encoder PLL plus one integrator)")
    # Levant's gradient in L is exact but only local (it grows geometrically while the filter is
    # out of its sliding set), so it is tuned by the batched searches alone
    _peer("levant", ("L",), {"L": (1.0, 1e5, True)}, {"L": 1e3},
          lambda v, s: (levant.Levant(s), levant.LevantParams(v[0])), False,
          "Levant's robust exact differentiator, second order")
    # the band must be about R: the line through two samples may miss a third by R on a straight motion
    _peer("foaw", ("d",), {"d": (1.25e-7, 2e-6, True)}, {"d": 5e-7},
          lambda v, s: (foaw.FOAW(s), foaw.FOAWParams(v[0])), False,
          "first-order adaptive windowing, then a difference (Janabi-Sharifi et al. 2000)")
    _peer("lae_edge", ("wb_hz", "zeta"), {"wb_hz": (5.0, 400.0, True), "zeta": (0.3, 2.0, False)},
          {"wb_hz": PAPER.wb_hz, "zeta": PAPER.zeta},
          lambda v, s: (lae_edge.LAEEdge(s), lae_gains(v[0], v[1], s.Ts)), True,
          "LAE on the edge-interpolated position (new: time stamps + LAE)")
    # the training family has no constant-speed runs, which the slow LAE is for: the blend's
    # constants are held by the search and chosen on validation motion afterwards
    from tuning.optim import blend_rule

    _peer("lae_edge_blend", blend_rule.PARAMS, blend_rule.BOUNDS, blend_rule.START,
          lambda v, s: (lae_edge_blend.LAEEdgeBlend(s), blend_rule.params_of(v, s)), True,
          "a fast lae_edge blended with a slow one by their disagreement for the speed (new)",
          held=blend_rule.HELD, choose=blend_rule.choose)


def _register_timestamp():
    from lae_jax.peers.timestamp import Timestamp, timestamp_params

    def estimate(values, data, spec, temperature=None):
        del temperature
        settings = timestamp_params(int(values["n_edges"]), int(values["order"]), int(values["skip"]))
        return batch_estimate(Timestamp(spec, settings, STREAM_SLOTS), None, data, spec)

    choices = tuple({"n_edges": n, "order": o, "skip": k} for n in (4, 8, 16, 32) for o in (2, 3) for k in (1, 4, 16)
                    if n > o)
    register(Entry("timestamp", (), {}, {"n_edges": 8, "order": 2, "skip": 1}, estimate, False,
                   "least-squares polynomial through the last latched edges (Merry et al. 2010)", choices,
                   STREAM_SLOTS))


_register_peers()
_register_timestamp()
