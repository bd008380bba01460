"""Data-quality checks (pkd_jax.recordings.quality): synthetic detection / error paths, then the shared arms."""
import itertools
import json
import warnings

import numpy as np
import pytest
import scipy.io as sio

from pkd_jax.core.types import Samples
from pkd_jax.recordings import quality as Q
from pkd_jax.recordings.dfnn4gcc import load_arm_dir, read_mat
from pkd_jax.studies.real_arm import dirty_data
from pkd_jax.studies.real_arm.dirty_data import BLOCK, SPIKE_ROWS, TRAIN


# ---------------------------------------------------------------- synthetic data
def scan(levels: int = 4, seed: int = 0) -> Samples:
    """A DFNN4GCC-like grid scan (joint 6 fastest) over joints 3-6, u = sign of the last motion."""
    grid = np.radians(np.linspace(-40, 40, levels))
    rows = np.array(list(itertools.product(grid, repeat=4)))          # (levels^4, 4)
    q = np.concatenate([np.full((len(rows), 2), 0.1), rows], 1)
    q += np.random.default_rng(seed).normal(0, np.radians(0.05), q.shape)   # tracking error
    dq = np.diff(q, axis=0, prepend=q[:1] - 1e-3)
    u = np.zeros_like(q)
    for i in range(len(q)):
        moved = np.abs(dq[i]) > np.radians(1.0)
        u[i] = np.where(moved, dq[i] > 0, u[i - 1] if i else 1)
    tau = 0.02 * np.sin(q + np.arange(6)) + 0.01 * np.cos(np.roll(q, 1, 1))
    tau += np.random.default_rng(seed + 1).normal(0, 1e-3, tau.shape)
    f = np.float32
    return Samples(q.astype(f), u.astype(f), tau.astype(f), np.ones(len(q), f))


def merged(flags):
    """{(split, joint, reason): rows} with the rows of several flags of one key united."""
    out = {}
    for f in flags:
        k = (f.split, f.joint, f.reason)
        out[k] = tuple(sorted(set(out.get(k, ())) | set(f.rows)))
    return out


def with_tau(s, j, rows, values):
    t = np.array(s.tau)
    t[rows, j] = values
    return s._replace(tau=t)


def test_clean_scan_flags_nothing():
    s = scan()
    assert Q.check_split(s, "syn", safe_limits=np.full(6, 0.05)) == []


def test_spike_is_an_outlier_and_far_outside_the_limits():
    s = scan()
    rows = [5, 77, 130]
    d = with_tau(s, 4, rows, [59.5, 59.6, 59.7])            # distinct values: not stuck
    got = merged(Q.check_split(d, "syn", safe_limits=np.full(6, 0.05)))
    assert got == {("syn", 5, "outlier"): (5, 77, 130), ("syn", 5, "torque_limit"): (5, 77, 130)}
    f = [f for f in Q.check_split(d, "syn") if f.reason == "outlier"][0]
    assert f.values == pytest.approx((59.5, 59.6, 59.7)) and f.files == ()
    assert "robust z > 8.0" in f.detail


def test_torque_limit_factor_boundary_and_zero_limit():
    s = scan()
    lim = np.array([0.05, 0.05, 0.05, 0.05, 0.0, 0.05])     # joint 5: limit 0 means no limit
    d = with_tau(s, 0, [10, 11], [2.4 * 0.05, -2.6 * 0.05])
    d = with_tau(d, 4, [12], [1.0])
    flags = [f for f in Q.check_split(d, "syn", safe_limits=lim) if f.reason == "torque_limit"]
    assert [(f.joint, f.rows) for f in flags] == [(1, (11,))]
    with pytest.raises(ValueError, match="3 safe torque limits for 6 joints"):
        Q.check_split(s, "syn", safe_limits=np.ones(3))


def test_safe_limits_from_gc():
    gc = {"safe_upper_torque_limit": [0.06, 0.7, 0.6, 0.1, 0.04, 0.03, 0],
          "safe_lower_torque_limit": [-0.07, 0.3, 0.1, -0.15, -0.03, -0.035, 0]}
    np.testing.assert_allclose(Q.safe_limits_from_gc(gc), [0.07, 0.7, 0.6, 0.15, 0.04, 0.035])
    assert Q.safe_limits_from_gc(None) is None and Q.safe_limits_from_gc({"db_vel_vec": [1]}) is None
    with pytest.raises(ValueError, match="need >= 6 entries, have 3 and 7"):
        Q.safe_limits_from_gc({**gc, "safe_lower_torque_limit": [0, 0, 0]})


