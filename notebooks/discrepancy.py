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
# # What does the model get wrong? Diagnosing a rig model against a measured log
#
# A rig model (mass, viscous friction, drive gain, controller) is only as good as the force it
# predicts.  `lae_jax.diagnosis.diagnose` answers three questions about a measured closed-loop log:
#
# 1. **What is missing?**  It computes the *force residual* of the model: the drive force
#    ``Kf u`` minus the force the model says the motion needs (``m a + Fv v + ...``), with the
#    velocity and acceleration taken from the encoder through a zero-phase low-pass filter.  A
#    right model leaves noise; a missing effect leaves its own signature (a jump at v = 0, a
#    ripple periodic in position, a constant shift, ...).
# 2. **Which effect explains it?**  Every effect of a fixed vocabulary (Coulomb, Stribeck, offset,
#    cogging, encoder cyclic error, input delay, input disturbance, or a plain refit of mass and
#    viscous) is fitted on the first 70 % of the log and scored on the last 30 %.  The best one is
#    kept only if a block bootstrap says its improvement is real; then the search repeats.
# 3. **How much better is the extended model?**  Both models are re-simulated in closed loop from
#    the log's reference and compared with the measured position.
#
# Part 1 runs this on a real record, the EMPS benchmark.  Part 2 runs it on a synthetic rig with
# a hidden effect, where the right answer is known, and shows how two effects that look alike
# (cogging and encoder cyclic error) are told apart.  Every number below is computed in this run,
# except the published EMPS reference model, which is quoted for comparison.

# %%
import jax

jax.config.update("jax_enable_x64", True)  # positions are sub-micrometre differences of metres

import math

import matplotlib.pyplot as plt
import numpy as np

from lae_jax.diagnosis import TOLERANCE, identify as idf, parameter_errors, resimulate, run_diagnosis
from lae_jax.diagnosis.synthetic import NOISE_SIGMA, hidden_case
from lae_jax.io.logs import emps_model_path, emps_path, read_log
from lae_jax.io.model_file import check_model, read_model, rig_model
from lae_jax.plant.rigsim import PDPosition, controller_law


def prepared(log, model, cutoff_hz):
    """Velocity/acceleration estimates and sample masks, with the controller law of the model."""
    ctrl = model["controller"]
    u_law = np.asarray(controller_law(PDPosition(ctrl["kp"], ctrl["kv"]), log.x, log.x_ref, log.Ts, ctrl["u_max"]))
    return idf.prepare(log.t, log.x, log.u, log.Ts, u_law=u_law, cutoff_hz=cutoff_hz, u_max=ctrl["u_max"])


def used_mask(prep):
    """Samples that enter the force residual (moving, away from the ends and the split)."""
    return np.asarray(prep.train) | np.asarray(prep.held)


def held_position_rmse(log, x_sim):
    """RMS of simulated minus measured position over the held-out block (the last 30 %)."""
    held = np.arange(log.t.shape[0]) >= round(idf.TRAIN_FRACTION * log.t.shape[0])
    return float(np.sqrt(np.mean((np.asarray(x_sim) - log.x)[held] ** 2)))


def print_round(report, r=0):
    """Every candidate of search round ``r``: held-out RMS residual and bootstrap interval."""
    base = report["effects"][r]["rmse_before"]
    print(f"round {r + 1}: the current model leaves {base:.4g} N (held-out RMS force residual)")
    for c in sorted(report["rounds"][r], key=lambda c: c["rmse_held"]):
        print(f"  {c['name']:18s} {c['rmse_held']:9.4g} N  ratio {c['ratio']:.3f} "
              f"(95 % interval {c['ci'][0]:.3f}-{c['ci'][1]:.3f}), {c['n_params']} parameters")


# %% [markdown]
# ## Sizes
# How many effects each search may add, the length of the synthetic log and its seed (the test
# suite shrinks the first two lines: two effects for EMPS, the first round only for part 2).

# %%
EMPS_MAX_EFFECTS = 4
HIDDEN_MAX_EFFECTS = 4
HIDDEN_DURATION_S = 8.0
SEED = 9  # a log that travels over several periods of the hidden error

