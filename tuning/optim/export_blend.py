"""Firmware export of the blend (:mod:`lae_jax.peers.lae_edge_blend`) as a C99 header.

:func:`blend_header_text` turns the content of a ``lae_edge_blend`` ``gains.json`` into
``lae_gains.h`` with the same entry points as the paper's header (:mod:`tuning.optim.export`):
``lae_init(&s, count0)`` and ``lae_step(&s, count, has_edge, edge_tick, edge_count)``, so firmware
written for one takes the other.  Each call runs what the JAX kernels run at one instant: the M/T
output (stale bound on, as the blend is tuned), the position interpolated between the counts
(:func:`lae_jax.peers.lae_edge.interpolated_position`), both LAEs on it, the blend, then the
period's first edge taken in.  The position enters as a count difference (exact in integers)
plus the change of its part within a count, so neither a wrapping counter nor a float build loses
anything to the size of the count.
"""
from __future__ import annotations

from lae_jax.estimators.gains import check_jury
from lae_jax.params import LAEGains

from tuning.optim.export import c_double, header_spec, opening

ESTIMATOR = "lae_edge_blend"
#: Float build against float64 JAX, relative to each signal's peak, asserted by
#: tests/app/test_export_blend.py over 2500 samples (random profile and eq. (12), two rigs);
#: measured worst 3.1e-6 (the fast LAE and the blend on eq. (12)), v 1.2e-7.
FLOAT32_BOUND = 2e-5
#: The same for the weight w (absolute, w in [0, 1]; measured worst 1.2e-4): f/noise divides a
#: rounding of the accelerations by the small noise level at rest, so w moves more than the blend.
FLOAT32_WEIGHT_BOUND = 1e-3
# (macro, unit, meaning) after LAE_TS, LAE_RESOLUTION, LAE_CLOCK_PERIOD; values from BlendParams.
_DEFINES = (
    ("LAE_FAST_KD1", "1/s^2", "fast LAE position gain"),
    ("LAE_FAST_KD2", "1/s", "fast LAE velocity gain"),
    ("LAE_SLOW_KD1", "1/s^2", "slow LAE position gain"),
    ("LAE_SLOW_KD2", "1/s", "slow LAE velocity gain"),
    ("LAE_SPEED_SCALE", "1/s", "noise level of the disagreement per unit speed"),
    ("LAE_FLOOR", "m/s^2", "noise level of the disagreement at rest"),
    ("LAE_SMOOTHING", "dimensionless", "weight of the newest disagreement in its low-pass"),
)


def blend_defines(gains: dict) -> dict:
    """The header's values of a validated ``lae_edge_blend`` gains file.

    Parameters
    ----------
    gains : dict
        Content of ``gains.json`` with ``estimator`` ``"lae_edge_blend"`` (checked by
        :func:`tuning.optim.gainsfile.validate`: every parameter present and within its bounds).

    Returns
    -------
    dict
        Macro name to Python float or int.

    Raises
    ------
    ValueError
        As :func:`tuning.optim.gainsfile.validate`, for a clock that does not divide ``Ts`` or
        for more than 2**30 ticks per period.
    """
    from tuning.optim.gainsfile import validate

    validate(gains)
    if gains["estimator"] != ESTIMATOR:
        raise ValueError(f"estimator must be {ESTIMATOR!r} for this header, got {gains['estimator']!r}")
    spec = header_spec(gains["resolution"], gains["Ts"], gains["clock_period"])
    out = {"LAE_TS": spec.Ts, "LAE_RESOLUTION": spec.resolution, "LAE_CLOCK_PERIOD": spec.clock_period}
    out.update(blend_macros(gains["params"], spec))
    out.update(LAE_TICKS_PER_PERIOD=spec.ticks_per_period, LAE_STALE_BOUND=1)
    return out


