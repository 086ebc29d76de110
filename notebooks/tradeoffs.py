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
# # Design trade-offs of the LAE and of acceleration feedback
#
# S.-H. Lee and J.-B. Song, "Acceleration Estimator for Low-Velocity and Low-Acceleration Regions
# Based on Encoder Position Data", IEEE/ASME Trans. Mechatronics 6(1):58-64, 2001.
#
# The paper fixes its gains by hand: a 50 Hz LAE at damping 0.707, the switching thresholds
# Vmin = 1.2 mm/s and C = 0.05, and Ka = 25 V s^2/m.  This notebook maps what happens around
# those choices, with the library's estimation set, estimators, closed loop and scores, evaluated
# over batches
# (vmapped over the gains where the functions allow):
#
# 1. open loop: the LAE's RMS error against its bandwidth and damping (lag against quantisation);
# 2. open loop: the combined estimator's error over the (Vmin, C) plane;
# 3. closed loop: Ka against the stop region, the ripple and the phase margin, and how the benefit
#    holds up when the Coulomb friction is not what the rig's nominal value says.
#
# Every conclusion below is printed from the data of this run; the batch is small, so the exact
# optima move a little with the seeds and the sizes.

# %%
import jax

jax.config.update("jax_enable_x64", True)  # positions are sub-micrometre differences of metres

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.ticker import NullFormatter, ScalarFormatter

from lae_jax import metrics
from lae_jax.constants import PAPER_C, PAPER_KA, PAPER_VMIN, PAPER_WB_HZ, PAPER_ZETA
from lae_jax.control.batch import loop_batch
from lae_jax.control.linear import lae_margins
from lae_jax.control.loop import EstimatorGains, LoopConfig
from lae_jax.control.scores import LIMITS, loop_scores
from lae_jax.estimation_set import estimation_set, pooled_errors
from lae_jax.estimators.gains import lae_gains
from lae_jax.estimators.interface import Reading, run_columns
from lae_jax.estimators.paper import LAE, Combined, CombinedGains
from lae_jax.params import SwitchParams, encoder_spec
from lae_jax.plant.draws import PlantDraws, draw_plants
from lae_jax.plant.rig import calibration_reference, paper_controller, paper_rig

spec = encoder_spec()


def hz_axis(ax):
    """Plain tick labels on a log frequency axis."""
    ax.set_xticks([20, 50, 100, 200, 300])
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())

# %% [markdown]
# ## Sizes
# Profiles and periods of the open-loop batch, plant draws of the closed loop, and points per
# axis of every grid (the test suite shrinks these four lines).

# %%
N_PROFILES = 16
N_PERIODS = 2500
N_PLANTS = 8
N_GRID = 9

# %% [markdown]
# ## 1. LAE bandwidth and damping (open loop)
# A batch of the default profile family (random speeds, reversals, dwell) is read once by the hard
# encoder; the LAE is then run for every (bandwidth, damping) pair of the grid in one vmapped
# call.  Errors are pooled over all samples after 50 ms, and over the low-velocity
# (|v| < 5 mm/s) and low-acceleration (|a| < 10 % of the peak) regions.

# %%
data = estimation_set(jax.random.PRNGKey(0), N_PROFILES, N_PERIODS, spec)
print(f"batch: {N_PROFILES} profiles x {N_PERIODS} periods ({N_PERIODS * spec.Ts:.2f} s each), "
      f"{int(data.low_vel.sum())} low-velocity and {int(data.low_acc.sum())} low-acceleration samples")

bandwidths = np.geomspace(20.0, 300.0, N_GRID)
dampings = np.array([0.4, 0.707, 1.0])
W, Z = np.meshgrid(bandwidths, dampings)  # [damping, bandwidth]
reading = Reading(data.counts, v=data.v, dv=data.dv)  # what every estimator of the batch reads


