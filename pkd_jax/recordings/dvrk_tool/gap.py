"""The direction gap of a sweep's poses: how far a pose's torque is from the other direction's.

At one commanded angle of the swept joint and one held angle (theta), the holding torque of a
data_pos sweep and of a data_neg sweep differ by the joint's friction hysteresis when each pose
is reached moving in its folder's direction. The tool reaches a sweep's first pose from the far
end of the previous sweep, moving the other way, so there the gap shrinks or flips; a few poses
on it has built up again. :func:`direction_gap` measures the mean gap
tau(pos sweep) - tau(neg sweep) of the swept joint by pose index (first, second, third, mid,
last) of one direction's sweeps, each pose matched with the mean over the other direction's
sweeps of the same theta at the same commanded angle; tau is the mean of a pose's readings.
"""
from __future__ import annotations

import numpy as np

from pkd_jax.recordings.dvrk_tool.sweeps import DOF, Sweep

POSES = ("first", "second", "third", "mid", "last", "kept")
"""Pose labels: indices 0, 1, 2, n // 2, n - 1 of a sweep of n, and "kept" every pose the tool
keeps (indices 2 ... n - 2, ``mlse.m``)."""
ANGLE_DECIMALS = 9            # rad: commanded angles equal to 1e-9 rad are the same pose of the plan


def _pose_indices(label: str, n: int) -> range:
    if label == "kept":
        return range(2, n - 1)
    i = {"first": 0, "second": 1, "third": 2, "mid": n // 2, "last": n - 1}[label]
    return range(i, i + 1) if i < n else range(0)


def direction_gap(sweeps: list[Sweep], joint: int, by: int = 1) -> dict[str, tuple[float, int]]:
    """{pose label: (mean gap tau(pos) - tau(neg) in N m, pairs averaged)} of ``joint`` (0-based)
    over its sweeps of direction ``by`` (1: by the pos sweep's pose index, 0: by the neg
    sweep's); a label a sweep is too short for, or with no matching pose, is left out of its mean
    (nan and 0 pairs if none)."""
    own = [s for s in sweeps if s.joint == joint and s.direction == by]
    other: dict = {}
    for s in sweeps:
        if s.joint == joint and s.direction != by:
            tau = s.effort[:, joint].mean(1)
            for c, t in zip(np.round(s.commanded[:, joint], ANGLE_DECIMALS), tau):
                other.setdefault((s.theta, c), []).append(t)
    sign = 1.0 if by == 1 else -1.0
    out = {}
    for label in POSES:
        gaps = []
        for s in own:
            for i in _pose_indices(label, len(s.commanded)):
                ref = other.get((s.theta, np.round(s.commanded[i, joint], ANGLE_DECIMALS)))
                if ref:
                    gaps.append(sign * (s.effort[i, joint].mean() - np.mean(ref)))
        out[label] = (float(np.mean(gaps)) if gaps else float("nan"), len(gaps))
    return out


def gap_table(sweeps: list[Sweep]) -> dict[int, dict[int, dict[str, tuple[float, int]]]]:
    """{joint (0-based): {by (1 pos, 0 neg): direction_gap}} for every joint with sweeps of both directions."""
    joints = sorted({s.joint for s in sweeps if s.joint < DOF})
    return {j: {by: direction_gap(sweeps, j, by) for by in (1, 0)} for j in joints
            if {s.direction for s in sweeps if s.joint == j} == {0, 1}}


def gap_markdown(table: dict) -> str:
    """The table as markdown rows: one per joint and direction, the gaps in N m (3 decimals)."""
    lines = ["| joint | by the pose of | " + " | ".join(POSES) + " |", "|---|---|" + "---|" * len(POSES)]
    for j, row in table.items():
        for by, gaps in row.items():
            lines.append(f"| {j + 1} | {'pos' if by else 'neg'} sweep | "
                         + " | ".join(f"{gaps[k][0]:+.3f}" for k in POSES) + " |")
    return "\n".join(lines)


__all__ = ["ANGLE_DECIMALS", "POSES", "direction_gap", "gap_markdown", "gap_table"]
