"""The blend's C header against the JAX kernel, sample by sample (tuning.optim.export_blend)."""
import re

import jax
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.encoder.edges import substep_times
from lae_jax.encoder.mt import mt_velocity
from lae_jax.estimators.interface import readings_of, run
from lae_jax.params import LAEGains, SwitchParams, encoder_spec
from lae_jax.peers.lae_edge import LAEEdge
from lae_jax.peers.lae_edge_blend import LAEEdgeBlend
from lae_jax.pipeline import open_loop
from tests.helpers import CC, DRIVER_END, DRIVER_START, run_header
from tuning.optim import blend_rule
from tuning.optim.export import header_text, write_header
from tuning.optim.export_blend import FLOAT32_BOUND, FLOAT32_WEIGHT_BOUND

jax.config.update("jax_enable_x64", True)

K = 2500
DRIVER = DRIVER_START + r"""        printf("%.17g %.17g %.17g %.17g %.17g %.17g\n", (double)o.v, (double)o.a_fast, (double)o.a_slow,
               (double)o.w, (double)o.a, (double)o.v_lae);
""" + DRIVER_END
FIELDS = ("v", "a_fast", "a_slow", "w", "a", "v_lae")
PAPER = encoder_spec()
OTHER = encoder_spec(1e-6, 1e-3, 5e-7, 10)  # Ts = 1 ms, R = 1 um, 2000 ticks per period


def blend_gains(spec, wb_hz=137.6, zeta=0.301, slow_wb_hz=75.7, slow_zeta=0.39, speed_scale=0.198,
                floor=0.0205, smoothing=0.1):
    """A ``lae_edge_blend`` gains.json-like dict, as ``lae-tune tune --estimator lae_edge_blend`` writes it."""
    params = dict(wb_hz=wb_hz, zeta=zeta, slow_wb_hz=slow_wb_hz, slow_zeta=slow_zeta, speed_scale=speed_scale,
                  floor=floor, smoothing=smoothing)
    return {"schema_version": 2, "estimator": "lae_edge_blend", "Ts": spec.Ts, "resolution": spec.resolution,
            "clock_period": spec.clock_period, "substeps": spec.substeps, "params": params,
            "provenance": {"seed": 0}}


def _reference(gains, profile, spec):
    """JAX outputs (float64) of the blend and the readings as an int64 table [K, 4]."""
    t = substep_times(K, spec)
    motion = profiles.eq12(t) if profile == "eq12" else profiles.random_profile(jax.random.PRNGKey(5), t, vmax=0.05)
    r = open_loop(motion.x, motion.v, spec, LAEGains(1e4, 200.0), SwitchParams()).readings
    table = np.stack([np.asarray(r.counts), np.asarray(r.has_edge), np.asarray(r.edge_tick),
                      np.asarray(r.edge_count)], axis=1)
    assert np.array_equal(table, np.round(table)), "hard readings must be whole numbers"
    params = blend_rule.params_from(gains["params"], spec)
    mt = mt_velocity(r, spec, stale_bound=True)
    seen = readings_of(r, mt)
    out = run(LAEEdgeBlend(spec), params, seen)
    fast, slow = (run(LAEEdge(spec), g, seen) for g in (params.fast, params.slow))
    ref = {"v": mt.v, "a_fast": fast.a, "a_slow": slow.a, "w": out.aux, "a": out.a, "v_lae": out.v}
    return {k: np.asarray(val, dtype=float) for k, val in ref.items()}, table.astype(np.int64)


def _run_c(folder, gains, table, float32=False):
    """Compile the driver against the exported header and run it over ``table``."""
    return run_header(folder, write_header, gains, table, DRIVER, FIELDS, float32)


@pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
@pytest.mark.parametrize("profile", ["random", "eq12"])
@pytest.mark.parametrize("spec", [PAPER, OTHER], ids=["paper-rig", "1ms-1um-rig"])
def test_c_blend_matches_jax(profile, spec, tmp_path):
    """Double build: the M/T velocity within 8 ulp; the LAEs and the blend within 1e-12 of each
    signal's peak, the weight within 1e-10 (JAX rounds positions in absolute counts, the header
    as a count difference plus a fraction: 1e-16 of the count; f/noise enlarges it by the peak
    acceleration over the noise level at rest).  Float build: within ``FLOAT32_BOUND`` of each
    peak, the weight within ``FLOAT32_WEIGHT_BOUND``.  Both ends of the weight are exercised."""
    gains = blend_gains(spec)
    ref, table = _reference(gains, profile, spec)
    assert (ref["w"] == 0).mean() > 0.05 and (ref["w"] == 1).mean() > 0.05  # both LAEs get chosen
    got = _run_c(tmp_path, gains, table)
    np.testing.assert_array_max_ulp(got["v"], ref["v"], maxulp=8)
    for name in FIELDS[1:]:
        peak = max(np.max(np.abs(ref[name])), 1.0 if name == "w" else 0.0)
        err = np.max(np.abs(got[name] - ref[name])) / peak
        print(f"{profile} Ts={spec.Ts:g} {name}: double error {err:.1e} of peak")
        assert err <= (1e-10 if name == "w" else 1e-12), name
    f32 = _run_c(tmp_path, gains, table, float32=True)
    for name in FIELDS:
        peak = max(np.max(np.abs(ref[name])), 1.0 if name == "w" else 0.0)
        err = np.max(np.abs(f32[name] - ref[name])) / peak
        print(f"{profile} Ts={spec.Ts:g} {name}: float32 error {err:.1e} of peak")
        assert err <= (FLOAT32_WEIGHT_BOUND if name == "w" else FLOAT32_BOUND), name


@pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
def test_wrapping_counter_gives_the_same_outputs(tmp_path):
    """Positions are counts from the first one: a counter wrapping past INT32_MAX changes nothing."""
    gains = blend_gains(PAPER)
    _, table = _reference(gains, "eq12", PAPER)
    shifted = table.copy()
    for col in (0, 3):
        shifted[:, col] = (table[:, col] + 2**31 - 7000 + 2**31) % 2**32 - 2**31
    assert shifted[:, 0].min() < 0 < shifted[:, 0].max()
    plain, wrapped = _run_c(tmp_path, gains, table), _run_c(tmp_path, gains, shifted)
    for name in FIELDS:
        assert np.array_equal(plain[name], wrapped[name]), name


def test_header_carries_the_rig_and_both_laes():
    gains = blend_gains(OTHER)
    values = dict(re.findall(r"^#define (LAE_\w+)\s+(\S+)$", header_text(gains), flags=re.M))
    params = blend_rule.params_from(gains["params"], OTHER)
    assert float(values["LAE_TS"]) == OTHER.Ts and float(values["LAE_RESOLUTION"]) == OTHER.resolution
    assert values["LAE_TICKS_PER_PERIOD"] == "2000" and values["LAE_STALE_BOUND"] == "1"
    for macro, val in (("LAE_FAST_KD1", params.fast.KD1), ("LAE_FAST_KD2", params.fast.KD2),
                       ("LAE_SLOW_KD1", params.slow.KD1), ("LAE_SLOW_KD2", params.slow.KD2),
                       ("LAE_SPEED_SCALE", params.speed_scale), ("LAE_FLOOR", params.floor)):
        assert float(values[macro]) == float(val), macro  # bit-identical round trip
    assert float(values["LAE_FAST_KD1"]) > float(values["LAE_SLOW_KD1"])


@pytest.mark.parametrize("edit, match", [
    (lambda g: g["params"].pop("slow_zeta"), "missing 'slow_zeta'"),
    (lambda g: g["params"].update(smoothing=1.5), "smoothing must lie in"),
    (lambda g: g.update(clock_period=3e-6), "whole number"),
    (lambda g: g.pop("Ts"), "missing key"),
    (lambda g: g.update(clock_period=g["Ts"] / 2**31), "at most 2\\*\\*30 ticks"),
], ids=["missing-param", "out-of-range", "clock-not-dividing", "missing-Ts", "too-many-ticks"])
def test_bad_blend_gains_are_refused_and_nothing_written(edit, match, tmp_path):
    gains = blend_gains(PAPER)
    edit(gains)
    with pytest.raises(ValueError, match=match):
        write_header(tmp_path, gains)
    assert list(tmp_path.iterdir()) == []