def lae_estimate(wb_hz, zeta=PAPER_ZETA):
    """LAE acceleration [K, B] of the batch at bandwidth ``wb_hz`` and damping ``zeta``."""
    return run_columns(LAE(spec), lae_gains(wb_hz, zeta, spec.Ts), reading).a


def combined_estimate(wb_hz, vmin, c, zeta=PAPER_ZETA):
    """Combined (hard rule) acceleration [K, B] of the batch and where it uses the LAE."""
    out = run_columns(Combined(spec), CombinedGains(lae_gains(wb_hz, zeta, spec.Ts), SwitchParams(vmin, c)), reading)
    return out.a, out.aux.use_lae


@jax.jit
def lae_grid(w, z):
    """Pooled (all, low velocity, low acceleration) RMS of the LAE at each (w, z)."""
    one = lambda w, z: jnp.stack(pooled_errors(lae_estimate(w, z), data))  # noqa: E731
    return jax.vmap(one)(w, z)


rms = np.asarray(lae_grid(jnp.asarray(W.ravel()), jnp.asarray(Z.ravel()))).reshape(len(dampings), N_GRID, 3)
nd_rms = [float(e) for e in pooled_errors(data.a_nd, data)]
region_names = ("all samples", "low velocity", "low acceleration")

fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharex=True)
for r, ax in enumerate(axes):
    for j, z in enumerate(dampings):
        ax.loglog(bandwidths, rms[j, :, r], "o-", ms=3, label=f"zeta = {z:g}")
    ax.axhline(nd_rms[r], color="grey", ls=":", label="ND")
    ax.axvline(PAPER_WB_HZ, color="k", lw=0.6, ls="--")
    ax.set(title=region_names[r], xlabel="LAE bandwidth (Hz)")
    hz_axis(ax)
axes[0].set_ylabel("RMS error (m/s$^2$)")
axes[0].legend(fontsize=8)
fig.tight_layout()

for r, name in enumerate(region_names):
    j, i = np.unravel_index(np.nanargmin(rms[:, :, r]), rms.shape[:2])
    print(f"{name:17s}: best on this batch {bandwidths[i]:6.1f} Hz at zeta {dampings[j]:g} "
          f"-> {rms[j, i, r]:.3f} m/s^2 (ND: {nd_rms[r]:.3f})")
j707 = int(np.argmin(np.abs(dampings - 0.707)))
best_wb = float(bandwidths[np.nanargmin(rms[j707, :, 0])])
print(f"at zeta 0.707 the best bandwidth on this batch is {best_wb:.1f} Hz; the paper's {PAPER_WB_HZ:g} Hz "
      f"gives {float(lae_grid(jnp.array([PAPER_WB_HZ]), jnp.array([0.707]))[0, 0]):.3f} m/s^2 overall")

# %% [markdown]
# The curves are U-shaped: at low bandwidth the estimate lags the true acceleration (its error
# grows with how fast the acceleration changes), at high bandwidth the LAE follows the encoder's
# count staircase and its output is quantisation noise.  To separate the two, the error is
# recomputed after delaying the truth by the best constant lag (per profile, 0 to 20 ms): what is
# left is quantisation noise plus the filter's distortion of the shape; the quadrature difference
# is what the lag costs.

# %%
MAX_SHIFT = 50  # samples = 20 ms


@jax.jit
def lag_split(w):
    """Per profile: (RMS without shift, RMS after the best delay, that delay) at bandwidth w."""
    a = lae_estimate(w)
    raw = metrics.masked_rms(a - data.a_true, data.keep, axis=0)
    shifted, delay = jax.vmap(lambda e, r: metrics.best_shift_rms(e, r, spec.Ts, MAX_SHIFT), in_axes=(1, 1))(a, data.a_true)
    return raw, shifted, delay


