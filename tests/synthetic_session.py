"""A synthetic session folder of the dVRK gravity-compensation tool (written with
scipy.io.savemat), for the reader's and the studies' tests."""
import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import scipy.io as sio

from pkd_jax.recordings import dvrk_session as D

# plan ranges (deg); joint 1 and 4 per arm, as the tool's own plan gives them
RANGE = {1: ({"MTML": -7, "MTMR": -63}, {"MTML": 40, "MTMR": 37}), 2: (-14, 40), 3: (-34, 34),
         4: ({"MTML": -190, "MTMR": -80}, {"MTML": 80, "MTMR": 190}), 5: (-85, 175), 6: (-40, 40)}
THETA_JOINT = {3: 2, 4: 3, 5: 3, 6: 5}   # swept joint -> the joint held at Theta (1 based)
POSES, READINGS = 4, 3
START = datetime(2019, 2, 12, 20, 25, 4)


def plan(arm: str = "MTMR", sn="12345") -> dict:
    dc = {"sample_num": READINGS, "steady_time": 0.5, "is_pos_dir": True, "is_neg_dir": True}
    for j, (lo, hi) in RANGE.items():
        e = {"Train_Joint_No": j, "train_angle_min": lo, "train_angle_max": hi, "train_angle_delta": 10,
             "init_joint_range": [0] * 7}
        if j in THETA_JOINT:
            e.update(Theta_Joint_No=THETA_JOINT[j], theta_angle_min=0, theta_angle_max=10, theta_angle_delta=10)
        dc[f"joint{j}"] = e
    dc["joint3"].update(couple_upper_limit=41, couple_lower_limit=-11)
    return {"data_collection": dc, "ARM_NAME": arm, "SN": sn, "date_time": "February-12-2019-20:25:04"}


def sweep_arrays(joint: int, u: int, theta: float, rng) -> dict:
    """joint_trajectory, current_position, desired_effort, Theta of one sweep of ``joint`` (0 based)."""
    cmd = np.full((7, POSES), 0.1)
    cmd[joint] = np.radians(np.linspace(-20, 20, POSES)[:: 1 if u else -1])
    if joint + 1 in THETA_JOINT:
        cmd[THETA_JOINT[joint + 1] - 1] = np.radians(theta)
    cp = cmd[:, :, None] + rng.normal(0, 1e-4, (7, POSES, READINGS))
    de = rng.normal(0, 0.5, (7, POSES, 1)) + rng.normal(0, 1e-3, (7, POSES, READINGS))
    return {"joint_trajectory": cmd, "current_position": cp, "desired_effort": de,
            "Theta": np.array([[float(theta)]])}


def name_of(theta: float, t: datetime) -> str:
    return f"theta{theta:g}-{t.strftime('%B')}-{t.day}-{t.year}-{t:%H_%M_%S}.mat"


def write_session(root: Path, arm: str = "MTMR", per_direction: int = 1, seed: int = 0) -> tuple[Path, dict]:
    """A session of 6 joints x 2 directions x ``per_direction`` sweeps; time runs joint 6 first,
    data_neg before data_pos (so time order is not folder order). Returns the folder and
    relative path -> (written arrays, joint, u, time, k-th file of its (joint, direction))."""
    rng = np.random.default_rng(seed)
    path = root / "session"
    path.mkdir()
    (path / D.INFO_NAME).write_text(json.dumps(plan(arm)))
    (path / f"gc-{arm}-12345.json").write_text("{}")
    written, t = {}, START
    for j in reversed(range(6)):
        for k in range(per_direction):
            for folder, u in (("data_neg", 0), ("data_pos", 1)):
                theta = 10 * (k % 2) if j + 1 in THETA_JOINT else 0
                d = path / f"Train_Joint{j + 1}" / folder
                d.mkdir(parents=True, exist_ok=True)
                a = sweep_arrays(j, u, theta, rng)
                rel = f"Train_Joint{j + 1}/{folder}/{name_of(theta, t)}"
                sio.savemat(str(path / rel), a)
                written[rel] = (a, j, u, t, k)
                t += timedelta(seconds=POSES)
    return path, written


def savez_at(path: Path, when: datetime, **arrays) -> Path:
    """An .npz as ``np.savez`` writes it, its zip entries stamped ``when`` (np.savez stamps the
    time of writing; the ROS 2 tool's files carry no other time)."""
    import zipfile
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        for k, v in arrays.items():
            info = zipfile.ZipInfo(f"{k}.npy", date_time=when.timetuple()[:6])
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(v), allow_pickle=False)
    return path


def as_ros2(matlab: Path, out: Path) -> tuple[Path, dict]:
    """The MATLAB tool's recording folder ``matlab`` rewritten in the ROS 2 tool's layout (the
    same arrays; ``collect_data.py``'s names ``theta<T>-<NNN>.npz``, NNN counting the files of
    that theta in the folder in collection order, ``current_date_time`` the file's stem, Theta an
    integer; ``data_collection.json`` with ARM_NAME and the workspace, ``workspace.json`` with the
    serial number, no SN in the plan). Returns the folder and ROS 2 path -> MATLAB path."""
    info = json.loads((matlab / D.INFO_NAME).read_text())
    dc = info["data_collection"]
    arm, sn = info["ARM_NAME"], str(info["SN"])
    pick = lambda v: v[arm] if isinstance(v, dict) else v  # noqa: E731
    ranges = {f"joint{j}": {"min_deg": float(pick(dc[f"joint{j}"]["train_angle_min"])),
                            "max_deg": float(pick(dc[f"joint{j}"]["train_angle_max"]))} for j in range(1, 7)}
    workspace = {"userId": "test", "arm": arm, "serialNumber": sn, "rateHz": 500.0, "jointRanges": ranges}
    out.mkdir(parents=True)
    (out / "workspace.json").write_text(json.dumps(workspace))
    (out / "data_collection.json").write_text(json.dumps({"data_collection": dc, "ARM_NAME": arm,
                                                          "workspace": workspace}))
    for gc in matlab.glob("gc-*.json"):
        (out / gc.name).write_bytes(gc.read_bytes())
    _, sweeps, _ = D.read_sweeps(matlab)
    mapping, counts = {}, {}
    for s in sweeps:                                     # collection order: the NNN of the tool
        d = sio.loadmat(str(matlab / s.file))
        folder = Path(s.file).parent
        theta = int(round(float(d["Theta"].flat[0])))
        k = counts.get((folder, theta), 0)
        counts[(folder, theta)] = k + 1
        rel = (folder / f"theta{theta}-{k:03d}.npz").as_posix()
        (out / folder).mkdir(parents=True, exist_ok=True)
        savez_at(out / rel, s.time, joint_trajectory=d["joint_trajectory"], current_position=d["current_position"],
                 desired_effort=d["desired_effort"], Theta=np.array(theta), current_date_time=np.array(Path(rel).stem))
        mapping[rel] = s.file
    return out, mapping