# %% [markdown]
# ## Part 1. The EMPS benchmark
#
# The Electro-Mechanical Positioning System is a DC motor driving a load through a ball screw,
# under a position loop ``u = kp kv (x_ref - x) - kv v``.  The record (24,841 samples at 1 kHz)
# and its reference model come from A. Janot, M. Gautier, M. Brunot, "Data Set and Reference
# Models of EMPS", 2019 Workshop on Nonlinear System Identification Benchmarks, Eindhoven.
#
# The nominal model shipped beside it is deliberately incomplete: mass and viscous friction
# only, at round start values, with the drive gain and the loop gains of the record.

# %%
model = read_model(emps_model_path())
log = read_log(emps_path(), resolution=model["encoder"]["resolution"])
rig = rig_model(model)
print(f"record: {log.t.shape[0]} samples, Ts = {1e3 * log.Ts:g} ms, {log.t[-1] - log.t[0]:.1f} s, "
      f"travel {1e3 * np.ptp(log.x):.1f} mm, encoder step {1e9 * model['encoder']['resolution']:g} nm")
print("nominal model:", {k: model["plant"][k] for k in ("mass", "force_constant", "viscous", "coulomb", "offset")})
print("controller:", model["controller"])

# %% [markdown]
# ### The nominal model's force residual
# Velocity and acceleration are estimated from the encoder with a 20 Hz zero-phase low-pass
# (the EMPS motion is slow; above 20 Hz the differentiated encoder is mostly noise).  Samples
# near a stop are left out: at rest the friction force is whatever stiction holds, not a
# function of velocity.
#
# Plotted against velocity, the residual splits into two branches, one for each direction of
# motion, with a step between them at v = 0.  A force of constant size that always opposes the
# motion is Coulomb friction, which the nominal model does not have.  The two branches are also
# not symmetric about zero: a constant force offset.

# %%
CUTOFF_HZ = 20.0
prep = prepared(log, model, CUTOFF_HZ)
nominal = idf.evaluate(prep, rig)
used = used_mask(prep)
v, r = np.asarray(prep.v)[used], nominal.residual[used]

fig, ax = plt.subplots(1, 2, figsize=(12, 3.8))
ax[0].plot(log.t, np.where(used, nominal.residual, np.nan), lw=0.5)
ax[0].axvline(log.t[round(idf.TRAIN_FRACTION * log.t.shape[0])], color="grey", ls="--", lw=0.8)
ax[0].set(xlabel="time (s); dashed: start of the held-out block", ylabel="force residual (N)",
          title="nominal model: residual against time")
ax[1].plot(v, r, ".", ms=1, alpha=0.3)
ax[1].axvline(0.0, color="k", lw=0.6)
ax[1].set(xlabel="velocity estimate (m/s)", ylabel="force residual (N)", title="against velocity")
fig.tight_layout()

band = 0.25 * np.percentile(np.abs(v), 99)  # the slow quarter of the speed range on each side
up, down = np.median(r[(v > 0) & (v < band)]), np.median(r[(v < 0) & (v > -band)])
print(f"held-out RMS force residual of the nominal model: {nominal.rmse_held:.3g} N")
print(f"median residual at slow speed: {up:+.2f} N moving forwards, {down:+.2f} N moving backwards")
print(f"-> a step of {up - down:.2f} N at v = 0: a Coulomb level of about {(up - down) / 2:.1f} N, "
      f"and an offset of about {(up + down) / 2:+.1f} N")

# %% [markdown]
# ### The diagnosis
# The greedy search adds one effect per round as long as the held-out residual drops
# significantly (by at least 2 %, at the upper end of a 95 % bootstrap interval).  Each round
# refits the model's own mass and viscous friction together with the candidate.

# %%
emps = run_diagnosis(log, model, cutoff_hz=CUTOFF_HZ, max_effects=EMPS_MAX_EFFECTS)
report = emps.report  # what `lae-tune diagnose` writes as diagnosis.json
print(report["summary"])
kept = [e for e in report["effects"] if e["significant"]]
for e in kept:
    print(f"kept {e['name']:10s} gain {100 * e['gain']:5.1f} %  (ratio interval {e['ratio_ci95'][0]:.3f}-"
          f"{e['ratio_ci95'][1]:.3f})  params {e['params']}")
    if e["name"] == "stribeck" and e["params"]["static"] < report["model_after"]["coulomb"]:
        print(f"  note: this Stribeck term has static {e['params']['static']:.3g} N below the Coulomb level "
              f"{report['model_after']['coulomb']:.3g} N, a friction *dip* at low speed; a model file holds only "
              f"static >= coulomb, so the written model, its re-simulation and the whole-record fit leave it out")
