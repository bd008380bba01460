"""The dVRK tool's session reader (pkd_jax.recordings.dvrk_session): synthetic sessions written
with scipy.io.savemat (values, order, limits, every bad input, checks, splits), then the shared
MTMR_28002 session."""
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from conftest import REPO
from pkd_jax.recordings import dvrk_session as D
from synthetic_session import POSES, RANGE, write_session

SESSION = Path(os.environ.get("PKD_DATA", REPO.parent / "shared" / "data" / "dfnn4gcc")).parent / "dvrk-gc"


def rewrite(path: Path, rel: str, **changes) -> Path:
    """Re-save one file with keys replaced (None deletes a key)."""
    d = {k: v for k, v in sio.loadmat(str(path / rel)).items() if not k.startswith("__")}
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    sio.savemat(str(path / rel), d)
    return path / rel


def one_line_error(exc, match: str, names: Path, path: Path):
    with pytest.raises(exc, match=match) as e:
        D.read_session(path)
    msg = str(e.value)
    assert "\n" not in msg and str(names) in msg, msg
    return msg


@pytest.fixture
def synthetic(tmp_path):
    return write_session(tmp_path)


def row_of(session, rel: str, pose: int) -> int:
    i = [f[0] for f in session.files].index(rel)
    return int(np.nonzero(session.sweep == i)[0][pose])


# ---------------------------------------------------------------- reading
def test_rows_are_the_readings_mean_with_the_swept_joints_mask_and_direction(synthetic):
    path, written = synthetic
    s = D.read_session(path)
    assert s.name == "MTMR_12345" and s.gc_json == path / "gc-MTMR-12345.json"
    assert s.samples.q.shape == s.samples.mask.shape == (12 * POSES, 6)
    assert all(np.asarray(a).dtype == np.float32 for a in s.samples) and s.spread.dtype == np.float64
    for i, (rel, j, u, theta, n, when) in enumerate(s.files):
        a, wj, wu, wt, _ = written[rel]
        assert (j, u, n, when) == (wj, wu, POSES, wt.isoformat())
        rows = s.sweep == i
        assert np.all(s.swept[rows] == j)
        np.testing.assert_allclose(s.samples.q[rows], a["current_position"][:6].mean(2).T, atol=1e-6)
        np.testing.assert_allclose(s.samples.tau[rows], a["desired_effort"][:6].mean(2).T, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(s.spread[rows], a["desired_effort"][:6].std(2, ddof=1).T, rtol=1e-12)
        np.testing.assert_allclose(s.commanded[rows], a["joint_trajectory"][:6].T)
        want = np.zeros((POSES, 6))
        want[2:POSES - 1, j] = 1                   # the tool's choice: poses 1, 2 and the last masked
        np.testing.assert_array_equal(s.samples.mask[rows], want)
        np.testing.assert_array_equal(s.dropped[rows], [True, True, False, True])
        np.testing.assert_array_equal(s.samples.u[rows][:, j], u)
        np.testing.assert_array_equal(np.delete(s.samples.u[rows], j, 1), 1.0)
    assert s.seconds_per_pose == pytest.approx(POSES * 11 / (12 * POSES))
    assert s.layout == "matlab" and s.order == "time: 12 from file name" and s.notes == ()
    every = D.read_session(path, drop_ends=False)
    assert not every.dropped.any() and np.asarray(every.samples.mask).sum() == 12 * POSES
    np.testing.assert_array_equal(np.asarray(every.samples.mask)[~s.dropped], np.asarray(s.samples.mask)[~s.dropped])


@pytest.mark.parametrize("n, want", [(1, [1]), (2, [1, 1]), (3, [1, 1, 1]), (4, [1, 1, 0, 1]),
                                     (6, [1, 1, 0, 0, 0, 1])])
def test_end_poses_are_the_first_two_and_the_last(n, want):
    np.testing.assert_array_equal(D.end_poses(n), np.array(want, bool))


def test_read_sweeps_gives_each_file_as_written_in_time_order(synthetic):
    path, written = synthetic
    info, sweeps, layout = D.read_sweeps(path)
    assert layout == "matlab" and info["ARM_NAME"] == "MTMR" and info["SN"] == "12345"
    assert info["reader"] == {"layout": "matlab", "plan": D.INFO_NAME, "order": "time: 12 from file name",
                              "time_sources": {"file name": 12}}
    assert [s.time for s in sweeps] == sorted(w[3] for w in written.values())
    for s in sweeps:
        a, j, u, t, _ = written[s.file]
        assert (s.joint, s.direction, s.time) == (j, u, t) and s.theta == float(a["Theta"][0, 0])
        np.testing.assert_array_equal(s.commanded, a["joint_trajectory"].T)
        np.testing.assert_array_equal(s.position, a["current_position"].transpose(1, 0, 2))
        np.testing.assert_array_equal(s.effort, a["desired_effort"].transpose(1, 0, 2))
        assert s.commanded.dtype == s.position.dtype == s.effort.dtype == np.float64
        assert s.position.shape == (POSES, 7, 3) and s.position.flags.c_contiguous


def test_files_are_in_collection_time_order_not_folder_order(synthetic):
    path, written = synthetic
    s = D.read_session(path)
    times = [f[5] for f in s.files]
    assert times == sorted(times) and sorted(f[0] for f in s.files) == sorted(written)
    assert [f[1] for f in s.files] == [5, 5, 4, 4, 3, 3, 2, 2, 1, 1, 0, 0]   # joint 6 was swept first
    assert [f[2] for f in s.files][:2] == [0, 1]
    assert np.all(np.diff(s.sweep) >= 0)


@pytest.mark.parametrize("arm", ["MTMR", "MTML"])
def test_limits_are_the_plans_swept_ranges_in_radians_picked_by_arm(tmp_path, arm):
    s = D.read_session(write_session(tmp_path, arm)[0])
    lo = [RANGE[j][0][arm] if isinstance(RANGE[j][0], dict) else RANGE[j][0] for j in range(1, 7)]
    hi = [RANGE[j][1][arm] if isinstance(RANGE[j][1], dict) else RANGE[j][1] for j in range(1, 7)]
    np.testing.assert_allclose(s.limits.lower, np.radians(lo))
    np.testing.assert_allclose(s.limits.upper, np.radians(hi))
    assert s.limits.coupling == (1, 2)
    assert (s.limits.coupling_lower, s.limits.coupling_upper) == pytest.approx(np.radians([-11, 41]))
    assert s.name == f"{arm}_12345"


# ---------------------------------------------------------------- bad input
def test_missing_folder_info_and_joint_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="recording folder not found"):
        D.read_session(tmp_path / "nowhere")
    path, _ = write_session(tmp_path)
    (path / D.INFO_NAME).rename(path / "moved.json")
    one_line_error(FileNotFoundError, "not found", path / D.INFO_NAME, path)
    (path / "moved.json").rename(path / D.INFO_NAME)
    (path / "Train_Joint4").rename(path / "elsewhere")
    one_line_error(FileNotFoundError, "joint 4's sweeps not found", path / "Train_Joint4", path)


