"""The exported C header against the JAX kernels, sample by sample (tuning.optim.export)."""
import re

import jax
import numpy as np
import pytest

from lae_jax import profiles
from lae_jax.encoder.edges import substep_times
from lae_jax.estimators.paper import lae
from lae_jax.estimators.gains import lae_gains
from lae_jax.params import LAEGains, SwitchParams, encoder_spec
from lae_jax.pipeline import EstimatorOptions, open_loop
from tests.helpers import CC, DRIVER_END, DRIVER_START, run_header
from tuning.optim.export import FLOAT32_BOUND, header_text, write_header

jax.config.update("jax_enable_x64", True)

K = 2500  # 1 s at Ts = 400 us
DEFINES = ("LAE_TS", "LAE_RESOLUTION", "LAE_CLOCK_PERIOD", "LAE_TICKS_PER_PERIOD", "LAE_KD1", "LAE_KD2",
           "LAE_VMIN", "LAE_C", "LAE_KA", "LAE_KP", "LAE_KI", "LAE_U_MAX", "LAE_HYSTERESIS",
           "LAE_STALE_BOUND", "LAE_USE_COMBINED", "LAE_HAS_LOOP")

DRIVER = DRIVER_START + r"""        printf("%.17g %.17g %.17g %.17g %.17g %.17g %d\n", (double)o.v, (double)o.dv, (double)o.a_nd,
               (double)o.a_lae, (double)o.a, (double)o.a_loop, o.use_lae);
""" + DRIVER_END
FIELDS = ("v", "dv", "a_nd", "a_lae", "a", "a_loop", "use_lae")


def gains_dict(estimator="combined", vmin=0.0012, C=0.05, hysteresis=0.0, stale_bound=False, **extra):
    """A gains.json-like dict with the 50 Hz pole-matched LAE of the paper's setup."""
    spec = encoder_spec()
    g = lae_gains(50.0, 0.707, spec.Ts)
    out = dict(estimator=estimator, Ts=spec.Ts, resolution=spec.resolution, clock_period=spec.clock_period,
               KD1=float(g.KD1), KD2=float(g.KD2), vmin=vmin, C=C, Ka=25.0, Kp=60.0, Ki=2000.0, u_max=10.0,
               wb_hz=50.0, zeta=0.707, mapping="pole_matched", hysteresis=hysteresis, stale_bound=stale_bound)
    out.update(extra)
    return out


def loop_block(wb_hz, zeta):
    """The ``loop`` block of gains.json for a pole-matched loop LAE."""
    g = lae_gains(wb_hz, zeta, encoder_spec().Ts)
    return {"wb_hz": wb_hz, "zeta": zeta, "KD1": float(g.KD1), "KD2": float(g.KD2)}


def _motion(name, spec):
    t = substep_times(K, spec)
    if name == "eq12":
        return profiles.eq12(t)
    return profiles.random_profile(jax.random.PRNGKey(5), t)


def _reference(gains, motion, spec):
    """JAX outputs (float64) and the readings as an int64 table [K, 4]."""
    res = open_loop(
        motion.x, motion.v, spec, LAEGains(gains["KD1"], gains["KD2"]),
        SwitchParams(gains["vmin"], gains["C"]),
        options=EstimatorOptions(stale_bound=gains["stale_bound"], hysteresis=gains["hysteresis"]),
    )
    r = res.readings
    table = np.stack([np.asarray(r.counts), np.asarray(r.has_edge), np.asarray(r.edge_tick),
                      np.asarray(r.edge_count)], axis=1)
    assert np.array_equal(table, np.round(table)), "hard readings must be whole numbers"
    a = res.combined.a if gains["estimator"] == "combined" else res.lae.a
    loop = gains.get("loop")  # Ka's LAE: its own gains on the same counts, else the main LAE
    a_loop = lae(r.counts, LAEGains(loop["KD1"], loop["KD2"]), spec).a if loop else res.lae.a
    ref = {"v": res.mt.v, "dv": res.mt.dv, "a_nd": res.a_nd, "a_lae": res.lae.a, "a": a, "a_loop": a_loop,
           "use_lae": res.combined.use_lae}
    return {k: np.asarray(val, dtype=float) for k, val in ref.items()}, table.astype(np.int64)


