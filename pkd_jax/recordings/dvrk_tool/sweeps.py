"""The sweep files of a dVRK gravity-compensation tool recording folder, as the tool wrote them.

Two layouts (jhu-dvrk/dvrk-gravity-compensation), detected from the folder:

``matlab``  (``dataCollection.m``, ``collect_mtm_one_joint.m``): ``dataCollection_info.json`` (the
            plan ``data_collection.joint<k>``, ``ARM_NAME``, ``SN``) and
            ``Train_Joint<k>/data_pos|data_neg/theta<T>-<time>.mat``;
``ros2``    (the Python / ROS 2 package ``dvrk_mtm_gc``: ``define_workspace.py``, ``collect_data.py``):
            ``workspace.json`` (``arm``, ``serialNumber``, ``jointRanges``), ``data_collection.json``
            (the plan, ``ARM_NAME`` and a copy of the workspace under ``workspace``; the swept ranges
            written into the plan from ``jointRanges``) and
            ``Train_Joint<k>/data_pos|data_neg/theta<T>-<NNN>.npz``.

Every sweep file holds ``joint_trajectory`` (7, N) commanded angles (rad), ``current_position``
and ``desired_effort`` (7, N, R) R readings per pose of the measured angles (rad) and the holding
torques (N m), ``Theta`` the angle (deg, rounded to an integer by both versions) the plan's
``Theta_Joint_No`` is held at, and mostly ``current_date_time``. Joint k sweeps in one direction
while the others hold (data_pos: increasing, data_neg: decreasing).

A sweep's time stamp is the file name's (:mod:`.names`), else its ``current_date_time``'s, else
(``.npz`` only) the time numpy wrote into the file's zip entries (``np.savez``: local time, 2 s
resolution; the ROS 2 tool's names and ``current_date_time`` hold none). The sweeps are in time
order when every file has a time stamp, else in the order of their paths; ``info["reader"]``
says which and from what.
"""
from __future__ import annotations

import zipfile
from collections import Counter
from datetime import datetime
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.io as sio

from pkd_jax.core.files import read_json
from pkd_jax.recordings.dvrk_tool.names import parse_name, parse_time

DOF = 6                       # joints modelled (joint 7 of the MTM is not; its folder is not read)
FILE_JOINTS = 7               # rows of the tool's arrays: the MTM's 7 joints
ARMS = ("MTML", "MTMR")
INFO_NAME = "dataCollection_info.json"        # the MATLAB tool's plan
PLAN_NAME = "data_collection.json"            # the ROS 2 tool's plan
WORKSPACE_NAME = "workspace.json"             # the ROS 2 tool's workspace (arm, serial number)
LAYOUTS = {"matlab": (INFO_NAME, ".mat"), "ros2": (PLAN_NAME, ".npz")}
DIRECTIONS = (("data_pos", 1), ("data_neg", 0))   # folder, direction of the swept joint
THETA_TOL_DEG = 1e-6
"""deg: the file name's theta vs the file's Theta; measured on MTMR_28002's 122 files: 0."""
THETA_ROUND_DEG = 0.5
"""deg: the file's Theta vs the commanded angle of the plan's Theta_Joint_No. Both tool versions
write Theta rounded to an integer (``int32(rad2deg(.))``, ``int(round(np.degrees(.)))``); on
MTMR_28002 the difference is at most 7e-15 deg."""


class Sweep(NamedTuple):
    """One sweep file of the tool, as recorded (arrays pose-major, C-contiguous)."""

    file: str                  # path relative to the recording folder (posix)
    joint: int                 # swept joint, 0-based
    direction: int             # 1 = data_pos, 0 = data_neg
    theta: float               # deg, the angle Theta_Joint_No is held at
    time: datetime | None      # the file's time stamp (module docstring), None if none
    commanded: np.ndarray      # (n, 7) float64 rad: joint_trajectory.T
    position: np.ndarray       # (n, 7, R) float64 rad: current_position
    effort: np.ndarray         # (n, 7, R) float64 N m: desired_effort