def test_stuck_value_while_the_joint_moves():
    s = scan()
    moving = list(range(0, 256, 3))[:20]                     # joint 6 takes all its positions
    d = with_tau(s, 5, moving, 0.013)
    assert merged(Q.check_split(d, "syn")) == {("syn", 6, "stuck"): tuple(moving)}
    f = Q.check_split(d, "syn")[0]
    assert f.values == pytest.approx((0.013,) * 20) and "20 rows read 0.013 N m" in f.detail


def test_repeated_value_of_a_standing_joint_is_legitimate():
    s = scan()
    # joint 3 stands still over rows 0..63 (the slowest grid joint): its effort may repeat
    assert Q.check_split(with_tau(s, 2, np.arange(64), 0.0131), "syn") == []
    # fewer than STUCK_MIN_ROWS equal values of a moving joint are not a stuck reading
    few = list(range(0, 256, 3))[:Q.STUCK_MIN_ROWS - 1]
    assert Q.check_split(with_tau(s, 5, few, 0.013), "syn") == []
    # values 2 float32 ulps apart count as equal, 1e-5 apart do not
    rows = list(range(0, 256, 3))[:20]
    v = np.float32(0.013) + np.float32(0.013) * 2.0 ** -23 * (np.arange(20) % 2)
    assert merged(Q.check_split(with_tau(s, 5, rows, v), "syn")) == {("syn", 6, "stuck"): tuple(rows)}
    assert Q.check_split(with_tau(s, 5, rows, 0.013 + 1e-5 * np.arange(20)), "syn") == []


def test_direction_contradicting_the_motion():
    s = scan()
    u = np.array(s.u)
    q = np.asarray(s.q)
    moved6 = np.nonzero(np.abs(np.diff(q[:, 5])) > np.radians(1))[0] + 1
    rows = moved6[[3, 40, 100]]
    u[rows, 5] = 1 - u[rows, 5]
    u[17, 2] = 1 - u[17, 2]            # joint 3 did not move into row 17: cannot be seen
    flags = Q.check_split(s._replace(u=u), "syn")
    assert merged(flags) == {("syn", 6, "direction"): tuple(sorted(rows))}
    assert flags[0].values == tuple(float(x) for x in u[sorted(rows), 5])


def test_direction_skipped_when_row_order_is_not_motion_order():
    s = scan()
    u = np.random.default_rng(7).integers(0, 2, s.u.shape).astype(np.float32)
    flags, notes = Q._check(s._replace(u=u), "syn")
    assert flags == [] and len(notes) == 2
    assert notes[1].startswith("syn: direction check skipped: row order is not motion order")
    assert notes[0] == "syn: torque_limit check skipped: no safe torque limits (no dVRK json)"


def test_masked_rows_are_ignored_and_files_named():
    s = scan()
    d = with_tau(s, 4, [5, 200], [59.5, 60.0])
    d = d._replace(mask=np.where(np.arange(256) == 5, 0.0, 1.0).astype(np.float32))
    files = (("a.mat", 128), ("b.mat", 128))
    flags = Q.check_split(d, "syn", files)
    assert [(f.reason, f.rows, f.files) for f in flags] == [("outlier", (200,), ("b.mat",))]
    with pytest.raises(ValueError, match="files hold 250 rows, the split 256"):
        Q.check_split(d, "syn", (("a.mat", 250),))
    with pytest.raises(ValueError, match=r"files must be \(path, rows\) pairs .* got 'a.mat'"):
        Q.check_split(d, "syn", ("a.mat",))


def test_direction_pairs_stay_inside_one_file():
    s = scan()
    u = np.array(s.u)
    # row 128 starts a second file, recorded separately: its u is not judged against row 127
    # (joint 4 moves -80 deg from row 127 to 128 in the scan; u says positive)
    u[128, 3] = 1 - u[128, 3]
    d = s._replace(u=u)
    assert Q.check_split(d, "syn", (("a.mat", 128), ("b.mat", 128))) == []
    assert merged(Q.check_split(d, "syn"))[("syn", 4, "direction")] == (128,)


def test_exclude_masks_flagged_rows_without_deleting():
    s = scan()
    d = with_tau(s, 4, [5, 77], [59.5, 59.6])
    flags = Q.check_split(d, "train")
    e = Q.exclude(d, flags)
    assert e.q.shape == d.q.shape and e.tau.shape == d.tau.shape
    np.testing.assert_array_equal(np.nonzero(np.asarray(e.mask) == 0)[0], [5, 77])
    np.testing.assert_array_equal(e.tau, d.tau)
    assert Q.check_split(e, "train") == []                     # masked rows are not re-flagged
    np.testing.assert_array_equal(np.nonzero(Q.flagged_mask(flags, 256))[0], [5, 77])
    bad = Q.Flag("train", (), 1, "outlier", (300,), (1.0,))
    with pytest.raises(ValueError, match="names row 300, the split has 256 rows"):
        Q.flagged_mask([bad], 256)
    other = Q.Flag("test", (), 1, "outlier", (3,), (1.0,))
    with pytest.raises(ValueError, match=r"flags of several splits \['test', 'train'\]"):
        Q.exclude(d, [*flags, other])
    np.testing.assert_array_equal(np.nonzero(np.asarray(Q.exclude(d, [*flags, other], "test").mask) == 0)[0], [3])


