"""Firmware export: the tuned gains and one sampling instant of the estimator as a C99 header.

:func:`header_text` turns the content of ``gains.json`` into ``lae_gains.h``: every gain as a
``#define`` written with 17 significant digits (the C double is bit-identical to Python's), and
``static inline`` C code that runs, per call, exactly what the JAX kernels run at one instant:
:func:`lae_jax.encoder.mt.mt_output` (optional stale bound), ND (:func:`lae_jax.estimators.paper.nd`),
:func:`lae_jax.estimators.paper.lae_step` in counts, the hard rule
:func:`lae_jax.estimators.paper.select_lae`, then :func:`lae_jax.encoder.mt.mt_update` with the period's first
edge -- the order of ``mt_velocity``'s scan and of ``lae_jax.control.loop._loop_step``.  With doubles the
C outputs equal ``lae_jax.pipeline.open_loop``'s to a few ulp (``tests/app/test_export.py``).

With a ``loop`` block in the gains (``gains.json``, see :mod:`tuning.optim.gainsfile`) the step also
runs the loop LAE on the same counts (``LAE_LOOP_KD1``, ``LAE_LOOP_KD2``) and returns its output as
``a_loop``, the acceleration Ka multiplies; without one ``a_loop`` is the main LAE's ``a_lae``.
"""
from __future__ import annotations

import math
from pathlib import Path

from lae_jax.estimators.gains import MAPPINGS, check_jury
from lae_jax.io.atomic import write_text_atomic
from lae_jax.control.loop import ControllerGains, check_controller
from lae_jax.params import LAEGains, encoder_spec
from lae_jax.validation import check_nonnegative, check_positive

from lae_jax.control.law import PDPosition

from tuning.optim.gainsfile import BLEND, CONTROLLER_GAINS, check_params, is_loop_file, validate_loop


def gainsfile_controller_gains(kind: str) -> tuple:
    """The gains of a controller kind in ``gains.json``'s ``controller`` block.

    Parameters
    ----------
    kind : {"pi_velocity", "pd_position"}

    Returns
    -------
    tuple of str
    """
    return CONTROLLER_GAINS[kind]

ESTIMATORS = ("lae", "combined")
HEADER_NAME = "lae_gains.h"
#: Float build against float64 JAX, relative to each signal's peak, asserted by
#: tests/app/test_export.py over 2500 samples (random profile and eq. (12)); measured worst 4.0e-6
#: (dv and a_nd, a difference of two float32 velocities), a_lae 1.4e-6, the loop LAE's a_loop
#: 2.1e-6, v 1.1e-7.
FLOAT32_BOUND = 2e-5
_NUMBERS = ("Ts", "resolution", "clock_period", "KD1", "KD2", "vmin", "C", "Ka", "u_max", "wb_hz", "zeta")
_REQUIRED = ("estimator", *_NUMBERS, "mapping")
# (macro, gains key, unit, meaning); the order of the #defines in the header.
_DEFINES = (
    ("LAE_TS", "Ts", "s", "sampling period"),
    ("LAE_RESOLUTION", "resolution", "m/count", "encoder resolution R (quadrature x4 included)"),
    ("LAE_CLOCK_PERIOD", "clock_period", "s", "period of the auxiliary capture clock"),
    ("LAE_KD1", "KD1", "1/s^2", "LAE position gain, a_e = KD1*(x - x1) - KD2*x2"),
    ("LAE_KD2", "KD2", "1/s", "LAE velocity gain"),
    ("LAE_VMIN", "vmin", "m/s", "Condition 1 of the combined rule: |v| < vmin"),
    ("LAE_C", "C", "dimensionless", "Condition 2 of the combined rule: |dv| < C*|v|"),
    ("LAE_KA", "Ka", "u s^2/m", "acceleration feedback gain (eq. 13)"),
    ("LAE_U_MAX", "u_max", "u", "command saturation"),
    ("LAE_HYSTERESIS", "hysteresis", "dimensionless", "leave the LAE only past (1 + it) x both thresholds"),
)
# The controller's #defines per kind (``gains.json``'s ``controller`` block; version 1: PI).
_CONTROLLER_DEFINES = {
    "pi_velocity": (("LAE_KP", "Kp", "u s/m", "proportional velocity gain of eq. (13)"),
                    ("LAE_KI", "Ki", "u/m", "integral velocity gain of eq. (13)")),
    "pd_position": (("LAE_KPOS", "kp", "1/s", "position-loop gain: u = KPOS*KV*(x_r - x) - KV*v + KA*(a_r - a_loop)"),
                    ("LAE_KV", "kv", "u s/m", "velocity-loop gain")),
}
# The loop LAE's #defines, present only when the gains have a ``loop`` block.
_LOOP_DEFINES = (
    ("LAE_LOOP_KD1", "KD1", "1/s^2", "loop LAE position gain (its output a_loop is what LAE_KA multiplies)"),
    ("LAE_LOOP_KD2", "KD2", "1/s", "loop LAE velocity gain"),
)