def test_an_empty_direction_folder(synthetic):
    path, written = synthetic
    for rel in [r for r in written if r.startswith("Train_Joint2/data_neg/")]:
        (path / rel).unlink()
    one_line_error(ValueError, "no .mat files", path / "Train_Joint2" / "data_neg", path)


@pytest.mark.parametrize("arm, match", [("PSM1", "unknown arm name"), ("mtmr", "unknown arm name")])
def test_an_unknown_arm_name(synthetic, arm, match):
    path, _ = synthetic
    info = json.loads((path / D.INFO_NAME).read_text())
    info["ARM_NAME"] = arm
    (path / D.INFO_NAME).write_text(json.dumps(info))
    one_line_error(ValueError, match, path / D.INFO_NAME, path)


def test_a_plan_without_the_arms_entry_of_a_per_arm_range(synthetic):
    path, _ = synthetic
    info = json.loads((path / D.INFO_NAME).read_text())
    info["data_collection"]["joint4"]["train_angle_min"] = {"MTML": -190}
    (path / D.INFO_NAME).write_text(json.dumps(info))
    one_line_error(ValueError, r"joint4\.train_angle_min.*not for MTMR", path / D.INFO_NAME, path)


def _bad_files(path: Path, rel: str) -> dict:
    """name -> (change to make to file ``rel``, match)."""
    d = sio.loadmat(str(path / rel))
    cp, jt = d["current_position"], d["joint_trajectory"]
    nan = cp.copy()
    nan[2, 1, 0] = np.nan
    inf = d["desired_effort"].copy()
    inf[0, 0, 2] = np.inf
    return {
        "unreadable": (lambda: (path / rel).write_bytes(b"MATLAB 5.0 MAT-file, not really"), "cannot be read"),
        "missing key": (lambda: rewrite(path, rel, desired_effort=None), "missing key 'desired_effort'"),
        "poses differ": (lambda: rewrite(path, rel, current_position=cp[:, :-1]),
                         r"'current_position' must be \(7, 4, R\)"),
        "2-d readings": (lambda: rewrite(path, rel, desired_effort=d["desired_effort"][:, :, 0]),
                         "'desired_effort' must be"),
        "6 joints": (lambda: rewrite(path, rel, joint_trajectory=jt[:6]), r"'joint_trajectory' must be \(7, N\)"),
        "nan": (lambda: rewrite(path, rel, current_position=nan), "'current_position' holds 1 NaN or inf"),
        "inf": (lambda: rewrite(path, rel, desired_effort=inf), "'desired_effort' holds 1 NaN or inf"),
        "theta": (lambda: rewrite(path, rel, Theta=np.array([[5.0]])), "the file name says 0"),
        "reversed": (lambda: rewrite(path, rel, joint_trajectory=jt[:, ::-1]), "must increase"),
        "held moves": (lambda: rewrite(path, rel, joint_trajectory=jt + np.eye(7)[:, [5]] * np.arange(POSES) * 0.01),
                       r"held joints \[6\] change"),
        "theta joint": (lambda: rewrite(path, rel, joint_trajectory=jt + np.eye(7)[:, [1]] * 0.2),
                        r"joint 2 \(Theta_Joint_No of dataCollection_info.json\) is commanded to 11.46 deg"),
    }