def test_outlier_check_needs_enough_rows():
    s = scan()
    small = Samples(*(np.asarray(a)[:Q.OUTLIER_MIN_ROWS - 1] for a in s))
    small = with_tau(small, 0, [2], 59.5)
    flags, notes = Q._check(small, "tiny")
    assert flags == [] and "tiny: outlier check skipped: 7 rows < 8" in notes


# ------------------------------------------------- synthetic arm folder (loader + report)
def write_arm(root, s: Samples, gc=None):
    """A minimal DFNN4GCC arm folder: the training split from ``s``, a random/N40 from its head."""
    real = root / "real"
    q, u, tau = (np.asarray(a, np.float64) for a in s[:3])
    x = np.concatenate([np.sin(q), np.cos(q), u], 1)
    for rel, sl in ((TRAIN[5:], slice(None)), ("random/N40/D6_SinCosInput/data/D6_SinCosInput.mat", slice(0, 40))):
        (real / rel).parent.mkdir(parents=True, exist_ok=True)
        sio.savemat(str(real / rel), {"input_mat": x[sl], "output_mat": tau[sl]})
    cfg = {"joint_pos_lower_limit": [-45] * 6, "joint_pos_upper_limit": [45] * 6}
    (real / "dataCollection_config_customized.json").write_text(json.dumps(cfg))
    if gc is not None:
        (real / "gc-MTML-00000.json").write_text(json.dumps({"GC_controller": gc}))
    return root


GC = {"safe_upper_torque_limit": [0.05] * 7, "safe_lower_torque_limit": [-0.05] * 7}


def test_check_arm_on_a_synthetic_folder_names_files_and_keeps_test_rows(tmp_path):
    s = with_tau(scan(), 4, [5, 30], [59.5, 59.6])           # row 5 and 30 also sit in random/N40
    arm = load_arm_dir(write_arm(tmp_path / "MTML_00000", s, GC))
    before = {k: np.array(v.tau) for k, v in arm.splits.items()}
    rep = Q.check_arm(arm)
    for k, v in arm.splits.items():                          # nothing is edited
        np.testing.assert_array_equal(v.tau, before[k])
    assert merged(rep.flags) == {("uniform/N4", 5, "outlier"): (5, 30), ("uniform/N4", 5, "torque_limit"): (5, 30),
                                 ("random/N40", 5, "outlier"): (5, 30), ("random/N40", 5, "torque_limit"): (5, 30)}
    f = [f for f in rep.flags if f.split == "random/N40"][0]
    assert f.files == (str(tmp_path / "MTML_00000" / "real/random/N40/D6_SinCosInput/data/D6_SinCosInput.mat"),)
    keep = rep.keep_mask("random/N40")
    assert keep.shape == (40,) and np.nonzero(~keep)[0].tolist() == [5, 30]
    j = json.loads(json.dumps(rep.to_json()))
    assert j["splits"]["random/N40"]["flagged_rows"] == 2
    assert j["splits"]["uniform/N4"]["joints"]["5"]["outlier"]["rows"] == [5, 30]
    assert j["splits"]["uniform/N4"]["joints"]["5"]["torque_limit"]["count"] == 2
    assert j["thresholds"]["TORQUE_LIMIT_FACTOR"] == Q.TORQUE_LIMIT_FACTOR and j["notes"] == []
    assert rep.summary_line() == ("WARNING data quality MTML_00000: uniform/N4: 2/256 rows (j5 torque_limit 2, "
                                  "j5 outlier 2); random/N40: 2/40 rows (j5 torque_limit 2, j5 outlier 2)")
    with pytest.raises(KeyError, match="no split 'random/N400'"):
        rep.keep_mask("random/N400")


def test_nan_rows_still_rejected_by_the_loader(tmp_path):
    root = write_arm(tmp_path / "MTML_00000", scan())
    p = root / TRAIN
    d = sio.loadmat(str(p))
    d["output_mat"][9, 3] = np.nan
    sio.savemat(str(p), {"input_mat": d["input_mat"], "output_mat": d["output_mat"]})
    with pytest.raises(ValueError, match=r"1 rows contain NaN or inf \(first: row 9\)"):
        read_mat(p, np.radians([-45.0] * 6))