# ---------------------------------------------------------------- the plan
def detect_layout(path: Path) -> str:
    """"matlab" or "ros2" from the plan files of ``path``; both plans present: the sweep files'
    suffix decides. FileNotFoundError in one line naming what is missing when neither fits."""
    has = {k: (path / plan).is_file() for k, (plan, _) in LAYOUTS.items()}
    if has["matlab"] and has["ros2"]:
        suffixes = {f.suffix for f in path.glob("Train_Joint*/data_*/*") if f.suffix in (".mat", ".npz")}
        if len(suffixes) != 1:
            raise ValueError(f"{path}: holds both {INFO_NAME} and {PLAN_NAME} and sweep files "
                             f"{sorted(suffixes) or 'of neither kind'}: cannot tell the tool's layout")
        return "matlab" if suffixes == {".mat"} else "ros2"
    for k, v in has.items():
        if v:
            return k
    raise FileNotFoundError(f"{path / INFO_NAME}: not found, nor {PLAN_NAME} (a recording folder of the dVRK "
                            f"tool holds {INFO_NAME} (MATLAB tool) or {PLAN_NAME} + {WORKSPACE_NAME} (ROS 2 tool))")


def _object(path: Path, what: str = "") -> dict:
    d = read_json(path, what)
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return d


def read_plan(path: Path, layout: str) -> tuple[dict, Path]:
    """(the plan as a dict with ``data_collection``, ``ARM_NAME`` and ``SN``, its file). ROS 2:
    ``SN`` is the workspace's ``serialNumber`` (``data_collection.json``'s copy under ``workspace``,
    else ``workspace.json``), as ``identify_parameters.py`` takes it; ``ARM_NAME`` the plan's,
    else the workspace's ``arm``."""
    plan_path = path / LAYOUTS[layout][0]
    info = _object(plan_path)
    if layout == "ros2":
        ws = info.get("workspace")
        ws_path = plan_path
        if not isinstance(ws, dict):
            ws_path = path / WORKSPACE_NAME
            if not ws_path.is_file():
                raise FileNotFoundError(f"{ws_path}: not found (the ROS 2 tool's {PLAN_NAME} holds no 'workspace' "
                                        "with the arm's serial number)")
            ws = _object(ws_path)
        for k in ("arm", "serialNumber"):
            if k not in ws:
                raise ValueError(f"{ws_path}: the workspace has no field '{k}'")
        info = dict(info)
        info.setdefault("ARM_NAME", ws["arm"])
        if info["ARM_NAME"] != ws["arm"]:
            raise ValueError(f"{plan_path}: ARM_NAME {info['ARM_NAME']!r} but the workspace's arm is {ws['arm']!r}")
        info.setdefault("SN", str(ws["serialNumber"]).strip())
    for k in ("data_collection", "ARM_NAME", "SN"):
        if k not in info:
            raise ValueError(f"{plan_path}: missing field '{k}'")
    if info["ARM_NAME"] not in ARMS:
        raise ValueError(f"{plan_path}: unknown arm name ARM_NAME={info['ARM_NAME']!r} (expected one of {ARMS})")
    if not isinstance(info["data_collection"], dict):
        raise ValueError(f"{plan_path}: 'data_collection' must be an object")
    return info, plan_path


# ---------------------------------------------------------------- one file
def _load(path: Path) -> tuple[dict, datetime | None]:
    """The file's arrays and (``.npz``) the time of its first zip entry."""
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
            with zipfile.ZipFile(path) as zf:
                entries = zf.infolist()
                t = datetime(*entries[0].date_time) if entries else None
            return d, t
        return sio.loadmat(str(path)), None
    except Exception as e:  # numpy, zipfile and scipy raise several types for a broken file
        raise ValueError(f"{path}: cannot be read as a {path.suffix} file ({type(e).__name__}: {e})") from None