print()
print_round(report, 0)

# %% [markdown]
# The baseline of the first round is the plain refit of the model's own mass and viscous
# friction (`report["refit"]`, its changes in `report["changed_parameters"]`): every candidate
# refits them too, so only what it explains beyond the refit counts.  Coulomb friction lowers the
# residual by far the most.  The search names the effects in the order of what they explain, and
# stops when the residual is within the log's noise floor (`report["noise_floor"]`).
#
# ### Comparison with the published reference model
# The search scores candidates on the held-out block, so its parameters come from 70 % of the
# record.  To compare with the published model, each step's model is refitted on the whole
# record (`report["whole_record_fits"]`).  The benchmark's reference model is the inverse dynamics
# ``Kf u = M a + Fv v + Fc sign(v) + offset``, the same structure as mass + viscous + Coulomb +
# offset here.

# %%
# Janot, Gautier, Brunot (2019), "Data Set and Reference Models of EMPS" (the README beside the record)
PUBLISHED = {"mass": 95.1089, "viscous": 203.5034, "coulomb": 20.3935, "offset": -3.1648}
UNITS = {"mass": "kg", "viscous": "N s/m", "coulomb": "N", "offset": "N"}

fits = report["whole_record_fits"]
same = [f for f in fits if set(f["effects"]) == {"coulomb", "offset"}]
if same:
    whole = same[0]
else:  # the search kept something else first: compare its last whole-record fit
    whole = fits[-1] if fits else {**report["model_before"], "effects": []}
    print("no whole-record fit with exactly coulomb + offset; showing", whole["effects"])
print(f"whole-record fit after {' + '.join(whole['effects'])} against the published reference model:")
print(f"  {'':8s} {'this fit':>10s} {'published':>10s} {'difference':>11s}")
for k, ref in PUBLISHED.items():
    print(f"  {k:8s} {whole[k]:10.4f} {ref:10.4f} {100 * (whole[k] / ref - 1):+10.1f} %   {UNITS[k]}")
for f in fits:
    print("  after", " + ".join(f["effects"]) + ":", ", ".join(f"{k} {f[k]:.4g}" for k in PUBLISHED))

# %% [markdown]
# ### Re-simulation in closed loop
# The force residual is one test; the other is whether the extended model reproduces the motion.
# The nominal model, the extended model of the diagnosis (its model-file tables, as
# `lae-tune diagnose` writes them to extended_model.toml) and the published reference model are each run in closed loop from the record's
# reference position with the record's controller, and compared with the measured position.

# %%
extended = rig_model(check_model(emps.extended))
published = rig._replace(**PUBLISHED)
sims = {"nominal": resimulate(log, model, rig, prep)[0],
        "extended (" + " + ".join(e["name"] for e in kept) + ")": resimulate(log, model, extended, prep)[0],
        "published reference": resimulate(log, model, published, prep)[0]}

fig, ax = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
ax[0].plot(log.t, 1e3 * log.x, "k", lw=1.2, label="measured")
for name, xs in sims.items():
    ax[0].plot(log.t, 1e3 * xs, lw=0.8, label=name)
    ax[1].plot(log.t, 1e6 * (xs - log.x), lw=0.7, label=f"{name}: held-out RMS {1e6 * held_position_rmse(log, xs):.2f} um")
ax[0].set(ylabel="position (mm)", title="EMPS, closed-loop re-simulation from the reference")
ax[1].set(xlabel="time (s)", ylabel="simulated - measured (um)")
for a in ax:
    a.legend(fontsize=8)
fig.tight_layout()
for name, xs in sims.items():
    print(f"{name:32s} held-out RMS position error {1e6 * held_position_rmse(log, xs):7.2f} um")
ctrl = model["controller"]
stiffness = model["plant"]["force_constant"] * ctrl["kp"] * ctrl["kv"]  # N per m of position error
print(f"loop stiffness Kf kp kv = {stiffness:.3g} N/m: a friction force of {whole['coulomb']:.1f} N makes the "
      f"measured position trail the reference by {1e6 * whole['coulomb'] / stiffness:.1f} um")