def blend_macros(values: dict, spec) -> dict:
    """The blend's own macros (both LAEs' gains and the blend's constants) for :data:`BLEND_C`.

    Parameters
    ----------
    values : dict
        The seven values of :data:`tuning.optim.blend_rule.PARAMS` (checked against their bounds).
    spec : EncoderSpec
        Sampling.

    Returns
    -------
    dict
        Macro name to float, in the order of the header's table.

    Raises
    ------
    ValueError
        For an LAE outside the Jury region.
    """
    from tuning.optim import blend_rule

    p = blend_rule.params_from(values, spec)
    for lae in (p.fast, p.slow):
        check_jury(LAEGains(float(lae.KD1), float(lae.KD2)), spec.Ts)
    numbers = (p.fast.KD1, p.fast.KD2, p.slow.KD1, p.slow.KD2, p.speed_scale, p.floor, p.smoothing)
    return {macro: float(v) for (macro, *_), v in zip(_DEFINES, numbers)}


def blend_table(values: dict, spec) -> list:
    """Rows ``(macro, value, unit, meaning)`` of the blend's macros, for a header's comment and defines.

    Parameters
    ----------
    values : dict
        As in :func:`blend_macros`.
    spec : EncoderSpec
        Sampling.

    Returns
    -------
    list of tuple
    """
    macros = blend_macros(values, spec)
    return [(m, macros[m], u, what) for m, u, what in _DEFINES]


def blend_header_text(gains: dict) -> str:
    """C99 header ``lae_gains.h`` running the blend of a ``lae_edge_blend`` gains file.

    Parameters
    ----------
    gains : dict
        Content of ``gains.json`` (``estimator`` ``"lae_edge_blend"``, ``Ts``, ``resolution``,
        ``clock_period``, ``params`` with the seven values of :data:`tuning.optim.blend_rule.PARAMS`).

    Returns
    -------
    str
        The header text.

    Raises
    ------
    ValueError
        As :func:`blend_defines`.
    """
    values = blend_defines(gains)
    width = len("LAE_TICKS_PER_PERIOD") + 1
    units = {"LAE_TS": ("s", "sampling period"), "LAE_RESOLUTION": ("m/count", "encoder resolution R"),
             "LAE_CLOCK_PERIOD": ("s", "period of the auxiliary capture clock"),
             **{m: (u, what) for m, u, what in _DEFINES}}
    table = "\n".join(f" *   {m:<{width}}{values[m]!r} {u}: {what}" for m, (u, what) in units.items())
    params = gains["params"]
    lines = [f"#define {m:<{width}}{c_double(values[m]) if isinstance(values[m], float) else values[m]}"
             for m in values]
    return _TEMPLATE.format(table=table, opening=opening("\n".join(lines)) + BLEND_C, bound=f"{FLOAT32_BOUND:.0e}",
                            weight=f"{FLOAT32_WEIGHT_BOUND:.0e}",
                            fast=f"{params['wb_hz']!r} Hz, zeta = {params['zeta']!r}",
                            slow=f"{params['slow_wb_hz']!r} Hz, zeta = {params['slow_zeta']!r}")


