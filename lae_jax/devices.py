"""Batches over every device: the batch axis of a vmapped computation split across all devices.

One code path for one or many devices: :func:`over_devices` pads the batch to a multiple of the
device count (repeating its last entry), runs one program per device on its share of a 1-D mesh
over ``jax.devices()`` (``jax.shard_map``, axis ``"batch"``) and drops the padding. With one
device it calls the computation as it is: there is nothing to split. It works inside and outside
``jit``, under ``grad`` and ``vmap``. :func:`place_batch` lays a batch out as it is split, once,
for a batch used many times.

Search populations (:func:`tuning.optim.search.batched`), Monte-Carlo plant draws
(:func:`lae_jax.control.batch.loop_batch`) and profile batches
(:func:`lae_jax.estimation_set.estimation_set_from_motion`) go through it. Several hosts: start
each process with ``jax.distributed.initialize()`` (docs/performance.md, "Devices").
"""
from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from lae_jax.buckets import batch_size, pad_batch

#: Name of the mesh axis the batch is split over.
AXIS = "batch"


@lru_cache(maxsize=None)
def _mesh(devices: tuple) -> Mesh:
    return Mesh(np.asarray(devices, dtype=object), (AXIS,))


def batch_mesh() -> Mesh:
    """The 1-D mesh over every device (``jax.devices()``, all hosts), axis :data:`AXIS`.

    Returns
    -------
    jax.sharding.Mesh
    """
    return _mesh(tuple(jax.devices()))


def device_report() -> dict:
    """The devices a run uses, for ``report.json`` and ``bench.json``.

    Returns
    -------
    dict
        ``platform``, ``count`` (all hosts), ``local_count``, ``process_count``, ``kinds``.
    """
    devices = jax.devices()
    return {"platform": devices[0].platform, "count": len(devices), "local_count": jax.local_device_count(),
            "process_count": jax.process_count(), "kinds": sorted({d.device_kind for d in devices})}


def _batch_spec(ndim: int, axis: int) -> PartitionSpec:
    return PartitionSpec(*[AXIS if i == axis else None for i in range(ndim)])


def place_batch(x, axis: int, devices=None):
    """``x`` laid out as :func:`over_devices` splits it: its batch axis over ``devices``.

    Placing a batch once, before it is used many times, spares each call the copy of every
    device's share (a batch the devices do not divide is left as it is: the call pads it).

    Parameters
    ----------
    x : array
        A batch.
    axis : int
        Its batch axis.
    devices : sequence of jax.Device, optional
        As in :func:`over_devices`.

    Returns
    -------
    jax.Array
    """
    mesh = batch_mesh() if devices is None else _mesh(tuple(devices))
    x = jnp.asarray(x)
    if mesh.size == 1 or x.shape[axis] % mesh.size:
        return x
    return jax.device_put(x, NamedSharding(mesh, _batch_spec(x.ndim, axis)))


def over_devices(fn, args: tuple, in_axes: tuple, out_axis: int = 0, devices=None):
    """``fn(*args)`` with the batch axis of every argument split over all devices.

    Parameters
    ----------
    fn : callable
        A batched computation (e.g. a ``vmap``): every leaf of its arguments carries the batch on
        the axis ``in_axes`` gives, every leaf of its output on ``out_axis``, and batch entries
        do not mix.
    args : tuple
        Its arguments (pytrees).
    in_axes : tuple of int or None
        The batch axis of each argument's leaves; None: not batched (replicated).
    out_axis : int
        The batch axis of the output's leaves.
    devices : sequence of jax.Device, optional
        The devices to split over (default: ``jax.devices()``, every host's).

    Returns
    -------
    The output of ``fn``, of the unpadded batch size.
    """
    n = batch_size(args, in_axes, "over_devices")
    mesh = batch_mesh() if devices is None else _mesh(tuple(devices))
    if mesh.size == 1:  # nothing to split: nothing to compile but the computation
        return fn(*args)
    pad = (-n) % mesh.size
    placed = tuple(a if ax is None else jax.tree_util.tree_map(lambda x, ax=ax: pad_batch(jnp.asarray(x), pad, ax), a)
                   for a, ax in zip(args, in_axes))
    # One program per device on its share (shard_map), not one partitioned program: a kernel's
    # loops (the encoder's candidates, the searches' while loops) then end on each device's own
    # lanes, with no collective every step; batch entries do not mix, so nothing is exchanged.
    specs = tuple(PartitionSpec() if ax is None else jax.tree_util.tree_map(lambda x, ax=ax: _batch_spec(x.ndim, ax), a)
                  for a, ax in zip(placed, in_axes))
    out_shapes = jax.eval_shape(fn, *placed)
    out_specs = jax.tree_util.tree_map(lambda y: _batch_spec(len(y.shape), out_axis), out_shapes)
    out = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=out_specs, check_vma=False)(*placed)
    return jax.tree_util.tree_map(lambda y: jax.lax.slice_in_dim(y, 0, n, axis=out_axis), out)