def c_double(x: float) -> str:
    """A C double literal that reads back as exactly ``x``.

    Parameters
    ----------
    x : float
        The value.

    Returns
    -------
    str
        17 significant digits (they round-trip every double), with a ``.`` or ``e`` so C reads a
        double.
    """
    text = f"{x:.17g}"
    return text if ("." in text or "e" in text) else text + ".0"


def header_spec(resolution: float, Ts: float, clock_period: float):
    """The encoder spec of a header, whose C code keeps ticks in int32.

    Parameters
    ----------
    resolution, Ts, clock_period : float
        As in :func:`lae_jax.params.encoder_spec`.

    Returns
    -------
    EncoderSpec

    Raises
    ------
    ValueError
        As :func:`~lae_jax.params.encoder_spec` (a clock that does not divide ``Ts``...), or for
        more than 2**30 ticks per period (int32 with room for a period on top).
    """
    spec = encoder_spec(resolution, Ts, clock_period, 1)  # whole ticks per period
    if spec.ticks_per_period > 2**30:
        raise ValueError(f"Ts / clock_period must be at most 2**30 ticks, got {spec.ticks_per_period}")
    return spec


def _checked(gains: dict) -> dict:
    """Validate ``gains`` and return its values as Python floats, ints and strings."""
    missing = [key for key in _REQUIRED if key not in gains]
    if missing:
        raise ValueError(f"gains is missing the key {missing[0]!r} (required keys: {', '.join(_REQUIRED)})")
    g = {"estimator": gains["estimator"], "mapping": gains["mapping"]}
    for key in (*_NUMBERS, "hysteresis"):
        value = gains.get(key, 0.0)
        try:
            g[key] = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{key} must be a real number, got {value!r}") from None
        if not math.isfinite(g[key]):
            raise ValueError(f"{key} must be finite, got {g[key]!r}")
    if g["estimator"] not in (*ESTIMATORS, BLEND):
        raise ValueError(f"estimator must be one of {(*ESTIMATORS, BLEND)}, got {g['estimator']!r}")
    if (g["estimator"] == BLEND) != ("blend" in gains):
        raise ValueError(f"a blend block goes with estimator {BLEND!r} and it needs one")
    if g["mapping"] not in MAPPINGS:
        raise ValueError(f"mapping must be one of {MAPPINGS}, got {g['mapping']!r}")
    stale = gains.get("stale_bound", False)
    if stale not in (True, False):  # 0/1 and numpy bools pass, strings do not
        raise ValueError(f"stale_bound must be true or false, got {stale!r}")
    g["stale_bound"] = bool(stale)
    spec = header_spec(g["resolution"], g["Ts"], g["clock_period"])
    g["ticks"] = spec.ticks_per_period
    g["blend"] = None
    if g["estimator"] == BLEND:  # tuned with the stale bound on, which stops its interpolation at rest
        if not g["stale_bound"]:
            raise ValueError(f"estimator {BLEND!r} runs with the M/T stale bound: stale_bound must be true")
        from tuning.optim.export_blend import blend_table

        check_params(BLEND, gains["blend"], "blend")
        g["blend"] = {"values": dict(gains["blend"]), "rows": blend_table(gains["blend"], spec)}
    check_jury(LAEGains(g["KD1"], g["KD2"]), g["Ts"])
    check_positive("vmin", g["vmin"], "m/s")
    check_positive("C", g["C"])
    check_nonnegative("hysteresis", g["hysteresis"])
    check_positive("wb_hz", g["wb_hz"], "Hz")
    check_positive("zeta", g["zeta"])
    from tuning.optim.gainsfile import controller_block

    block = controller_block(gains)
    g["controller"] = block
    for key in gainsfile_controller_gains(block["kind"]):
        g[key] = block[key]
    substeps = gains.get("substeps", 10)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    g["substeps"] = substeps
    if block["kind"] == "pd_position":
        check_controller(PDPosition(block["kp"], block["kv"], g["Ka"], g["u_max"]))
    else:
        check_controller(ControllerGains(block["Kp"], block["Ki"], g["Ka"], g["u_max"]))
    loop = gains.get("loop")
    g["loop"] = None
    if loop is not None:
        validate_loop(loop, g["Ts"], g["mapping"])
        g["loop"] = {key: float(loop[key]) for key in ("wb_hz", "zeta", "KD1", "KD2")}
    return g


