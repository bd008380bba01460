"""Training a pose study's cell: the paper's PKD under the real-arm protocol
(:data:`pkd_jax.experiment.protocols.REAL`, its reference schedule), every seed in one vmapped
call on the same rows, early stopping on the even rows of the validation split, the teacher
samples of seed s drawn with the seed's key from the cell's teacher (:func:`cell_teacher`).

The teacher of a cell: ``json``, the arm's dVRK json (the dVRK tool's own recording), else (the
twin) the least-squares PTM of the full grid; ``rows``, the least-squares PTM of the cell's B
rows only, order and ridge chosen on the early-stopping rows
(:func:`pkd_jax.teacher.mlse4pol.identify_on_valid`): the teacher a user who records B rows has.

Every budget's cell has the same shape (rows padded with mask 0), so one compiled program serves
them all. The members' and the teacher's predictions on the test splits are kept beside the
cell (:func:`pkd_jax.experiment.store.members_path`, their digest in the cell, checked by the
store), for the bootstrap intervals.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.metrics import rrmse
from pkd_jax.core.samples import pad, repeat
from pkd_jax.core.train import config_record
from pkd_jax.core.types import Samples
from pkd_jax.experiment.acquisition import bootstrap_masks
from pkd_jax.experiment.digests import array_digest
from pkd_jax.experiment.learners import cell_spec, learner, train_grid
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.runner import describe_timing
from pkd_jax.experiment.store import members_path, read_members, write_members
from pkd_jax.recordings.dfnn4gcc import REVOLUTE
from pkd_jax.studies.pose_efficiency.config import CELL_FORMAT, TEACHERS, PoseConfig
from pkd_jax.studies.pose_efficiency.sources import Rows, Source
from pkd_jax.teacher.mlse4pol import identify_on_valid, ptm_predict, sample_ptm


class Prepared(NamedTuple):
    """A study's source and settings with what every cell shares: the learner's spec, every
    seed's initialisation and teacher-sample keys, and ``setting``, the training setting every
    cell's stored configuration holds."""

    src: Source
    pc: PoseConfig
    spec: tuple
    init_keys: jax.Array
    ptm_keys: jax.Array
    setting: dict


