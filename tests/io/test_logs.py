import numpy as np
import pytest

from lae_jax.io.logs import emps_path, read_log


def test_shipped_emps_record_reads_on_its_50_nm_grid():
    log = read_log(emps_path(), resolution=5e-8)
    assert log.t.shape == (24841,) and log.Ts == pytest.approx(1e-3, rel=1e-6)
    assert log.meta["layout"] == "EMPS" and log.meta["gtau"] == pytest.approx(35.15, rel=1e-3)
    assert log.x_ref is not None and log.v_ref is None
    assert np.abs(log.u).max() <= 10.0 + 1e-9  # the drive saturates at 10 V


def _write(tmp_path, name, **cols):
    path = tmp_path / name
    if name.endswith(".npz"):
        np.savez(path, **cols)
    else:
        keys = list(cols)
        np.savetxt(path, np.column_stack([cols[k] for k in keys]), delimiter=",", header=",".join(keys), comments="")
    return path


@pytest.mark.parametrize("name", ["log.npz", "log.csv"])
def test_npz_and_csv_round_trip(tmp_path, name):
    t = np.arange(500) * 1e-3
    x = np.round(0.01 * np.sin(t) / 5e-8) * 5e-8
    path = _write(tmp_path, name, t=t, x=x, u=np.cos(t), v_ref=0.01 * np.cos(t))
    log = read_log(path, resolution=5e-8)
    np.testing.assert_allclose(log.x, x, rtol=1e-12)
    assert log.v_ref is not None and log.x_ref is None


@pytest.mark.parametrize(
    "cols, match",
    [
        (dict(t=np.arange(10.0), x=np.zeros(10)), r"missing column\(s\) \['u'\]"),
        (dict(t=np.r_[0.0, 1.0, 1.0, 2.0], x=np.zeros(4), u=np.zeros(4)), "strictly increasing"),
        (dict(t=np.r_[0.0, 1.0, 2.0, 3.5], x=np.zeros(4), u=np.zeros(4)), "uniformly spaced"),
        (dict(t=np.arange(4.0), x=np.r_[0.0, np.nan, 0.0, 0.0], u=np.zeros(4)), "column x must be finite"),
        (dict(t=np.arange(4.0), x=np.r_[0.0, 1.3e-8, 0.0, 0.0], u=np.zeros(4)), "not on the encoder grid"),
        (dict(t=np.arange(4.0), x=np.zeros(4), u=np.zeros(3)), "column u must be 1-D with the length of t"),
    ],
)
def test_bad_logs_raise(tmp_path, cols, match):
    with pytest.raises(ValueError, match=match):
        read_log(_write(tmp_path, "bad.npz", **cols), resolution=5e-8)


def test_unknown_format_and_missing_file_raise(tmp_path):
    with pytest.raises(ValueError, match="log format must be one of"):
        read_log(tmp_path / "log.xlsx")
    with pytest.raises(ValueError, match="does not exist"):
        read_log(tmp_path / "log.npz")
    (tmp_path / "other.mat").write_bytes(b"not a mat file")
    with pytest.raises(ValueError, match="not a readable MATLAB file"):
        read_log(tmp_path / "other.mat")


def _csv_text(t, x, u, sep=","):
    return "\n".join([sep.join("txu")] + [sep.join(repr(float(v)) for v in row) for row in zip(t, x, u)])


@pytest.mark.parametrize("prefix, sep", [("\ufeff", ","), ("", ";"), ("", "\t"), ("", ", ")])
def test_a_csv_with_a_byte_order_mark_or_another_separator_reads_the_same(tmp_path, prefix, sep):
    t = np.arange(300) * 1e-3
    x = np.round(0.01 * np.sin(t) / 1e-6) * 1e-6
    path = tmp_path / "log.csv"
    path.write_text(prefix + _csv_text(t, x, np.cos(t), sep), encoding="utf-8")
    log = read_log(path, resolution=1e-6)
    np.testing.assert_array_equal(log.x, x)
    np.testing.assert_array_equal(log.t, t)


def test_bad_files_are_refused_with_what_is_wrong(tmp_path):
    t = np.arange(300) * 1e-3
    x = np.round(0.01 * np.sin(t) / 1e-6) * 1e-6
    counts = np.round(x / 1e-6)
    cases = {}
    (tmp_path / "latin1.csv").write_bytes(("t,x,u,\u00e9\n" + _csv_text(t, x, t)[6:]).encode("latin-1"))
    cases["latin1.csv"] = "not UTF-8 text"
    (tmp_path / "mixed.csv").write_text("t,x;u\n1,2,3\n")
    cases["mixed.csv"] = "mixes separators"
    (tmp_path / "counts.csv").write_text(_csv_text(t, counts, t))
    cases["counts.csv"] = "a grid step of 1.*encoder counts, not m"
    np.savez(tmp_path / "counts.npz", t=t, x=counts.astype(np.int64), u=t)
    cases["counts.npz"] = "column x holds int64 values: encoder counts"
    np.savez(tmp_path / "good.npz", t=t, x=x, u=t)
    whole = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(whole[:len(whole) // 2])
    cases["truncated.npz"] = "not a readable .npz archive"
    np.save(tmp_path / "single.npy", x)
    (tmp_path / "single.npy").rename(tmp_path / "single.npz")
    cases["single.npz"] = "archive of named columns"
    np.savez(tmp_path / "text.npz", t=t, x=x, u=np.array(["a"] * t.size))
    cases["text.npz"] = "column u must hold numbers"
    (tmp_path / "folder.csv").mkdir()
    cases["folder.csv"] = "is a folder, not a file"
    for name, match in cases.items():
        with pytest.raises(ValueError, match=match):
            read_log(tmp_path / name, resolution=1e-6)
            pytest.fail(f"{name} was read")
    nan = x.copy()
    nan[7] = np.nan
    np.savez(tmp_path / "nan.npz", t=t, x=nan, u=t)
    with pytest.raises(ValueError, match=r"column x must be finite everywhere.*first at index 7 \(value nan\)"):
        read_log(tmp_path / "nan.npz")