LOOP_DRIVER = DRIVER_START + r"""        printf("%.17g %.17g %.17g %.17g\n", (double)o.a_lae, (double)o.a_loop, (double)o.w, (double)o.a);
""" + DRIVER_END
LOOP_FIELDS = ("a_lae", "a_loop", "w", "a")


def loop_file_with_blend(spec):
    """A loop gains file (LAE, loop LAE, Ka, controller) reporting the blend, as ``lae-tune tune`` writes it."""
    from tuning.optim.gainsfile import make_gains

    return {**make_gains("lae_edge_blend", spec, 40.0, 0.8, 0.002, 0.05, 12.0, loop_wb_hz=25.0, loop_zeta=1.0,
                         blend=blend_gains(spec)["params"]), "stale_bound": True}


@pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
@pytest.mark.parametrize("spec", [PAPER, OTHER], ids=["paper-rig", "1ms-1um-rig"])
def test_loop_header_reports_the_blend(spec, tmp_path):
    """A loop file whose estimator is the blend: ``a`` and ``w`` are the blend's (the bounds of the
    blend's own header), ``a_lae`` and ``a_loop`` the two M/T LAEs (1e-12 of their peak; float within
    the paper header's bound), on another rig too."""
    from lae_jax.estimators.paper import lae

    gains = loop_file_with_blend(spec)
    ref, table = _reference({"params": gains["blend"]}, "random", spec)
    counts = table[:, 0].astype(float)
    want = {"a_lae": lae(counts, LAEGains(gains["KD1"], gains["KD2"]), spec).a,
            "a_loop": lae(counts, LAEGains(gains["loop"]["KD1"], gains["loop"]["KD2"]), spec).a,
            "w": ref["w"], "a": ref["a"]}
    from tuning.optim.export import FLOAT32_BOUND as LAE_FLOAT32_BOUND

    got = run_header(tmp_path, write_header, gains, table, LOOP_DRIVER, LOOP_FIELDS)
    f32 = run_header(tmp_path, write_header, gains, table, LOOP_DRIVER, LOOP_FIELDS, float32=True)
    float_bounds = {"a_lae": LAE_FLOAT32_BOUND, "a_loop": LAE_FLOAT32_BOUND, "w": FLOAT32_WEIGHT_BOUND,
                    "a": FLOAT32_BOUND}
    for name in LOOP_FIELDS:
        want_ = np.asarray(want[name], float)
        peak = max(np.max(np.abs(want_)), 1.0 if name == "w" else 0.0)
        err = np.max(np.abs(got[name] - want_)) / peak
        assert err <= (1e-10 if name == "w" else 1e-12), (name, err)
        assert np.max(np.abs(f32[name] - want_)) / peak <= float_bounds[name], name
    assert np.max(np.abs(got["a"] - got["a_lae"])) > 0.1 * np.max(np.abs(want["a_lae"]))  # really the blend


def test_loop_header_with_a_blend_needs_the_stale_bound_and_a_good_block(tmp_path):
    gains = loop_file_with_blend(PAPER)
    with pytest.raises(ValueError, match="stale_bound must be true"):
        write_header(tmp_path, {**gains, "stale_bound": False})
    with pytest.raises(ValueError, match="smoothing must lie in"):
        write_header(tmp_path, {**gains, "blend": {**gains["blend"], "smoothing": 2.0}})
    with pytest.raises(ValueError, match="blend block goes with"):
        write_header(tmp_path, {k: v for k, v in gains.items() if k != "blend"})
    assert list(tmp_path.iterdir()) == []
    values = dict(re.findall(r"^#define (LAE_\w+)\s+(\S+)$", header_text(gains), flags=re.M))
    assert values["LAE_USE_BLEND"] == "1" and values["LAE_HAS_LOOP"] == "1" and "LAE_FAST_KD1" in values
    lae_file = {k: v for k, v in gains.items() if k != "blend"} | {"estimator": "lae"}
    plain = dict(re.findall(r"^#define (LAE_\w+)\s+(\S+)$", header_text(lae_file), flags=re.M))
    assert plain["LAE_USE_BLEND"] == "0" and "LAE_FAST_KD1" not in plain
