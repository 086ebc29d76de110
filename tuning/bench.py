"""``lae-tune bench``: throughput of the batched open-loop pipeline against the NumPy reference.

Both are measured in the same run on the same kind of profiles, so their ratio is meaningful on a
shared, noisy machine even when the absolute figures are not.
"""
from __future__ import annotations

import os
import platform
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import profiles, reference
from lae_jax.encoder import substep_times
from lae_jax.gains import lae_gains
from lae_jax.io import write_json_atomic
from lae_jax.params import SwitchParams, encoder_spec
from lae_jax.pipeline import open_loop_batch


@partial(jax.jit, static_argnums=(2,))
def _pipeline(x, v, spec, gains, switch):
    out = open_loop_batch(x, v, spec, gains, switch)
    # Reduce on device so the timing covers the whole chain, not a host transfer.
    return jnp.sum(out.a_nd) + jnp.sum(out.lae.a) + jnp.sum(out.combined.a) + jnp.sum(out.mt.v)


def run_bench(batch=1024, n_samples=2500, reference_batch=2, seed=0, chunk=128, out=None, progress=True) -> dict:
    """Measure samples per second of the JAX pipeline and of :mod:`lae_jax.reference`.

    Parameters
    ----------
    batch : int
        Profiles in the JAX batch.
    n_samples : int
        Sampling periods per profile.
    reference_batch : int
        Profiles run through the per-sample NumPy reference (scaled to samples per second).
    seed : int
        PRNG seed of the profile family.
    chunk : int
        Profiles per compiled call (bounds memory; one compiled function serves every chunk).
    out : str or Path, optional
        Folder for ``bench.json``.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        Throughputs (samples/s), their ratio and the machine description.
    """
    from tqdm import tqdm

    for name, val in (("batch", batch), ("n_samples", n_samples), ("reference_batch", reference_batch), ("chunk", chunk)):
        if not isinstance(val, int) or val < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {val!r}")
    chunk = min(chunk, batch)
    if batch % chunk:
        raise ValueError(f"batch ({batch}) must be a multiple of chunk ({chunk})")
    spec = encoder_spec()
    gains = lae_gains(50.0, 0.707, spec.Ts)
    switch = SwitchParams(jnp.asarray(0.0012), jnp.asarray(0.05))
    t = substep_times(n_samples, spec)
    key = jax.random.PRNGKey(seed)
    family = jax.jit(profiles.random_family, static_argnums=(1,))
    paths = [family(k, chunk, t) for k in jax.random.split(key, batch // chunk)]

    bar = tqdm(total=len(paths) + reference_batch + 1, desc="bench", disable=not progress)
    jax.block_until_ready(_pipeline(paths[0].x, paths[0].v, spec, gains, switch))  # compile
    bar.update()
    start = time.perf_counter()
    for p in paths:
        jax.block_until_ready(_pipeline(p.x, p.v, spec, gains, switch))
        bar.update()
    jax_s = time.perf_counter() - start

    x_ref = np.asarray(paths[0].x[:, :reference_batch])
    v_ref = np.asarray(paths[0].v[:, :reference_batch])
    start = time.perf_counter()
    for b in range(reference_batch):
        reference.open_loop(x_ref[:, b], v_ref[:, b], spec, float(gains.KD1), float(gains.KD2), 0.0012, 0.05)
        bar.update()
    ref_s = time.perf_counter() - start
    bar.close()

    jax_rate = batch * n_samples / jax_s
    ref_rate = reference_batch * n_samples / ref_s
    report = {
        "open_loop": {
            "pipeline": "encoder + M/T + ND + LAE + combined, float64",
            "batch": batch,
            "samples_per_profile": n_samples,
            "jax_seconds": jax_s,
            "jax_samples_per_s": jax_rate,
            "reference_batch": reference_batch,
            "reference_seconds": ref_s,
            "reference_samples_per_s": ref_rate,
            "speedup_vs_reference": jax_rate / ref_rate,
        },
        "machine": {
            "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "jax": jax.__version__,
        },
    }
    if out is not None:
        write_json_atomic(Path(out) / "bench.json", report)
    return report
