"""The study's cells: one vmapped call per learner over seeds x its grid, kept with its members'
parameters and predictions (the store's members file), and the rows each cell gives on a split
(per seed, choices on validation, ensembles as ensembles).
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from pkd_jax.core.metrics import rrmse
from pkd_jax.core.train import config_record, init_params
from pkd_jax.core.types import Stats, encoded_dim
from pkd_jax.experiment.intervals import bootstrap_difference, bootstrap_row, row_errors
from pkd_jax.experiment.learners import CONFIRMED_BLIND, Learner, Profile, cell_spec, learner, learners, train_grid, uses_teacher
from pkd_jax.experiment.plots import curves
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.results import (
    choose_on_valid,
    ensemble_rrmse,
    grid_rows,
    summarise,
)
from pkd_jax.experiment.runner import describe_timing, repeat
from pkd_jax.experiment.store import (
    members_path,
    read_members,
    write_members,
)
from pkd_jax.studies.real_arm.config import ABLATION
from pkd_jax.studies.real_arm.sources import RealStudy
from pkd_jax.teacher.mlse4pol import ptm_predict


class Cell(NamedTuple):
    """One cell of the study: its store key, learner, (cfg, hyper, grid) and stored configuration."""

    key: str
    learner: Learner
    spec: tuple
    config: dict


def study_cells(st: RealStudy, prof: Profile = REAL) -> list[Cell]:
    """Every cell: the registry's learners, then the normalisation ablation of PKD."""
    rc = st.rc
    kw = dict(revolute=st.revolute, max_epochs=rc.max_epochs, beyond=rc.beyond, T_p=rc.T_p, choose_tp=rc.choose_tp,
              teacher_batch=rc.teacher_batch)
    lns = learners(rc.beyond, rc.learners)
    if rc.ablation:
        pkd = learner("PKD")
        lns += [pkd._replace(name=f"PKD_norm_{k}", grid="paper", rows=(("base", k),), beyond_rows=(),
                             flags=(("normalise_inputs", ni), ("normalise_outputs", no)))
                for k, (ni, no) in ABLATION.items()]
    out = []
    for ln in lns:
        cfg, hp, grid = spec = cell_spec(ln, prof, **kw)
        conf = {**st.base, "cfg": config_record(cfg), "hyper": hp, "grid": grid, "residual": ln.residual}
        out.append(Cell(ln.name, ln, spec, conf))
    return out


VALID = "valid"
"""Key of the early-stopping part among a cell's row sets (beside the test splits' short names)."""


SELECT = "select"
"""Key of the selection part among a cell's row sets."""


COMBINED = "PKD+residual-ensemble"


COMBINED_REASON = "the combination of two ensembles was added after a test miss on one real arm"


COMBINED_CONFIRMED = CONFIRMED_BLIND
"""The one combination row; it is test-informed (not a ``selected`` candidate)."""


def save_members(path: Path, res, pred: dict) -> str:
    """Write a cell's members (:func:`pkd_jax.experiment.store.members_path`): every member's
    parameters and statistics and every member's predictions on every split (for the model
    export and the test intervals). Returns the file's digest, which the cell records so that
    the store judges the file (a missing or changed file makes the cell stale)."""
    leaves = jax.tree.leaves((res.params, res.stats))
    return write_members(path, {**{f"leaf{i}": x for i, x in enumerate(leaves)},
                         **{f"pred_{k}": np.asarray(v, np.float32) for k, v in pred.items()}})


def load_members(path: Path, cfg) -> tuple:
    """(params, stats) of a cell written by :func:`save_members`; ``cfg`` (its TrainConfig) gives
    the pytree structure."""
    treedef = jax.tree.structure((init_params(jax.random.PRNGKey(0), cfg), fit_stats_template(cfg)))
    z = read_members(path, "leaf")
    if z is None:
        raise FileNotFoundError(f"{path}: the cell's members file is missing or unreadable (rerun with --recompute)")
    return jax.tree.unflatten(treedef, [z[str(i)] for i in range(treedef.num_leaves)])


@functools.lru_cache(maxsize=16)
def _member_predictions(path: str, mtime_ns: int) -> dict:
    z = read_members(path, "pred_")
    if z is None:
        raise FileNotFoundError(f"{path}: the cell's members file is missing or unreadable (rerun with --recompute)")
    return z


