"""A real arm's recordings in their roles, with its teacher: the one preparation that every study
on a real arm's folder shares (the real-arm study, the pose-efficiency study's pool, the dirty-data
study through the real-arm study).

The roles are :mod:`pkd_jax.recordings.splits`'s: training (``uniform/N4``), the validation
recording's even rows for early stopping and its odd rows for selection, the other random
recordings for the tests. Rows flagged by :func:`pkd_jax.recordings.quality.check_arm` leave
training and validation (mask 0, reported) unless ``keep_outliers``; a test split is never
edited, and one with flagged rows is also given without them (``<split>-unflagged``). The
teacher is the arm's dVRK json, or, where it has none, least squares on the training rows with
order and ridge chosen on the early-stopping rows (:func:`pkd_jax.teacher.mlse4pol.identify_on_valid`).
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from pkd_jax.core.types import Samples
from pkd_jax.experiment.progress import progress
from pkd_jax.recordings.dfnn4gcc import ArmData, load_arm_dir
from pkd_jax.recordings.quality import QualityReport, check_arm, exclude
from pkd_jax.recordings.splits import pick_splits, training_split, validation_roles
from pkd_jax.teacher.mlse4pol import PTMParams, from_dvrk_json, identify_on_valid, psi_mtm


class RealSource(NamedTuple):
    """One real arm's rows in their roles and its teacher."""

    arm: ArmData
    train_name: str            # the training split's name (``uniform/N4``)
    valid_name: str            # the validation recording's name (``random/N160``; MTMR_28002 ``random/N10``)
    train: Samples             # training rows (flagged rows masked unless keep_outliers)
    valid: Samples             # early-stopping rows: the validation recording's even rows
    select: Samples            # selection rows: its odd rows, seen by no training run
    tests: dict                # test split name (``N400``, ...) -> Samples, and ``<name>-unflagged`` where flagged
    quality: QualityReport
    theta: PTMParams           # the teacher
    ptm_info: dict             # where the teacher came from (``source``, and the least squares' choices)


def prepare_arm(arm: ArmData | str | Path, keep_outliers: bool = False, psi=None) -> RealSource:
    """The rows of an arm (an :class:`~pkd_jax.recordings.dfnn4gcc.ArmData` or its folder) in their
    roles, and its teacher (module docstring). ``psi``: the teacher's potential basis for the least
    squares where the arm has no json (default the MTM's). Prints the quality summary and the
    teacher's source."""
    if not isinstance(arm, ArmData):
        arm = load_arm_dir(arm)
    train_name = training_split(arm.splits)
    valid_name, test_names = pick_splits(arm.splits)
    quality = check_arm(arm)
    progress(quality.summary_line())
    train, valid_all = arm.splits[train_name], arm.splits[valid_name]
    if not keep_outliers:
        train = exclude(train, quality.flags, train_name)
        valid_all = exclude(valid_all, quality.flags, valid_name)
    valid, select = validation_roles(valid_all)
    tests = test_splits(arm, quality, test_names)
    if arm.gc_json is not None:
        theta, ptm_info = from_dvrk_json(arm.gc_json), {"source": arm.gc_json.name}
    else:
        theta, ptm_info = identify_on_valid(train, valid, psi_mtm if psi is None else psi)
        ptm_info["source"] = f"least squares on {train_name}, order and ridge chosen on the even rows of {valid_name}"
    progress(f"PTM: {ptm_info}")
    return RealSource(arm, train_name, valid_name, train, valid, select, tests, quality, theta, ptm_info)


def test_splits(arm: ArmData, quality: QualityReport, names) -> dict[str, Samples]:
    """The test splits ``names`` of an arm, never edited (``random/N400`` -> ``N400``), and each one
    with flagged rows also without them (``N400-unflagged``)."""
    tests = {k.split("/")[-1]: arm.splits[k] for k in names}
    for k in names:
        if quality.flagged(k).any():
            tests[k.split("/")[-1] + "-unflagged"] = exclude(arm.splits[k], quality.flags, k)
    return tests


def entries(s: Samples) -> int:
    """Known joint torques of a split (rows x joints with mask 1)."""
    return int(np.asarray(s.mask).sum())


__all__ = ["RealSource", "entries", "prepare_arm", "test_splits"]
