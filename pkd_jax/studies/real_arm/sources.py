"""The data a real-arm study runs on, prepared once: an arm folder (DFNN4GCC layout: training
grid, early-stopping, selection and test splits, quality flags, the teacher), a dVRK tool
recording folder (its sweeps with per-joint masks, whole-sweep splits, the tool's json; the
tool's own identification replayed on it), or recordings of any arm in the table format.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from pkd_jax.arms.mjcf import load_mjcf_arm
from pkd_jax.core.files import read_json
from pkd_jax.core.types import Samples
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.real_source import entries, prepare_arm, test_splits
from pkd_jax.experiment.store import (
    array_digest,
    file_digest,
)
from pkd_jax.recordings.dfnn4gcc import REVOLUTE, ArmData, read_limits_config
from pkd_jax.recordings.dvrk_session import (
    SPLIT_RULE,
    TEST_SPLIT,
    DvrkSession,
    check_session,
    exclude_flagged,
    session_splits,
)
from pkd_jax.recordings.quality import QualityReport, check_arm, exclude
from pkd_jax.recordings.splits import SELECTION_RULE, pick_splits, training_split
from pkd_jax.recordings.table import read_recordings
from pkd_jax.studies.real_arm.config import RealConfig
from pkd_jax.teacher.dvrk_tool_fit import json_vector, reproduction_report
from pkd_jax.teacher.mjcf_basis import mjcf_potential_basis
from pkd_jax.teacher.mlse4pol import from_dvrk_json, psi_mtm, sample_ptm


class RealStudy(NamedTuple):
    arm: ArmData
    rc: RealConfig
    valid_name: str
    train: object
    valid: object         # the early-stopping part of the validation recording
    select: object        # its selection part (pkd_jax.recordings.splits.validation_roles)
    tests: dict           # short name ("N40") -> Samples
    theta: object         # the PTM
    ptm_info: dict
    init_keys: jax.Array
    ptm_sets: object      # (seeds, T_p, n) teacher samples
    base: dict
    quality: QualityReport  # implausible rows of every split (pkd_jax.recordings.quality)
    psi: object = psi_mtm   # the teacher's potential basis (the MTM's, or an MJCF arm's)
    revolute: tuple = REVOLUTE
    basis: str | None = "mtm"   # its name in the numpy predictor (None: the file cannot carry this teacher)
    rule: str | None = None     # the roles of the splits, where not those of pkd_jax.recordings.splits
    session: object = None      # the dVRK tool's session trained on (pkd_jax.recordings.dvrk_session), if any


def prepare(arm: ArmData, rc: RealConfig, psi=None) -> RealStudy:
    """Splits, quality flags, the teacher and its samples of one arm. ``psi``: the teacher's
    potential basis (default the MTM's, for a 6-joint arm; another arm needs its own, e.g.
    :func:`pkd_jax.teacher.mjcf_basis.mjcf_potential_basis` of its MJCF)."""
    train_name = training_split(arm.splits)
    valid_name, _ = pick_splits(arm.splits)
    n = int(arm.splits[train_name].q.shape[-1])
    if psi is None and n != 6:
        raise ValueError(f"{arm.name} has {n} joints: the MTM's teacher basis needs 6; give the arm's MJCF (--mjcf)")
    basis = "mtm" if psi is None else None
    psi = psi_mtm if psi is None else psi
    if arm.gc_json is not None and n != 6:
        raise ValueError(f"{arm.name}: a dVRK gc json describes a 6-joint MTM, the recordings have {n} joints")
    src = prepare_arm(arm, keep_outliers=rc.keep_outliers, psi=psi)
    train, valid, select, tests, quality = src.train, src.valid, src.select, src.tests, src.quality
    theta, ptm_info = src.theta, src.ptm_info
    progress(f"{arm.name}: train {train_name} ({entries(train)}), {valid_name}: early stopping {entries(valid)} + "
             f"selection {entries(select)}, tests {', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}; "
             f"limits {arm.limits_source}")
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(rc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, rc.T_p, arm.limits, psi))(ptm_keys)
    base = {"arm": arm.name, "seeds": rc.seeds, "T_p": rc.T_p, "max_epochs": rc.max_epochs, "cell_format": 3,
            "roles": SELECTION_RULE.format(valid=valid_name),
            "excluded_rows": {k: int(quality.flagged(k).sum()) for k in (train_name, valid_name)
                              if not rc.keep_outliers}}
    if basis is None:
        base["basis"] = list(getattr(psi, "names", [])) or repr(psi)
    return RealStudy(arm, rc, valid_name, train, valid, select, tests, theta, ptm_info, init_keys, ptm_sets, base,
                     quality, psi, (True,) * n, basis)


SESSION_RULE = ("a dVRK tool session: training on its sweeps, early stopping and grid choices on the held-out "
                "sweeps session/valid ({split_rule}); the selected row on {select}; a joint's torque counts "
                "only in the sweeps that move it (its direction known); tests: {tests}")


def prepare_session(session: DvrkSession, arm: ArmData | None, rc: RealConfig) -> RealStudy:
    """A study trained on the dVRK tool's own recordings (:mod:`pkd_jax.recordings.dvrk_session`):
    training, early-stopping and selection sweeps from the session by its rule (whole sweeps,
    :func:`~pkd_jax.recordings.dvrk_session.session_splits`), each row's torque counted only at
    its swept joint (the per-joint mask); the teacher is the json the tool identified from the
    same session; teacher samples inside the session plan's limits.

    With an arm folder ``arm``: the selected row is chosen on its validation recording
    (:func:`pkd_jax.recordings.splits.pick_splits`: ``random/N160``, MTMR_28002 ``random/N10``),
    random poses like the console's, all of its rows (early stopping is on the session's
    sweeps); the session's select sweeps train too; tests are the arm folder's other random
    splits. Without: the selected row on the held-out sweeps ``session/select``, tests on
    ``session/test``. Held-out sweeps are lines through the same few poses as the training
    sweeps, so a choice on them favours what fits those lines (docs/dvrk-tool.md measures
    this). Rows flagged by :func:`~pkd_jax.recordings.dvrk_session.check_session` leave
    training and selection."""
    if session.gc_json is None:
        raise ValueError(f"{session.path}: the session has no gc-*.json (the tool's identified json is its teacher)")
    report = check_session(session)
    progress(report.summary_line())
    samples = session.samples if rc.keep_outliers else exclude_flagged(session, report)
    parts = session_splits(session, samples=samples, test=arm is None)
    train, valid, select = parts["session/train"], parts["session/valid"], parts["session/select"]
    if arm is not None:
        if arm.name != session.name:
            raise ValueError(f"the session {session.path} is of {session.name}, the arm folder of {arm.name}")
        quality = check_arm(arm)
        valid_name, test_names = pick_splits({k: v for k, v in arm.splits.items() if k.startswith("random/")})
        select = arm.splits[valid_name] if rc.keep_outliers else exclude(arm.splits[valid_name], quality.flags, valid_name)
        train = Samples(*(np.concatenate([np.asarray(a), np.asarray(b)])
                          for a, b in zip(train, parts["session/select"])))
        tests = test_splits(arm, quality, test_names)
        split_files = {k: v for k, v in (arm.split_files or {}).items() if k in test_names + [valid_name]}
    else:
        quality = QualityReport(session.name, {}, {}, (), ("no arm folder: tested on the session's held-out sweeps",))
        valid_name, test_names = "session/select", []
        tests = {"session-test": parts[TEST_SPLIT]}
        split_files = {}
    split_files["session"] = tuple((str(session.path / f[0]), int(f[4])) for f in session.files)
    gc = read_json(session.gc_json, "the session's gc json").get("GC_controller")
    sarm = ArmData(session.name, {**parts, **({} if arm is None else {k: arm.splits[k] for k in [valid_name] + test_names})},
                   session.limits, "the session's sweep plan (dataCollection_info.json)", session.gc_json,
                   gc if isinstance(gc, dict) else None, split_files)
    n_of = lambda x: int(np.asarray(x.mask).sum())  # noqa: E731
    progress(f"{session.name}: session {session.path.name}: train {n_of(train)}, early stopping {n_of(valid)}, "
             f"selection {n_of(select)} joint torques (rows x known joints); tests "
             f"{', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}")
    theta = from_dvrk_json(session.gc_json)
    ptm_info = {"source": f"{session.gc_json.name} (the dVRK tool's json of the session)"}
    rule = SESSION_RULE.format(split_rule=SPLIT_RULE,
                               select=f"{valid_name} of the arm folder (all rows)" if arm is not None else
                               "the held-out sweeps session/select",
                               tests="the other random splits of the arm folder" if arm is not None
                               else "the held-out sweeps session/test")
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(rc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, rc.T_p, session.limits, psi_mtm))(ptm_keys)
    base = {"arm": session.name, "seeds": rc.seeds, "T_p": rc.T_p, "max_epochs": rc.max_epochs, "cell_format": 3,
            "roles": rule, "session": session.path.name,
            "excluded_entries": 0 if rc.keep_outliers else int(np.asarray(report.flagged()).sum())}
    return RealStudy(sarm, rc, valid_name, train, valid, select, tests, theta, ptm_info,
                     init_keys, ptm_sets, base, quality, psi_mtm, REVOLUTE, "mtm", rule, session)


def session_inputs(st: RealStudy) -> dict[str, str]:
    """Digests of what a session study's cells depend on beyond its files: the per-joint masks
    of the rows that train, early-stop and select (the tool's dropped poses, the flags) and the
    tool's json (the teacher)."""
    masks = {k: np.asarray(s.mask) for k, s in (("train", st.train), ("valid", st.valid), ("select", st.select))}
    return {"session_masks": array_digest(np.concatenate([m.reshape(-1) for m in masks.values()])),
            "tool_json": file_digest(st.arm.gc_json)}


def tool_reproduction(session: DvrkSession, tests: dict) -> dict:
    """The dVRK tool's identification replayed on the session's own sweeps
    (:func:`pkd_jax.teacher.dvrk_tool_fit.reproduction_report`: ``mlse.m`` for the MATLAB layout,
    the ROS 2 port's ``identify_params`` for the npz layout) against the json of the session,
    both scored on the study's test splits: the check that the reader reads what the tool read."""
    gc = read_json(session.gc_json, "the session's gc json")
    if not isinstance(gc.get("lse"), dict):
        why = f"{session.gc_json.name} has no 'lse' section (the tool's fit settings): the identification cannot be replayed"
        progress(f"WARNING {why}")
        return {"skipped": why}
    layout = session.layout
    rep = reproduction_report(session.sweeps, gc, json_vector(gc), tests,
                              variant="python" if layout == "ros2" else "matlab")
    test = "; ".join(f"{k} {v['reproduced_avg_rrmse']:.2f} vs the json's {v['tool_json_avg_rrmse']:.2f} %"
                     for k, v in rep["test"].items())
    progress(f"the tool's identification replayed on {session.path.name} ({layout} layout): {rep['n_agree']}/"
             f"{rep['n_params']} parameters within 1 % of {session.gc_json.name} (largest relative difference "
             f"{rep['max_rel_diff']:.2g}); {test}")
    return {"layout": layout, **rep}


def recordings_arm(path: str | Path, mjcf: str | Path | None = None, limits_json: str | Path | None = None):
    """(ArmData, teacher basis or None, record) of recordings in the table format
    (:func:`pkd_jax.recordings.table.read_recordings`): limits from ``limits_json`` (a dVRK
    collection config), else the MJCF's joint ranges, else read off the data; the teacher's
    basis derived from the MJCF (:func:`pkd_jax.teacher.mjcf_basis.mjcf_potential_basis`), or
    None (the MTM's, for 6 joints)."""
    limits, sim_arm = None, None
    if mjcf is not None:
        sim_arm = load_mjcf_arm(mjcf, disturbance="file")
        limits = sim_arm.limits
    if limits_json is not None:
        limits = read_limits_config(limits_json)
    arm = read_recordings(path, limits=limits, arm_name=Path(path).stem)
    if sim_arm is not None and sim_arm.n != int(next(iter(arm.splits.values())).q.shape[-1]):
        raise ValueError(f"{mjcf}: {sim_arm.n} hinge joints, the recordings {path} have "
                         f"{int(next(iter(arm.splits.values())).q.shape[-1])}")
    psi = None if sim_arm is None else mjcf_potential_basis(sim_arm)
    record = {"recordings": str(path), "mjcf": None if mjcf is None else str(mjcf),
              "limits": arm.limits_source if limits_json is None else str(limits_json),
              "basis": "mtm" if psi is None else list(psi.names)}
    return arm, psi, record
