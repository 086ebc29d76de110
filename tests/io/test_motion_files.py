"""The user's own logs as training and held-out motion (lae_jax.motion_files)."""
import jax
import numpy as np
import pytest

from lae_jax.control.law import PDPosition
from lae_jax.control.loop import EstimatorGains, closed_loop
from lae_jax.estimation_set import estimation_set_from_motion
from lae_jax.estimators.gains import lae_gains
from lae_jax.io.logs import Log
from lae_jax.motion_files import MEASURED_X_REFUSAL, closed_loop_truth, motion_from_logs
from lae_jax.plant.rig import paper_controller, paper_rig


def _velocity(t):
    return 0.05 * np.sin(2 * np.pi * 1.3 * t) + 0.02 * np.sin(2 * np.pi * 4.1 * t + 0.3)


def _position(t):
    return (-0.05 / (2 * np.pi * 1.3) * np.cos(2 * np.pi * 1.3 * t)
            - 0.02 / (2 * np.pi * 4.1) * np.cos(2 * np.pi * 4.1 * t + 0.3))


def _log(spec, n=5000, column="v_ref", t0=0.0, Ts=None, v=None):
    Ts = spec.Ts if Ts is None else Ts
    t = t0 + np.arange(n) * Ts
    x = np.floor(_position(t) / spec.resolution) * spec.resolution  # what an encoder would give
    v_ref = _velocity(t) if v is None else v(t)
    cols = {"v_ref": v_ref, "x_ref": None}
    if column == "x_ref":
        cols = {"v_ref": None, "x_ref": _position(t)}
    elif column is None:
        cols = {"v_ref": None, "x_ref": None}
    return Log(t, x, np.zeros(n), cols["v_ref"], cols["x_ref"], Ts, {})


@pytest.mark.parametrize("column", ["v_ref", "x_ref"])
def test_truth_is_a_smooth_interpolation_with_consistent_x_v_a(spec, column):
    mw = motion_from_logs([_log(spec, column=column)], spec, 0.3, jax.random.PRNGKey(0))
    h, S = spec.substep_period, spec.substeps
    for part in (mw.train, mw.held_out):
        x, v, a = (np.asarray(f) for f in (part.x, part.v, part.a))
        # v is the integral of a and x the integral of v: each sub-step's increment is the trapezoid
        # rule's to O(h^3) (a shift of a by one sub-step would be 1e-3 of an increment)
        dv, dx = np.diff(v, axis=0), np.diff(x, axis=0)
        np.testing.assert_allclose(dv, 0.5 * h * (a[1:] + a[:-1]), rtol=0, atol=1e-6 * np.abs(dv).max())
        np.testing.assert_allclose(dx, 0.5 * h * (v[1:] + v[:-1]), rtol=0, atol=1e-6 * np.abs(dx).max())
        assert x.shape == (mw.n_periods * S + 1, part.x.shape[1])
    # at the log's instants the truth is the reference itself, and close to the exact motion between them
    w = mw.windows[0]
    k0 = int(round(w["start_s"] / spec.Ts))
    t = k0 * spec.Ts + np.asarray(mw.train.t)
    ref = _velocity(t[::S]) if column == "v_ref" else _position(t[::S])
    got = np.asarray(mw.train.v if column == "v_ref" else mw.train.x)[::S, 0]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    exact_a = np.gradient(_velocity(t), t)
    assert np.abs(np.asarray(mw.train.a)[5:-5, 0] - exact_a[5:-5]).max() < 1e-3 * np.abs(exact_a).max()


