"""Recordings of any arm as a plain CSV / npz table: exact round trips and one-line errors."""
import re

import numpy as np
import pytest

from pkd_jax.core.sampling import make_limits
from pkd_jax.recordings.dfnn4gcc import ArmData, load_arm_dir
from pkd_jax.recordings.table import columns, read_recordings, write_recordings

LIM3 = make_limits([-90, -45, -170], [90, 45, 170])          # degrees -> radians


def synthetic_rows(n_rows=(7, 5, 3), names=("train", "valid", "random/N3"), seed=0):
    """q inside LIM3 (radians), u in {0, 1}, tau in N m, per split, as float64 numpy."""
    r = np.random.default_rng(seed)
    out = {}
    for k, name in zip(n_rows, names):
        q = r.uniform(LIM3.lower, LIM3.upper, (k, 3))
        out[name] = (q, r.integers(0, 2, (k, 3)).astype(np.float64), r.normal(0, 0.3, (k, 3)))
    return out


def write_csv(path, splits, header=None, cell=None):
    """The CSV a user would write by hand: ``%.17g`` numbers, integer u, a header line; ``cell``
    ((row, column) -> text) overrides single cells to make a malformed file."""
    header = header or columns(3)
    lines = [",".join(header)]
    i = 0
    for name, (q, u, tau) in splits.items():
        for a, b, c in zip(q, u, tau):
            vals = dict(zip(columns(3), [*(f"{x:.17g}" for x in a), *(str(int(x)) for x in b),
                                         *(f"{x:.17g}" for x in c), name]))
            i += 1
            for (row, col), text in (cell or {}).items():
                if row == i:
                    vals[col] = text
            lines.append(",".join(vals[h] for h in header if h in vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_samples_equal(got, splits):
    assert list(got.splits) == list(splits)
    for name, (q, u, tau) in splits.items():
        s = got.splits[name]
        for a, want in ((s.q, q), (s.u, u), (s.tau, tau)):
            assert a.dtype == np.float32
            np.testing.assert_array_equal(np.asarray(a), want.astype(np.float32))
        np.testing.assert_array_equal(np.asarray(s.mask), np.ones(len(q), np.float32))


def test_csv_reads_exact_values_and_splits_in_order(tmp_path):
    splits = synthetic_rows()
    arm = read_recordings(write_csv(tmp_path / "arm7_1.csv", splits), limits=LIM3)
    assert_samples_equal(arm, splits)
    assert arm.name == "arm7_1" and arm.limits_source == "given" and arm.gc_json is None
    assert arm.split_files == {k: ((str(tmp_path / "arm7_1.csv"), len(v[0])),) for k, v in splits.items()}


def test_column_order_is_free_and_limits_can_be_inferred(tmp_path):
    splits = synthetic_rows()
    header = ["split", *reversed(columns(3)[:-1])]
    arm = read_recordings(write_csv(tmp_path / "r.csv", splits, header=header), arm_name="mine")
    assert_samples_equal(arm, splits)
    assert arm.name == "mine" and arm.limits_source == "inferred from data"
    allq = np.concatenate([v[0] for v in splits.values()])
    np.testing.assert_allclose(arm.limits.lower, allq.min(0) - np.radians(1.0))
    np.testing.assert_allclose(arm.limits.upper, allq.max(0) + np.radians(1.0))


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_write_read_round_trip_is_identical(tmp_path, suffix):
    splits = synthetic_rows(seed=1)
    arm = read_recordings(write_csv(tmp_path / "in.csv", splits), limits=LIM3)
    out = write_recordings(arm, tmp_path / f"out{suffix}")
    back = read_recordings(out, limits=LIM3, n_joints=3)
    assert_samples_equal(back, splits)
    assert list(back.splits) == list(arm.splits)


def test_npz_with_user_dtypes(tmp_path):
    splits = synthetic_rows(seed=2)
    q, u, tau = (np.concatenate([v[k] for v in splits.values()]) for k in range(3))
    names = np.concatenate([[k] * len(v[0]) for k, v in splits.items()])
    arrays = {f"q{j + 1}": q[:, j] for j in range(3)}
    arrays.update({f"u{j + 1}": u[:, j].astype(bool) for j in range(3)})
    arrays.update({f"tau{j + 1}": tau[:, j] for j in range(3)}, split=names)
    np.savez(tmp_path / "user.npz", **arrays)
    assert_samples_equal(read_recordings(tmp_path / "user.npz", limits=LIM3), splits)
    arrays["q2"] = arrays["q2"].copy()
    arrays["q2"][4] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'nan.npz'}: row 5, column 'q2'") + ".*NaN"):
        read_recordings(tmp_path / "nan.npz")


def _err(path, **kw):
    with pytest.raises(ValueError) as e:
        read_recordings(path, **kw)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_malformed_files_name_file_row_and_column(tmp_path):
    splits = synthetic_rows()
    # row 2 of the file's data is the second 'train' row, on line 3
    miss = _err(write_csv(tmp_path / "miss.csv", splits, header=[c for c in columns(3) if c != "tau2"]))
    assert "line 1 (header)" in miss and "missing column 'tau2'" in miss
    extra = _err(write_csv(tmp_path / "extra.csv", splits, header=columns(3) + ["temperature"]))
    assert "line 1 (header)" in extra and "unknown column 'temperature'" in extra
    nan = _err(write_csv(tmp_path / "nan.csv", splits, cell={(2, "tau3"): "nan"}))
    assert "data row 2 (line 3), column 'tau3'" in nan and "NaN or inf" in nan
    inf = _err(write_csv(tmp_path / "inf.csv", splits, cell={(9, "q1"): "-inf"}))
    assert "data row 9 (line 10), column 'q1'" in inf
    text = _err(write_csv(tmp_path / "text.csv", splits, cell={(3, "q2"): "abc"}))
    assert "data row 3 (line 4), column 'q2'" in text and "'abc' is not a number" in text
    deg = _err(write_csv(tmp_path / "deg.csv", splits, cell={(4, "q3"): "120.5"}), limits=LIM3)
    assert "data row 4 (line 5), column 'q3'" in deg and "degrees" in deg and "radians" in deg
    bad_u = _err(write_csv(tmp_path / "u.csv", splits, cell={(6, "u1"): "0.5"}))
    assert "data row 6 (line 7), column 'u1'" in bad_u and "not 0 or 1" in bad_u
    empty = _err(write_csv(tmp_path / "split.csv", splits, cell={(12, "split"): " "}))
    assert "data row 12 (line 13), column 'split'" in empty and "empty split name" in empty
    short = tmp_path / "short.csv"
    short.write_text("\n".join(write_csv(tmp_path / "ok.csv", splits).read_text().splitlines()[:3]
                               + ["0.1,0.2,0.3,1,0,1,0.5,0.5,0.5"]) + "\n")
    assert "data row 3 (line 4), column 'split' (missing)" in _err(short)
    head_only = tmp_path / "head.csv"
    head_only.write_text(",".join(columns(3)) + "\n")
    assert "no data rows" in _err(head_only)
    wrong_n = _err(write_csv(tmp_path / "n.csv", splits), n_joints=4)
    assert "line 1 (header)" in wrong_n and "run to joint 3" in wrong_n and "expected 4" in wrong_n
    lim6 = make_limits([-90] * 6, [90] * 6)
    assert "expected 6 joints (n_joints or the limits)" in _err(write_csv(tmp_path / "n6.csv", splits), limits=lim6)
    gap = _err(write_csv(tmp_path / "gap.csv", splits, header=[c for c in columns(3) if c != "u2"]))
    assert "line 1 (header)" in gap and "missing column 'u2'" in gap


def test_coupling_limit_is_checked(tmp_path):
    splits = {"train": (np.array([[0.0, 0.5, 0.6]]), np.zeros((1, 3)), np.zeros((1, 3)))}
    lim = make_limits([-90, -45, -170], [90, 45, 170], (1, 2), -30, 30)
    msg = _err(write_csv(tmp_path / "c.csv", splits), limits=lim)
    assert "data row 1 (line 2), column 'q2+q3'" in msg and "coupling" in msg


def test_writer_refuses_what_the_reader_would(tmp_path):
    arm = read_recordings(write_csv(tmp_path / "in.csv", synthetic_rows()), limits=LIM3)
    s = arm.splits["valid"]
    with pytest.raises(ValueError, match="split 'valid' has no rows"):
        write_recordings(arm._replace(splits={**arm.splits, "valid": s._replace(mask=0 * s.mask)}), tmp_path / "o.csv")
    with pytest.raises(ValueError, match="split name ''"):
        write_recordings(arm._replace(splits={"": s}), tmp_path / "o.csv")
    with pytest.raises(ValueError, match="unknown recordings format '.txt'"):
        write_recordings(arm, tmp_path / "o.txt")
    assert not (tmp_path / "o.csv").exists()


def test_shared_mtm_converts_to_csv_and_back(tmp_path, data_dir):
    arm_dir = data_dir / "MTML_34863"
    if not arm_dir.is_dir():
        pytest.skip(f"{arm_dir} not found")
    arm = load_arm_dir(arm_dir)
    back = read_recordings(write_recordings(arm, tmp_path / "MTML_34863.csv"), limits=arm.limits)
    assert isinstance(back, ArmData) and back.name == "MTML_34863"
    assert list(back.splits) == list(arm.splits) and "uniform/N4" in back.splits
    for name, s in arm.splits.items():
        for a, b in zip(s, back.splits[name]):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