def prepare(src: Source, pc: PoseConfig) -> Prepared:
    """The learner's spec and every seed's initialisation and teacher-sample keys (as the
    real-arm study draws them: seed s -> PRNGKey(s) split into the two)."""
    for t in pc.teachers:
        if t not in TEACHERS:
            raise ValueError(f"unknown teacher {t!r}; known: {list(TEACHERS)}")
    if pc.replicates < 1:
        raise ValueError(f"PoseConfig.replicates must be >= 1, got {pc.replicates}")
    cfg, hp, grid = spec = cell_spec(learner("PKD"), REAL, revolute=REVOLUTE, max_epochs=pc.max_epochs, beyond=False,
                                     T_p=pc.T_p)
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(pc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    setting = {"arm": src.name, "kind": src.kind, "seeds": pc.seeds, "T_p": pc.T_p, "max_epochs": pc.max_epochs,
               "learner": "PKD", "cfg": config_record(cfg), "hyper": hp, "grid": grid, "cell_format": CELL_FORMAT}
    return Prepared(src, pc, spec, init_keys, ptm_keys, setting)


def teacher_samples(prep: Prepared, theta) -> Samples:
    """(seeds, T_p, n) every seed's teacher samples of ``theta`` (seed s: its own key)."""
    return jax.vmap(lambda k: sample_ptm(k, theta, prep.pc.T_p, prep.src.limits))(prep.ptm_keys)


def rows_digest(rows: Rows) -> str:
    return array_digest(*(np.asarray(x) for x in rows.sys))


def theta_digest(theta) -> str:
    return array_digest(*(np.asarray(x) for x in theta))


_ROWS_TEACHERS: dict = {}


def cell_teacher(src: Source, rows: Rows, teacher: str) -> tuple:
    """(PTMParams, info) of a cell's teacher: ``json``, the source's own (the arm's dVRK json;
    the twin's full-grid least squares); ``rows``, the least squares of the cell's rows only,
    order and ridge chosen on the early-stopping rows (never a test row)."""
    if teacher == "json":
        return src.theta, dict(src.ptm_info)
    if teacher == "rows":
        key = (rows_digest(rows), array_digest(*(np.asarray(x) for x in src.valid)))
        if key not in _ROWS_TEACHERS:          # the fit is a function of these arrays alone
            if len(_ROWS_TEACHERS) >= 512:
                _ROWS_TEACHERS.clear()
            theta, info = identify_on_valid(rows.sys, src.valid)
            info["source"] = (f"least squares on the cell's {int(rows.sys.q.shape[0])} rows, order and ridge "
                              f"chosen on the early-stopping rows")
            _ROWS_TEACHERS[key] = (theta, info)
        theta, info = _ROWS_TEACHERS[key]
        return theta, dict(info)
    raise ValueError(f"unknown teacher {teacher!r}; known: {list(TEACHERS)}")


def train_cell(prep: Prepared, rows: Rows, theta, out: Path, key: str, pad_to: int = 0):
    """Every seed on the same rows (padded to ``pad_to`` rows with mask 0,
    :func:`pkd_jax.core.samples.pad`) with teacher samples of ``theta``, in one vmapped call;
    (cell dict, TrainResult). The members' and the teacher's predictions on every test split go
    to :func:`members_path` (their digest into the cell's ``members_digest``)."""
    src, pc = prep.src, prep.pc
    cfg, hp, grid = prep.spec
    # every budget padded to one row count (mask 0): one compiled program serves all cells
    sys_ = repeat(pad(rows.sys, max(pad_to, int(rows.sys.q.shape[0]))), pc.seeds)
    err, _, pred, res, t = train_grid(cfg, hp, grid, prep.init_keys, sys_,
                                      repeat(src.valid, pc.seeds), src.tests, REVOLUTE, teacher_samples(prep, theta),
                                      group=pc.group)
    preds = {k: np.asarray(pred[k][:, 0], np.float32) for k in src.tests}
    ptm = {k: np.asarray(ptm_predict(theta, s.q, s.u), np.float32) for k, s in src.tests.items()}
    arrays = {**{f"pred_{k}": v for k, v in preds.items()}, **{f"teacher_{k}": v for k, v in ptm.items()}}
    digest = write_members(members_path(out, key), arrays)
    tests = src.tests
    cell = {"rows": int(rows.sys.q.shape[0]), "rows_digest": rows_digest(rows),
            "members_digest": digest,
            "rrmse": {k: {"per_seed": (100 * err[k][:, 0]).round(4).tolist(),
                          "ensemble": (100 * np.asarray(rrmse(jnp.asarray(p.mean(0)), tests[k].tau,
                                                              tests[k].mask))).round(4).tolist(),
                          "teacher": (100 * np.asarray(rrmse(jnp.asarray(ptm[k]), tests[k].tau,
                                                             tests[k].mask))).round(4).tolist()}
                      for k, p in preds.items()},
            "timing": t, "stop_epoch": np.asarray(res.stop_epoch).tolist()}
    if rows.index is not None:
        cell["index"] = np.asarray(rows.index).tolist()
    progress(f"{key}: {describe_timing(t)}; " + ", ".join(
        f"{k} PKD {np.mean(np.asarray(v['per_seed']).mean(-1)):.1f} %, ensemble {np.mean(v['ensemble']):.1f} %, "
        f"teacher {np.mean(v['teacher']):.1f} %" for k, v in cell["rrmse"].items()))
    return cell, res


def bootstrap_members(prep: Prepared, rows: Rows, theta, seed, pad_to: int = 0) -> tuple:
    """The planner's ensemble: every seed on its own bootstrap resample of ``rows``
    (:func:`pkd_jax.experiment.acquisition.bootstrap_masks` with ``seed``; padded to ``pad_to``
    rows as the cells are, so that one program serves both) with teacher samples of ``theta``,
    in one vmapped call; (TrainResult, timing)."""
    src, pc = prep.src, prep.pc
    cfg, hp, grid = prep.spec
    sys_ = pad(rows.sys, max(pad_to, int(rows.sys.q.shape[0])))
    masks = bootstrap_masks(np.asarray(sys_.mask), pc.seeds, seed)
    sys_ = repeat(sys_, pc.seeds)._replace(mask=jnp.asarray(masks, sys_.mask.dtype))
    _, _, _, res, t = train_grid(cfg, hp, grid, prep.init_keys, sys_, repeat(src.valid, pc.seeds), {}, REVOLUTE,
                                 teacher_samples(prep, theta), group=pc.group)
    return res, t


def member_predictions_of(out: Path, key: str) -> dict:
    """{split: (seeds, N, n)} the members' test predictions of a cell (:func:`members_path`)."""
    return read_members(members_path(out, key), "pred_")


def teacher_predictions_of(out: Path, key: str) -> dict:
    """{split: (N, n)} the test predictions of a cell's teacher (:func:`members_path`)."""
    return read_members(members_path(out, key), "teacher_")


__all__ = ["Prepared", "bootstrap_members", "cell_teacher", "member_predictions_of", "prepare", "rows_digest",
           "teacher_predictions_of", "teacher_samples", "theta_digest", "train_cell"]