def header_text(gains: dict) -> str:
    """C99 header ``lae_gains.h`` with the gains and a per-sample estimator.

    Parameters
    ----------
    gains : dict
        Content of ``gains.json``: ``estimator`` ("lae" or "combined"), ``Ts`` (s),
        ``resolution`` (m/count), ``clock_period`` (s, dividing Ts), ``KD1`` (1/s^2) and ``KD2``
        (1/s) inside the Jury region, ``vmin`` (m/s) > 0, ``C`` > 0, ``Ka``, ``Kp``, ``Ki`` >= 0,
        ``u_max`` (V) > 0, ``wb_hz`` (Hz) > 0, ``zeta`` > 0, ``mapping`` (one of
        :data:`lae_jax.estimators.gains.MAPPINGS`); optional ``hysteresis`` >= 0 (default 0) and
        ``stale_bound`` (default False), and ``loop``: ``{"wb_hz", "zeta", "KD1", "KD2"}`` of the
        loop LAE (checked as in :func:`tuning.optim.gainsfile.validate_loop`), whose output ``a_loop``
        the step returns for Ka (default: none, ``a_loop`` is the main LAE's output).  A
        ``lae_edge_blend`` gains file gets the blend's header
        (:func:`tuning.optim.export_blend.blend_header_text`).

    Returns
    -------
    str
        The header text.

    Raises
    ------
    ValueError
        On a missing key (named) or a value outside its range.
    """
    if isinstance(gains, dict) and "estimator" in gains and not is_loop_file(gains):  # a peer's: the other header
        from tuning.optim.export_blend import blend_header_text

        return blend_header_text(gains)
    from tuning.optim.export_blend import BLEND_C

    g = _checked(gains)
    width = len("LAE_TICKS_PER_PERIOD") + 1
    loop, blend = g["loop"], g["blend"]
    rows = [(m, g[k], u, what) for m, k, u, what in _DEFINES]
    rows += [(m, g[k], u, what) for m, k, u, what in _CONTROLLER_DEFINES[g["controller"]["kind"]]]
    rows += [(m, loop[k], u, what) for m, k, u, what in _LOOP_DEFINES] if loop else []
    rows += blend["rows"] if blend else []
    table = "\n".join(f" *   {m:<{width}}{value!r} {u}: {what}" for m, value, u, what in rows)
    if loop:
        table += (f"\n *   (loop LAE from wb = 2*pi*{loop['wb_hz']!r} Hz, zeta = {loop['zeta']!r}, "
                  f"mapping \"{g['mapping']}\")")
    if blend:
        v = blend["values"]
        table += (f"\n *   (blend: fast LAE from wb = 2*pi*{v['wb_hz']!r} Hz, zeta = {v['zeta']!r}; slow LAE from "
                  f"wb = 2*pi*{v['slow_wb_hz']!r} Hz, zeta = {v['slow_zeta']!r}; mapping \"pole_matched\")")
    ints = (("LAE_TICKS_PER_PERIOD", g["ticks"]), ("LAE_STALE_BOUND", int(g["stale_bound"])),
            ("LAE_USE_COMBINED", int(g["estimator"] == "combined")), ("LAE_HAS_LOOP", int(loop is not None)),
            ("LAE_USE_BLEND", int(blend is not None)),
            ("LAE_PD_POSITION", int(g["controller"]["kind"] == "pd_position")),
            ("LAE_SIM_SUBSTEPS", g["substeps"]))
    defines = "\n".join([f"#define {m:<{width}}{c_double(value)}" for m, value, *_ in rows]
                        + [f"#define {m:<{width}}{value}" for m, value in ints])
    return _TEMPLATE.format(
        table=table, defines=defines, estimator=g["estimator"], wb_hz=repr(g["wb_hz"]),
        zeta=repr(g["zeta"]), mapping=g["mapping"], bound=f"{FLOAT32_BOUND:.0e}",
        velocity=g["controller"]["velocity"], ka=g["controller"]["ka"],
        opening=opening(defines) + (BLEND_C if blend else ""),
    )