def test_windows_split_by_time_never_overlap(spec):
    logs = [_log(spec, n=6000), _log(spec, n=4000, t0=2.5)]
    duration = 0.25
    mw = motion_from_logs(logs, spec, duration, jax.random.PRNGKey(1), train_fraction=0.6)
    S = spec.substeps
    for info in mw.logs:
        rows = [w for w in mw.windows if w["log"] == info["name"]]
        train = [w["start_s"] for w in rows if w["part"] == "train"]
        held = [w["start_s"] for w in rows if w["part"] == "held_out"]
        assert train and held
        assert max(train) + duration <= info["split_s"] + 1e-12 < min(held)
        spans = sorted((s, s + duration) for s in train + held)
        assert all(b0 <= a1 + 1e-12 for (_, b0), (a1, _) in zip(spans, spans[1:]))
    # the batches hold the windows the list says, in its order
    train_rows = [w for w in mw.windows if w["part"] == "train"]
    held_rows = [w for w in mw.windows if w["part"] == "held_out"]
    assert mw.train.v.shape[1] == len(train_rows) and mw.held_out.v.shape[1] == len(held_rows)
    for batch, rows in ((mw.train, train_rows), (mw.held_out, held_rows)):
        for j, w in enumerate(rows):
            t0 = 0.0 if w["log"] == "log[0]" else 2.5
            t = t0 + w["start_s"] + np.asarray(batch.t[::S])
            np.testing.assert_allclose(np.asarray(batch.v[::S, j]), _velocity(t), atol=1e-12)


def test_encoder_phases_are_random_in_one_count_and_follow_the_key(spec):
    log = _log(spec, n=8000)
    a = motion_from_logs([log], spec, 0.2, jax.random.PRNGKey(3))
    b = motion_from_logs([log], spec, 0.2, jax.random.PRNGKey(3))
    c = motion_from_logs([log], spec, 0.2, jax.random.PRNGKey(4))
    for off in (a.train_offsets, a.held_out_offsets):
        off = np.asarray(off)
        assert (off >= 0).all() and (off < spec.resolution).all() and np.unique(off).size == off.size
    np.testing.assert_array_equal(a.train_offsets, b.train_offsets)
    assert not np.array_equal(np.asarray(a.train_offsets), np.asarray(c.train_offsets))


def test_measured_x_alone_is_refused_with_the_reason(spec):
    with pytest.raises(ValueError, match="log\\[0\\]: the log has no x_ref or v_ref") as err:
        motion_from_logs([_log(spec, column=None)], spec, 0.3, jax.random.PRNGKey(0))
    assert MEASURED_X_REFUSAL in str(err.value)


def test_a_time_step_other_than_ts_is_refused_naming_both(spec):
    with pytest.raises(ValueError, match=r"log\[0\]: the log's time step 0\.0005 s differs from the spec's Ts = 0\.0004 s"):
        motion_from_logs([_log(spec, Ts=5e-4)], spec, 0.3, jax.random.PRNGKey(0))
    # equal within 1e-9 passes, 1e-6 does not
    motion_from_logs([_log(spec, Ts=spec.Ts * (1 + 1e-11))], spec, 0.3, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="time step"):
        motion_from_logs([_log(spec, Ts=spec.Ts * (1 + 1e-6))], spec, 0.3, jax.random.PRNGKey(0))


def test_too_short_a_log_is_refused_with_the_numbers(spec):
    with pytest.raises(ValueError, match=r"log\[0\]: too little motion for one window of duration_s = 0\.5 s.*"
                                         r"lasts 0\.7996 s.*0 held-out windows; give a log of at least 1\.67 s"):
        motion_from_logs([_log(spec, n=2000)], spec, 0.5, jax.random.PRNGKey(0))


def test_a_reference_that_does_not_move_is_refused(spec):
    creep = 0.1 * spec.resolution / spec.Ts  # a tenth of a count per period
    with pytest.raises(ValueError, match=r"log\[0\]: too little motion in the train part: the v_ref reference moves "
                                         r"less than one count per period \(0\.00125 m/s\)"):
        motion_from_logs([_log(spec, v=lambda t: creep * np.sin(t))], spec, 0.3, jax.random.PRNGKey(0))