# %% [markdown]
# The position loop has no integrator, so a steady force shows as a steady position error: the
# loop pushes with ``Kf kp kv`` newtons per metre of error.  The real axis, held back by its
# Coulomb friction, trails the reference by a few micrometres that flip sign with the direction
# of motion; the nominal model, with no friction, tracks too well, and its simulated-minus-measured
# error is that square wave.  With Coulomb friction and the offset the square wave is gone and
# what is left are the spikes at the accelerations.
#
# ## Part 2. A hidden effect that looks like another one
#
# `lae_jax.diagnosis.synthetic.hidden_case` simulates a small paper-like axis (5 kg, PD position loop) with
# one effect added to the truth and returns the log and the nominal model that lacks it.  Here
# the hidden effect is an **encoder cyclic error**: the encoder reads ``x + A sin(2 pi x / P +
# phase)``.  Its look-alike is **cogging**, a force ``A sin(2 pi x / P + phase)`` on the mover.
# Both leave a residual periodic in position, but
#
# * cogging is a real force: its size does not depend on how fast the mover goes;
# * an encoder error is not a force at all.  It corrupts the measured position, and so the
#   velocity and acceleration estimated from it; the error in acceleration is
#   ``e''(x) v^2 + e'(x) a``, so the apparent force grows with the square of the speed, and
#   vanishes when the mover creeps.
#
# The same seed gives the same reference trajectory and noise for every effect, so a cogging
# case of the same seed is made alongside (not diagnosed) to show the contrast.

# %%
case = hidden_case(SEED, "encoder_cyclic", HIDDEN_DURATION_S)
look_alike = hidden_case(SEED, "cogging", HIDDEN_DURATION_S)
hmodel = check_model(case.model)
hrig = rig_model(hmodel)
print(f"hidden: {case.effect}, {case.params}; its apparent force is {100 * case.fraction:.1f} % of the RMS drive force")
print(f"look-alike, same trajectory: {look_alike.effect}, {look_alike.params} ({100 * look_alike.fraction:.1f} %)")
print(f"log: {case.log.t.shape[0]} samples at Ts = {1e6 * case.log.Ts:g} us, travel {1e3 * np.ptp(case.log.x):.1f} mm "
      f"= {np.ptp(case.log.x) / case.params['period']:.1f} periods of the hidden error")

# %% [markdown]
# ### The nominal residual of both logs
# Top: against position, the cogging residual is one sine that every pass of the mover traces
# again at any speed; the encoder residual repeats with the encoder's period too, but each pass
# has its own size, the fastest (yellow) the largest.  Bottom left: divided by ``m v^2`` on the
# fast samples, the encoder residual collapses onto one curve, ``-e''(x)`` of the true error
# (dashed, from the case's parameters).  Bottom right: the RMS residual in bins of v^2 (equal
# sample counts): flat for cogging, growing for the encoder.

# %%
hprep = prepared(case.log, hmodel, idf.CUTOFF_HZ)
lprep = prepared(look_alike.log, check_model(look_alike.model), idf.CUTOFF_HZ)
h_nominal = idf.evaluate(hprep, hrig)
l_nominal = idf.evaluate(lprep, rig_model(check_model(look_alike.model)))


def binned_rms(prep, residual, n_bins=10):
    """v^2 at the bin centres and the RMS residual in bins of equal sample count."""
    m = used_mask(prep)
    v2, res = np.asarray(prep.v)[m] ** 2, residual[m]
    edges = np.quantile(v2, np.linspace(0, 1, n_bins + 1))
    idx = np.clip(np.searchsorted(edges, v2, side="right") - 1, 0, n_bins - 1)
    return (np.array([np.median(v2[idx == i]) for i in range(n_bins)]),
            np.array([np.sqrt(np.mean(res[idx == i] ** 2)) for i in range(n_bins)]))


fig, ax = plt.subplots(2, 2, figsize=(12, 7.5))
trend = {}
for a, (name, p, fit_) in zip(ax[0], (("encoder cyclic error (hidden)", hprep, h_nominal),
                                      ("cogging (look-alike)", lprep, l_nominal))):
    m = used_mask(p)
    sc = a.scatter(1e3 * np.asarray(p.x)[m], fit_.residual[m], c=1e3 * np.abs(np.asarray(p.v)[m]), s=1,
                   cmap="viridis", rasterized=True)
    a.set(xlabel="position (mm)", ylabel="nominal force residual (N)", title=name)
    fig.colorbar(sc, ax=a, label="|v| (mm/s)")
    v2c, rms_b = binned_rms(p, fit_.residual)
    trend[name] = (v2c, rms_b)
    ax[1, 1].plot(v2c, rms_b / rms_b.mean(), "o-", label=name)