raw, shifted, delay = (np.asarray(x) for x in jax.vmap(lag_split)(jnp.asarray(bandwidths)))
raw_q, noise_q = np.sqrt(np.mean(raw ** 2, axis=1)), np.sqrt(np.mean(shifted ** 2, axis=1))
lag_q = np.sqrt(np.maximum(raw_q ** 2 - noise_q ** 2, 0.0))
fig, ax = plt.subplots(1, 2, figsize=(11, 3.4))
ax[0].loglog(bandwidths, raw_q, "o-", label="RMS error")
ax[0].loglog(bandwidths, noise_q, "s--", label="after the best delay (noise + distortion)")
ax[0].loglog(bandwidths, lag_q, "^:", label="lag part")
ax[0].set(xlabel="LAE bandwidth (Hz), zeta 0.707", ylabel="RMS (m/s$^2$)")
ax[0].legend(fontsize=8)
ax[1].semilogx(bandwidths, 1e3 * np.median(delay, axis=1), "o-")
ax[1].set(xlabel="LAE bandwidth (Hz), zeta 0.707", ylabel="best delay, median (ms)")
for a in ax:
    hz_axis(a)
fig.tight_layout()
for i in (0, int(np.argmin(raw_q)), N_GRID - 1):
    print(f"{bandwidths[i]:6.1f} Hz: lag part {lag_q[i]:.3f}, noise part {noise_q[i]:.3f} m/s^2, "
          f"median delay {1e3 * np.median(delay[i]):.2f} ms")
cross = np.nonzero(noise_q > lag_q)[0]
print("the noise part overtakes the lag part from",
      f"{bandwidths[cross[0]]:.1f} Hz" if cross.size else "no bandwidth of the grid")

# %% [markdown]
# The same in time: one profile of the batch in its low-velocity region, where its acceleration
# changes fastest, with the lowest, the best and the highest bandwidth of the grid (zeta 0.707).

# %%
traces = {}
for w in (bandwidths[0], best_wb, bandwidths[-1]):
    traces[w] = np.asarray(lae_estimate(float(w))[:, 0])
vt, at = np.asarray(data.v_true[:, 0]), np.asarray(data.a_true[:, 0])
k0 = int(round(metrics.SKIP_S / spec.Ts))
jerk = np.abs(np.gradient(at))
slow = np.asarray(data.low_vel[:, 0])
kc = int(np.argmax(np.where(slow, jerk, -1.0))) if slow.any() else k0 + int(np.argmin(np.abs(vt[k0:])))
sl = slice(max(kc - 150, k0), min(kc + 150, N_PERIODS))
tk = np.arange(N_PERIODS) * spec.Ts
fig, ax = plt.subplots(figsize=(9, 3.5))
for (w, a), lw, alpha in zip(traces.items(), (1.4, 1.4, 0.6), (1.0, 1.0, 0.6)):
    ax.plot(tk[sl], a[sl], lw=lw, alpha=alpha, label=f"LAE {w:.0f} Hz")
ax.plot(tk[sl], at[sl], "k--", label="true")
ax.set(xlabel="time (s)", ylabel="acceleration (m/s$^2$)",
       title=f"profile 0 around t = {tk[kc]:.3f} s (v = {1e3 * vt[kc]:.1f} mm/s)")
_ = ax.legend(fontsize=8)

# %% [markdown]
# ## 2. The switching thresholds (Vmin, C) of the combined estimator
# The combined estimator uses the LAE where the speed is below Vmin or the velocity changes
# slowly (Condition 2, |dv| < C |v|, with v and dv the M/T velocity and its latest change),
# and ND elsewhere.  Its pooled RMS error is
# mapped over a log grid of both thresholds, at the paper's bandwidth and at the best LAE
# bandwidth of section 1 (damping 0.707).  The paper's point is marked.

# %%
vmins = np.geomspace(1e-4, 0.05, N_GRID)
Cs = np.geomspace(1e-4, 1.0, N_GRID)
VM, CC = np.meshgrid(vmins, Cs)  # [C, Vmin]