def member_predictions(path: Path) -> dict:
    """{split: (seeds, G, N, n) predictions} of a cell written by :func:`save_members`, read once
    per version of the file (the intervals and the uncertainty ask for them many times)."""
    return _member_predictions(str(path), Path(path).stat().st_mtime_ns)


def fit_stats_template(cfg):
    """The unit :class:`~pkd_jax.core.types.Stats` of ``cfg`` (mu 0, sigma 1): the structure of
    its statistics, and the statistics of a net that passes its output through."""
    e, n = encoded_dim(cfg.revolute), len(cfg.revolute)
    return Stats(np.zeros(e), np.ones(e), np.zeros(n), np.ones(n))


def train_cell(st: RealStudy, ln: Learner, spec: tuple, out: Path) -> dict:
    """All seeds x the grid of one learner in one vmapped call; rows per split (the test splits
    and the two validation parts); the members kept beside the cell (:func:`members_path`)."""
    cfg, hp, grid = spec
    sets = {**st.tests, VALID: st.valid, SELECT: st.select}
    err, verr, pred, res, t = train_grid(cfg, hp, grid, st.init_keys, repeat(st.train, st.rc.seeds),
                                         repeat(st.valid, st.rc.seeds), sets, st.revolute,
                                         st.ptm_sets if uses_teacher(ln) else None,
                                         st.theta if ln.residual else None, st.psi, chunk=st.rc.chunk, group=st.rc.group)
    digest = save_members(members_path(out, ln.name), res, pred)
    pick = choose_on_valid(verr)
    cell = {"rows": {k: grid_rows(err[k], verr, pred[k], s) for k, s in sets.items()}, "timing": t,
            "stop_epoch": np.asarray(res.stop_epoch).tolist(), "best_epoch": np.asarray(res.best_epoch).tolist(),
            "valid_rrmse_runs": (100 * verr).round(4).tolist(),
            # the mean prediction of the validation-chosen members per split (ensemble combinations)
            "ens_pred": {k: pred[k][np.arange(st.rc.seeds), pick].mean(0).astype(np.float32).tolist()
                         for k in sets},
            "members_digest": digest}
    n_g = len(grid)
    curves(np.asarray(res.train_curve)[::n_g], np.asarray(res.valid_curve)[::n_g], f"{st.arm.name} {ln.name}",
           out / f"curves_{ln.name}.png")
    progress(f"{ln.name}: {describe_timing(t)}, epochs {cell['stop_epoch']}")
    return cell


def rows_of(st: RealStudy, cells: list[Cell], done: dict, split: str, samples) -> tuple[dict, dict]:
    """(table, ablation) of one split: the PTM row, every learner's rows (registry names), the
    PKD+residual-ensemble combination (with --beyond) and the normalisation ablation."""
    ptm = rrmse(ptm_predict(st.theta, samples.q, samples.u, st.psi), samples.tau, samples.mask)
    table = {"PTM": summarise(np.asarray(ptm)[None])}
    ablation = {}
    for c in cells:
        r = done[c.key]["rows"][split]
        for rk, row in c.learner.row_names(st.rc.beyond).items():
            (ablation if c.key.startswith("PKD_norm_") else table)[row] = r[rk]
        if c.key == "PKD" and st.rc.ablation:
            ablation["both"] = r["base"]
    if st.rc.beyond and {"PKD", "residual"} <= set(done):
        # PKD-val ensemble and residual-ensemble together: the mean of all 2 x seeds members
        both = np.stack([np.asarray(done[n]["ens_pred"][split]) for n in ("PKD", "residual")])
        table[COMBINED] = summarise(ensemble_rrmse(both, samples.tau, samples.mask)[None])
    return table, ablation