ax[1, 1].set(xlabel="v$^2$ (m$^2$/s$^2$), bin medians", ylabel="RMS residual in the bin / mean over bins",
             title="size of the residual against speed squared")
ax[1, 1].legend(fontsize=8)
hv, hx = np.asarray(hprep.v), np.asarray(hprep.x)
fast = used_mask(hprep) & (np.abs(hv) > 0.5 * np.percentile(np.abs(hv), 99))
ax[1, 0].plot(1e3 * hx[fast], h_nominal.residual[fast] / (hmodel["plant"]["mass"] * hv[fast] ** 2), ".", ms=1,
              alpha=0.4, label="residual / (m v$^2$), fast half of the speed range")
k_true = 2 * math.pi / case.params["period"]
xs_line = np.linspace(hx.min(), hx.max(), 2000)
ax[1, 0].plot(1e3 * xs_line, case.params["amplitude"] * k_true ** 2 * np.sin(k_true * xs_line + case.params["phase"]),
              "k--", lw=1, label="-e''(x) of the true encoder error")
ax[1, 0].set(xlabel="position (mm)", ylabel="1/m", title="encoder residual per m v$^2$")
ax[1, 0].legend(fontsize=8, markerscale=8)
fig.tight_layout()
for name, (v2c, rms_b) in trend.items():
    slope = np.polyfit(v2c, rms_b, 1)[0]
    print(f"{name:30s}: RMS residual {rms_b[0]:.3f} N in the slowest bin, {rms_b[-1]:.3f} N in the fastest "
          f"(x{rms_b[-1] / rms_b[0]:.1f}); least-squares slope {slope:.3g} N per m^2/s^2")

# %% [markdown]
# ### The diagnosis of the encoder log
# The search fits both periodic candidates (each with its own period search) alongside the
# others; the held-out residual decides.  Cogging can only mimic the encoder error with a
# ripple of constant size, which cannot follow one that grows from nothing at a crawl to its
# largest at full speed.

# %%
hidden = run_diagnosis(case.log, hmodel, max_effects=HIDDEN_MAX_EFFECTS, seed=SEED)
hreport = hidden.report
print(hreport["summary"])
print_round(hreport, 0)
cands = {c["name"]: c for c in hreport["rounds"][0]}
named = [e["name"] for e in hreport["effects"] if e["significant"]]
print()
print(f"named: {hreport['cause']} (kept: {named}); hidden: {case.effect}")
print(f"held-out RMS after fitting encoder_cyclic {cands['encoder_cyclic']['rmse_held']:.4g} N, "
      f"after fitting cogging {cands['cogging']['rmse_held']:.4g} N "
      f"(x{cands['cogging']['rmse_held'] / cands['encoder_cyclic']['rmse_held']:.1f}); "
      f"cogging kept: {'cogging' in named}")

fig, ax = plt.subplots(figsize=(8, 3.2))
order = sorted(cands, key=lambda n: cands[n]["rmse_held"])
colors = ["C3" if n == case.effect else "C1" if n == look_alike.effect else "C0" for n in order]
ax.bar(order, [cands[n]["rmse_held"] for n in order], color=colors)
ax.axhline(hreport["rmse_before"], color="k", ls="--", lw=0.8, label="nominal model")
ax.set(ylabel="held-out RMS residual (N)", title="round 1 candidates (red: hidden, orange: look-alike)")
ax.tick_params(axis="x", rotation=30)
_ = ax.legend(fontsize=8)

# %% [markdown]
# ### Recovered parameters against the truth
# Amplitude (m) and period (m) as relative errors, phase as a wrapped error in rad; the
# tolerances are those of the project's diagnosis bench (`lae_jax.diagnosis.TOLERANCE`).

# %%
found = next((e for e in hreport["effects"] if e["name"] == case.effect), None)
if found is None:
    print(f"{case.effect} was not among the effects found; nothing to compare")
