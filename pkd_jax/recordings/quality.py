"""Plausibility checks of measured holding torques, per split and joint.

Four checks, each a pure numpy function judging one split's rows with mask 1 (row indices are
indices into that split's arrays, i.e. the row order of its file(s)):

``torque_limit``  |tau_j| > TORQUE_LIMIT_FACTOR * L_j, with L_j = max(|lo_j|, |hi_j|) of the
                  dVRK json's ``GC_controller.safe_lower/upper_torque_limit`` (7 entries, the
                  7th unused). Clean data exceed the clamps somewhat; the largest
                  max |tau_j| / L_j measured on the shared arms is 1.745 (MTML_34863,
                  uniform/N4, joint 6; joint 1 reaches 1.585 on random/N160) and 1.047 on
                  MTML_41878 (whose json keeps the default limits +-1; joint 2), so the factor
                  2.5 leaves a margin of 1.43 and still flags a reading at 3 L_j.
``outlier``       robust z-score of tau per split and joint, z = |tau - median| / s with
                  s = max(MAD_TO_SIGMA * MAD, OUTLIER_MIN_SIGMA); flagged when z > OUTLIER_Z.
                  Largest z measured on the clean shared arms: 5.02 (MTMR_28002 uniform/N4,
                  joint 5); MTMLs <= 4.54. The residual against the json PTM was measured too
                  and not used: it is heavy-tailed on clean data (z up to 13.6, MTML_41878
                  random/N400 joint 3; the PTM's own model error), so it would need a
                  threshold near 20, and there is no PTM for MTMR_28002.
``stuck``         >= STUCK_MIN_ROWS rows of one joint carry the same value (relative difference
                  <= STUCK_RTOL, i.e. 2 float32 ulps: equal as stored) while that joint's own
                  position spans more than STUCK_Q_SPAN_DEG over those rows. Clean data repeat
                  values legitimately while the joint itself stands still (the dVRK
                  controller's effort does not change: MTML_34863 joint 5 holds -0.0255 N m in
                  919 rows of uniform/N4 while the other joints move 268 deg); the largest
                  own-joint span of such a group on the shared arms is 0.17 deg (distinct
                  grid positions of a joint are >= 3.6 deg apart on the MTMLs, >= 1.2 deg
                  on MTMR_28002 joint 3, where the coupling limit moves them). An
                  absolute tolerance of even 1e-8 N m merges distinct joint-5 values of
                  different positions on MTML_34863, hence the relative one.
``direction``     u_j of row i contradicts the sign of q_j(i) - q_j(i-1) where that motion
                  exceeds DIRECTION_MIN_STEP_DEG (consecutive rows of one file). This assumes
                  row order = collection order, which holds on the MTML files (100 % of such
                  motions agree) but not on the older MTMR_28002 training files (each pose
                  approached from one side: 75-80 %), so a split is only checked when the
                  median over joints of that agreement is >= DIRECTION_MIN_AGREEMENT; a note
                  says when it is skipped. Smaller motions (0.2-1 deg) agree only ~50 %: noise.
                  Rows with mask 0 still count as visited positions (see direction_rows).
                  It found a loader bug: MTMR_28002 random/N319 rows 93, 94, 236, 237
                  (joint 5) were flagged because q5 = 175.7 / 175.1 deg in the file had been
                  unwrapped from -180 deg (no json for that arm) to -184.3 / -184.9 deg;
                  :mod:`pkd_jax.recordings.dfnn4gcc` now unwraps joint 5 from -90 deg and nothing is flagged.

NaN/inf rows never get here: :func:`pkd_jax.recordings.dfnn4gcc.read_mat` rejects them. Nothing here edits a
split: :func:`exclude` returns a copy with mask 0 on flagged rows (shape unchanged) for
training splits; for test splits use :meth:`QualityReport.keep_mask` to report with and
without the flagged rows.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from pkd_jax.core.types import Samples

TORQUE_LIMIT_FACTOR = 2.5
OUTLIER_Z = 8.0
MAD_TO_SIGMA = 1.4826          # sigma of a normal distribution = 1.4826 * MAD
OUTLIER_MIN_SIGMA = 1e-3       # N m; floor on s (smallest clean MAD-sigma: 0.011 N m)
OUTLIER_MIN_ROWS = 8           # fewer real rows: no robust scale, outlier check skipped
STUCK_MIN_ROWS = 16
STUCK_RTOL = 2.0 ** -22        # relative; float32 has 2**-23 resolution
STUCK_Q_SPAN_DEG = 2.0
DIRECTION_MIN_STEP_DEG = 1.0
DIRECTION_MIN_AGREEMENT = 0.95
REASONS = ("torque_limit", "outlier", "stuck", "direction")


class Flag(NamedTuple):
    """One finding: ``rows`` of ``split`` where ``joint`` (1-based) fails check ``reason``."""

    split: str
    files: tuple           # the file(s) holding those rows, () if unknown
    joint: int             # 1-based joint number
    reason: str            # one of REASONS
    rows: tuple            # row indices into the split (ints, ascending)
    values: tuple          # the offending values at those rows (tau in N m; u for "direction")
    detail: str = ""       # the threshold that was crossed, in words


def safe_limits_from_gc(gc: dict | None, n: int = 6) -> np.ndarray | None:
    """L_j = max(|safe_lower_torque_limit_j|, |safe_upper_torque_limit_j|), j < n; None if absent."""
    if not gc or "safe_upper_torque_limit" not in gc or "safe_lower_torque_limit" not in gc:
        return None
    lo = np.asarray(gc["safe_lower_torque_limit"], np.float64)
    hi = np.asarray(gc["safe_upper_torque_limit"], np.float64)
    if lo.shape[0] < n or hi.shape[0] < n:
        raise ValueError(f"GC_controller.safe_lower/upper_torque_limit need >= {n} entries, "
                         f"have {lo.shape[0]} and {hi.shape[0]}")
    if not (np.all(np.isfinite(lo[:n])) and np.all(np.isfinite(hi[:n]))):
        raise ValueError("GC_controller.safe_lower/upper_torque_limit contain NaN or inf")
    return np.maximum(np.abs(lo[:n]), np.abs(hi[:n]))


def torque_limit_rows(tau: np.ndarray, limits: np.ndarray) -> list[tuple[int, np.ndarray, str]]:
    """(joint index, rows, detail) with |tau_j| > TORQUE_LIMIT_FACTOR * L_j; joints with L_j <= 0 skipped."""
    out = []
    for j, lim in enumerate(limits):
        if lim <= 0:
            continue
        r = np.nonzero(np.abs(tau[:, j]) > TORQUE_LIMIT_FACTOR * lim)[0]
        if r.size:
            out.append((j, r, f"|tau| > {TORQUE_LIMIT_FACTOR} x safe limit {lim:.4g} N m"))
    return out


def robust_z(x: np.ndarray) -> np.ndarray:
    """|x - median| / max(MAD_TO_SIGMA * MAD, OUTLIER_MIN_SIGMA), per column."""
    med = np.median(x, 0)
    s = np.maximum(MAD_TO_SIGMA * np.median(np.abs(x - med), 0), OUTLIER_MIN_SIGMA)
    return np.abs(x - med) / s


def outlier_rows(tau: np.ndarray) -> list[tuple[int, np.ndarray, str]]:
    """(joint index, rows, detail) with robust z of tau > OUTLIER_Z (needs >= OUTLIER_MIN_ROWS rows)."""
    if len(tau) < OUTLIER_MIN_ROWS:
        return []
    z = robust_z(tau)
    return [(j, r, f"robust z > {OUTLIER_Z} (median {np.median(tau[:, j]):.4g} N m)")
            for j in range(tau.shape[1]) if (r := np.nonzero(z[:, j] > OUTLIER_Z)[0]).size]


def equal_value_groups(v: np.ndarray) -> list[np.ndarray]:
    """Row groups of >= STUCK_MIN_ROWS equal values: sorted values chained while the gap between
    neighbours is <= STUCK_RTOL * |value|."""
    order = np.argsort(v, kind="stable")
    sv = v[order]
    breaks = np.nonzero(np.diff(sv) > STUCK_RTOL * np.abs(sv[1:]))[0] + 1
    return [np.sort(g) for g in np.split(order, breaks) if g.size >= STUCK_MIN_ROWS]


def stuck_rows(tau: np.ndarray, q: np.ndarray) -> list[tuple[int, np.ndarray, str]]:
    """(joint index, rows, detail) per group of equal tau_j whose own q_j spans > STUCK_Q_SPAN_DEG."""
    out = []
    for j in range(tau.shape[1]):
        for g in equal_value_groups(tau[:, j]):
            span = float(np.degrees(np.ptp(q[g, j])))
            if span > STUCK_Q_SPAN_DEG:
                out.append((j, g, f"{g.size} rows read {tau[g[0], j]:.6g} N m while joint moved "
                                  f"{span:.1f} deg > {STUCK_Q_SPAN_DEG} deg"))
    return out


def _pairs(n: int, segments: Sequence[int]) -> np.ndarray:
    """Indices i (into n rows) with row i-1 in the same segment; ``segments`` = rows per file."""
    first = np.cumsum([0, *segments])[:-1]
    i = np.arange(1, n)
    return i[~np.isin(i, first)]


def direction_rows(q: np.ndarray, u: np.ndarray, segments: Sequence[int],
                   real: np.ndarray | None = None) -> tuple[list, str | None]:
    """(joint index, rows, detail) where u_j contradicts the motion into that row, and a note
    (None when the check ran) saying why the split was skipped.

    Only rows in ``real`` (default all) are judged, but every row of a file counts as a
    visited position: a row excluded (mask 0) still sits between its neighbours in time."""
    i = _pairs(len(q), segments)
    if real is not None:
        i = i[np.asarray(real, bool)[i]]
    dq = q[i] - q[i - 1]
    moved = np.abs(dq) > np.radians(DIRECTION_MIN_STEP_DEG)
    wrong = moved & (u[i] != (dq > 0))
    has = moved.any(0)
    if not has.any():
        return [], "direction check skipped: no joint moves between consecutive rows"
    agree = 1.0 - wrong[:, has].sum(0) / moved[:, has].sum(0)
    if np.median(agree) < DIRECTION_MIN_AGREEMENT:
        return [], ("direction check skipped: row order is not motion order (u agrees with the "
                    f"motion between consecutive rows in {np.round(100 * agree, 1).tolist()} % per "
                    f"joint; median < {100 * DIRECTION_MIN_AGREEMENT:.0f} %)")
    return [(j, i[wrong[:, j]], f"u contradicts the sign of a > {DIRECTION_MIN_STEP_DEG} deg motion "
             "from the previous row") for j in range(q.shape[1]) if wrong[:, j].any()], None


def _files_of(rows: np.ndarray, files: Sequence[tuple[str, int]]) -> tuple:
    if not files:
        return ()
    edges = np.cumsum([0, *(n for _, n in files)])
    return tuple(f for (f, _), a, b in zip(files, edges[:-1], edges[1:]) if np.any((rows >= a) & (rows < b)))


def _validate(name: str, n: int, n_joints: int, files, safe_limits) -> None:
    for f in files:
        if not (isinstance(f, (tuple, list)) and len(f) == 2 and isinstance(f[1], (int, np.integer))):
            raise ValueError(f"split '{name}': files must be (path, rows) pairs (ArmData.split_files), got {f!r}")
    if files and sum(k for _, k in files) != n:
        raise ValueError(f"split '{name}': files hold {sum(k for _, k in files)} rows, the split {n}")
    if safe_limits is not None and len(safe_limits) != n_joints:
        raise ValueError(f"split '{name}': {len(safe_limits)} safe torque limits for {n_joints} joints")


def _check(s: Samples, name: str, files: Sequence[tuple[str, int]] = (),
           safe_limits: np.ndarray | None = None) -> tuple[list[Flag], list[str]]:
    """Flags and notes (skipped checks) of one split."""
    q, u, tau = (np.asarray(a, np.float64) for a in (s.q, s.u, s.tau))
    mask = np.asarray(s.mask) > 0
    n = len(q)
    _validate(name, n, tau.shape[1], files, safe_limits)
    real = np.nonzero(mask)[0]
    found, notes = [], []       # (reason, joint index, rows into the split, detail)
    if safe_limits is not None:
        found += [("torque_limit", j, real[r], d) for j, r, d in torque_limit_rows(tau[real], safe_limits)]
    else:
        notes.append(f"{name}: torque_limit check skipped: no safe torque limits (no dVRK json)")
    if real.size < OUTLIER_MIN_ROWS:
        notes.append(f"{name}: outlier check skipped: {real.size} rows < {OUTLIER_MIN_ROWS}")
    found += [("outlier", j, real[r], d) for j, r, d in outlier_rows(tau[real])]
    found += [("stuck", j, real[r], d) for j, r, d in stuck_rows(tau[real], q[real])]
    d, note = direction_rows(q, u, [k for _, k in files] or [n], mask)
    found += [("direction", *f) for f in d]
    if note:
        notes.append(f"{name}: {note}")
    flags = []
    for reason, j, rows, detail in found:
        vals = (u if reason == "direction" else tau)[rows, j]
        flags.append(Flag(name, _files_of(rows, files), j + 1, reason, tuple(int(x) for x in rows),
                          tuple(float(x) for x in vals), detail))
    return flags, notes


def check_split(s: Samples, name: str, files: Sequence[tuple[str, int]] = (),
                safe_limits: np.ndarray | None = None) -> list[Flag]:
    """All checks on one split's real rows (mask 1).

    ``files``: ((path, rows), ...) making the split in row order (``ArmData.split_files``);
    it names the file of each flag and keeps the direction check inside one file.
    ``safe_limits``: L_j per joint (:func:`safe_limits_from_gc`); None skips ``torque_limit``.
    """
    return _check(s, name, files, safe_limits)[0]


def flagged_mask(flags: Sequence[Flag], n: int, split: str | None = None) -> np.ndarray:
    """Boolean (n,): True on rows named by ``flags`` (of ``split`` when given).

    Without ``split`` all flags must belong to one split (ValueError naming them otherwise)."""
    flags = [f for f in flags if split is None or f.split == split]
    names = sorted({f.split for f in flags})
    if len(names) > 1:
        raise ValueError(f"flags of several splits {names}; pass split=")
    out = np.zeros(n, bool)
    for f in flags:
        r = np.asarray(f.rows, int)
        if r.size and (r.min() < 0 or r.max() >= n):
            raise ValueError(f"flag of split '{f.split}' names row {int(r.max())}, the split has {n} rows")
        out[r] = True
    return out


def exclude(s: Samples, flags: Sequence[Flag], split: str | None = None) -> Samples:
    """The same Samples with mask 0 on flagged rows; no row is deleted (shapes unchanged).

    Meant for training splits; test splits are reported with and without their flagged rows
    instead (:meth:`QualityReport.keep_mask`)."""
    bad = flagged_mask(flags, int(s.mask.shape[0]), split)
    return s._replace(mask=s.mask * np.asarray(~bad, np.asarray(s.mask).dtype))


class QualityReport(NamedTuple):
    """All flags of one arm, the rows and files of each split, and notes on skipped checks."""

    arm: str
    n_rows: dict           # split -> rows
    files: dict            # split -> ((path, rows), ...)
    flags: tuple           # Flag, ...
    notes: tuple           # str, ...

    def flagged(self, split: str) -> np.ndarray:
        """Boolean mask of the flagged rows of ``split``."""
        if split not in self.n_rows:
            raise KeyError(f"no split '{split}' in the quality report of {self.arm} (has {sorted(self.n_rows)})")
        return flagged_mask(self.flags, self.n_rows[split], split)

    def keep_mask(self, split: str) -> np.ndarray:
        """Boolean mask of the unflagged rows of ``split`` (e.g. RRMSE without flagged test rows)."""
        return ~self.flagged(split)

    def to_json(self) -> dict:
        """Per split: rows, files, flagged-row count, and per joint and reason the rows
        (JSON-serialisable; for ``results.json`` under ``data_quality``)."""
        splits = {}
        for name, n in self.n_rows.items():
            joints: dict = {}
            for f in (f for f in self.flags if f.split == name):
                e = joints.setdefault(str(f.joint), {}).setdefault(
                    f.reason, {"count": 0, "rows": [], "detail": []})
                e["rows"] = sorted(set(e["rows"]) | set(f.rows))
                e["count"] = len(e["rows"])
                e["detail"].append(f.detail)
            splits[name] = {"rows": n, "files": [list(x) for x in self.files.get(name, ())],
                            "flagged_rows": int(self.flagged(name).sum()), "joints": joints}
        return {"arm": self.arm, "thresholds": thresholds(), "splits": splits, "notes": list(self.notes)}

    def summary_line(self) -> str:
        """One console line: clean, or the flagged rows per split with joint:reason counts."""
        parts = []
        for name, n in self.n_rows.items():
            fs = [f for f in self.flags if f.split == name]
            if fs:
                what = ", ".join(f"j{f.joint} {f.reason} {len(f.rows)}" for f in fs)
                parts.append(f"{name}: {int(self.flagged(name).sum())}/{n} rows ({what})")
        if not parts:
            return (f"data quality {self.arm}: no implausible rows in {len(self.n_rows)} splits "
                    f"({sum(self.n_rows.values())} rows)")
        return f"WARNING data quality {self.arm}: " + "; ".join(parts)


def thresholds() -> dict:
    """The named thresholds, for the record."""
    return {"TORQUE_LIMIT_FACTOR": TORQUE_LIMIT_FACTOR, "OUTLIER_Z": OUTLIER_Z, "MAD_TO_SIGMA": MAD_TO_SIGMA,
            "OUTLIER_MIN_SIGMA": OUTLIER_MIN_SIGMA, "OUTLIER_MIN_ROWS": OUTLIER_MIN_ROWS,
            "STUCK_MIN_ROWS": STUCK_MIN_ROWS, "STUCK_RTOL": STUCK_RTOL, "STUCK_Q_SPAN_DEG": STUCK_Q_SPAN_DEG,
            "DIRECTION_MIN_STEP_DEG": DIRECTION_MIN_STEP_DEG, "DIRECTION_MIN_AGREEMENT": DIRECTION_MIN_AGREEMENT}


def check_arm(arm) -> QualityReport:
    """All checks on every split of an :class:`pkd_jax.recordings.dfnn4gcc.ArmData` (safe torque limits from
    its dVRK json's ``GC_controller`` where present). Nothing is edited."""
    flags, notes, n_rows, files = [], [], {}, {}
    for name, s in arm.splits.items():
        fs = tuple((arm.split_files or {}).get(name, ()))
        f, nt = _check(s, name, fs, safe_limits_from_gc(arm.gc_controller, int(s.tau.shape[1])))
        flags += f
        notes += nt
        n_rows[name], files[name] = int(s.tau.shape[0]), fs
    return QualityReport(arm.name, n_rows, files, tuple(flags), tuple(notes))