def test_informed_rows(st: RealStudy, cells: list[Cell], confirmed: bool = False) -> dict:
    """{row: reason} of the rows whose rule or setting was chosen after a look at test numbers
    and that no later test confirmed (the fenced rows, no candidates of ``selected``); with
    ``confirmed`` those that a later test did confirm, {row: (reason, confirmation)}."""
    pick = (lambda ln: bool(ln.confirmed)) if confirmed else (lambda ln: not ln.confirmed)  # noqa: E731
    info = (lambda ln: (ln.test_informed, ln.confirmed)) if confirmed else (lambda ln: ln.test_informed)  # noqa: E731
    out = {row: info(c.learner) for c in cells if c.learner.test_informed and pick(c.learner)
           for row in c.learner.row_names(st.rc.beyond).values()}
    if st.rc.beyond and {"PKD", "residual"} <= {c.key for c in cells} and confirmed == bool(COMBINED_CONFIRMED):
        out[COMBINED] = (COMBINED_REASON, COMBINED_CONFIRMED) if confirmed else COMBINED_REASON
    return out


# ------------------------------------------------------------------ rows as members (export, intervals)
def row_source(st: RealStudy, cells: list[Cell], row: str):
    """(cell, grid_rows key) that reports ``row``, or None for the PTM and the combination."""
    for c in cells:
        for rk, name in c.learner.row_names(st.rc.beyond).items():
            if name == row and not c.key.startswith("PKD_norm_"):
                return c, rk
    return None


def runs_of(rk: str, verr: np.ndarray) -> tuple[np.ndarray, bool]:
    """(run indices seed * G + g, ensemble?) of the members behind a grid_rows key: "base" /
    "val" are one member per seed (the row is their mean RRMSE), the "_ens" keys one predictor
    (the mean of those members' predictions)."""
    verr = np.asarray(verr)
    seeds, n_g = verr.shape
    pick = choose_on_valid(verr)
    if rk in ("base", "base_ens"):
        runs = np.arange(seeds) * n_g
    elif rk in ("val", "val_ens"):
        runs = np.arange(seeds) * n_g + pick
    elif rk == "val2_ens":
        two = np.argsort(verr, axis=-1, kind="stable")[:, :2]
        runs = np.concatenate([np.arange(seeds) * n_g + two[:, 0], np.arange(seeds) * n_g + two[:, 1]])
    else:
        raise ValueError(f"no members for the row kind {rk!r}")
    return runs, rk.endswith("_ens")


def row_predictions(st: RealStudy, cells: list[Cell], done: dict, out: Path, row: str, split: str) -> np.ndarray:
    """(M, N, n) predictions behind one row on one split: M seeds for a per-seed row, 1 for the
    PTM and for an ensemble (its mean prediction)."""
    s = st.tests[split] if split in st.tests else {VALID: st.valid, SELECT: st.select}[split]
    if row == "PTM":
        return np.asarray(ptm_predict(st.theta, s.q, s.u, st.psi))[None]
    if row == COMBINED:
        return np.stack([np.asarray(done[n]["ens_pred"][split]) for n in ("PKD", "residual")]).mean(0)[None]
    c, rk = row_source(st, cells, row)
    pred = member_predictions(members_path(out, c.key))[split]
    flat = pred.reshape(-1, *pred.shape[2:])
    runs, ens = runs_of(rk, done[c.key]["valid_rrmse_runs"])
    p = flat[runs]
    return p.mean(0, keepdims=True) if ens else p


def row_intervals(st: RealStudy, cells: list[Cell], done: dict, out: Path, chosen: str) -> dict:
    """Per test split: the bootstrap interval of the headline rows and of their differences."""
    heads = [r for r in ("PTM", "LfS", "PKD", chosen) if r == "PTM" or row_source(st, cells, r) or r == COMBINED]
    heads = list(dict.fromkeys(heads))
    res = {}
    for k, s in st.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:   # e.g. a test split whose every row is flagged, unflagged
            res[k] = {"rows": {}, "differences": {}, "note": "no row to score"}
            continue
        errs = {r: row_errors(row_predictions(st, cells, done, out, r, k), np.asarray(s.tau), np.asarray(s.mask))
                for r in heads}
        rows = {r: bootstrap_row(e, st.rc.draws, seed=1) for r, e in errs.items()}
        diffs = {}
        for a, b in (("PKD", "LfS"), ("PKD", "PTM"), ("LfS", "PTM"), (chosen, "PTM")):
            if a in errs and b in errs and a != b:
                diffs[f"{a} - {b}"] = bootstrap_difference(errs[a], errs[b], st.rc.draws, seed=2)
        res[k] = {"rows": rows, "differences": diffs}
    return res
