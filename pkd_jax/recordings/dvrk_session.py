"""Reader for a session folder of the dVRK gravity-compensation tool (its MATLAB version).

What a dVRK site has after the tool's automatic data collection (the layout of
``data/dvrk-gc/README.md``): ``dataCollection_info.json`` (the sweep plan
``data_collection.joint<k>`` and ``ARM_NAME``, ``SN``), the json the tool identified
(``gc-<ARM>-<SN>.json``), and one ``.mat`` file per sweep,
``Train_Joint<k>/data_pos|data_neg/theta<T>-<Month>-<day>-<year>-<HH>_<MM>_<SS>.mat``, with
``joint_trajectory`` (7, N) commanded angles (rad), ``current_position`` and ``desired_effort``
(7, N, R) R readings per pose of the measured angles (rad) and the holding torques (N m), and
``Theta`` (1, 1) the angle (deg) the plan's ``Theta_Joint_No`` is held at.

In a file joint k sweeps in one direction while the others hold, so only joint k's direction of
last motion is known (data_pos: u = 1, data_neg: u = 0). The rows therefore carry a per-joint
mask: 1 at the swept joint, 0 at the others (their u is set to 1 and means nothing). A row is
the mean of its R readings; the std over the readings (``spread``) is kept as a noise estimate.
Joint 7 is not modelled: its rows of the arrays are not read.

:func:`check_session` judges the rows (tracking, unsteady readings, drift of the held joints;
thresholds below, measured on the shared MTMR_28002 session: 122 files, 6718 poses);
:func:`session_splits` holds out whole sweeps for early stopping and selection.
"""
from __future__ import annotations

import re
from datetime import datetime
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.io as sio

from pkd_jax.core.files import read_json
from pkd_jax.core.types import JointLimits, Samples

DOF = 6                       # joints modelled (joint 7 of the MTM is not)
FILE_JOINTS = 7               # rows of the tool's arrays: the MTM's 7 joints
ARMS = ("MTML", "MTMR")
INFO_NAME = "dataCollection_info.json"
DIRECTIONS = (("data_pos", 1), ("data_neg", 0))   # folder, u of the swept joint
COUPLING = (1, 2)             # joints 2 + 3 (zero based), bounded by the joint3 plan's couple limits
MONTHS = ("January", "February", "March", "April", "May", "June", "July", "August", "September",
          "October", "November", "December")
_NAME = re.compile(r"^theta(-?\d+(?:\.\d+)?)-([A-Za-z]+)-(\d{1,2})-(\d{4})-(\d{1,2})_(\d{1,2})_(\d{1,2})\.mat$")
THETA_TOL_DEG = 1e-6
"""deg: the file name's theta vs the file's Theta, and vs the commanded angle of the plan's
Theta_Joint_No; measured on MTMR_28002's 122 files: 0 and at most 7e-15 deg."""

TRACKING_MAX_DEG = 4.0
"""|mean measured - commanded| of the swept joint above which a row is flagged (``tracking``).
Measured on MTMR_28002: max per swept joint 0.19, 1.07, 0.69, 1.48, 2.09, 2.37 deg (joints 1-6;
the wrist's low gains leave the largest steady error), so 4 deg leaves a margin of 1.7."""
UNSTEADY_Z = 10.0
"""Robust z of the swept joint's torque spread above which a row is flagged (``unsteady``):
z = (spread - median) / max(MAD_TO_SIGMA * MAD, UNSTEADY_MIN_SIGMA), median and MAD over the
session's rows that sweep that joint. Largest z measured on MTMR_28002: 5.5 (joint 3; joints 1-6:
2.0, 2.9, 5.5, 1.2, 2.6, 1.5; largest spread 0.0167 N m, joint 1), so 10 leaves a margin of 1.8."""
MAD_TO_SIGMA = 1.4826         # sigma of a normal distribution = 1.4826 * MAD
UNSTEADY_MIN_SIGMA = 1e-3     # N m; floor on the scale: joints 4-6 read the same effort in most
                              # readings (median spread 1e-5 N m on joints 5, 6), a MAD of ~0