def write_header(path, gains: dict) -> Path:
    """Write :func:`header_text` atomically.

    Parameters
    ----------
    path : str or Path
        Destination file, or an existing folder to write ``lae_gains.h`` into.
    gains : dict
        Gains as for :func:`header_text` (validated before anything is written).

    Returns
    -------
    Path
        The file written.
    """
    text = header_text(gains)
    path = Path(path)
    return write_text_atomic(path / HEADER_NAME if path.is_dir() else path, text)


#: C shared by every header (the paper's and :mod:`tuning.optim.export_blend`'s): lae_real, the M/T
#: window (lae_jax.encoder.mt) and one LAE update in counts; it needs LAE_TICKS_PER_PERIOD,
#: LAE_RESOLUTION, LAE_CLOCK_PERIOD, LAE_TS and LAE_STALE_BOUND defined before it.
SHARED_C = r"""#ifdef LAE_FLOAT32
typedef float lae_real;
#define LAE_FABS fabsf
#else
typedef double lae_real;
#define LAE_FABS fabs
#endif

/* Ticks a window may stay open: past it the age saturates instead of overflowing int32 (about
 * 35 min at a 1 us clock; lae_jax keeps counting, the speed read there is zero anyway). */
#define LAE_AGE_MAX (INT32_MAX - LAE_TICKS_PER_PERIOD)

/* The synchronous M/T window between two sampling instants (lae_jax.encoder.mt). */
typedef struct {
    int32_t age;    /* ticks from the window's opening edge to the coming instant; -1: none yet */
    int32_t count;  /* count right after the opening edge */
    int32_t length; /* ticks of the latest published window; 0: none yet */
    lae_real v, dv; /* latest visible M/T velocity and its change at publication, m/s */
} lae_mt;

/* a - b modulo 2^32: a wrapping hardware counter still gives the small true difference (signed
 * overflow would be undefined behaviour). */
static inline int32_t lae_count_diff(int32_t a, int32_t b)
{
    const uint32_t d = (uint32_t)a - (uint32_t)b;
    return d <= (uint32_t)INT32_MAX ? (int32_t)d : -(int32_t)~d - 1;
}

/* No window yet. */
static inline void lae_mt_init(lae_mt *m)
{
    m->age = -1;
    m->count = 0;
    m->length = 0;
    m->v = 0;
    m->dv = 0;
}

/* The M/T velocity visible at t_k (lae_jax.encoder.mt.mt_output): a window open for a whole period
 * without an edge, and longer than the last published one, bounds the speed by R/(t_k - t_o). */
static inline lae_real lae_mt_seen(const lae_mt *m)
{
    const lae_real R = (lae_real)LAE_RESOLUTION;
    lae_real v = m->v;
    if (LAE_STALE_BOUND && m->age >= LAE_TICKS_PER_PERIOD && m->length > 0 && m->age > m->length) {
        const lae_real cap = R / ((lae_real)m->age * (lae_real)LAE_CLOCK_PERIOD);
        if (v > cap) v = cap;
        if (v < -cap) v = -cap;
    }
    return v;
}

/* Take in the period's first edge (lae_jax.encoder.mt.mt_update), v_seen the velocity seen at t_k:
 * the edge closes the open window and opens the next. */
static inline void lae_mt_take(lae_mt *m, lae_real v_seen, int has_edge, int32_t edge_tick, int32_t edge_count)
{
    const int32_t N = LAE_TICKS_PER_PERIOD;
    m->v = v_seen;
    if (has_edge) {
        if (m->age >= 0) {
            const int32_t length = m->age + edge_tick;
            const lae_real v_new = (lae_real)lae_count_diff(edge_count, m->count) * (lae_real)LAE_RESOLUTION
                                   / ((lae_real)length * (lae_real)LAE_CLOCK_PERIOD);
            m->dv = v_new - v_seen;
            m->v = v_new;
            m->length = length;
        }
        m->age = N - edge_tick;
        m->count = edge_count;
    } else if (m->age >= 0) {
        m->age = m->age > LAE_AGE_MAX - N ? LAE_AGE_MAX : m->age + N;
    }
}

/* One LAE update (lae_jax.estimators.paper.lae_step): diff = n(k) - n(k-1) in counts (exact in
 * integers for a count); (lead, vel) the LAE's state.  Returns a_e/R in counts/s^2. */
static inline lae_real lae_track(lae_real *lead, lae_real *vel, lae_real diff, lae_real kd1, lae_real kd2)
{
    const lae_real Ts = (lae_real)LAE_TS;
    const lae_real err = diff - *lead;
    const lae_real acc = kd1 * err - kd2 * *vel;
    *lead = -err + Ts * *vel + (lae_real)(LAE_TS * LAE_TS / 2) * acc;
    *vel = *vel + Ts * acc;
    return acc;
}
"""