_TEMPLATE = r"""/* lae_gains.h -- generated by tuning.optim.export_blend (lae_jax); do not edit, re-export instead.
 *
 * Estimator "lae_edge_blend" (lae_jax.peers.lae_edge_blend): two low-acceleration estimators
 * (eqs. 10-11 of S.-H. Lee and J.-B. Song, "Acceleration Estimator for Low-Velocity and
 * Low-Acceleration Regions Based on Encoder Position Data", IEEE/ASME Trans. Mechatronics
 * 6(1):58-64, 2001) track the position interpolated between the counts from the latest latched
 * edge and the synchronous M/T velocity (lae_jax.peers.lae_edge), and are blended by how much they
 * disagree for the speed:
 *   f_k = f_k-1 + LAE_SMOOTHING*(|a_fast - a_slow| - f_k-1)
 *   w_k = clip(f_k/(LAE_SPEED_SCALE*|v| + LAE_FLOOR) - 1, 0, 1)
 *   a_k = a_slow + w_k*(a_fast - a_slow)
 * one sampling instant per lae_step() call, as lae_jax's JAX kernels.
 *
 * Gains (fast LAE from wb = 2*pi*{fast}; slow LAE from wb = 2*pi*{slow};
 * mapping "pole_matched"):
{table}
 *   LAE_TICKS_PER_PERIOD: N = Ts/clock_period, capture-clock ticks per sampling period
 *   LAE_STALE_BOUND: 1, the M/T stale bound, so the interpolation stops when the mover stops
 *
 * Arithmetic is in lae_real: double, or float when LAE_FLOAT32 is defined before inclusion.
 * Double matches lae_jax (float64) to 1e-12 of each signal's peak, the weight w to 1e-10 (lae_jax
 * rounds the position in absolute counts, this code as a count difference plus a fraction); float
 * stays within {bound} of each signal's peak (measured 3e-06), w within {weight} (measured
 * 1.2e-04).  Checked by tests/app/test_export_blend.py on x86-64 (FLT_EVAL_METHOD == 0),
 * compiled with -ffp-contract=off.
 */
{opening}
typedef struct {{
    lae_mt mt;       /* the M/T window */
    lae_blend blend; /* both LAEs and their blend */
}} lae_state;

typedef struct {{
    lae_real v;      /* M/T velocity visible at t_k, m/s */
    lae_real x;      /* position between the counts, counts from n(t_0) */
    lae_real a_fast; /* fast LAE, m/s^2 */
    lae_real a_slow; /* slow LAE, m/s^2 */
    lae_real w;      /* weight of the fast LAE, in [0, 1] */
    lae_real a;      /* the estimator's output, m/s^2 */
    lae_real v_lae;  /* the blended LAE velocity, m/s */
}} lae_output;

/* Both LAEs in the middle of the first count at rest, no edge and no window yet; count0 = n(t_0). */
static inline void lae_init(lae_state *s, int32_t count0)
{{
    lae_mt_init(&s->mt);
    lae_blend_init(&s->blend, count0);
}}

/* One sampling instant t_k.  count = n(t_k); (has_edge, edge_tick, edge_count) = first latched
 * edge of [t_k, t_k+1): tick offset from k*N in [1, N] and the count right after it.  Returns
 * what is visible at t_k, then takes in that edge. */
static inline lae_output lae_step(lae_state *s, int32_t count, int has_edge, int32_t edge_tick,
                                  int32_t edge_count)
{{
    lae_output o;
    o.v = lae_mt_seen(&s->mt);
    const lae_blend_output b = lae_blend_step(&s->blend, &s->mt, o.v, count);
    o.x = b.x;
    o.a_fast = b.a_fast;
    o.a_slow = b.a_slow;
    o.w = b.w;
    o.a = b.a;
    o.v_lae = b.v_lae;
    lae_blend_take(&s->blend, count, has_edge, edge_count);
    lae_mt_take(&s->mt, o.v, has_edge, edge_tick, edge_count);
    return o;
}}

#endif /* LAE_GAINS_H */
"""

