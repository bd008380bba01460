"""The dVRK tool's recording folders as the tool wrote them (pkd_jax.recordings.dvrk_tool): every
naming of its sweep files, the ROS 2 layout (the MATLAB folder rewritten in it reads to the same
rows bit for bit), the choice of the tool's json, bad input, and the direction gap by pose."""
import json
import re
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from conftest import cli_error
from pkd_jax.recordings import dvrk_session as D
from pkd_jax.recordings.dvrk_tool import gap as G
from pkd_jax.recordings.dvrk_tool.names import parse_name, parse_time
from pkd_jax.recordings.dvrk_tool.sweeps import Sweep
from pkd_jax.recordings.dvrk_tool.tool_json import choose_tool_json
from synthetic_session import as_ros2, savez_at, write_session

SHARED = Path("dvrk-gc") / "MTMR_28002" / "February-12-2019-20_25_04"   # under the shared data's folder


def same_rows(a: D.DvrkSession, b: D.DvrkSession) -> None:
    """Bit for bit the same rows, masks, spreads, commands, sweeps and file order (names aside)."""
    for x, y in zip(a.samples, b.samples):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for k in ("spread", "commanded", "swept", "sweep", "dropped"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert [f[1:5] for f in a.files] == [f[1:5] for f in b.files]
    assert all(np.array_equal(p, q) for p, q in zip(a.limits, b.limits))


# ---------------------------------------------------------------- names
T = datetime(2018, 11, 4, 14, 15, 1)


@pytest.mark.parametrize("name, theta, when", [
    ("theta0-November-04-2018-14-15-01.mat", 0.0, T),          # collect_mtm_one_joint.m: datestr with dashes
    ("theta-10-November-04-2018-14-15-01MTML.mat", -10.0, T),  # the arm appended
    ("theta5-November-4-2018-14_15_01.mat", 5.0, T),           # a copy with underscores
    ("theta20-Nov-04-2018-14-15-01.mat", 20.0, T),             # a month of three letters
    ("theta0-2018-11-04_14-15-01.mat", 0.0, T),                # year first
    ("theta0-000.npz", 0.0, None),                             # collect_data.py: no time
    ("sweep-3.mat", None, None),                               # nothing of the tool's
    ("theta0-Febtober-12-2019-20_25_04.mat", 0.0, None),       # no such month
    ("theta0-February-30-2019-20_25_04.mat", 0.0, None),       # no such day
])
def test_parse_name(name, theta, when):
    assert parse_name(name) == (theta, when)


def test_parse_time_of_current_date_time():
    assert parse_time("February-12-2019-21:11:44") == datetime(2019, 2, 12, 21, 11, 44)
    assert parse_time("theta0-000") is None


def rename_all(path: Path, written: dict, fmt) -> dict:
    """Rename every file of a synthetic session to fmt(theta, time); old -> new relative path."""
    out = {}
    for rel, (a, *_rest) in written.items():
        t = _rest[2]
        new = (Path(rel).parent / fmt(float(a["Theta"][0, 0]), t)).as_posix()
        (path / rel).rename(path / new)
        out[rel] = new
    return out


@pytest.mark.parametrize("fmt", [
    lambda th, t: f"theta{th:g}-{t:%B-%d-%Y-%H-%M-%S}.mat",
    lambda th, t: f"theta{th:g}-{t:%B-%d-%Y-%H-%M-%S}MTMR.mat",
    lambda th, t: f"theta{th:g}-{t:%b-%d-%Y-%H_%M_%S}.mat",
], ids=["datestr", "arm appended", "abbreviated month"])
def test_every_naming_of_the_tool_reads_to_the_same_rows(tmp_path, fmt):
    (tmp_path / "a").mkdir()
    a = D.read_session(write_session(tmp_path / "a")[0])
    (tmp_path / "b").mkdir()
    path, written = write_session(tmp_path / "b")
    rename_all(path, written, fmt)
    b = D.read_session(path)
    same_rows(a, b)
    assert b.order == "time: 12 from file name"


def test_names_without_time_read_current_date_time_and_without_theta_the_files_theta(tmp_path):
    (tmp_path / "a").mkdir()
    a = D.read_session(write_session(tmp_path / "a")[0])
    (tmp_path / "b").mkdir()
    path, written = write_session(tmp_path / "b")
    counts: dict = {}
    for rel, (arr, j, u, t, k) in written.items():
        folder = Path(rel).parent
        i = counts[folder] = counts.get(folder, -1) + 1
        new = folder / f"sweep{i}.mat"
        d = {**arr, "current_date_time": np.array([t.strftime("%B-%d-%Y-%H:%M:%S")])}
        (path / rel).unlink()
        sio.savemat(str(path / new), d)
    b = D.read_session(path)
    same_rows(a, b)
    assert b.order == "time: 12 from current_date_time"
    assert [f[3] for f in a.files] == [f[3] for f in b.files]      # theta from the file's Theta


def test_npz_without_any_time_text_is_ordered_by_its_entries_time_else_by_path(tmp_path):
    (tmp_path / "a").mkdir()
    a = D.read_session(write_session(tmp_path / "a")[0])
    out = as_ros2(a.path, tmp_path / "ros2")[0]
    b = D.read_session(out)
    same_rows(a, b)
    assert b.layout == "ros2" and b.order == "time: 12 from npz entry time" and b.name == "MTMR_12345"
    assert b.seconds_per_pose == a.seconds_per_pose and [f[5] for f in a.files] == [f[5] for f in b.files]
    # np.savez as the tool calls it: entries stamped now, so ties; broken by path
    f = sorted(out.glob("Train_Joint1/data_pos/*.npz"))[0]
    z = dict(np.load(f))
    savez_at(f, datetime(2000, 1, 1), **z)
    c = D.read_session(out)
    assert c.files[0][0] == f.relative_to(out).as_posix() and c.files[0][5] == "2000-01-01T00:00:00"


# ---------------------------------------------------------------- the ROS 2 layout
def test_the_ros2_layout_reads_the_same_rows_as_the_matlab_folder_it_was_written_from(tmp_path):
    (tmp_path / "a").mkdir()
    a = D.read_session(write_session(tmp_path / "a", per_direction=3)[0])
    out, mapping = as_ros2(a.path, tmp_path / "ros2")
    assert (out / "workspace.json").is_file() and "SN" not in json.loads((out / "data_collection.json").read_text())
    assert all(Path(r).name[-8:-4].lstrip("-").isdigit() for r in mapping)
    b = D.read_session(out)
    same_rows(a, b)
    assert [mapping[f[0]] for f in b.files] == [f[0] for f in a.files]
    assert b.info["SN"] == "12345" and b.gc_json == out / "gc-MTMR-12345.json"
    _, sa, la = D.read_sweeps(a.path)
    _, sb, lb = D.read_sweeps(out)
    assert (la, lb) == ("matlab", "ros2")
    for x, y in zip(sa, sb):
        for k in ("joint", "direction", "theta", "time"):
            assert getattr(x, k) == getattr(y, k)
        for k in ("commanded", "position", "effort"):
            np.testing.assert_array_equal(getattr(x, k), getattr(y, k))


def test_the_shared_mtmr_28002_recording_in_the_ros2_layout(tmp_path, data_dir):
    folder = data_dir.parent / SHARED
    if not folder.is_dir():
        pytest.skip(f"dVRK tool recording not found at {folder}")
    a = D.read_session(folder)
    b = D.read_session(as_ros2(folder, tmp_path / "ros2")[0])
    same_rows(a, b)                   # (the npz entries' times are the names' to 2 s)
    assert b.layout == "ros2" and len(b.files) == 122 and b.name == "MTMR_28002"
    assert int(a.dropped.sum()) == 3 * 122 and np.asarray(a.samples.mask).sum() == 6718 - 3 * 122
    table = G.gap_table(D.read_sweeps(folder)[1])                 # docs/dvrk-tool.md's table
    assert sorted(table) == list(range(6))
    for j, row in table.items():
        for by, gaps in row.items():
            assert gaps["first"][0] < gaps["kept"][0], (j, by, gaps)   # the first pose is the other side's
    assert table[1][1]["first"][0] == pytest.approx(-0.015, abs=5e-4)
    assert table[1][1]["kept"][0] == pytest.approx(0.077, abs=5e-4)
    assert table[3][1]["first"][0] == pytest.approx(-0.004, abs=5e-4)


@pytest.mark.parametrize("remove, match", [
    (("data_collection.json", "workspace.json", "dataCollection_info.json"), "dataCollection_info.json: not found, "
     "nor data_collection.json"),
    (("workspace.json",), r"workspace.json: not found \(the ROS 2 tool's data_collection.json holds no 'workspace'"),
])
def test_a_ros2_folder_without_its_plan_or_workspace(tmp_path, remove, match):
    (tmp_path / "a").mkdir()
    out, _ = as_ros2(write_session(tmp_path / "a")[0], tmp_path / "ros2")
    plan = json.loads((out / "data_collection.json").read_text())
    plan.pop("workspace")
    (out / "data_collection.json").write_text(json.dumps(plan))
    for name in remove:
        (out / name).unlink(missing_ok=True)
    with pytest.raises(FileNotFoundError, match=match) as e:
        D.read_session(out)
    assert "\n" not in str(e.value) and str(out) in str(e.value)


def test_a_ros2_file_of_another_shape_or_with_nan_is_one_line_naming_it(tmp_path):
    (tmp_path / "a").mkdir()
    out, mapping = as_ros2(write_session(tmp_path / "a")[0], tmp_path / "ros2")
    rel = sorted(mapping)[0]
    z = dict(np.load(out / rel))
    bad = z["desired_effort"].copy()
    bad[1, 0, 0] = np.nan
    np.savez(out / rel, **{**z, "desired_effort": bad})
    with pytest.raises(ValueError, match=f"{out / rel}: 'desired_effort' holds 1 NaN"):
        D.read_session(out)
    np.savez(out / rel, **{**z, "current_position": z["current_position"][:, :, 0]})
    with pytest.raises(ValueError, match=f"{out / rel}: 'current_position' must be"):
        D.read_session(out)
    (out / rel).write_bytes(b"PK not a zip")
    with pytest.raises(ValueError, match=f"{out / rel}: cannot be read as a .npz file"):
        D.read_session(out)


def test_a_folder_of_mat_files_with_only_the_ros2_plan(tmp_path):
    (tmp_path / "a").mkdir()
    path, _ = write_session(tmp_path / "a")
    out, _ = as_ros2(path, tmp_path / "ros2")
    (path / D.INFO_NAME).unlink()
    (path / "data_collection.json").write_text((out / "data_collection.json").read_text())
    with pytest.raises(ValueError, match=r"no \.npz files \(an empty sweep folder; it holds \.mat files"):
        D.read_session(path)


def test_the_real_arm_script_reports_a_bad_recording_file_in_one_line_exit_2(tmp_path, capsys, sweep):
    (tmp_path / "a").mkdir()
    out, mapping = as_ros2(write_session(tmp_path / "a")[0], tmp_path / "ros2")
    rel = sorted(mapping)[0]
    z = dict(np.load(out / rel))
    z["current_position"] = z["current_position"] * np.nan
    np.savez(out / rel, **z)
    err = cli_error(capsys, sweep("real_arm").main, ["--dvrk-session", str(out), "--out", str(tmp_path / "o")])
    assert f"{out / rel}: 'current_position' holds" in err and not (tmp_path / "o" / "results.json").exists()


# ---------------------------------------------------------------- the tool's json
@pytest.mark.parametrize("names, want, says", [
    (["gc-MTMR-1.json", "gc-MTMR-1-Trust.json"], "gc-MTMR-1.json", None),
    (["gc-MTMR-1-notTrust.json", "gc-MTMR-1-Trust.json"], "gc-MTMR-1-Trust.json", "trusted it; also present"),
    (["gc-MTMR-1-not-trusted.json"], "gc-MTMR-1-not-trusted.json", "did NOT trust it"),
    (["gc-MTMR-1-notTrust.json"], "gc-MTMR-1-notTrust.json", "did NOT trust it"),
    (["gc-MTMR-1-old.json", "gc-MTMR-1-notTrust.json"], "gc-MTMR-1-old.json", "without a verdict"),
    (["gc-MTML-2.json"], None, "none of MTMR 1 .*other gc jsons: gc-MTML-2.json"),
])
def test_choose_tool_json(tmp_path, names, want, says):
    for n in names:
        (tmp_path / n).write_text("{}")
    p, note = choose_tool_json(tmp_path, "MTMR", "1")
    assert (p.name if p else None) == want
    assert (note is None) if says is None else (note is not None and "\n" not in note and
                                               re.search(says, note))


def test_tool_json_named_by_the_caller(synthetic_path):
    path = synthetic_path
    (path / "gc-MTMR-12345-Trust.json").write_text("{}")
    s = D.read_session(path, tool_json="gc-MTMR-12345-Trust.json")
    assert s.gc_json == path / "gc-MTMR-12345-Trust.json" and s.notes == ("tool json: gc-MTMR-12345-Trust.json "
                                                                          "(named by tool_json)",)
    with pytest.raises(FileNotFoundError, match="nowhere.json: the tool json named"):
        D.read_session(path, tool_json="nowhere.json")
    (path / "gc-MTMR-12345.json").unlink()
    s = D.read_session(path)
    assert s.gc_json.name == "gc-MTMR-12345-Trust.json" and "no gc-MTMR-12345.json" in s.notes[0]


@pytest.fixture
def synthetic_path(tmp_path):
    return write_session(tmp_path)[0]


# ---------------------------------------------------------------- the direction gap
def _sweep(direction, taus, theta=0.0, angles=(0, 1, 2, 3, 4, 5)):
    a = np.radians(np.asarray(angles, float))[:: 1 if direction else -1]
    cmd = np.zeros((len(a), 7))
    cmd[:, 0] = a
    eff = np.zeros((len(a), 7, 2))
    eff[:, 0, :] = np.asarray(taus, float)[:, None] + np.array([-1e-3, 1e-3])   # readings around tau
    return Sweep("f", 0, direction, theta, None, cmd, cmd[:, :, None].repeat(2, 2), eff)


def test_direction_gap_by_pose_against_hand_values():
    g = np.arange(6) * 0.1                       # gravity torque at the 6 angles
    h = 0.05                                     # half the hysteresis
    pos = g + h
    pos[0] = g[0] - h                            # reached moving down: the neg side
    neg = (g - h)[::-1].copy()                   # neg sweeps visit 5 ... 0
    neg[0] = g[5] + h                            # reached moving up
    neg2 = neg + 0.02                            # a second neg sweep: the mean of the two is matched
    other = _sweep(1, g + 9.0, theta=10.0)       # another theta: never matched with the theta-0 sweeps
    gp = G.direction_gap([_sweep(1, pos), _sweep(0, neg), _sweep(0, neg2), other], 0, by=1)
    assert gp["first"] == (pytest.approx(-0.01), 1)      # (g0 - h) - (g0 - h + 0.01)
    assert gp["second"][0] == pytest.approx(2 * h - 0.01)
    assert gp["mid"][0] == pytest.approx(2 * h - 0.01)   # index 3
    assert gp["last"][0] == pytest.approx(-0.01)         # matched with the neg sweeps' first poses
    assert gp["kept"] == (pytest.approx(2 * h - 0.01), 3)   # indices 2, 3, 4
    gn = G.direction_gap([_sweep(1, pos), _sweep(0, neg)], 0, by=0)
    assert gn["first"][0] == pytest.approx(0.0) and gn["last"][0] == pytest.approx(0.0)
    assert gn["third"][0] == pytest.approx(2 * h)
    assert G.direction_gap([_sweep(1, pos)], 0)["mid"] == (pytest.approx(float("nan"), nan_ok=True), 0)
    table = G.gap_table([_sweep(1, pos), _sweep(0, neg)])
    assert set(table) == {0} and set(table[0]) == {1, 0} and table[0][0]["third"][0] == pytest.approx(2 * h)
    assert G.gap_markdown(table).splitlines()[2].startswith("| 1 | pos sweep | ")