@jax.jit
def combined_grid(wb, vm, c):
    """Pooled RMS (all samples) and share of samples on the LAE at each (Vmin, C)."""
    def one(vm, c):
        a, use = combined_estimate(wb, vm, c)
        return pooled_errors(a, data)[0], jnp.sum(jnp.where(data.keep, use, False)) / jnp.sum(data.keep)
    return jax.vmap(one)(vm, c)


maps = {}
for wb in (PAPER_WB_HZ, best_wb):
    err, share = combined_grid(wb, jnp.asarray(VM.ravel()), jnp.asarray(CC.ravel()))
    at_paper = combined_grid(wb, jnp.array([PAPER_VMIN]), jnp.array([PAPER_C]))
    lae_only = float(lae_grid(jnp.array([wb]), jnp.array([PAPER_ZETA]))[0, 0])
    maps[wb] = (np.asarray(err).reshape(VM.shape), np.asarray(share).reshape(VM.shape),
                float(at_paper[0][0]), float(at_paper[1][0]), lae_only)

norm = LogNorm(min(m[0].min() for m in maps.values()), max(m[0].max() for m in maps.values()))
fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
for ax, (wb, (err, share, e_p, s_p, e_lae)) in zip(axes, maps.items()):
    im = ax.pcolormesh(vmins, Cs, err, norm=norm, shading="nearest", cmap="viridis")
    if N_GRID > 2:
        cs = ax.contour(vmins, Cs, share, levels=[0.25, 0.5, 0.75], colors="w", linewidths=0.7)
        ax.clabel(cs, fmt=lambda x: f"{x:.0%} LAE", fontsize=7)
    ax.plot(PAPER_VMIN, PAPER_C, "r*", ms=12, label="paper (1.2 mm/s, 0.05)")
    ib = np.unravel_index(np.argmin(err), err.shape)
    ax.plot(vmins[ib[1]], Cs[ib[0]], "o", color="m", mfc="none", mew=2, ms=10, label="best on the grid")
    ax.set(xscale="log", yscale="log", xlabel="Vmin (m/s)", title=f"combined, LAE {wb:.0f} Hz")
    edge = " (on the edge of the grid)" if {0, N_GRID - 1} & set(ib) else ""
    print(f"LAE {wb:5.1f} Hz: best (Vmin, C) on the grid = ({vmins[ib[1]]:.2g} m/s, {Cs[ib[0]]:.2g}){edge} -> "
          f"{err[ib]:.3f} m/s^2 with {share[ib]:.0%} of samples on the LAE; paper's point {e_p:.3f} m/s^2 "
          f"({s_p:.0%} on the LAE); LAE alone {e_lae:.3f}, ND alone {nd_rms[0]:.3f}")
axes[0].set_ylabel("C")
axes[0].legend(fontsize=8, loc="upper left", framealpha=0.9)
fig.colorbar(im, ax=axes, label="RMS error (m/s$^2$)")

# %% [markdown]
# White contours are the share of samples handed to the LAE (25, 50, 75 %).  Raising either
# threshold hands more samples to the LAE, so the map moves between ND's error (both small) and
# the LAE's (both large); how much a mixture gains over the LAE alone depends on the bandwidth,
# since ND is only worth using where the LAE's lag costs more than ND's noise.

# %%
switch_gain = {}
for wb, (err, share, e_p, s_p, e_lae) in maps.items():
    switch_gain[wb] = 1.0 - err.min() / e_lae
    print(f"LAE {wb:5.1f} Hz: the best switching on the grid is {abs(switch_gain[wb]):.0%} "
          f"{'below' if switch_gain[wb] > 0 else 'above'} the LAE alone, and "
          f"{abs(1 - err.min() / e_p):.0%} {'below' if err.min() < e_p else 'above'} the paper's thresholds")