def _array(path: Path, d: dict, key: str) -> np.ndarray:
    if key not in d:
        raise ValueError(f"{path}: missing key '{key}'")
    try:
        return np.asarray(d[key], np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: '{key}' is not a numeric array") from None


def _text(d: dict, key: str) -> str | None:
    v = d.get(key)
    if v is None:
        return None
    a = np.asarray(v)
    return " ".join(str(x) for x in a.ravel()) if a.dtype.kind in "US" else None


def strict_direction(path: Path, cmd: np.ndarray, joint: int, u: int) -> None:
    """ValueError unless the swept joint's commanded angle moves strictly in the folder's direction."""
    step = np.diff(cmd)
    bad = np.nonzero(step <= 0 if u == 1 else step >= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{path}: joint {joint + 1}'s commanded angle must {'increase' if u else 'decrease'} "
                         f"from pose to pose ({'data_pos' if u else 'data_neg'}), pose {i} -> {i + 1} moves "
                         f"{np.degrees(step[i]):+.4g} deg")


def read_sweep(path: Path, rel: str, joint: int, u: int, plan: dict, plan_path: Path) -> tuple[Sweep, str]:
    """One sweep file -> (its :class:`Sweep`, where its time stamp came from). ValueError in one
    line naming the file for a file of another shape, NaN or inf readings, a theta that
    disagrees, a swept joint moving against its folder or a held joint moving."""
    d, zip_time = _load(path)
    jt = _array(path, d, "joint_trajectory")
    cp = _array(path, d, "current_position")
    de = _array(path, d, "desired_effort")
    th = _array(path, d, "Theta")
    if jt.ndim != 2 or jt.shape[0] != FILE_JOINTS or jt.shape[1] < 1:
        raise ValueError(f"{path}: 'joint_trajectory' must be ({FILE_JOINTS}, N), has shape {jt.shape}")
    n = jt.shape[1]
    for key, a in (("current_position", cp), ("desired_effort", de)):
        if a.ndim != 3 or a.shape[:2] != (FILE_JOINTS, n) or a.shape[2] < 2:
            raise ValueError(f"{path}: '{key}' must be ({FILE_JOINTS}, {n}, R) with R >= 2 readings "
                             f"(N = {n} poses of joint_trajectory), has shape {a.shape}")
    if cp.shape != de.shape:
        raise ValueError(f"{path}: 'current_position' {cp.shape} and 'desired_effort' {de.shape} differ in shape")
    if th.size != 1:
        raise ValueError(f"{path}: 'Theta' must be one number, has shape {th.shape}")
    for key, a in (("joint_trajectory", jt[:DOF]), ("current_position", cp[:DOF]), ("desired_effort", de[:DOF]),
                   ("Theta", th)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: '{key}' holds {int((~np.isfinite(a)).sum())} NaN or inf values")
    file_theta = float(th.flat[0])
    theta, t = parse_name(path.name)
    if theta is None:
        theta = file_theta
    elif abs(file_theta - theta) > THETA_TOL_DEG:
        raise ValueError(f"{path}: 'Theta' is {file_theta:g} deg, the file name says {theta:g}")
    source = "file name"
    if t is None:
        cdt = _text(d, "current_date_time")
        t, source = (parse_time(cdt), "current_date_time") if cdt else (None, "")
    if t is None and zip_time is not None:
        t, source = zip_time, "npz entry time"
    cmd = jt.T                                                    # (n, 7)
    strict_direction(path, cmd[:, joint], joint, u)
    moving = [j + 1 for j in range(DOF) if j != joint and np.ptp(cmd[:, j]) > 0]
    if moving:
        raise ValueError(f"{path}: the commanded angles of held joints {moving} change within the sweep")
    tj = plan.get("Theta_Joint_No")
    if (isinstance(tj, int) and 1 <= tj <= DOF and tj - 1 != joint
            and abs(np.degrees(cmd[0, tj - 1]) - theta) > THETA_ROUND_DEG + THETA_TOL_DEG):
        raise ValueError(f"{path}: joint {tj} (Theta_Joint_No of {plan_path.name}) is commanded to "
                         f"{np.degrees(cmd[0, tj - 1]):.4g} deg, Theta is {theta:g}")
    pose_major = lambda a: np.ascontiguousarray(a.transpose(1, 0, 2))  # noqa: E731
    sweep = Sweep(rel, joint, u, theta, t, np.ascontiguousarray(cmd), pose_major(cp), pose_major(de))
    return sweep, source if t is not None else "none"


# ---------------------------------------------------------------- the folder
def read_sweeps(path: str | Path) -> tuple[dict, list[Sweep], str]:
    """(the plan / info dict, the sweeps in time order, the layout: "matlab" or "ros2") of one
    recording folder: every ``Train_Joint<1..6>/data_pos|data_neg/*<suffix>`` of the directions
    the plan has on (``is_pos_dir`` / ``is_neg_dir``, default on). ``info["reader"]`` records the
    layout, the plan file and the order (``"time"`` or ``"file names"``) with the count of each
    time-stamp source. One-line FileNotFoundError / ValueError naming the file for a missing
    folder, plan or sweep folder, an empty sweep folder or a bad file; nothing is dropped."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: recording folder not found")
    layout = detect_layout(path)
    info, plan_path = read_plan(path, layout)
    suffix = LAYOUTS[layout][1]
    dc = info["data_collection"]
    wanted = [(folder, u) for folder, u in DIRECTIONS if dc.get("is_pos_dir" if u else "is_neg_dir", True)]
    if not wanted:
        raise ValueError(f"{plan_path}: 'is_pos_dir' and 'is_neg_dir' are both false: no sweeps planned")
    sweeps, sources = [], Counter()
    for j in range(DOF):
        tj = path / f"Train_Joint{j + 1}"
        if not tj.is_dir():
            raise FileNotFoundError(f"{tj}: folder of joint {j + 1}'s sweeps not found")
        plan = dc.get(f"joint{j + 1}")
        if not isinstance(plan, dict):
            raise ValueError(f"{plan_path}: 'data_collection' has no plan entry 'joint{j + 1}'")
        for folder, u in wanted:
            d = tj / folder
            if not d.is_dir():
                raise FileNotFoundError(f"{d}: folder not found ({plan_path.name} plans this direction)")
            files = sorted(d.glob(f"*{suffix}"))
            if not files:
                others = sorted({f.suffix for f in d.iterdir() if f.suffix in (".mat", ".npz")})
                raise ValueError(f"{d}: no {suffix} files (an empty sweep folder"
                                 + (f"; it holds {', '.join(others)} files, not the {layout} tool's)" if others
                                    else ")"))
            for f in files:
                s, src = read_sweep(f, f.relative_to(path).as_posix(), j, u, plan, plan_path)
                sweeps.append(s)
                sources[src] += 1
    untimed = [s.file for s in sweeps if s.time is None]
    if untimed:
        sweeps.sort(key=lambda s: s.file)
        order = (f"file names: no time stamp in {len(untimed)} of {len(sweeps)} files "
                 f"(e.g. {untimed[0]}), so the sweeps are in the order of their paths")
    else:
        sweeps.sort(key=lambda s: (s.time, s.file))
        order = "time: " + ", ".join(f"{n} from {k}" for k, n in sorted(sources.items()))
    info = {**info, "reader": {"layout": layout, "plan": plan_path.name, "order": order,
                               "time_sources": dict(sorted(sources.items()))}}
    return info, sweeps, layout


__all__ = ["ARMS", "DIRECTIONS", "DOF", "FILE_JOINTS", "INFO_NAME", "LAYOUTS", "PLAN_NAME", "Sweep",
           "THETA_ROUND_DEG", "THETA_TOL_DEG", "WORKSPACE_NAME", "detect_layout", "read_plan", "read_sweep",
           "read_sweeps", "strict_direction"]
