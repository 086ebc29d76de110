"""Batches rounded up to a few sizes, so one compiled program serves batches of many sizes.

A run reads a training set of 32 profiles, validation and test sets of 48 and a held-out set of
64: compiled per size, the same reader is compiled three times, and compilation is most of what
a default ``lae-tune tune`` spends.  :func:`call_bucketed` pads the batch axis to a multiple of
:data:`BUCKET` (the last entry repeated), calls the compiled function and drops the copies;
batch entries do not mix, so the kept entries are those of the unpadded call.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from lae_jax.validation import is_concrete

#: Batch sizes are rounded up to a multiple of this.
BUCKET = 64


def pad_batch(x, pad: int, axis: int):
    """``x`` with its last entry along ``axis`` repeated ``pad`` more times.

    Parameters
    ----------
    x : array
        A batch.
    pad : int
        Entries to add, >= 0.
    axis : int
        The batch axis.

    Returns
    -------
    array
        ``x`` itself when ``pad`` is 0.
    """
    if pad == 0:
        return x
    last = jax.lax.slice_in_dim(x, x.shape[axis] - 1, x.shape[axis], axis=axis)
    return jnp.concatenate([x, jnp.repeat(last, pad, axis=axis)], axis=axis)


def batch_size(args: tuple, in_axes: tuple, caller: str) -> int:
    """The one batch size of the batched arguments' leaves.

    Parameters
    ----------
    args : tuple
        Arguments (pytrees).
    in_axes : tuple of int or None
        The batch axis of each argument's leaves; None: not batched.
    caller : str
        Named in the error.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        When the batched leaves disagree.
    """
    sizes = {jnp.shape(leaf)[ax] for a, ax in zip(args, in_axes) if ax is not None
             for leaf in jax.tree_util.tree_leaves(a)}
    if len(sizes) != 1:
        raise ValueError(f"{caller}: the batched arguments must share one batch size, got sizes {sorted(sizes)}")
    return sizes.pop()


def call_bucketed(fn, args: tuple, in_axes: tuple, out_axis: int = 0, bucket: int = BUCKET):
    """``fn(*args)`` with the batch padded to a multiple of ``bucket`` and the padding dropped.

    Parameters
    ----------
    fn : callable
        A compiled batched computation whose batch entries do not mix.
    args : tuple
        Its arguments (pytrees).
    in_axes : tuple of int or None
        The batch axis of each argument's leaves; None: not batched.
    out_axis : int
        The batch axis of the output's leaves.
    bucket : int
        Multiple the batch is rounded up to.

    Returns
    -------
    The output of ``fn`` for the unpadded batch.  Inside a trace ``fn`` is called as it is (the
    caller's program is compiled for its own shapes anyway).
    """
    if not all(is_concrete(leaf) for a, ax in zip(args, in_axes) if ax is not None
               for leaf in jax.tree_util.tree_leaves(a)):
        return fn(*args)
    n = batch_size(args, in_axes, "call_bucketed")
    pad = (-n) % bucket
    if pad == 0:
        return fn(*args)
    padded = tuple(a if ax is None else jax.tree_util.tree_map(lambda x, ax=ax: pad_batch(jnp.asarray(x), pad, ax), a)
                   for a, ax in zip(args, in_axes))
    return jax.tree_util.tree_map(lambda y: jax.lax.slice_in_dim(y, 0, n, axis=out_axis), fn(*padded))