# ---------------------------------------------------------------- the shared arms
def load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")        # MTMR_28002: limits read off the data
        return load_arm_dir(path)


@pytest.mark.parametrize("name", ["MTML_34863", "MTML_41878"])
def test_clean_mtml_arms_flag_nothing(data_dir, name):
    rep = Q.check_arm(load(data_dir / name))
    assert rep.flags == () and rep.notes == ()
    assert rep.summary_line() == f"data quality {name}: no implausible rows in 4 splits (8792 rows)"


def test_clean_mtmr_flags_nothing_once_joint_5_unwraps_into_its_range(data_dir):
    arm = load(data_dir / "MTMR_28002")
    rep = Q.check_arm(arm)
    assert rep.flags == ()
    assert [n.split(":")[0] for n in rep.notes] == ["uniform/N4", "uniform/N4", "random/N10", "random/N319"]
    assert "row order is not motion order" in rep.notes[1]
    # rows 93 and 236 hold q5 = 175.7 and 175.1 deg (sin/cos); unwrapping joint 5 from -180 deg
    # put them at -184.3 / -184.9 deg and the direction check flagged the moves into and out of
    # them (rows 93, 94, 236, 237); pkd_jax.recordings.dfnn4gcc now unwraps joint 5 from -90 deg
    s = arm.splits["random/N319"]
    np.testing.assert_allclose(np.degrees(np.asarray(s.q)[[93, 236], 4]), [175.74, 175.06], atol=0.01)


def copy_arm(data_dir, tmp_path, name="MTML_34863"):
    return dirty_data.copy_arm(data_dir / name, tmp_path / name)


def corrupt(arm, spike=False, stuck=False):
    dirty_data.corrupt(arm, spike, stuck)   # joint 5: 59.5 N m in SPIKE_ROWS; joint 4: 0.53 N m in BLOCK


@pytest.mark.parametrize("spike,stuck", [(True, False), (False, True), (True, True)])
def test_corrupted_copy_flags_exactly_the_corrupted_rows(data_dir, tmp_path, spike, stuck):
    arm_dir = copy_arm(data_dir, tmp_path)
    corrupt(arm_dir, spike, stuck)
    arm = load(arm_dir)
    rep = Q.check_arm(arm)
    want = {}
    if spike:   # one value in 32 rows at 4 joint-5 positions: also a stuck reading
        want.update({("uniform/N4", 5, r): SPIKE_ROWS for r in ("torque_limit", "outlier", "stuck")})
    if stuck:   # 0.53 N m is 5.1 robust sigmas from joint 4's median: no outlier, by design
        want.update({("uniform/N4", 4, r): BLOCK for r in ("torque_limit", "stuck")})
    assert merged(rep.flags) == want
    assert all(f.files == (str(arm_dir / TRAIN),) for f in rep.flags)
    n_bad = len(set(SPIKE_ROWS * spike) | set(BLOCK * stuck))
    assert int(rep.flagged("uniform/N4").sum()) == n_bad
    assert rep.summary_line().startswith(f"WARNING data quality MTML_34863: uniform/N4: {n_bad}/8192 rows")
    # excluding the flagged rows leaves a split that passes every check
    clean = Q.exclude(arm.splits["uniform/N4"], rep.flags, "uniform/N4")
    assert clean.mask.shape == (8192,) and int(np.asarray(clean.mask).sum()) == 8192 - n_bad
    lim = Q.safe_limits_from_gc(arm.gc_controller)
    assert Q.check_split(clean, "uniform/N4", arm.split_files["uniform/N4"], lim) == []


def test_corrupted_mtmr_copy_without_json(data_dir, tmp_path):
    arm_dir = copy_arm(data_dir, tmp_path, "MTMR_28002")
    neg = arm_dir / "real/uniform/N4/D6_SinCosInput/dual/data/D6N4_neg_sincosinput.mat"
    d = sio.loadmat(str(neg))
    y = d["output_mat"].copy()
    y[[10, 500, 3000], 5] = [59.5, 59.6, 59.7]      # joint 6 of the second file (rows 4096+)
    sio.savemat(str(neg), {"input_mat": d["input_mat"], "output_mat": y})
    rep = Q.check_arm(load(arm_dir))
    got = merged(rep.flags)
    assert got.pop(("uniform/N4", 6, "outlier")) == (4106, 4596, 7096)
    assert got == {}
    assert [f.files for f in rep.flags if f.split == "uniform/N4"] == [(str(neg),)]