def test_still_windows_are_left_out_and_counted(spec):
    def moves_then_dwells(t):  # moves in the first second only
        return np.where((t >= 0.0) & (t < 1.0), _velocity(t) * np.sin(np.pi * t) ** 3, 0.0)

    log = _log(spec, n=10000, v=moves_then_dwells)
    with pytest.raises(ValueError, match="log\\[0\\]: too little motion in the held_out part"):
        motion_from_logs([log], spec, 0.25, jax.random.PRNGKey(0), train_fraction=0.5)
    both = _log(spec, n=10000, v=lambda t: moves_then_dwells(t) + moves_then_dwells(t - 3.0))
    mw = motion_from_logs([both], spec, 0.25, jax.random.PRNGKey(0), train_fraction=0.5)
    info = mw.logs[0]
    total = 4999 // 625 + (9999 - 4999 - 1) // 625  # windows that fit in each part
    assert info["still_windows"] > 0 and info["train_windows"] > 0 and info["held_out_windows"] > 0
    assert info["train_windows"] + info["held_out_windows"] + info["still_windows"] == total
    assert mw.train.v.shape[1] == info["train_windows"]
    assert (np.abs(np.asarray(mw.train.v)).max(axis=0) >= spec.resolution / spec.Ts).all()


def test_an_evaluation_holds_out_every_window(spec):
    """``train_fraction = 0``: no training part, the whole log cut into held-out windows from its start."""
    mw = motion_from_logs([_log(spec, n=5000)], spec, 0.25, jax.random.PRNGKey(0), train_fraction=0.0)
    assert mw.train.x.shape[1] == 0
    assert mw.held_out.x.shape[1] == mw.logs[0]["held_out_windows"] == 4999 // 625
    assert [w["start_s"] for w in mw.windows] == pytest.approx([i * 0.25 for i in range(7)])
    with pytest.raises(ValueError, match="too little motion for one window of duration_s = 0.25 s"):
        motion_from_logs([_log(spec, n=600)], spec, 0.25, jax.random.PRNGKey(0), train_fraction=0.0)


def test_bad_arguments_name_themselves(spec):
    log = _log(spec)
    for kwargs, match in ((dict(duration_s=-1.0), "duration_s"), (dict(duration_s=0.01), "at least 200"),
                          (dict(duration_s=0.3, train_fraction=1.0), "train_fraction")):
        with pytest.raises(ValueError, match=match):
            motion_from_logs([log], spec, key=jax.random.PRNGKey(0), **kwargs)
    with pytest.raises(ValueError, match="at least one motion file"):
        motion_from_logs([], spec, 0.3, jax.random.PRNGKey(0))


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip_from_a_written_log_to_an_estimation_set(tmp_path, spec, suffix):
    log = _log(spec, n=3000)
    path = tmp_path / f"motion{suffix}"
    cols = {"t": log.t, "x": log.x, "u": log.u, "v_ref": log.v_ref}
    if suffix == ".npz":
        np.savez(path, **cols)
    else:
        np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols), comments="",
                   fmt="%.17g")
    mw = motion_from_logs([path], spec, 0.2, jax.random.PRNGKey(0), resolution_check=True)
    assert mw.logs[0]["name"] == path.name and mw.windows[0]["column"] == "v_ref"
    direct = motion_from_logs([log], spec, 0.2, jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(mw.train.a), np.asarray(direct.train.a), rtol=0, atol=1e-9)
    data = estimation_set_from_motion(mw.held_out, mw.held_out_offsets, spec)
    assert data.a_true.shape == (mw.n_periods, mw.held_out.x.shape[1])
    np.testing.assert_array_equal(np.asarray(data.a_true), np.asarray(mw.held_out.a[:-1:spec.substeps]))