DRIFT_MAX_DEG = 4.0
"""|measured - file median| of a held joint's angle above which a row is flagged (``drift``).
Measured on MTMR_28002: at most 1.87 deg (joint 5 while joint 2 sweeps; the held joints' ranges
per file reach the same 1.87 deg), so 4 deg leaves a margin of 2.1."""
CHECKS = ("tracking", "unsteady", "drift")
SPLITS = ("session/train", "session/valid", "session/select")
TEST_SPLIT = "session/test"
SPLIT_RULE = ("whole sweeps: within each (joint, direction), files in time order, index i % every == 2 "
              "-> session/valid, i % every == 4 -> session/select, the rest -> session/train")


SECONDS_PER_POSE = 0.96
"""Recording time per pose of the dVRK tool's own sessions: the shared MTMR_28002 session, 6718
poses in 6447 s by its files' timestamps (10 readings after 0.5 s settling; docs/dvrk-tool.md).
The planners' and the pose-efficiency study's recording-time estimates use it."""

class DvrkSession(NamedTuple):
    """One session of the dVRK tool: rows of all sweeps in collection-time order."""

    name: str                  # ARM_NAME + "_" + SN, e.g. "MTMR_28002"
    path: Path                 # the session folder
    samples: Samples           # q, u, tau (N, 6) float32; mask (N, 6) float32, 1 at the swept joint
    spread: np.ndarray         # (N, 6) float64: std (ddof 1) of the R effort readings, N m
    swept: np.ndarray          # (N,) int: the joint (0 based) swept in the row's file
    sweep: np.ndarray          # (N,) int: index of the row's file in ``files``
    files: tuple               # ((relative path, joint 0 based, direction 1/0, theta deg, rows, ISO time), ...)
    gc_json: Path | None       # gc-<ARM>-<SN>.json of the session folder, if present
    limits: JointLimits        # radians: each joint's swept range of its plan entry, joints 2 + 3 coupled
    info: dict                 # the parsed dataCollection_info.json
    seconds_per_pose: float    # (last - first file time) / poses; nan for a session of one file
    commanded: np.ndarray      # (N, 6) float64: joint_trajectory of joints 1-6, rad


class Flag(NamedTuple):
    """One finding: ``row`` of the session fails ``check`` for the mask column ``joint`` (the
    row's swept joint, 0 based; for ``drift`` the detail names the held joint that moved)."""

    row: int
    joint: int
    check: str                 # one of CHECKS
    detail: str


class SessionReport(NamedTuple):
    """Flags of one session, and the largest value each check measured (for the record)."""

    name: str
    n_rows: int
    flags: tuple               # Flag, ...
    tracking_deg: np.ndarray   # (6,) max |measured - commanded| of each joint over the rows sweeping it
    unsteady_z: np.ndarray     # (6,) max robust z of each joint's spread over the rows sweeping it
    drift_deg: np.ndarray      # (files, 6) range of each held joint's angle per file, nan at the swept one

    @property
    def max_drift_deg(self) -> float:
        return float(np.nanmax(self.drift_deg)) if np.isfinite(self.drift_deg).any() else 0.0

    def flagged(self) -> np.ndarray:
        """Boolean (N, 6): True at the (row, joint) of every flag."""
        out = np.zeros((self.n_rows, DOF), bool)
        for f in self.flags:
            out[f.row, f.joint] = True
        return out

    def summary_line(self) -> str:
        """One console line: clean, or the flagged rows per check and joint (1 based)."""
        stats = (f"max tracking {np.max(self.tracking_deg):.2f} deg, max unsteady z {np.max(self.unsteady_z):.1f}, "
                 f"max held drift {self.max_drift_deg:.2f} deg")
        if not self.flags:
            return f"session {self.name}: no implausible rows in {self.n_rows} ({stats})"
        counts: dict = {}
        for f in self.flags:
            counts[(f.check, f.joint)] = counts.get((f.check, f.joint), 0) + 1
        what = ", ".join(f"j{j + 1} {c} {n}" for (c, j), n in sorted(counts.items(), key=lambda x: (x[0][1], x[0][0])))
        n = int(self.flagged().any(1).sum())
        return f"WARNING session {self.name}: {n}/{self.n_rows} rows flagged ({what}; {stats})"