def _run_c(folder, gains, table, float32=False):
    """Compile the driver against the exported header and run it over ``table``."""
    return run_header(folder, write_header, gains, table, DRIVER, FIELDS, float32)


CASES = {
    "random-combined-paper": ("random", dict(estimator="combined")),
    "random-combined-loop": ("random", {"estimator": "combined", "loop": loop_block(40.0, 1.0)}),
    "eq12-combined-hysteresis-loop": ("eq12", {"estimator": "combined", "vmin": 0.005, "C": 0.01, "hysteresis": 0.2,
                                               "stale_bound": True, "loop": loop_block(25.0, 0.5)}),
    "random-lae-stale": ("random", dict(estimator="lae", stale_bound=True)),
    "eq12-lae-paper": ("eq12", dict(estimator="lae")),
}


@pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
@pytest.mark.parametrize("case", list(CASES))
def test_c_header_matches_jax(case, tmp_path):
    """The C code against ``open_loop`` on 2500 samples.

    Double build: the switching choice is identical at every sample; ``v``, ``dv`` and ``a_nd``
    are within 8 ulp (measured: v and dv bit-identical, a_nd 1 ulp, as XLA turns ``dv/Ts`` into
    ``dv*(1/Ts)``).  ``a_lae`` and ``a`` are within 8 ulp plus an absolute floor of 1e-12 of the
    peak: XLA on CPU contracts every ``x*y + z`` of ``lae_step`` into an FMA (an FMA emulation
    reproduces JAX bit for bit) while the header is compiled without contraction, and
    ``KD1*err - KD2*vel`` cancels, so the difference is absolute, on the scale of the terms
    (measured: 3.4e-15 of the peak).

    Float build: within ``FLOAT32_BOUND`` of each signal's peak (measured worst, over these
    cases: see ``tuning.optim.export.FLOAT32_BOUND``); the choice may differ at most at 1 % of the
    samples (a threshold crossed within float32 rounding) and ``a`` is compared where it agrees.

    ``a_loop`` (what Ka multiplies) is held to the LAE's bounds against ``lae_jax.estimators.paper.lae``
    run with the ``loop`` block's gains on the same counts; without a loop block it is ``a_lae``
    bit for bit.
    """
    spec = encoder_spec()
    profile, options = CASES[case]
    gains = gains_dict(**options)
    ref, table = _reference(gains, _motion(profile, spec), spec)
    got = _run_c(tmp_path, gains, table)
    assert np.array_equal(got["use_lae"], ref["use_lae"])
    assert 0 < ref["use_lae"].mean() < 1  # both branches of the rule are exercised
    for name in ("v", "dv", "a_nd"):
        np.testing.assert_array_max_ulp(got[name], ref[name], maxulp=8)
    if "loop" not in gains:
        assert np.array_equal(got["a_loop"], got["a_lae"])
    else:
        assert np.max(np.abs(got["a_loop"] - got["a_lae"])) > 1e-3 * np.max(np.abs(ref["a_lae"]))  # really another LAE
    for name in ("a_lae", "a", "a_loop"):
        np.testing.assert_allclose(got[name], ref[name], rtol=8 * np.finfo(float).eps,
                                   atol=1e-12 * np.max(np.abs(ref[name])), err_msg=name)

    f32 = _run_c(tmp_path, gains, table, float32=True)
    agree = f32["use_lae"] == ref["use_lae"]
    assert agree.mean() >= 0.99
    for name in FIELDS[:-1]:
        keep = agree if name == "a" else slice(None)
        err = np.max(np.abs(f32[name] - ref[name])[keep]) / np.max(np.abs(ref[name]))
        print(f"{case} {name}: float32 error {err:.2e} of peak, choice differs at {1 - agree.mean():.2%}")
        assert err <= FLOAT32_BOUND, name


@pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
def test_wrapping_counter_gives_the_same_outputs(tmp_path):
    """Only count differences enter the C code, taken modulo 2^32: a counter that wraps past
    INT32_MAX gives bit-identical outputs."""
    spec = encoder_spec()
    gains = gains_dict(stale_bound=True)
    _, table = _reference(gains, _motion("eq12", spec), spec)
    shifted = table.copy()
    for col in (0, 3):  # counts and edge counts, moved next to INT32_MAX and wrapped to int32
        shifted[:, col] = (table[:, col] + 2**31 - 7000 + 2**31) % 2**32 - 2**31
    assert shifted[:, 0].min() < 0 < shifted[:, 0].max()  # it does wrap
    plain, wrapped = _run_c(tmp_path, gains, table), _run_c(tmp_path, gains, shifted)
    for name in FIELDS:
        assert np.array_equal(plain[name], wrapped[name]), name


def test_header_has_every_define_with_exact_doubles():
    gains = gains_dict(hysteresis=0.2, stale_bound=True)
    text = header_text(gains)
    values = dict(re.findall(r"^#define (LAE_\w+)\s+(\S+)$", text, flags=re.M))
    assert set(DEFINES) <= set(values)
    keys = ("Ts", "resolution", "clock_period", "KD1", "KD2", "vmin", "C", "Ka", "Kp", "Ki", "u_max",
            "hysteresis")
    for macro, key in zip(("LAE_" + k.upper() for k in keys), keys):
        assert float(values[macro]) == gains[key], macro  # bit-identical round trip
    assert values["LAE_TICKS_PER_PERIOD"] == "400"
    assert values["LAE_STALE_BOUND"] == "1" and values["LAE_USE_COMBINED"] == "1"
    assert "IEEE/ASME Trans. Mechatronics" in text and "pole_matched" in text
    includes = re.findall(r"#include\s+(\S+)", text)
    assert sorted(includes) == ["<math.h>", "<stdint.h>"]


def test_unstable_gains_are_refused():
    gains = gains_dict()
    with pytest.raises(ValueError, match="KD2"):
        header_text(dict(gains, KD2=2.5 / gains["Ts"]))  # above 2/Ts: outside the Jury region
    with pytest.raises(ValueError, match="KD2"):
        header_text(dict(gains, KD2=gains["KD1"] * gains["Ts"] / 4))  # below KD1*Ts/2


@pytest.mark.parametrize("key", ["KD1", "vmin", "clock_period", "estimator", "mapping"])
def test_missing_key_is_named(key):
    gains = gains_dict()
    del gains[key]
    with pytest.raises(ValueError, match=f"'{key}'"):
        header_text(gains)


@pytest.mark.parametrize("key, value, match", [
    ("estimator", "nd", "estimator"), ("hysteresis", -0.1, "hysteresis"), ("vmin", 0.0, "vmin"),
    ("clock_period", 3e-6, "whole number"), ("stale_bound", "yes", "stale_bound"), ("Kp", float("nan"), "Kp"),
])
def test_bad_values_are_refused(key, value, match):
    with pytest.raises(ValueError, match=match):
        header_text(gains_dict(**{key: value}))