def test_file_errors_are_the_readers(tmp_path, spec):
    log = _log(spec, n=3000)
    v = log.v_ref.copy()
    v[7] = np.nan
    path = tmp_path / "nan.npz"
    np.savez(path, t=log.t, x=log.x, u=log.u, v_ref=v)
    with pytest.raises(ValueError, match="nan.npz: column v_ref"):
        motion_from_logs([path], spec, 0.2, jax.random.PRNGKey(0))
    t = log.t.copy()
    t[100:] += 0.5 * spec.Ts
    path = tmp_path / "jump.npz"
    np.savez(path, t=t, x=log.x, u=log.u, v_ref=log.v_ref)
    with pytest.raises(ValueError, match="jump.npz: column t"):
        motion_from_logs([path], spec, 0.2, jax.random.PRNGKey(0))


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
@pytest.mark.parametrize("law", ["pi", "pd"])
def test_closed_loop_truth_is_the_loops_own_plant_motion(spec, law):
    mw = motion_from_logs([_log(spec, n=2600)], spec, 0.2, jax.random.PRNGKey(2))
    ref, offsets = mw.held_out, mw.held_out_offsets
    controller = paper_controller(25.0) if law == "pi" else PDPosition(kp=40.0, kv=60.0, Ka=25.0, u_max=10.0)
    truth = closed_loop_truth(ref, offsets, paper_rig(), controller, spec)
    S, h = spec.substeps, spec.substep_period
    assert truth.x.shape == ref.x.shape
    # at the sampling instants it is the loop's own trajectory
    est = EstimatorGains(lae_gains(50.0, 0.707, spec.Ts))
    res = closed_loop(ref.v[:-1:S, 0], ref.a[:-1:S, 0], paper_rig(), controller, est, spec, x0=ref.x[0, 0],
                      offset=offsets[0], x_ref=ref.x[:-1:S, 0])
    np.testing.assert_allclose(np.asarray(truth.x[:-1:S, 0]), np.asarray(res.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(truth.v[:-1:S, 0]), np.asarray(res.v), rtol=0, atol=1e-12)
    # x, v, a consistent on the sub-steps: the trapezoidal position update and the mean sub-step acceleration
    x, v, a = (np.asarray(f[:, 0]) for f in (truth.x, truth.v, truth.a))
    np.testing.assert_allclose(np.diff(x), 0.5 * h * (v[1:] + v[:-1]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(a[1:-1], (v[2:] - v[:-2]) / (2 * h), rtol=1e-9, atol=1e-9)
    # it follows the reference, but it is not the reference
    settle = int(0.05 / h)
    err = np.sqrt(np.mean((v[settle:] - np.asarray(ref.v[settle:, 0])) ** 2))
    scale = np.sqrt(np.mean(np.asarray(ref.v[settle:, 0]) ** 2))
    assert 0 < err < 0.3 * scale


@pytest.mark.slow  # 5-50 s of compilation or an end-to-end run: in the slow run
def test_motion_sets_read_both_truths(spec):
    from lae_jax.motion_files import motion_sets

    log = _log(spec, n=2600)
    ref = motion_sets([log], spec, 0.2, jax.random.PRNGKey(0))
    loop = motion_sets([log], spec, 0.2, jax.random.PRNGKey(0), truth="closed_loop", plant=paper_rig(),
                       controller=paper_controller(25.0))
    assert ref.info["truth"] == "reference" and loop.info["truth"] == "closed_loop"
    assert ref.train.a_true.shape == loop.train.a_true.shape == (500, 3)
    np.testing.assert_array_equal(np.asarray(ref.held_out.offsets), np.asarray(loop.held_out.offsets))
    assert not np.allclose(np.asarray(ref.train.v_true), np.asarray(loop.train.v_true))
    with pytest.raises(ValueError, match="truth must be one of"):
        motion_sets([log], spec, 0.2, jax.random.PRNGKey(0), truth="x")
    with pytest.raises(ValueError, match="needs the rig model"):
        motion_sets([log], spec, 0.2, jax.random.PRNGKey(0), truth="closed_loop")