def thresholds() -> dict:
    """The named thresholds, for the record."""
    return {"TRACKING_MAX_DEG": TRACKING_MAX_DEG, "UNSTEADY_Z": UNSTEADY_Z, "MAD_TO_SIGMA": MAD_TO_SIGMA,
            "UNSTEADY_MIN_SIGMA": UNSTEADY_MIN_SIGMA, "DRIFT_MAX_DEG": DRIFT_MAX_DEG}


# ---------------------------------------------------------------- reading
def _read_info(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (a dVRK tool session folder holds {INFO_NAME})")
    info = read_json(path)
    if not isinstance(info, dict):
        raise ValueError(f"{path}: expected a JSON object")
    for k in ("data_collection", "ARM_NAME", "SN"):
        if k not in info:
            raise ValueError(f"{path}: missing field '{k}'")
    if info["ARM_NAME"] not in ARMS:
        raise ValueError(f"{path}: unknown arm name ARM_NAME={info['ARM_NAME']!r} (expected one of {ARMS})")
    if not isinstance(info["data_collection"], dict):
        raise ValueError(f"{path}: 'data_collection' must be an object")
    return info


def _plan_value(path: Path, plan: dict, key: str, arm: str, entry: str) -> float:
    """A number of a plan entry; a per-arm dict {"MTML": .., "MTMR": ..} picked by ``arm``."""
    if key not in plan:
        raise ValueError(f"{path}: plan entry '{entry}' has no field '{key}'")
    v = plan[key]
    if isinstance(v, dict):
        if arm not in v:
            raise ValueError(f"{path}: '{entry}.{key}' gives values for {sorted(v)}, not for {arm}")
        v = v[arm]
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: '{entry}.{key}' must be a number, got {v!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{path}: '{entry}.{key}' is not finite")
    return v


def _limits(path: Path, info: dict) -> JointLimits:
    """Each joint's swept range (the plan's train_angle_min/max, deg) and joint 3's couple limits, in rad."""
    dc, arm = info["data_collection"], info["ARM_NAME"]
    lo, hi = np.zeros(DOF), np.zeros(DOF)
    for j in range(DOF):
        entry = f"joint{j + 1}"
        plan = dc.get(entry)
        if not isinstance(plan, dict):
            raise ValueError(f"{path}: 'data_collection' has no plan entry '{entry}'")
        no = plan.get("Train_Joint_No")
        if no != j + 1:
            raise ValueError(f"{path}: '{entry}.Train_Joint_No' is {no!r}, expected {j + 1}")
        lo[j] = _plan_value(path, plan, "train_angle_min", arm, entry)
        hi[j] = _plan_value(path, plan, "train_angle_max", arm, entry)
        if lo[j] >= hi[j]:
            raise ValueError(f"{path}: '{entry}' has train_angle_min {lo[j]} >= train_angle_max {hi[j]}")
    cl = _plan_value(path, dc["joint3"], "couple_lower_limit", arm, "joint3")
    cu = _plan_value(path, dc["joint3"], "couple_upper_limit", arm, "joint3")
    if cl >= cu:
        raise ValueError(f"{path}: 'joint3' has couple_lower_limit {cl} >= couple_upper_limit {cu}")
    return JointLimits(np.radians(lo), np.radians(hi), COUPLING, float(np.radians(cl)), float(np.radians(cu)))


def _file_time(path: Path) -> tuple[float, datetime]:
    """(theta deg, time) from ``theta<T>-<Month>-<day>-<year>-<HH>_<MM>_<SS>.mat``."""
    m = _NAME.match(path.name)
    if m is None or m.group(2) not in MONTHS:
        raise ValueError(f"{path}: file name has no parsable timestamp "
                         "(expected theta<T>-<Month>-<day>-<year>-<HH>_<MM>_<SS>.mat)")
    theta, month, day, year, hh, mm, ss = m.groups()
    try:
        t = datetime(int(year), MONTHS.index(month) + 1, int(day), int(hh), int(mm), int(ss))
    except ValueError as e:
        raise ValueError(f"{path}: file name has no parsable timestamp ({e})") from None
    return float(theta), t


def _array(path: Path, d: dict, key: str) -> np.ndarray:
    if key not in d:
        raise ValueError(f"{path}: missing key '{key}'")
    try:
        return np.asarray(d[key], np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: '{key}' is not a numeric array") from None


def _strict_direction(path: Path, cmd: np.ndarray, joint: int, u: int) -> None:
    """ValueError unless the swept joint's commanded angle moves strictly in the folder's direction."""
    step = np.diff(cmd)
    bad = np.nonzero(step <= 0 if u == 1 else step >= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{path}: joint {joint + 1}'s commanded angle must {'increase' if u else 'decrease'} "
                         f"from pose to pose ({'data_pos' if u else 'data_neg'}), pose {i} -> {i + 1} moves "
                         f"{np.degrees(step[i]):+.4g} deg")


def _read_sweep(path: Path, joint: int, u: int, plan: dict, info_path: Path) -> dict:
    """One sweep file -> commanded (n, 6), the readings' mean q and tau and the torque spread."""
    theta, t = _file_time(path)
    try:
        d = sio.loadmat(str(path))
    except Exception as e:  # scipy raises several types for a broken file
        raise ValueError(f"{path}: cannot be read as a .mat file ({type(e).__name__}: {e})") from None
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
    if abs(float(th.flat[0]) - theta) > THETA_TOL_DEG:
        raise ValueError(f"{path}: 'Theta' is {float(th.flat[0])} deg, the file name says {theta:g}")
    cmd = jt[:DOF].T                                             # (n, 6)
    _strict_direction(path, cmd[:, joint], joint, u)
    held = [j for j in range(DOF) if j != joint]
    moving = [j + 1 for j in held if np.ptp(cmd[:, j]) > 0]
    if moving:
        raise ValueError(f"{path}: the commanded angles of held joints {moving} change within the sweep")
    tj = plan.get("Theta_Joint_No")
    if (isinstance(tj, int) and 1 <= tj <= DOF and tj - 1 != joint
            and abs(np.degrees(cmd[0, tj - 1]) - theta) > THETA_TOL_DEG):
        raise ValueError(f"{path}: joint {tj} (Theta_Joint_No of {info_path.name}) is commanded to "
                         f"{np.degrees(cmd[0, tj - 1]):.4g} deg, Theta is {theta:g}")
    return {"time": t, "theta": theta, "cmd": cmd, "q": cp[:DOF].mean(2).T, "tau": de[:DOF].mean(2).T,
            "spread": de[:DOF].std(2, ddof=1).T}


def read_session(path: str | Path) -> DvrkSession:
    """Read one session folder of the dVRK tool (its ``dataCollection_info.json`` and all
    ``Train_Joint<1..6>/data_pos|data_neg/*.mat``); rows in collection-time order (the file
    names' timestamps; a Train_Joint7 folder, joint 7 not being modelled, is not read). A
    direction the plan switches off (``is_pos_dir`` / ``is_neg_dir`` false) needs no folder.
    Every problem raises a one-line ValueError (FileNotFoundError for a
    missing folder or file) naming the file; nothing is dropped."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: session folder not found")
    info_path = path / INFO_NAME
    info = _read_info(info_path)
    limits = _limits(info_path, info)
    dc = info["data_collection"]
    wanted = [(folder, u) for folder, u in DIRECTIONS
              if dc.get("is_pos_dir" if u else "is_neg_dir", True)]
    if not wanted:
        raise ValueError(f"{info_path}: 'is_pos_dir' and 'is_neg_dir' are both false: no sweeps planned")
    found = []
    for j in range(DOF):
        tj = path / f"Train_Joint{j + 1}"
        if not tj.is_dir():
            raise FileNotFoundError(f"{tj}: folder of joint {j + 1}'s sweeps not found")
        for folder, u in wanted:
            d = tj / folder
            if not d.is_dir():
                raise FileNotFoundError(f"{d}: folder not found ({INFO_NAME} plans this direction)")
            mats = sorted(d.glob("*.mat"))
            if not mats:
                raise ValueError(f"{d}: no .mat files (an empty sweep folder)")
            found += [(f, j, u) for f in mats]
    sweeps = [(f, j, u, _read_sweep(f, j, u, dc[f"joint{j + 1}"], info_path)) for f, j, u in found]
    sweeps.sort(key=lambda s: (s[3]["time"], str(s[0])))

    n = [len(s[3]["q"]) for s in sweeps]
    cat = {k: np.concatenate([s[3][k] for s in sweeps]) for k in ("cmd", "q", "tau", "spread")}
    swept = np.repeat([s[1] for s in sweeps], n).astype(int)
    direction = np.repeat([s[2] for s in sweeps], n)
    rows = np.arange(len(swept))
    u = np.ones((len(swept), DOF), np.float32)
    u[rows, swept] = direction
    mask = np.zeros((len(swept), DOF), np.float32)
    mask[rows, swept] = 1.0
    samples = Samples(cat["q"].astype(np.float32), u, cat["tau"].astype(np.float32), mask)
    files = tuple((s[0].relative_to(path).as_posix(), s[1], s[2], s[3]["theta"], k, s[3]["time"].isoformat())
                  for s, k in zip(sweeps, n))
    span = (sweeps[-1][3]["time"] - sweeps[0][3]["time"]).total_seconds()
    gc = path / f"gc-{info['ARM_NAME']}-{info['SN']}.json"
    return DvrkSession(f"{info['ARM_NAME']}_{info['SN']}", path, samples, cat["spread"], swept,
                       np.repeat(np.arange(len(sweeps)), n), files, gc if gc.is_file() else None, limits, info,
                       span / len(swept) if len(sweeps) > 1 else float("nan"), cat["cmd"])


# ---------------------------------------------------------------- checks
def _segments(session: DvrkSession) -> list[np.ndarray]:
    """Row indices of each file, in ``files`` order."""
    return [np.nonzero(session.sweep == i)[0] for i in range(len(session.files))]


def check_session(session: DvrkSession) -> SessionReport:
    """Quality checks on every row's swept joint (thresholds: the module's constants):

    ``tracking``  |mean measured - commanded| of the swept joint > TRACKING_MAX_DEG;
    ``unsteady``  robust z of the swept joint's torque spread > UNSTEADY_Z (median and MAD over
                  the rows that sweep that joint);
    ``drift``     a held joint's measured angle off its file median by > DRIFT_MAX_DEG.

    A swept joint whose commanded angle does not move strictly in its file's direction is an
    error (ValueError naming the file), not a flag. Nothing is edited (:func:`exclude_flagged`)."""
    q = np.asarray(session.samples.q, np.float64)
    cmd, spread, swept = session.commanded, session.spread, session.swept
    rows = np.arange(len(swept))
    flags: list[Flag] = []
    for i, seg in enumerate(_segments(session)):
        rel, j, u = session.files[i][:3]
        _strict_direction(session.path / rel, cmd[seg, j], j, u)

    err = np.degrees(np.abs(q[rows, swept] - cmd[rows, swept]))
    flags += [Flag(int(r), int(swept[r]), "tracking",
                   f"|measured - commanded| {err[r]:.3g} deg > {TRACKING_MAX_DEG} deg")
              for r in np.nonzero(err > TRACKING_MAX_DEG)[0]]
    tracking = np.array([err[swept == j].max() if np.any(swept == j) else 0.0 for j in range(DOF)])

    s = spread[rows, swept]
    z = np.zeros(len(s))
    for j in range(DOF):
        r = swept == j
        if r.any():
            med = np.median(s[r])
            z[r] = (s[r] - med) / max(MAD_TO_SIGMA * np.median(np.abs(s[r] - med)), UNSTEADY_MIN_SIGMA)
    flags += [Flag(int(r), int(swept[r]), "unsteady",
                   f"torque spread {s[r]:.3g} N m, robust z {z[r]:.3g} > {UNSTEADY_Z}")
              for r in np.nonzero(z > UNSTEADY_Z)[0]]
    unsteady = np.array([z[swept == j].max() if np.any(swept == j) else 0.0 for j in range(DOF)])

    drift = np.full((len(session.files), DOF), np.nan)
    for i, seg in enumerate(_segments(session)):
        j = session.files[i][1]
        held = [h for h in range(DOF) if h != j]
        drift[i, held] = np.degrees(np.ptp(q[seg][:, held], 0))
        off = np.degrees(np.abs(q[seg][:, held] - np.median(q[seg][:, held], 0)))
        for a, b in zip(*np.nonzero(off > DRIFT_MAX_DEG)):
            flags.append(Flag(int(seg[a]), int(j), "drift", f"held joint {held[b] + 1} off its file median by "
                                                           f"{off[a, b]:.3g} deg > {DRIFT_MAX_DEG} deg"))
    flags.sort(key=lambda f: (f.row, f.joint, CHECKS.index(f.check)))
    return SessionReport(session.name, len(swept), tuple(flags), tracking, unsteady, drift)


def exclude_flagged(session: DvrkSession, report: SessionReport) -> Samples:
    """The session's samples with the per-joint mask 0 at every flagged (row, joint); no row is
    deleted (shapes unchanged). ValueError if the report is of another session."""
    n = int(session.swept.shape[0])
    if report.name != session.name or report.n_rows != n:
        raise ValueError(f"report of {report.name} ({report.n_rows} rows) does not match session "
                         f"{session.name} ({n} rows)")
    m = np.asarray(session.samples.mask)
    return session.samples._replace(mask=m * (~report.flagged()).astype(m.dtype))


# ---------------------------------------------------------------- splits
def session_splits(session: DvrkSession, every: int = 5, samples: Samples | None = None,
                   test: bool = False) -> dict[str, Samples]:
    """Hold out whole sweeps (the rows of one sweep are strongly correlated), never single rows:
    within each (joint, direction), files in time order, file index i % every == 2 goes to
    "session/valid" (early stopping), i % every == 4 to "session/select" (selection of the model),
    the rest to "session/train". Each value keeps only its rows (in session order) and their
    per-joint mask. ``samples``: rows of the session to split instead of ``session.samples``
    (e.g. :func:`exclude_flagged`'s). A (joint, direction) with fewer than 5 files has no
    select file (fewer than 3: no valid file either). ``test``: also file index i % every == 0
    to "session/test" (for a session with no other recording to test on; the training sweeps
    are then 2 in every 5)."""
    if not isinstance(every, (int, np.integer)) or every < 5:
        raise ValueError(f"every must be an integer >= 5 (indices 2 and 4 of each group), got {every!r}")
    s = session.samples if samples is None else samples
    n = int(session.swept.shape[0])
    if int(np.asarray(s.q).shape[0]) != n:
        raise ValueError(f"samples have {np.asarray(s.q).shape[0]} rows, session {session.name} {n}")
    role = np.empty(len(session.files), object)
    seen: dict = {}
    for i, (_, j, u, *_rest) in enumerate(session.files):   # files are in time order
        k = seen.get((j, u), 0)
        seen[(j, u)] = k + 1
        role[i] = (SPLITS[1] if k % every == 2 else SPLITS[2] if k % every == 4
                   else TEST_SPLIT if test and k % every == 0 else SPLITS[0])
    row_role = role[session.sweep]
    return {name: Samples(*(np.asarray(a)[row_role == name] for a in s)) for name in SPLITS + ((TEST_SPLIT,) if test else ())}


__all__ = ["CHECKS", "DRIFT_MAX_DEG", "DvrkSession", "Flag", "SECONDS_PER_POSE", "SPLITS", "SPLIT_RULE", "SessionReport",
           "TEST_SPLIT",
           "TRACKING_MAX_DEG", "UNSTEADY_Z", "check_session", "exclude_flagged", "read_session",
           "session_splits", "thresholds"]