#: The blend in C, shared by this header and the paper's header of a loop file that reports the
#: blend (:func:`tuning.optim.export.header_text`); it needs SHARED_C and the macros of
#: :func:`blend_macros`.  lae_blend_step runs before the M/T window takes in the period's edge
#: (it reads the window's age), lae_blend_take takes in that edge.
BLEND_C = r"""
/* The blend's state (lae_jax.peers.lae_edge_blend): the position between the counts and both LAEs. */
typedef struct {
    int32_t base;        /* n(t_0), for the position output */
    int32_t last_count;  /* n(t_k-1) */
    int32_t boundary;    /* count boundary crossed by the latest opening edge (once any_edge) */
    int any_edge;        /* an edge has been latched */
    lae_real last_frac;  /* interpolated position at t_k-1 minus n(t_k-1), in [0, 1] counts */
    lae_real fast_lead;  /* fast LAE x1(k)/R - position at t_k-1, counts */
    lae_real fast_vel;   /* fast LAE x2(k)/R, counts/s */
    lae_real slow_lead;  /* slow LAE, the same */
    lae_real slow_vel;
    lae_real disagreement; /* low-passed |a_fast - a_slow|, m/s^2 */
} lae_blend;

typedef struct {
    lae_real x, a_fast, a_slow, w, a, v_lae; /* as in the blend header's lae_output */
} lae_blend_output;

/* Both LAEs in the middle of the first count at rest, no edge yet; count0 = n(t_0). */
static inline void lae_blend_init(lae_blend *b, int32_t count0)
{
    b->base = count0;
    b->last_count = count0;
    b->boundary = count0;
    b->any_edge = 0;
    b->last_frac = (lae_real)0.5;
    b->fast_lead = 0;
    b->fast_vel = 0;
    b->slow_lead = 0;
    b->slow_vel = 0;
    b->disagreement = 0;
}

/* The blend at t_k: count = n(t_k), v = the M/T velocity seen at t_k (stale bound on), mt before it
 * takes in the period's edge. */
static inline lae_blend_output lae_blend_step(lae_blend *b, const lae_mt *mt, lae_real v, int32_t count)
{
    const lae_real R = (lae_real)LAE_RESOLUTION;
    const lae_real fast_vel = b->fast_vel * R, slow_vel = b->slow_vel * R;
    lae_blend_output o;
    lae_real frac, diff, gap, noise, w;

    /* Position (lae_jax.peers.lae_edge.interpolated_position): the latest edge's boundary carried
     * by the M/T velocity for the ticks since it, kept inside the current count; as the part of a
     * count above n(t_k), so that float keeps its precision however far the mover goes. */
    if (b->any_edge) {
        frac = (lae_real)lae_count_diff(b->boundary, count)
               + v * (lae_real)mt->age * (lae_real)(LAE_CLOCK_PERIOD / LAE_RESOLUTION);
    } else {
        frac = (lae_real)0.5;
    }
    if (frac < 0) frac = 0;
    if (frac > 1) frac = 1;
    o.x = (lae_real)lae_count_diff(count, b->base) + frac;
    diff = (lae_real)lae_count_diff(count, b->last_count) + (frac - b->last_frac);

    o.a_fast = lae_track(&b->fast_lead, &b->fast_vel, diff, (lae_real)LAE_FAST_KD1, (lae_real)LAE_FAST_KD2) * R;
    o.a_slow = lae_track(&b->slow_lead, &b->slow_vel, diff, (lae_real)LAE_SLOW_KD1, (lae_real)LAE_SLOW_KD2) * R;
    b->last_count = count;
    b->last_frac = frac;

    /* The blend (lae_jax.peers.lae_edge_blend.LAEEdgeBlend.step). */
    gap = o.a_fast - o.a_slow;
    b->disagreement = b->disagreement + (lae_real)LAE_SMOOTHING * (LAE_FABS(gap) - b->disagreement);
    noise = (lae_real)LAE_SPEED_SCALE * LAE_FABS(v) + (lae_real)LAE_FLOOR;
    w = b->disagreement / noise - 1;
    if (w < 0) w = 0;
    if (w > 1) w = 1;
    o.w = w;
    o.a = o.a_slow + w * gap;
    o.v_lae = slow_vel + w * (fast_vel - slow_vel);
    return o;
}

/* The boundary the period's first edge crossed (lae_jax.peers.lae_edge.crossed_boundary): its
 * count after when it went up, one above when down. */
static inline void lae_blend_take(lae_blend *b, int32_t count, int has_edge, int32_t edge_count)
{
    if (has_edge) {
        b->boundary = lae_count_diff(edge_count, count) > 0 ? edge_count : (int32_t)((uint32_t)edge_count + 1u);
        b->any_edge = 1;
    }
}
"""