# %% [markdown]
# ## 3. Ka against the stop region (closed loop)
# The rig follows the calibration profile (eq. (3), 0.2 Hz, 0.04 m/s, 4 s) under the PI loop with
# acceleration feedback ``Ka*a_e`` through the 50 Hz LAE (the paper's choice for the loop), over
# random plant draws (mass, friction, back-EMF, encoder phase within `PLANT_RANGES`).  The stop
# region is measured at the second reversal (3.75 s); the ripple is the RMS of what Ka adds to
# ``u`` at high frequency; the margins are those of the linearised nominal loop.  The loop is
# vmapped over Ka as well as over the draws.

# %%
ref = calibration_reference(4.0, spec.Ts)  # reversals at 1.25 s and 3.75 s
draws = draw_plants(jax.random.PRNGKey(1), N_PLANTS, spec)
kas = np.linspace(0.0, 50.0, N_GRID)
LOOP_WB_HZ, LOOP_ZETA = 50.0, 0.707
loop_config = LoopConfig()  # the LAE feeds the Ka term
# the gains computed under jit, as the tuning's loop computes them (an eager computation is 1 ulp off)
loop_estimator = jax.jit(lambda wb, z: EstimatorGains(lae_gains(wb, z, spec.Ts), SwitchParams(PAPER_VMIN, PAPER_C)))(
    LOOP_WB_HZ, LOOP_ZETA)
print(f"estimator in the loop: {loop_config.estimator}; Ka grid {np.round(kas, 1).tolist()} V s^2/m")


def loop_run(ka, draws):
    """The loop with the paper's PI gains and acceleration gain ``ka`` over every draw ([K, D])."""
    return loop_batch(paper_controller(ka), loop_estimator, draws, ref.v, ref.a, spec, loop_config)


res_ka = jax.vmap(lambda ka: loop_run(ka, draws))(jnp.asarray(kas))
scores = [loop_scores(jax.tree_util.tree_map(lambda x, i=i: x[i], res_ka), ref.v, spec) for i in range(N_GRID)]
marg = [lae_margins(LOOP_WB_HZ, LOOP_ZETA, float(ka), spec) for ka in kas]

stop_p95 = np.array([np.nanpercentile(s["stop_region_ms"], 95) for s in scores])
stop_mean = np.array([np.nanmean(s["stop_region_ms"]) for s in scores])
rip_p95 = np.array([np.percentile(s["ripple_rms_v"], 95) for s in scores])
sat_p95 = np.array([np.percentile(s["saturation_fraction"], 95) for s in scores])
pm = np.array([m.phase_margin_deg for m in marg])
gm = np.array([m.gain_margin_db for m in marg])

fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
ax[0].plot(kas, stop_p95, "o-", label="p95 over draws")
ax[0].plot(kas, stop_mean, "s--", label="mean")
ax[0].axvline(PAPER_KA, color="k", lw=0.6, ls="--")
ok = ((rip_p95 <= LIMITS["ripple_rms_v"]) & (sat_p95 <= LIMITS["saturation_fraction"])
      & (pm >= LIMITS["phase_margin_deg"]) & (gm >= LIMITS["gain_margin_db"]))
for a in ax:
    for ka in kas[~ok]:  # grid points that break a limit
        a.axvspan(ka - 0.5 * (kas[1] - kas[0]), ka + 0.5 * (kas[1] - kas[0]), color="r", alpha=0.06, lw=0)
ax[0].set(xlabel="Ka (V s$^2$/m)", ylabel="stop region (ms)", title="shaded: a limit of LIMITS broken")
ax[0].legend(fontsize=8)
ax[1].plot(kas, rip_p95, "o-")
ax[1].axhline(LIMITS["ripple_rms_v"], color="r", ls=":", label="limit")
ax[1].set(xlabel="Ka (V s$^2$/m)", ylabel="ripple RMS, p95 (V)")
ax[1].legend(fontsize=8)
ax[2].plot(kas, np.where(np.isfinite(pm), pm, np.nan), "o-", label="phase margin (deg)")
ax[2].plot(kas, np.where(np.isfinite(gm), gm, np.nan), "s--", label="gain margin (dB)")
ax[2].axhline(LIMITS["phase_margin_deg"], color="C0", ls=":")
ax[2].axhline(LIMITS["gain_margin_db"], color="C1", ls=":")
ax[2].set(xlabel="Ka (V s$^2$/m)", title="linearised nominal loop")
ax[2].legend(fontsize=8)
fig.tight_layout()

