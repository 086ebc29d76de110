# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Reproducing Lee & Song (2001) with lae_jax
#
# S.-H. Lee and J.-B. Song, "Acceleration Estimator for Low-Velocity and Low-Acceleration Regions
# Based on Encoder Position Data", IEEE/ASME Trans. Mechatronics 6(1):58-64, 2001.
#
# This notebook walks through the open-loop part of the paper with the library's API:
# profile -> encoder -> M/T velocity -> ND, LAE and the combined estimator -> metrics.

# %%
import jax

jax.config.update("jax_enable_x64", True)  # positions are sub-micrometre differences of metres

import matplotlib.pyplot as plt
import numpy as np

from lae_jax import metrics
from lae_jax import profiles
from lae_jax.encoder.edges import read_encoder, substep_times
from lae_jax.estimators.paper import combined, lae, nd
from lae_jax.estimators.gains import lae_gains
from lae_jax.encoder.mt import mt_velocity
from lae_jax.params import SwitchParams, encoder_spec

DURATION_S = 1.0  # the test suite runs a shorter horizon

# %% [markdown]
# ## The paper's rig
# 0.5 um per count, Ts = 400 us, a 1 us auxiliary clock; the motion is sampled on 40 us sub-steps
# and interpolated inside each by a cubic Hermite, so edges inside a sub-step are found.

# %%
spec = encoder_spec()
K = int(round(DURATION_S / spec.Ts))
t = substep_times(K, spec)
S = spec.substeps
print(spec, "periods:", K)

# %% [markdown]
# ## Eq. (3) at 1 Hz: ND against the LAE (Figs. 5 and 10)

# %%
sine = profiles.sine(t, amplitude=0.04, freq_hz=1.0)
readings = read_encoder(sine.x, sine.v, spec)
mt = mt_velocity(readings, spec)
a_nd = nd(mt, spec)
a_lae = lae(readings.counts, lae_gains(50.0, 0.707, spec.Ts, "continuous"), spec).a
a_ref, v_true, t_k = sine.a[: K * S : S], sine.v[: K * S : S], t[: K * S : S]

fig, ax = plt.subplots(figsize=(8, 3.5))
ax.plot(t_k, a_nd, lw=0.6, label="ND (eq. 5)")
ax.plot(t_k, a_lae, lw=1.0, label="LAE 50 Hz")
ax.plot(t_k, a_ref, "k--", label="analytic")
ax.set(xlabel="time (s)", ylabel="acceleration (m/s$^2$)")
ax.legend()

for name, est in (("ND", a_nd), ("LAE 50 Hz", a_lae)):
    err = metrics.region_errors(est, a_ref, v_true, spec.Ts)
    print(f"{name:10s} rms all {float(err.rms_all):.4f}  low-acc {float(err.rms_low_acceleration):.4f}  "
          f"low-vel {float(err.rms_low_velocity):.4f} m/s^2")

# %% [markdown]
# ## The M/T window at reversal (Fig. 3) and the zero-velocity glitch (Fig. 7)
# Near the reversal no edge arrives for several periods, so the window T_v = Ts + dT grows.
# The window that straddles the reversal counts one pulse backwards over zero displacement.

# %%
window_us = np.asarray(mt.window_ticks) * spec.clock_period * 1e6
longest = float(metrics.max_window_near_zero(mt.window_ticks, mt.published, v_true, spec.clock_period))
print(f"longest M/T window near zero velocity: {longest * 1e6:.0f} us = {longest / spec.Ts:.1f} Ts")
glitch = np.nonzero(np.asarray(mt.published) & (np.asarray(mt.pulses) == -1))[0]
print("first windows with m = -1 published at t =", np.round(glitch[:3] * spec.Ts, 4), "s")

# %% [markdown]
# ## Eq. (12) and the combined estimator (Fig. 13)
# With the literal rule and the paper's thresholds most samples satisfy Condition 1 or 2, so the
# combination inherits the LAE's lag in the burst and ND's spikes right after reversals.

# %%
prof = profiles.eq12(t)
r12 = read_encoder(prof.x, prof.v, spec)
mt12 = mt_velocity(r12, spec)
nd12 = nd(mt12, spec)
lae12 = lae(r12.counts, lae_gains(50.0, 0.707, spec.Ts, "continuous"), spec).a
comb = combined(mt12, nd12, lae12, SwitchParams(0.0012, 0.05))
a12, v12 = prof.a[: K * S : S], prof.v[: K * S : S]
for name, est in (("ND", nd12), ("LAE", lae12), ("combined", comb.a)):
    err = metrics.region_errors(est, a12, v12, spec.Ts)
    print(f"{name:9s} rms all {float(err.rms_all):.3f} m/s^2")
print(f"share of samples on the LAE: {float(np.mean(np.asarray(comb.use_lae)[125:])):.1%}")

fig, ax = plt.subplots(figsize=(8, 3.5))
ax.plot(t_k, comb.a, lw=0.7, label="combined")
ax.plot(t_k, a12, "k--", label="analytic")
ax.set(xlabel="time (s)", ylabel="acceleration (m/s$^2$)")
ax.legend()
