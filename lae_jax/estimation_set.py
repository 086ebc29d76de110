"""The estimation set: open-loop encoder and M/T readings of a batch of profiles, with the truth.

The encoder and the M/T method do not depend on any estimator's gains, so a batch is read once
(hard quantiser) and every estimator or gain setting is scored on the same readings.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import metrics
from lae_jax import profiles
from lae_jax.buckets import call_bucketed
from lae_jax.devices import over_devices
from lae_jax.encoder.edges import edges_per_substep, read_encoder, substep_times
from lae_jax.encoder.mt import mt_velocity
from lae_jax.estimators.paper import nd
from lae_jax.params import EncoderSpec
from lae_jax.peers.timestamp import edge_rows, substep_slots


class EstimationSet(NamedTuple):
    """Encoder readings and truth of a batch of profiles, time-major ``[K, B]``.

    Attributes
    ----------
    counts, v, dv, a_nd : array [K, B]
        Counts, M/T velocity and its change, ND (fixed by the encoder).
    a_true, v_true : array [K, B]
        Truth at the sampling instants.
    keep, low_acc, low_vel : bool array [K, B]
        Samples after 50 ms, and the low-acceleration and low-velocity regions
        (:func:`lae_jax.metrics.region_masks`).
    readings : EncoderReadings
        The hard encoder readings ([K, B] fields), for estimators that use edges.
    path_x, path_v : array [K*substeps + 1, B]
        The true motion on the sub-step grid (for estimators that need every edge).
    offsets : array [B]
        Encoder phases in metres.
    edges : EdgeStream, optional
        Every latched edge of each period ([K, slots, B] fields), for estimators that declare edge
        slots; attached once by :func:`with_edge_slots`, since it does not depend on any gain.
    """

    counts: object
    v: object
    dv: object
    a_nd: object
    a_true: object
    v_true: object
    keep: object
    low_acc: object
    low_vel: object
    readings: object = None
    path_x: object = None
    path_v: object = None
    offsets: object = None
    edges: object = None


def estimation_set(key, n_profiles: int, n_periods: int, spec: EncoderSpec, vmax: float = 0.1,
                   stale_bound: bool = True) -> EstimationSet:
    """Draw profiles of the default family and read them with the hard encoder.

    Parameters
    ----------
    key : jax.Array
        PRNG key (profiles and encoder phases are drawn from it).
    n_profiles : int
        Profiles in the batch, >= 1.
    n_periods : int
        Sampling periods per profile, >= 200.
    spec : EncoderSpec
        Encoder and sampling.
    vmax : float
        Peak speed bound of the family in m/s.
    stale_bound : bool
        M/T stale bound (on, as deployed in the loop).

    Returns
    -------
    EstimationSet
    """
    if not isinstance(n_profiles, (int, np.integer)) or n_profiles < 1:
        raise ValueError(f"n_profiles must be an integer >= 1, got {n_profiles!r}")
    if not isinstance(n_periods, (int, np.integer)) or n_periods < 200:
        raise ValueError(f"n_periods must be an integer >= 200 (80 ms at the paper's Ts), got {n_periods!r}")
    k_prof, offsets = _phases(key, int(n_profiles), spec.resolution)
    fam = profiles.random_family(k_prof, int(n_profiles), substep_times(int(n_periods), spec), float(vmax))
    return estimation_set_from_motion(fam, offsets, spec, bool(stale_bound))


@partial(jax.jit, static_argnums=(1, 2))
def _phases(key, n_profiles, resolution):
    """The profiles' key and the encoder phases, drawn as one compiled program (to the last bit)."""
    k_prof, k_phase = jax.random.split(key)
    return k_prof, jax.random.uniform(k_phase, (n_profiles,), maxval=resolution)


def _read(x, v, offsets, spec, stale_bound):
    def one(x, v, offset):
        r = read_encoder(x, v, spec, offset=offset)
        mt = mt_velocity(r, spec, stale_bound=stale_bound)
        return r, mt.v, mt.dv, nd(mt, spec)

    # the profiles are split over every device (one code path for one or many)
    return over_devices(jax.vmap(one, in_axes=(1, 1, 0), out_axes=1), (x, v, offsets), (1, 1, 0), out_axis=1)


_read_jit = jax.jit(_read, static_argnums=(3, 4))