for ka, sp, sm, rp, sa, p, g in zip(kas, stop_p95, stop_mean, rip_p95, sat_p95, pm, gm):
    print(f"Ka {ka:5.1f}: stop p95 {sp:5.1f} ms, mean {sm:5.1f} ms, ripple p95 {rp:.3f} V, "
          f"saturation p95 {sa:.2%}, PM {p:5.1f} deg, GM {g:5.1f} dB")
checks = {"ripple": rip_p95 > LIMITS["ripple_rms_v"], "saturation": sat_p95 > LIMITS["saturation_fraction"],
          "phase margin": pm < LIMITS["phase_margin_deg"], "gain margin": gm < LIMITS["gain_margin_db"]}
for name, broken in checks.items():
    print(f"{name:12s} limit first broken at Ka = " + (f"{kas[broken].min():.1f}" if broken.any() else "none of the grid"))
print(f"Ka meets every limit of LIMITS up to {kas[ok].max() if ok.any() else float('nan'):.1f} V s^2/m "
      f"on this grid" + ("" if ok.all() or not ok.any() else f"; the first Ka that breaks one is {kas[~ok].min():.1f}"))
best_ka = float("nan")
if ok.any():
    i = int(np.flatnonzero(ok)[np.nanargmin(stop_p95[ok])])
    best_ka = float(kas[i])
    print(f"the smallest p95 stop region within the limits is {stop_p95[i]:.1f} ms at Ka = {kas[i]:.1f} "
          f"(Ka = 0: {stop_p95[0]:.1f} ms, a {1 - stop_p95[i] / stop_p95[0]:.0%} reduction)")

# %% [markdown]
# Ka shortens the stop: the LAE sees the mover decelerate into the stop and the Ka term pushes
# ``u`` through the friction band sooner.  The price is the ripple (Ka multiplies the LAE's
# quantisation noise straight into ``u``) and the margins (the LAE's lag sits inside the Ka
# loop); the printout shows which limit binds first.  Beyond it a short "stop region" is no
# longer a good sign: the mover is then shaken through zero by a loop close to instability
# (large ripple, saturation).
#
# Velocity near the second reversal for the first draw, at Ka = 0, at the best Ka within the
# limits and at the largest Ka of the grid:

# %%
sl = slice(int(3.6 / spec.Ts), int(3.9 / spec.Ts))
fig, ax = plt.subplots(figsize=(9, 3.3))
shown = [0] + [int(np.argmin(np.abs(kas - best_ka)))] * bool(np.isfinite(best_ka)) + [N_GRID - 1]
for i in dict.fromkeys(shown):
    ax.plot(np.asarray(ref.t[sl]), 1e3 * np.asarray(res_ka.v[i, sl, 0]), lw=0.9, label=f"Ka = {kas[i]:.1f}")
ax.plot(np.asarray(ref.t[sl]), 1e3 * np.asarray(ref.v[sl]), "k--", lw=0.8, label="reference")
ax.set(xlabel="time (s)", ylabel="velocity (mm/s)")
_ = ax.legend(fontsize=8)

# %% [markdown]
# ### Robustness to the Coulomb friction
# The nominal rig is broadcast to a batch of plants whose Coulomb and break-away forces are both
# scaled by the same factor (0.5x to 2x, the Stribeck ratio kept), each with several encoder
# phases; the stop region is compared between PI alone (Ka = 0) and the paper's Ka = 25.

