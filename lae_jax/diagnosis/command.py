"""What the logged controller output says about the model's controller: one rule for the controller residual.

For a closed-loop log the model's controller law evaluated on the logged position and reference
gives ``u_law``, and ``u - u_law`` is what the diagnosis calls the controller residual.  A large
residual has several readings, which this module tells apart on the logged ``u`` itself:

a. **Refit.**  The law is linear in its gains: ``pd_position`` ``u = (kp kv) (x_ref - x_m) - kv v
   - Ka a``, ``pi_velocity`` ``u = Kp (v_ref - v) + Ki I - Ka a`` (``I`` the integral of the error,
   frozen while ``u`` saturates; the Ka column only when the model has a Ka).  The gains are solved
   by least squares on the training block, jointly with each disturbance waveform, for the model's
   velocity convention and every other one the model file can state and a log can reproduce
   (``central`` / ``backward``, with the model's filter or none).  Saturated samples are left out.
b. **Waveform.**  The remainder is tested for a disturbance (:mod:`lae_jax.diagnosis.waveform`: a
   bias, a sine, a square / pulse wave, harmonics 2..5 on a fundamental), chosen by the held-out
   error, ties to the simpler.
c. **Decision** (held-out block, RMS; ``better`` means at least :data:`SIGNIFICANT_GAIN` lower RMS
   than a competitor lying above the floor, :data:`FLOOR_FRACTION` of RMS(u)):

   * ``controller_mismatch``: even the best hypothesis leaves most of var(u) unexplained
     (explained fraction below :data:`EXPLAINED_MIN`); a refit counts only with gains >= 0 (a
     negative gain is no controller a model file can hold: it is positive feedback);
   * ``velocity_mismatch`` / ``gains_mismatch``: a refit is better than the model's gains (with
     their best waveform) and uses another velocity convention, or gains more than
     :data:`GAIN_TOLERANCE` away from the model's;
   * ``disturbance``: a waveform on top of the model's own law is better than none;
   * ``consistent``: none of these.

Only ``consistent`` and ``disturbance`` leave ``input_disturbance`` a possible cause
(:func:`disturbance_allowed`): a residual the wrong law makes is no disturbance.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.signal import lfilter

from lae_jax.control import law as cl
from lae_jax.diagnosis import identify as idf
from lae_jax.diagnosis import waveform as wf
from lae_jax.io import model_file as mf
from lae_jax.plant import effects as ef

#: Below this explained fraction of var(u) (held-out) the model's controller does not make u.
EXPLAINED_MIN = 0.5
#: A refit whose gains are all within this relative distance of the model's is the model's law.
GAIN_TOLERANCE = 0.05
#: A hypothesis is better than another when its held-out RMS remainder is this fraction lower.
SIGNIFICANT_GAIN = wf.SIGNIFICANT_GAIN
#: RMS remainder, as a fraction of RMS(u), below which nothing is significantly better.
FLOOR_FRACTION = 1e-3
VERDICTS = ("consistent", "disturbance", "gains_mismatch", "velocity_mismatch", "controller_mismatch")
#: Velocities a log of positions can reproduce (the M/T velocity needs the encoder's edge times).
LOG_VELOCITIES = ("central", "backward")


class Hypothesis(NamedTuple):
    """One reading of the logged u: a controller law and a disturbance waveform on top of it.

    Attributes
    ----------
    velocity : str
        ``"central"`` or ``"backward"``.
    velocity_filter_hz : float
        Low-pass of that velocity (0: none).
    refit : bool
        Gains solved on the log (False: the model's).
    gains : dict
        By the model file's names (``kp``, ``kv``, ``Ka`` or ``Kp``, ``Ki``, ``Ka``).
    rms_law : float
        Held-out RMS of ``u - law`` (units of u).
    explained_law : float
        ``1 - rms_law^2 / var(u)`` (held-out).
    waveform : str
        ``"none"`` or a name of :data:`lae_jax.diagnosis.waveform.WAVEFORMS`.
    disturbance : lae_jax.plant.effects.Disturbance
    rms : float
        Held-out RMS of ``u - law - waveform``.
    explained : float
        ``1 - rms^2 / var(u)`` (held-out).
    """

    velocity: str
    velocity_filter_hz: float
    refit: bool
    gains: dict
    rms_law: float
    explained_law: float
    waveform: str
    disturbance: ef.Disturbance
    rms: float
    explained: float


class CommandAnalysis(NamedTuple):
    """The verdict on the logged u and the numbers behind it (see the module docstring).

    Attributes
    ----------
    verdict : str
        One of :data:`VERDICTS`.
    message : str
        What it means, for a person.
    kind : str
        ``"pd_position"`` or ``"pi_velocity"``.
    ka : str
        The model's Ka convention (kept by a refit).
    u_max : float
    rms_u : float
        Held-out RMS of u about its mean (units of u).
    floor : float
        RMS below which nothing is significantly better.
    model : Hypothesis
        The model's law as given, with its best waveform.
    refits : tuple of Hypothesis
        The refits, the model's convention first.
    chosen : Hypothesis
        The hypothesis the verdict rests on.
    """

    verdict: str
    message: str
    kind: str
    ka: str
    u_max: float
    rms_u: float
    floor: float
    model: Hypothesis
    refits: tuple
    chosen: Hypothesis


def velocities(x_m, Ts: float, velocity: str, filter_hz: float = 0.0):
    """Fed-back velocity and acceleration of the rig simulation's law (:mod:`lae_jax.plant.rigsim`).

    Parameters
    ----------
    x_m : array [T]
        Measured positions (``x_m[-1] = x_m[-2] = x_m[0]`` before the start).
    Ts : float
    velocity : {"central", "backward"}
    filter_hz : float
        First-order low-pass of the velocity, starting from 0 (0: none).

    Returns
    -------
    tuple
        ``(v, a)``: the (filtered) difference and the unfiltered acceleration of the backward one.
    """
    x = np.asarray(x_m, float)
    x1 = np.r_[x[:1], x[:-1]]
    x2 = np.r_[x[:1], x[:1], x[:-2]][: x.size]
    vb, vb1 = (x - x1) / Ts, (x1 - x2) / Ts
    v = (x - x2) / (2 * Ts) if velocity == "central" else vb
    if filter_hz:
        alpha = cl.filter_alpha(cl.ControllerLaw(velocity, "measured", float(filter_hz)), Ts)
        v = lfilter([alpha], [1.0, alpha - 1.0], v)
    return v, (vb - vb1) / Ts


def regressors(kind: str, x_m, ref, u, Ts: float, u_max: float, velocity: str, filter_hz: float, with_ka: bool):
    """Columns of the controller law, linear in its coefficients.

    Parameters
    ----------
    kind : {"pd_position", "pi_velocity"}
    x_m, ref, u : array [T]
        Measured position, the reference (``x_ref`` or ``v_ref``), the logged output.
    Ts, u_max : float
    velocity, filter_hz
        As in :func:`velocities`.
    with_ka : bool
        Add the Ka column.

    Returns
    -------
    numpy.ndarray [T, p]
        pd_position: ``[x_ref - x_m, -v]`` (coefficients ``kp kv``, ``kv``); pi_velocity:
        ``[v_ref - v, I]`` (``Kp``, ``Ki``), ``I[k] = Ts sum_{j<k} (v_ref - v)_j`` over the samples
        where u does not saturate; then ``-a`` (``Ka``) with ``with_ka``.
    """
    v, a = velocities(x_m, Ts, velocity, filter_hz)
    ref, x_m = np.asarray(ref, float), np.asarray(x_m, float)
    if kind == "pd_position":
        cols = [ref - x_m, -v]
    else:
        e = ref - v
        held = np.abs(np.asarray(u, float)) >= u_max
        cols = [e, Ts * np.r_[0.0, np.cumsum(np.where(held, 0.0, e))[:-1]]]
    if with_ka:
        cols.append(-a)
    return np.stack(cols, 1)


def _coefficients(kind: str, gains, with_ka: bool) -> np.ndarray:
    c = [float(gains.kp) * float(gains.kv), float(gains.kv)] if kind == "pd_position" else [float(gains.Kp), float(gains.Ki)]
    return np.asarray(c + ([float(gains.Ka)] if with_ka else []))


def _gains(kind: str, coef, with_ka: bool) -> dict:
    coef = [float(c) for c in coef]
    if kind == "pd_position":
        out = {"kp": coef[0] / coef[1] if coef[1] != 0 else math.inf, "kv": coef[1]}
    else:
        out = {"Kp": coef[0], "Ki": coef[1]}
    return {**out, "Ka": coef[2] if with_ka else 0.0}


def _rms(r, mask):
    return math.sqrt(float(np.mean(np.square(r[mask]))))


class _Context(NamedTuple):
    t: np.ndarray
    u: np.ndarray
    train: np.ndarray
    held: np.ndarray
    Ts: float
    var_u: float
    floor: float


def _hypothesis(ctx: _Context, velocity, filter_hz, refit, gains, law_out, waveform, disturbance, prediction):
    explained = lambda rms: 1.0 - rms * rms / ctx.var_u if ctx.var_u > 0 else -math.inf  # noqa: E731
    rms_law = _rms(ctx.u - law_out, ctx.held)
    rms = _rms(ctx.u - law_out - prediction, ctx.held)
    return Hypothesis(velocity, float(filter_hz), refit, gains, rms_law, explained(rms_law), waveform, disturbance,
                      rms, explained(rms))


def _fixed_law(ctx: _Context, law_out, velocity, filter_hz, gains):
    """The law as given and the waveform its remainder holds; also every waveform fitted there."""
    r = ctx.u - law_out
    fits = wf.fit_all(ctx.t, r, ctx.train, ctx.Ts)
    best = wf.choose(fits, r, ctx.held, ctx.floor)
    return _hypothesis(ctx, velocity, filter_hz, False, gains, law_out, best, fits[best].disturbance,
                       fits[best].prediction), fits


def _joint(ctx: _Context, X, name, d):
    """Gains and the linear waveform parameters solved together, for fixed nonlinear ones."""
    W = wf.columns(ctx.t, name, d)
    coef = wf.lstsq(np.concatenate([X, W], 1), ctx.u, ctx.train)
    p = X.shape[1]
    return coef[:p], wf.from_coefficients(name, d, coef[p:])


def _train_mse(ctx: _Context, X, coef, d):
    return float(np.mean((ctx.u - X @ coef - wf.evaluate(ctx.t, d))[ctx.train] ** 2))


def _refit(ctx: _Context, X, kind, with_ka, velocity, filter_hz, seeds: dict) -> Hypothesis:
    """Gains refitted on u with each waveform and the best by held-out error.

    A plain refit lets the gains take up what a disturbance makes the loop do, so the waveform's
    nonlinear parameters start from two places, the remainder of the plain refit and ``seeds``
    (the waveforms of the model's own remainder); the one with the lower training error is
    searched once more on the remainder of the joint law."""
    coef0 = wf.lstsq(X, ctx.u, ctx.train)
    first = wf.fit_all(ctx.t, ctx.u - X @ coef0, ctx.train, ctx.Ts)
    total = {"none": wf.WaveformFit("none", ef.Disturbance(), X @ coef0, 0)}
    parts = {"none": (coef0, ef.Disturbance())}
    for name in wf.WAVEFORMS:
        tries = [_joint(ctx, X, name, start) for start in (first[name].disturbance, seeds[name].disturbance)]
        coef, d = min(tries, key=lambda cd: _train_mse(ctx, X, *cd))
        if name != "bias":  # the nonlinear parameters once more, on the remainder of the joint law
            again = wf.fit(ctx.t, ctx.u - X @ coef, ctx.train, ctx.Ts, name)
            coef, d = min([(coef, d), _joint(ctx, X, name, again.disturbance)], key=lambda cd: _train_mse(ctx, X, *cd))
        parts[name] = (coef, d)
        total[name] = wf.WaveformFit(name, d, X @ coef + wf.evaluate(ctx.t, d), wf.N_PARAMS[name])
    best = wf.choose(total, ctx.u, ctx.held, ctx.floor)
    coef, d = parts[best]
    law_out = X @ coef
    return _hypothesis(ctx, velocity, filter_hz, True, _gains(kind, coef, with_ka), law_out, best, d,
                       total[best].prediction - law_out)


def _better(a: Hypothesis, b: Hypothesis, floor: float) -> bool:
    return b.rms > floor and a.rms < (1 - SIGNIFICANT_GAIN) * b.rms


def _differs(refit: dict, model: dict) -> bool:
    for key, value in model.items():
        ref = abs(float(value))
        if ref == 0.0:
            continue  # a gain the model does not have is not refitted (Ka)
        if not abs(refit[key] - value) <= GAIN_TOLERANCE * ref:
            return True
    return False


def _split(prep: idf.Prepared, u_max: float, train_fraction: float):
    """The prep's training / held-out blocks for u, keeping the samples where the model's law
    saturates (a wrong law may saturate everywhere) but not those where u does."""
    n = len(prep.u)
    k = np.arange(n)
    split = int(round(train_fraction * n))
    ok = (k >= 2) & (np.abs(prep.u) < u_max) & np.isfinite(prep.u)
    return ok & (k < split), ok & (k >= split)


def analyse_command(log, model: dict, prep: idf.Prepared, train_fraction: float = idf.TRAIN_FRACTION):
    """Judge what the model's controller makes of the logged u (see the module docstring).

    Parameters
    ----------
    log : lae_jax.io.logs.Log
        The log (its reference: ``x_ref`` for pd_position, ``v_ref`` for pi_velocity).
    model : dict
        Checked model tables with a ``[controller]``.
    prep : lae_jax.diagnosis.identify.Prepared
        The log prepared for the diagnosis (its ``u``, times and measured positions).
    train_fraction : float
        The prep's training block (default the diagnosis's).

    Returns
    -------
    CommandAnalysis or None
        None when the model has no controller or the log no reference (an open-loop log).
    """
    from lae_jax.diagnosis.resimulate import reference_of

    found = mf.controller(model)
    if found is None:
        return None
    gains, law = found
    ref = reference_of(log, gains)
    if ref is None:
        return None
    if law.velocity not in LOG_VELOCITIES:
        raise ValueError(f"[controller] velocity = {law.velocity!r}: the analysis of a logged u needs a difference "
                         f"velocity, one of {LOG_VELOCITIES}")
    kind = "pd_position" if isinstance(gains, cl.PDPosition) else "pi_velocity"
    u_max, Ts = float(gains.u_max), float(prep.Ts)
    x_m = np.asarray(prep.x if prep.x_measured is None else prep.x_measured, float)
    u, t = np.asarray(prep.u, float), np.asarray(prep.t, float)
    train, held = _split(prep, u_max, train_fraction)
    if train.sum() < 100 or held.sum() < 100:
        raise ValueError(f"too few unsaturated samples of u to analyse ({int(train.sum())} training, "
                         f"{int(held.sum())} held-out; need 100 each)")
    var_u = float(np.var(u[held]))
    ctx = _Context(t, u, train, held, Ts, var_u, FLOOR_FRACTION * math.sqrt(float(np.mean(u[held] ** 2))))
    with_ka = float(gains.Ka) != 0.0
    columns = lambda v, f: regressors(kind, x_m, ref, u, Ts, u_max, v, f, with_ka)  # noqa: E731
    f_model = float(law.velocity_filter_hz)
    model_gains = _gains(kind, _coefficients(kind, gains, with_ka), with_ka)
    given, seeds = _fixed_law(ctx, columns(law.velocity, f_model) @ _coefficients(kind, gains, with_ka),
                              law.velocity, f_model, model_gains)
    conventions = [(law.velocity, f_model)]
    for v in LOG_VELOCITIES:
        for f in (f_model, 0.0):
            if (v, f) not in conventions:
                conventions.append((v, f))
    refits = tuple(_refit(ctx, columns(v, f), kind, with_ka, v, f, seeds) for v, f in conventions)
    admissible = [h for h in refits if _admissible(h)]
    best = admissible[0] if admissible else None
    for h in admissible[1:]:
        if _better(h, best, ctx.floor):
            best = h
    verdict, chosen = _decide(given, best, model_gains, ctx.floor)
    analysis = CommandAnalysis(verdict, "", kind, law.ka, u_max, math.sqrt(var_u), ctx.floor, given, refits, chosen)
    return analysis._replace(message=_message(analysis, law))


def _admissible(h: Hypothesis) -> bool:
    """Whether a refit is a controller at all: finite gains >= 0, as a model file holds them (a
    negative velocity gain, say, is positive feedback that no stable loop runs)."""
    return all(math.isfinite(v) and v >= 0 for v in h.gains.values())


def _decide(given: Hypothesis, best, model_gains: dict, floor: float):
    if best is None or max(given.explained, best.explained) < EXPLAINED_MIN:
        return "controller_mismatch", best if best is not None and best.explained > given.explained else given
    other = (best.velocity, best.velocity_filter_hz) != (given.velocity, given.velocity_filter_hz)
    if _better(best, given, floor) and (other or _differs(best.gains, model_gains)):
        return ("velocity_mismatch" if other else "gains_mismatch"), best
    if given.waveform != "none":
        return "disturbance", given
    return "consistent", given


def _velocity_text(velocity, filter_hz):
    return f"{velocity} difference" + (f" filtered at {filter_hz:g} Hz" if filter_hz else "")


def _gains_text(gains: dict):
    return ", ".join(f"{k} = {v:.6g}" for k, v in gains.items() if not (k == "Ka" and v == 0.0))


def _message(a: CommandAnalysis, law) -> str:
    c = a.chosen
    convention = ("u = kp kv (x_ref - x) - kv v" if a.kind == "pd_position"
                  else "u = Kp (v_ref - v) + Ki integral(v_ref - v)")
    if a.verdict == "controller_mismatch":
        return (f"the model's controller does not produce this u (at best {max(0.0, 100 * c.explained):.0f} % of var(u) "
                f"explained): check the kind ({a.kind}), the gains' convention ({convention}), the velocity")
    if a.verdict == "gains_mismatch":
        return (f"u follows the model's law with other gains: {_gains_text(c.gains)} (model: "
                f"{_gains_text(a.model.gains)}); check the gains' convention ({convention})")
    if a.verdict == "velocity_mismatch":
        return (f"u follows the law on the {_velocity_text(c.velocity, c.velocity_filter_hz)} (model: "
                f"{_velocity_text(a.model.velocity, a.model.velocity_filter_hz)}), gains {_gains_text(c.gains)}; "
                f"set [controller] velocity = {c.velocity!r}, velocity_filter_hz = {c.velocity_filter_hz:g}")
    if a.verdict == "disturbance":
        return f"u holds a disturbance beyond the model's law: {_waveform_text(c)}"
    return (f"the model's controller law reproduces the logged u (remainder {c.rms:.3g}, "
            f"{100 * c.rms / a.rms_u if a.rms_u > 0 else 0:.2g} % of RMS u)")


def _waveform_text(h: Hypothesis) -> str:
    p = disturbance_params(h)
    if h.waveform == "bias":
        return f"a bias of {p['bias']:.4g}"
    if h.waveform == "harmonics":
        amplitudes = ", ".join(f"{k}: {a:.3g}" for k, a in ef.harmonic_amplitudes(h.disturbance.harmonics).items())
        return (f"a periodic wave, bias {p['bias']:.4g}, fundamental {p['frequency']:.4g} Hz of amplitude "
                f"{p['amplitude']:.4g}, harmonic amplitudes {amplitudes}")
    text = f"a {h.waveform} wave, bias {p['bias']:.4g}, amplitude {p['amplitude']:.4g}, {p['frequency']:.4g} Hz"
    return text + (f", duty {p['duty']:.3g}" if h.waveform == "square" else "")


def disturbance_params(h: Hypothesis) -> dict:
    """The waveform of a hypothesis by the ``[effects.input_disturbance]`` names.

    Parameters
    ----------
    h : Hypothesis

    Returns
    -------
    dict
        ``waveform``, ``bias``, ``amplitude``, ``frequency``, ``phase``, ``duty`` (plain floats; the
        duty only for a square wave); for harmonics also ``s2, c2 .. s5, c5`` and
        ``harmonic_amplitudes`` (``{"2": hypot(s2, c2), ..}``).
    """
    out = {**wf.disturbance_params(h.disturbance), "waveform": h.waveform}
    if h.waveform == "harmonics":
        out["harmonic_amplitudes"] = {str(k): a for k, a in ef.harmonic_amplitudes(h.disturbance.harmonics).items()}
    return out


def disturbance_allowed(analysis) -> bool:
    """Whether ``input_disturbance`` may be named a cause on this log.

    Parameters
    ----------
    analysis : CommandAnalysis or None
        None (no controller residual) allows it: the fit itself then refuses an open-loop log.

    Returns
    -------
    bool
        False when the model's controller, gains or velocity do not make the logged u.
    """
    return analysis is None or analysis.verdict in ("consistent", "disturbance")


def refitted_controller(analysis: CommandAnalysis):
    """The controller the chosen hypothesis found: gains and law, for a new ``u_law``.

    Parameters
    ----------
    analysis : CommandAnalysis

    Returns
    -------
    tuple
        ``(PDPosition or PIVelocity, ControllerLaw)`` with the model's ``u_max`` and Ka convention.
    """
    c = analysis.chosen
    g = c.gains
    gains = (cl.PDPosition(g["kp"], g["kv"], g["Ka"], analysis.u_max) if analysis.kind == "pd_position"
             else cl.PIVelocity(g["Kp"], g["Ki"], g["Ka"], analysis.u_max))
    return gains, cl.ControllerLaw(c.velocity, analysis.ka, c.velocity_filter_hz)


def _hypothesis_report(h: Hypothesis) -> dict:
    return {"velocity": h.velocity, "velocity_filter_hz": h.velocity_filter_hz, "refit": h.refit,
            "gains": {k: float(v) for k, v in h.gains.items()}, "rms_law": h.rms_law,
            "explained_law": h.explained_law, "waveform": h.waveform, "disturbance": disturbance_params(h),
            "rms": h.rms, "explained": h.explained}


def analysis_report(analysis: CommandAnalysis) -> dict:
    """The analysis as plain JSON-able values (``report["controller"]``).

    Parameters
    ----------
    analysis : CommandAnalysis

    Returns
    -------
    dict
        ``verdict``, ``message``, ``disturbance_allowed``, ``kind``, ``rms_u``,
        ``rms_remainder_before`` (u minus the model's law), ``rms_remainder_after`` (the chosen
        hypothesis), ``explained_fraction`` (its), ``waveform`` and ``disturbance`` (its waveform),
        ``chosen``, ``model`` and ``refits`` (every hypothesis), ``units``.
    """
    c = analysis.chosen
    return {
        "verdict": analysis.verdict, "message": analysis.message,
        "disturbance_allowed": disturbance_allowed(analysis), "kind": analysis.kind,
        "rms_u": analysis.rms_u, "floor": analysis.floor,
        "rms_remainder_before": analysis.model.rms_law, "rms_remainder_after": c.rms,
        "explained_fraction": c.explained, "waveform": c.waveform, "disturbance": disturbance_params(c),
        "chosen": _hypothesis_report(c), "model": _hypothesis_report(analysis.model),
        "refits": [_hypothesis_report(h) for h in analysis.refits],
        "units": {"rms": "units of u (held-out block)", "explained": "fraction of var(u), held-out"},
    }