def estimation_set_from_motion(motion, offsets, spec: EncoderSpec, stale_bound: bool = True) -> EstimationSet:
    """Read a batch of motions with the hard encoder.

    Parameters
    ----------
    motion : lae_jax.profiles.Trajectory
        True motions on the sub-step grid, ``x``, ``v``, ``a`` of shape [K*substeps + 1, B].
    offsets : array [B]
        Encoder phases in metres.
    spec : EncoderSpec
        Encoder and sampling.
    stale_bound : bool
        M/T stale bound.

    Returns
    -------
    EstimationSet
    """
    # one compiled reader for the batches of every size a run reads (lae_jax.buckets)
    readings, v, dv, a_nd = call_bucketed(partial(_read_jit, spec=spec, stale_bound=stale_bound),
                                          (motion.x, motion.v, offsets), (1, 1, 0), out_axis=1)
    S = spec.substeps
    n_periods = (motion.x.shape[0] - 1) // S
    a_true = motion.a[: n_periods * S : S]
    v_true = motion.v[: n_periods * S : S]
    keep, low_acc, low_vel = metrics.region_masks(v_true, a_true, spec.Ts)
    return EstimationSet(readings.counts, v, dv, a_nd, a_true, v_true, keep, low_acc, low_vel, readings,
                         motion.x, motion.v, offsets)


def pooled_errors(a, data: EstimationSet):
    """RMS errors pooled over every sample of the batch: all, low velocity, low acceleration.

    Parameters
    ----------
    a : array [K, B]
        Estimates.
    data : EstimationSet
        Truth and masks.

    Returns
    -------
    tuple of arrays
        ``(rms_all, rms_low_velocity, rms_low_acceleration)`` in m/s^2.
    """
    err = a - data.a_true
    return tuple(metrics.masked_rms(err, m, axis=None) for m in (data.keep, data.low_vel, data.low_acc))


def with_edge_slots(data: EstimationSet, spec: EncoderSpec, slots: int) -> EstimationSet:
    """The set with every period's latched edges attached (for time-stamping estimators).

    Parameters
    ----------
    data : EstimationSet
        A set with its true motion (``path_x``, ``path_v``, ``offsets``).
    spec : EncoderSpec
        Encoder and sampling.
    slots : int
        Edge slots per period, >= 1.

    Returns
    -------
    EstimationSet
        ``data`` with ``edges`` of ``slots`` slots (returned as is when it already has them).

    Raises
    ------
    ValueError
        Without the true motion, or when a period holds more edges than ``slots``.
    """
    if not isinstance(slots, (int, np.integer)) or isinstance(slots, bool) or slots < 1:
        raise ValueError(f"slots must be an integer >= 1, got {slots!r}")
    if data.edges is not None and data.edges.tick.shape[1] == slots:  # fields [K, slots, B]
        return data
    if data.path_x is None:
        raise ValueError("the estimation set has no true motion (path_x, path_v), so its edges cannot be listed")
    # search only as many slots per sub-step as the busiest sub-step needs (a power of two, so
    # few programs): the same stream as the default, at a fraction of the cost at low speed
    need = int(jnp.max(_edges_per_substep(data.path_x, data.path_v, data.offsets, spec)))
    substep = min(substep_slots(int(slots), spec.substeps), 1 << max(need - 1, 0).bit_length())
    stream, most = _edge_slots(data.path_x, data.path_v, data.offsets, spec, int(slots), substep)
    if int(jnp.max(most)) > slots:
        raise ValueError(f"a period holds {int(jnp.max(most))} edges, more than the {slots} edge slots; "
                         "lower the profiles' peak speed or give more slots")
    return data._replace(edges=stream)


@partial(jax.jit, static_argnums=(3, 4, 5))
def _edge_slots(path_x, path_v, offsets, spec, slots, substep):
    one = lambda x, v, off: edge_rows(x, v, off, spec, slots, substep)  # noqa: E731
    return jax.vmap(one, in_axes=(1, 1, 0), out_axes=(-1, 0))(path_x, path_v, offsets)


@partial(jax.jit, static_argnums=(3,))
def _edges_per_substep(path_x, path_v, offsets, spec):
    return jax.vmap(lambda x, v, off: edges_per_substep(x, v, spec, off), in_axes=(1, 1, 0))(path_x, path_v, offsets)