@pytest.mark.parametrize("case", ["unreadable", "missing key", "poses differ", "2-d readings", "6 joints", "nan",
                                  "inf", "theta", "reversed", "held moves", "theta joint"])
def test_a_bad_sweep_file_is_a_one_line_error_naming_it(synthetic, case):
    path, written = synthetic
    rel = next(r for r in written if r.startswith("Train_Joint3/data_pos/"))   # theta 0, joint 2 held at 0
    change, match = _bad_files(path, rel)[case]
    change()
    one_line_error(ValueError, match, path / rel, path)


def test_a_file_name_without_a_timestamp_reads_its_current_date_time_else_orders_by_name(synthetic):
    path, written = synthetic
    rel = next(r for r in written if r.startswith("Train_Joint5/data_neg/"))
    t = written[rel][3]
    bare = "Train_Joint5/data_neg/theta0-February-12-2019.mat"
    (path / rel).rename(path / bare)
    s = D.read_session(path)                                  # no time stamp anywhere in that file
    assert s.order.startswith("file names: no time stamp in 1 of 12 files (e.g. " + bare)
    assert [f[0] for f in s.files] == sorted(f[0] for f in s.files) and np.isnan(s.seconds_per_pose)
    assert s.files[[f[0] for f in s.files].index(bare)][5] is None and len(s.notes) == 1
    rewrite(path, bare, current_date_time=np.array([t.strftime("%B-%d-%Y-%H:%M:%S")]))
    s = D.read_session(path)
    assert s.order == "time: 1 from current_date_time, 11 from file name" and s.notes == ()
    assert s.files[[f[0] for f in s.files].index(bare)][5] == t.isoformat()
    assert [f[5] for f in s.files] == sorted(f[5] for f in s.files)


# ---------------------------------------------------------------- checks
def test_a_clean_session_has_no_flags(synthetic):
    r = D.check_session(D.read_session(synthetic[0]))
    assert r.flags == () and "no implausible rows" in r.summary_line()
    assert np.all(r.tracking_deg < 0.1) and r.max_drift_deg < 0.1


def test_planted_tracking_unsteady_and_drift_are_flagged_and_exactly_they_are_masked(synthetic):
    path, written = synthetic
    a = {rel: written[rel][0] for rel in written}
    r_track = next(r for r in written if r.startswith("Train_Joint2/data_pos/"))
    r_noisy = next(r for r in written if r.startswith("Train_Joint5/data_neg/"))
    r_drift = next(r for r in written if r.startswith("Train_Joint1/data_neg/"))
    cp = a[r_track]["current_position"].copy()
    cp[1, 2] += np.radians(6.0)                    # joint 2 stops 6 deg off its command at pose 2
    rewrite(path, r_track, current_position=cp)
    de = a[r_noisy]["desired_effort"].copy()
    de[4, 1] += np.array([-0.1, 0.0, 0.1])         # joint 5's readings swing 0.1 N m at pose 1
    rewrite(path, r_noisy, desired_effort=de)
    cp = a[r_drift]["current_position"].copy()
    cp[3, 3] += np.radians(7.0)                    # held joint 4 sags 7 deg at pose 3
    rewrite(path, r_drift, current_position=cp)

    s = D.read_session(path, drop_ends=False)      # every pose: the flags at poses 1 and 3 are in the mask
    rep = D.check_session(s)
    want = {(row_of(s, r_track, 2), 1, "tracking"), (row_of(s, r_noisy, 1), 4, "unsteady"),
            (row_of(s, r_drift, 3), 0, "drift")}
    assert {(f.row, f.joint, f.check) for f in rep.flags} == want
    assert "held joint 4" in next(f.detail for f in rep.flags if f.check == "drift")
    assert rep.summary_line().startswith("WARNING session MTMR_12345: 3/48 rows flagged")
    clean = D.exclude_flagged(s, rep)
    assert clean.mask.shape == s.samples.mask.shape
    gone = np.argwhere(np.asarray(s.samples.mask) != np.asarray(clean.mask))
    assert {tuple(x) for x in gone.tolist()} == {(r, j) for r, j, _ in want}
    np.testing.assert_array_equal(clean.tau, s.samples.tau)


