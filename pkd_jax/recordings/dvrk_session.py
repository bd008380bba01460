"""The rows of a dVRK gravity-compensation tool recording folder, their checks and splits.

:func:`read_session` builds on :func:`pkd_jax.recordings.dvrk_tool.sweeps.read_sweeps` (both of
the tool's layouts, every naming of its files; ``data/dvrk-gc/README.md``, docs/dvrk-tool.md):
the plan (``data_collection.joint<k>``, ``ARM_NAME``, ``SN``), the json the tool identified
(:func:`~pkd_jax.recordings.dvrk_tool.tool_json.choose_tool_json`) and one sweep per file, joint
k moving in one direction (data_pos: u = 1, data_neg: u = 0) while the others hold.

Only the swept joint's direction of last motion is known, so the rows carry a per-joint mask:
1 at the swept joint, 0 at the others (their u is set to 1 and means nothing). The tool reaches
the first pose of a sweep from the far end of the previous one, moving the other way, and its
identification leaves out the first two and the last pose of every sweep (``mlse.m``); so does
the mask here (``DvrkSession.dropped``; docs/dvrk-tool.md measures the direction gap by pose).
A row is the mean of its R readings; the std over the readings (``spread``) is kept as a noise
estimate. Joint 7 is not modelled.

:func:`check_session` judges the rows (tracking, unsteady readings, drift of the held joints;
thresholds below, measured on the shared MTMR_28002 session: 122 files, 6718 poses);
:func:`session_splits` holds out whole sweeps for early stopping and selection.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.recordings.dvrk_tool.sweeps import (
    ARMS,
    DOF,
    FILE_JOINTS,
    INFO_NAME,
    PLAN_NAME,
    WORKSPACE_NAME,
    Sweep,
    read_sweeps,
    strict_direction,
)
from pkd_jax.recordings.dvrk_tool.tool_json import choose_tool_json

COUPLING = (1, 2)             # joints 2 + 3 (zero based), bounded by the joint3 plan's couple limits
DROP_FIRST, DROP_LAST = 2, 1
"""Poses at each end of a sweep that the mask leaves out: the tool's own choice
(``mlse.m``: ``Torques_data(:,:,3:end-1)``)."""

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
    files: tuple               # ((relative path, joint 0 based, direction 1/0, theta deg, rows, ISO time or None), ...)
    gc_json: Path | None       # the tool's json (choose_tool_json), if any
    limits: JointLimits        # radians: each joint's swept range of its plan entry, joints 2 + 3 coupled
    info: dict                 # the plan (read_sweeps: ARM_NAME, SN, data_collection, reader)
    seconds_per_pose: float    # (last - first file time) / poses; nan for one file or a missing time
    commanded: np.ndarray      # (N, 6) float64: joint_trajectory of joints 1-6, rad
    layout: str = "matlab"     # the tool's layout read: "matlab" or "ros2"
    order: str = ""            # how the sweeps were ordered: "time: <n> from <source>, ..." or "file names: ..."
    dropped: np.ndarray | None = None  # (N,) bool: rows masked as a sweep's first DROP_FIRST / last DROP_LAST poses
    notes: tuple = ()          # one-line notes for the console (the tool json taken, an order by file names)
    sweeps: tuple = ()         # the Sweep records as read (read_sweeps: every reading, every pose)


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


def end_poses(n: int) -> np.ndarray:
    """(n,) bool: the poses of a sweep of n that the tool leaves out (``mlse.m``,
    ``Torques_data(:,:,3:end-1)``): the first DROP_FIRST and the last DROP_LAST."""
    out = np.zeros(n, bool)
    out[:DROP_FIRST] = True
    out[max(n - DROP_LAST, 0):] = True
    return out


def read_session(path: str | Path, tool_json: str | Path | None = None, drop_ends: bool = True) -> DvrkSession:
    """Read one recording folder of the dVRK tool, either layout (:func:`read_sweeps`); rows in
    the sweeps' order (time, else file names: ``order`` says which). A row is the mean of a
    pose's readings; the mask is 1 at the swept joint, except (``drop_ends``) at each sweep's
    first DROP_FIRST and last DROP_LAST poses, the tool's own choice (``dropped`` marks them;
    docs/dvrk-tool.md measures why: the first poses are reached moving the other way). The
    tool's json: ``tool_json`` if given, else :func:`choose_tool_json` (``notes`` says which when
    it is not ``gc-<ARM>-<SN>.json``). Every problem raises a one-line ValueError
    (FileNotFoundError for a missing folder or file) naming the file; no row is deleted."""
    path = Path(path)
    info, sweeps, layout = read_sweeps(path)
    limits = _limits(path / info["reader"]["plan"], info)
    n = [len(s.commanded) for s in sweeps]
    cat = lambda f: np.concatenate([f(s) for s in sweeps])  # noqa: E731
    q, tau = cat(lambda s: s.position[:, :DOF].mean(2)), cat(lambda s: s.effort[:, :DOF].mean(2))
    spread, cmd = cat(lambda s: s.effort[:, :DOF].std(2, ddof=1)), cat(lambda s: s.commanded[:, :DOF])
    swept = np.repeat([s.joint for s in sweeps], n).astype(int)
    direction = np.repeat([s.direction for s in sweeps], n)
    dropped = (np.concatenate([end_poses(k) for k in n]) if drop_ends else np.zeros(len(swept), bool))
    rows = np.arange(len(swept))
    u = np.ones((len(swept), DOF), np.float32)
    u[rows, swept] = direction
    mask = np.zeros((len(swept), DOF), np.float32)
    mask[rows, swept] = (~dropped).astype(np.float32)
    samples = Samples(q.astype(np.float32), u, tau.astype(np.float32), mask)
    files = tuple((s.file, s.joint, s.direction, s.theta, k, None if s.time is None else s.time.isoformat())
                  for s, k in zip(sweeps, n))
    times = [s.time for s in sweeps if s.time is not None]
    span = (max(times) - min(times)).total_seconds() if len(times) == len(sweeps) > 1 else float("nan")
    gc, note = choose_tool_json(path, info["ARM_NAME"], info["SN"], tool_json)
    notes = (() if note is None else (note,)) + (() if info["reader"]["order"].startswith("time")
                                                 else (f"{path.name}: sweeps ordered by {info['reader']['order']}",))
    return DvrkSession(f"{info['ARM_NAME']}_{info['SN']}", path, samples, spread, swept,
                       np.repeat(np.arange(len(sweeps)), n), files, gc, limits, info,
                       span / len(swept) if np.isfinite(span) else float("nan"), cmd,
                       layout, info["reader"]["order"], dropped, notes, tuple(sweeps))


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
        strict_direction(session.path / rel, cmd[seg, j], j, u)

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


__all__ = ["ARMS", "CHECKS", "DROP_FIRST", "DROP_LAST", "DRIFT_MAX_DEG", "DvrkSession", "FILE_JOINTS", "Flag",
           "INFO_NAME", "PLAN_NAME", "SECONDS_PER_POSE", "SPLITS", "SPLIT_RULE", "SessionReport", "Sweep", "TEST_SPLIT",
           "TRACKING_MAX_DEG", "UNSTEADY_Z", "WORKSPACE_NAME", "check_session", "end_poses", "exclude_flagged",
           "read_session", "read_sweeps", "session_splits", "thresholds"]