else:
    errors = parameter_errors(case.effect, case.params, found["params"])
    print(f"{'':10s} {'truth':>12s} {'recovered':>12s} {'error':>10s} {'tolerance':>10s}")
    for k, err in errors.items():
        kind = "rad" if k == "phase" else "rel."
        print(f"{k:10s} {case.params[k]:12.5g} {found['params'][k]:12.5g} {err:10.3g} {TOLERANCE[case.effect][k]:10.3g}  "
              f"({kind}{', within' if err <= TOLERANCE[case.effect][k] else ', outside'})")
    print(f"peak-to-peak encoder error: {2e3 * case.params['amplitude']:.3f} mm true, "
          f"{2e3 * found['params']['amplitude']:.3f} mm recovered, "
          f"phase difference {math.remainder(found['params']['phase'] - case.params['phase'], 2 * math.pi):+.3f} rad")

# %% [markdown]
# With the encoder error in the model most of the periodic pattern against position is gone.
# What remains is compared with two floors: the simulation's force noise after the same
# low-pass (white noise of `lae_jax.diagnosis.synthetic.NOISE_SIGMA` per sample, mostly above the cut-off),
# and the residual of the *true* model, evaluated the same way.  If the true model leaves as much
# as the fitted one, the remainder is a limit of the residual computation, not of the fit: the
# encoder term is linear in the error, but it is evaluated on a velocity and an acceleration that
# carry the error themselves, so terms of second order in ``2 pi A / P`` are left over (they show
# at half the encoder's period).

# %%
h_ext = rig_model(check_model(hidden.extended))
h_after = idf.evaluate(hprep, h_ext)
m = used_mask(hprep)
fig, ax = plt.subplots(figsize=(8, 3.4))
ax.plot(1e3 * np.asarray(hprep.x)[m], h_nominal.residual[m], ".", ms=1, alpha=0.4, label="nominal")
ax.plot(1e3 * np.asarray(hprep.x)[m], h_after.residual[m], ".", ms=1, alpha=0.4, label="+ " + " + ".join(named))
ax.set(xlabel="position (mm)", ylabel="force residual (N)")
ax.legend(fontsize=8, markerscale=8)
floor = np.asarray(idf.lowpass(NOISE_SIGMA * np.random.default_rng(SEED).standard_normal(case.log.t.shape[0]),
                                case.log.Ts, idf.CUTOFF_HZ))
print(f"force noise {NOISE_SIGMA:g} N per sample, {np.sqrt(np.mean(floor ** 2)):.2g} N after the "
      f"{idf.CUTOFF_HZ:g} Hz low-pass")
print(f"the true model leaves {idf.evaluate(hprep, case.truth).rmse_held:.4g} N held-out; "
      f"2 pi A / P = {2 * math.pi * case.params['amplitude'] / case.params['period']:.3f}")
print(f"held-out RMS force residual {hreport['rmse_before']:.4g} N -> {h_after.rmse_held:.4g} N; "
      f"re-simulated position error (held-out RMS) {1e6 * hreport['position_rmse_before']:.2f} um -> "
      f"{1e6 * hreport['position_rmse_after']:.2f} um")

# %% [markdown]
# ## Summary
# Computed from the runs above.

# %%
print(f"- EMPS: the nominal model's residual steps by {up - down:.1f} N at v = 0; the diagnosis keeps "
      f"{' then '.join(e['name'] for e in kept) or 'nothing'} and lowers the held-out force residual by "
      f"{100 * report['gain']:.0f} % ({report['rmse_before']:.3g} -> {report['rmse_after']:.3g} N).")
print(f"- EMPS, whole record after {' + '.join(whole['effects'])}: "
      + ", ".join(f"{k} {100 * (whole[k] / v_ - 1):+.1f} %" for k, v_ in PUBLISHED.items())
      + " from the published reference model.")
print(f"- EMPS re-simulation: held-out RMS position error {1e6 * held_position_rmse(log, sims['nominal']):.1f} um "
      f"(nominal) against {1e6 * held_position_rmse(log, list(sims.values())[1]):.1f} um (extended).")
print(f"- hidden {case.effect}: named {hreport['cause']}; its look-alike cogging leaves "
      f"{cands['cogging']['rmse_held'] / cands['encoder_cyclic']['rmse_held']:.1f}x the residual and is "
      f"{'kept (wrong)' if 'cogging' in named else 'not kept'}.")