# %%
rig = paper_rig()
scales = np.geomspace(0.5, 2.0, N_GRID)
D = N_GRID * N_PLANTS
scale_d = jnp.asarray(np.repeat(scales, N_PLANTS))  # [D]: N_PLANTS phases per scale
plants = jax.tree_util.tree_map(lambda x: jnp.full((D,), x, dtype=float), rig)
plants = plants._replace(coulomb=plants.coulomb * scale_d,
                          stribeck=plants.stribeck._replace(static=plants.stribeck.static * scale_d))
phases = jax.random.uniform(jax.random.PRNGKey(2), (N_PLANTS,), maxval=spec.resolution)
fric_draws = PlantDraws(plants, jnp.tile(phases, N_GRID))

robust = {}
for ka in (0.0, PAPER_KA):
    res = loop_run(ka, fric_draws)
    robust[ka] = loop_scores(res, ref.v, spec)["stop_region_ms"].reshape(N_GRID, N_PLANTS)

fig, ax = plt.subplots(figsize=(6.5, 3.6))
for ka, stops in robust.items():
    line, = ax.plot(scales * rig.coulomb, np.nanmean(stops, axis=1), "o-", label=f"Ka = {ka:g} (mean)")
    ax.fill_between(scales * rig.coulomb, np.nanmin(stops, axis=1), np.nanmax(stops, axis=1),
                    color=line.get_color(), alpha=0.2)
ax.axvline(rig.coulomb, color="k", lw=0.6, ls="--")
ax.set(xlabel="Coulomb friction Fc (N)", ylabel="stop region (ms)", title="band: min-max over encoder phases")
ax.legend(fontsize=8)
fig.tight_layout()

m0, m25 = np.nanmean(robust[0.0], axis=1), np.nanmean(robust[PAPER_KA], axis=1)
for s, a, b in zip(scales, m0, m25):
    print(f"Fc x{s:4.2f} ({s * rig.coulomb:.3f} N): stop {a:5.1f} ms with PI alone, "
          f"{b:5.1f} ms with Ka = {PAPER_KA:g} ({1 - b / a:.0%} shorter)")
slope = lambda m: np.polyfit(np.log(scales), np.log(m), 1)[0]  # noqa: E731
print(f"over this range the stop region grows like Fc^{slope(m0):.2f} with PI alone and "
      f"Fc^{slope(m25):.2f} with Ka = {PAPER_KA:g}; the reduction is {1 - m25[0] / m0[0]:.0%} at the lightest "
      f"friction and {1 - m25[-1] / m0[-1]:.0%} at the heaviest")

# %% [markdown]
# ## Summary
# Computed from the runs above.

# %%
print(f"- LAE bandwidth: at zeta 0.707 the error is smallest at {best_wb:.0f} Hz on this batch "
      f"({rms[j707].min(axis=0)[0]:.3f} m/s^2 against {maps[PAPER_WB_HZ][4]:.3f} at the paper's {PAPER_WB_HZ:g} Hz); "
      f"the noise part exceeds the lag part from "
      + (f"{bandwidths[cross[0]]:.0f} Hz" if cross.size else "no bandwidth of the grid") + ".")
for wb, g in switch_gain.items():
    print(f"- switching at {wb:.0f} Hz: the best (Vmin, C) of the grid is {abs(g):.0%} "
          f"{'better' if g > 0 else 'worse'} than the LAE alone.")
print(f"- Ka: within LIMITS the p95 stop region is smallest at Ka = {best_ka:.1f} "
      f"({np.nanmin(np.where(ok, stop_p95, np.nan)):.1f} ms against {stop_p95[0]:.1f} ms for PI alone).")
print(f"- friction: with Ka = {PAPER_KA:g} the mean stop region stays within {np.nanmin(m25):.1f}-{np.nanmax(m25):.1f} ms "
      f"for Fc from {scales[0]:.2g}x to {scales[-1]:.2g}x, against {np.nanmin(m0):.1f}-{np.nanmax(m0):.1f} ms with PI alone.")