def opening(defines: str) -> str:
    """What follows a header's comment: the include guard, the includes, ``defines`` and :data:`SHARED_C`.

    Parameters
    ----------
    defines : str
        The header's ``#define`` lines.

    Returns
    -------
    str
    """
    return f"#ifndef LAE_GAINS_H\n#define LAE_GAINS_H\n\n#include <math.h>\n#include <stdint.h>\n\n{defines}\n\n{SHARED_C}"


_TEMPLATE = r"""/* lae_gains.h -- generated by tuning.optim.export (lae_jax); do not edit, re-export instead.
 *
 * Acceleration estimator of S.-H. Lee and J.-B. Song, "Acceleration Estimator for Low-Velocity
 * and Low-Acceleration Regions Based on Encoder Position Data", IEEE/ASME Trans. Mechatronics
 * 6(1):58-64, 2001: synchronous M/T velocity, ND (eq. 5), the LAE (eqs. 10-11) and the combined
 * rule (Sec. III-B), one sampling instant per lae_step() call, as lae_jax's JAX kernels.
 *
 * Gains (estimator "{estimator}"; LAE from wb = 2*pi*{wb_hz} Hz, zeta = {zeta}, mapping "{mapping}"):
{table}
 *   LAE_TICKS_PER_PERIOD: N = Ts/clock_period, capture-clock ticks per sampling period
 *   LAE_STALE_BOUND: 1 caps |v| at R/(t_k - t_o) while the M/T window stays open (lae_jax.encoder.mt)
 *   LAE_USE_COMBINED: 1 outputs the combined rule's choice, 0 always the LAE
 *   LAE_HAS_LOOP: 1 runs a second, loop LAE (LAE_LOOP_KD1/KD2) on the same counts; 0: a_loop = a_lae
 *   LAE_USE_BLEND: 1 outputs the blended edge LAE (LAE_FAST_*, LAE_SLOW_*, lae_jax.peers.lae_edge_blend,
 *     as the header of tuning.optim.export_blend; w its weight) as a; the LAE above stays a_lae
 *     (its float bounds, a 2e-05 of its peak and w 1e-03, are checked by tests/app/test_export_blend.py)
 *   LAE_PD_POSITION: 1 the rig runs the PD position law (LAE_KPOS, LAE_KV), 0 the PI velocity law
 *   LAE_SIM_SUBSTEPS: sub-steps per period of the simulation the gains were tuned on (information)
 *   Controller velocity "{velocity}", Ka convention "{ka}" (docs/rig_model.md)
 *
 * Velocity loop (eq. 13): u = LAE_KP*(v_r - v) + LAE_KI*I + LAE_KA*(a_r - a_loop), or the position
 * loop u = LAE_KPOS*LAE_KV*(x_r - x) - LAE_KV*v + LAE_KA*(a_r - a_loop), with v and a_loop from the
 * lae_output of the same instant; a is the reported acceleration.
 *
 * Arithmetic is in lae_real: double, or float when LAE_FLOAT32 is defined before inclusion.
 * Double matches lae_jax (float64) to a few ulp, with the same switching choice at every sample
 * (the LAE to 1e-12 of its peak: XLA fuses its multiply-adds, this code does not).  Float stays
 * within {bound} of each signal's peak (measured 4e-06 over 2500 samples), and its switching
 * choice may differ at under 1 % of the samples (measured 0.04 %).  Checked by
 * tests/app/test_export.py on x86-64 (FLT_EVAL_METHOD == 0), compiled with -ffp-contract=off.
 */
{opening}
typedef struct {{
    lae_mt mt;          /* the M/T window */
    lae_real lead;      /* LAE x1(k)/R - n(k-1), counts */
    lae_real vel;       /* LAE x2(k)/R, counts/s */
    lae_real loop_lead; /* loop LAE x1(k)/R - n(k-1), counts (LAE_HAS_LOOP) */
    lae_real loop_vel;  /* loop LAE x2(k)/R, counts/s (LAE_HAS_LOOP) */
#if LAE_USE_BLEND
    lae_blend blend;    /* the blended edge LAE */
#endif
    int32_t last_count; /* n(k-1) */
    int on_lae;         /* previous choice of the combined rule (for the hysteresis) */
}} lae_state;

typedef struct {{
    lae_real v;     /* M/T velocity visible at t_k, m/s */
    lae_real dv;    /* its change at the latest publication, m/s */
    lae_real a_nd;  /* ND, dv/Ts, m/s^2 */
    lae_real a_lae; /* LAE, m/s^2 */
    lae_real a;     /* the estimator's output: a_lae, the combined choice or the blend, m/s^2 */
    lae_real a_loop; /* what LAE_KA multiplies: the loop LAE, or a_lae without one, m/s^2 */
    lae_real w;     /* the blend's weight of its fast LAE (LAE_USE_BLEND; else 0) */
    int use_lae;    /* the combined rule picks the LAE */
}} lae_output;

/* State with x1(0) = x(0), x2(0) = 0 and no M/T window yet; count0 = n(t_0). */
static inline void lae_init(lae_state *s, int32_t count0)
{{
    lae_mt_init(&s->mt);
    s->lead = 0;
    s->vel = 0;
    s->loop_lead = 0;
    s->loop_vel = 0;
#if LAE_USE_BLEND
    lae_blend_init(&s->blend, count0);
#endif
    s->last_count = count0;
    s->on_lae = 1;
}}

/* One sampling instant t_k.  count = n(t_k); (has_edge, edge_tick, edge_count) = first latched
 * edge of [t_k, t_k+1): tick offset from k*N in [1, N] and the count right after it.  Returns
 * what is visible at t_k, then takes in that edge (its velocity is published at t_k+1). */
static inline lae_output lae_step(lae_state *s, int32_t count, int has_edge, int32_t edge_tick,
                                  int32_t edge_count)
{{
    const lae_real Ts = (lae_real)LAE_TS, R = (lae_real)LAE_RESOLUTION;
    lae_output o;

    /* M/T output (lae_jax.encoder.mt.mt_output) */
    o.v = lae_mt_seen(&s->mt);
    o.dv = s->mt.dv;
    o.a_nd = o.dv / Ts;

    /* LAE in counts (lae_jax.estimators.paper.lae_step): the count difference is exact in integers;
     * the loop LAE runs on the same difference. */
    const lae_real diff = (lae_real)lae_count_diff(count, s->last_count);
    o.a_lae = lae_track(&s->lead, &s->vel, diff, (lae_real)LAE_KD1, (lae_real)LAE_KD2) * R;
#if LAE_HAS_LOOP
    o.a_loop = lae_track(&s->loop_lead, &s->loop_vel, diff, (lae_real)LAE_LOOP_KD1, (lae_real)LAE_LOOP_KD2) * R;
#else
    o.a_loop = o.a_lae;
#endif
    s->last_count = count;

    /* Combined rule (lae_jax.estimators.paper.select_lae); the thresholds are products in double, then
     * rounded to lae_real, as in JAX. */
    const lae_real absv = LAE_FABS(o.v);
    const lae_real vmin = s->on_lae ? (lae_real)(LAE_VMIN * (1.0 + LAE_HYSTERESIS)) : (lae_real)LAE_VMIN;
    const lae_real c = s->on_lae ? (lae_real)(LAE_C * (1.0 + LAE_HYSTERESIS)) : (lae_real)LAE_C;
    o.use_lae = absv < vmin || LAE_FABS(o.dv) < c * absv;
    s->on_lae = o.use_lae;
    o.a = (LAE_USE_COMBINED && !o.use_lae) ? o.a_nd : o.a_lae;
    o.w = 0;
#if LAE_USE_BLEND
    {{
        const lae_blend_output b = lae_blend_step(&s->blend, &s->mt, o.v, count);
        o.a = b.a;
        o.w = b.w;
        lae_blend_take(&s->blend, count, has_edge, edge_count);
    }}
#endif

    /* Take in the period's first edge (lae_jax.encoder.mt.mt_update); dv is taken against the value
     * seen (capped or not). */
    lae_mt_take(&s->mt, o.v, has_edge, edge_tick, edge_count);
    return o;
}}

#endif /* LAE_GAINS_H */
"""