def test_check_session_rejects_a_swept_joint_moving_against_its_folder(synthetic):
    s = D.read_session(synthetic[0])
    cmd = s.commanded.copy()
    rows = np.nonzero(s.sweep == 3)[0]
    cmd[rows, s.files[3][1]] = cmd[rows[::-1], s.files[3][1]]
    with pytest.raises(ValueError, match=re.escape(s.files[3][0]) + ".*must (increase|decrease)"):
        D.check_session(s._replace(commanded=cmd))


def test_exclude_flagged_refuses_another_sessions_report(tmp_path, synthetic):
    s = D.read_session(synthetic[0])
    (tmp_path / "other").mkdir()
    other = D.read_session(write_session(tmp_path / "other", "MTML")[0])
    with pytest.raises(ValueError, match="does not match"):
        D.exclude_flagged(s, D.check_session(other))


# ---------------------------------------------------------------- splits
def test_splits_hold_out_whole_sweeps_by_the_documented_rule(tmp_path):
    path, written = write_session(tmp_path, per_direction=6)
    s = D.read_session(path)
    n = len(s.swept)
    ids = s.samples._replace(q=np.repeat(np.arange(n, dtype=np.float32)[:, None], 6, 1))
    sp = D.session_splits(s, samples=ids)
    assert set(sp) == {"session/train", "session/valid", "session/select"}
    rows = {k: np.asarray(v.q[:, 0]).astype(int) for k, v in sp.items()}
    allrows = np.concatenate(list(rows.values()))
    assert len(allrows) == n and set(allrows.tolist()) == set(range(n))            # disjoint, union = all
    for k, v in sp.items():
        np.testing.assert_array_equal(v.mask, np.asarray(s.samples.mask)[rows[k]])
        np.testing.assert_array_equal(v.tau, np.asarray(s.samples.tau)[rows[k]])
        files = {s.files[i][0] for i in s.sweep[rows[k]]}
        assert len(rows[k]) == POSES * len(files)                                   # whole sweeps only
        # the k-th file (time order) of each (joint, direction), as written
        want = {rel for rel, (*_, kth) in written.items()
                if {"session/valid": kth == 2, "session/select": kth == 4}.get(k, kth in (0, 1, 3, 5))}
        assert files == want
        assert np.all(np.asarray(v.mask).sum(0) > 0)                               # every joint present
    sizes = [len(rows[k]) for k in ("session/train", "session/valid", "session/select")]
    assert sizes == [48 * POSES, 12 * POSES, 12 * POSES]
    with pytest.raises(ValueError, match="every must be an integer >= 5"):
        D.session_splits(s, every=4)


# ---------------------------------------------------------------- the shared session
def test_the_shared_mtmr_28002_session():
    folder = SESSION / "MTMR_28002" / "February-12-2019-20_25_04"
    if not folder.is_dir():
        pytest.skip(f"dVRK tool session not found at {folder}")
    s = D.read_session(folder)
    assert s.name == "MTMR_28002" and s.info["ARM_NAME"] == "MTMR" and s.gc_json.name == "gc-MTMR-28002.json"
    assert len(s.files) == 122 and len(s.swept) == 6718 == sum(f[4] for f in s.files)
    assert 0.90 <= s.seconds_per_pose <= 0.96
    assert np.degrees(s.limits.lower[0]) == pytest.approx(-63) and np.degrees(s.limits.upper[3]) == pytest.approx(190)
    rep = D.check_session(s)
    assert rep.flagged().any(1).sum() <= 0.01 * len(s.swept), rep.summary_line()
    for name, part in D.session_splits(s).items():
        per_joint = np.asarray(part.mask).sum(0)
        assert np.all(per_joint > 0), (name, per_joint)