def test_written_atomically(tmp_path):
    out = write_header(tmp_path, gains_dict())
    assert out == tmp_path / "lae_gains.h"
    assert write_header(tmp_path / "sub" / "g.h", gains_dict()).read_text() == out.read_text()
    with pytest.raises(ValueError):
        write_header(tmp_path / "bad.h", gains_dict(KD2=-1.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lae_gains.h", "sub"]
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["g.h"]


def test_loop_lae_macros_only_with_a_loop_block():
    plain = dict(re.findall(r"^#define (LAE_\w+)\s+(\S+)$", header_text(gains_dict()), flags=re.MULTILINE))
    assert plain["LAE_HAS_LOOP"] == "0" and "LAE_LOOP_KD1" not in plain and "LAE_LOOP_KD2" not in plain
    loop = loop_block(40.0, 1.0)
    values = dict(re.findall(r"^#define (LAE_\w+)\s+(\S+)$", header_text(gains_dict(loop=loop)), flags=re.MULTILINE))
    assert values["LAE_HAS_LOOP"] == "1"
    assert float(values["LAE_LOOP_KD1"]) == loop["KD1"] and float(values["LAE_LOOP_KD2"]) == loop["KD2"]
    assert float(values["LAE_KD1"]) == gains_dict()["KD1"]  # the estimation LAE is left as it was


@pytest.mark.parametrize("edit, match", [
    (lambda b: b.pop("KD2"), "missing key\\(s\\): loop.KD2"),
    (lambda b: b.update(KD2=1e5), "loop.KD2 must lie in the Jury region"),
    (lambda b: b.update(KD1=1.01 * b["KD1"]), "loop.KD1 = .* disagrees with loop.wb_hz"),
], ids=["missing-KD2", "outside-jury", "KD1-disagrees"])
def test_bad_loop_block_is_refused(edit, match):
    loop = loop_block(40.0, 1.0)
    edit(loop)
    with pytest.raises(ValueError, match=match):
        header_text(gains_dict(loop=loop))


@pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
def test_c_header_matches_jax_for_another_rig(tmp_path):
    """A spec other than the paper's (Ts = 1 ms, R = 1 um, a 0.5 us clock: 2000 ticks per period)
    and a PD position controller, written by :func:`tuning.optim.gainsfile.make_gains` (schema 2):
    the header carries the rig's spec and the C step matches JAX to the same bounds."""
    from lae_jax.control.law import ControllerLaw, PDPosition
    from tuning.optim.gainsfile import make_gains

    spec = encoder_spec(1e-6, 1e-3, 5e-7, 10)
    gains = make_gains("combined", spec, 30.0, 0.8, 0.002, 0.05, 3.0, controller=PDPosition(160.0, 240.0, 0.0, 10.0),
                       law=ControllerLaw("central", "measured"))
    gains = {**gains, "hysteresis": 0.0, "stale_bound": True}
    text = header_text(gains)
    for macro, value in (("LAE_TS", "0.001"), ("LAE_RESOLUTION", "9.9999999999999995e-07"),
                         ("LAE_TICKS_PER_PERIOD", "2000"), ("LAE_PD_POSITION", "1"), ("LAE_SIM_SUBSTEPS", "10"),
                         ("LAE_KPOS", "160.0"), ("LAE_KV", "240.0")):
        assert re.search(rf"#define {macro}\s+{re.escape(value)}\n", text), macro
    assert "#define LAE_KP " not in text
    ref, table = _reference(gains, _motion("random", spec), spec)
    got = _run_c(tmp_path, gains, table)
    assert np.array_equal(got["use_lae"], ref["use_lae"])
    assert 0 < ref["use_lae"].mean() < 1
    for name in ("v", "dv", "a_nd"):
        np.testing.assert_array_max_ulp(got[name], ref[name], maxulp=8)
    for name in ("a_lae", "a"):
        np.testing.assert_allclose(got[name], ref[name], rtol=8 * np.finfo(float).eps,
                                   atol=1e-12 * np.max(np.abs(ref[name])), err_msg=name)
    f32 = _run_c(tmp_path, gains, table, float32=True)
    agree = f32["use_lae"] == ref["use_lae"]
    assert agree.mean() >= 0.99
    for name in FIELDS[:-1]:
        keep = agree if name == "a" else slice(None)
        assert np.max(np.abs(f32[name] - ref[name])[keep]) / np.max(np.abs(ref[name])) <= FLOAT32_BOUND, name
