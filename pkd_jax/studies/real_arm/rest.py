"""Every row as the controller runs a released arm: eq. 23 with xi = 0, tau_c = (tau+ + tau-) / 2
(eq. 21), clamped to the json's safe limits, computed from the members' stored parameters;
the rows at rest and their bootstrap intervals.
"""
from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pkd_jax.deploy.controller import command
from pkd_jax.deploy.settings import GCSettings, default_settings, settings_from_dvrk
from pkd_jax.experiment.intervals import bootstrap_difference, bootstrap_row, row_errors
from pkd_jax.experiment.results import (
    predict_both_runs,
    rrmse_runs,
    summarise,
)
from pkd_jax.experiment.store import (
    members_path,
)
from pkd_jax.studies.real_arm.cells import COMBINED, SELECT, VALID, Cell, load_members, row_source, runs_of
from pkd_jax.studies.real_arm.sources import RealStudy
from pkd_jax.teacher.mlse4pol import ptm_both


# ------------------------------------------------------------------ at rest: the controller with xi = 0
def controller_settings(st: RealStudy) -> tuple[GCSettings, list[str]]:
    """(settings, defaulted fields) of the controller that runs this arm's models: the arm's own
    dVRK json (:func:`pkd_jax.deploy.settings.settings_from_dvrk`), or the defaults for an arm of
    other than 6 joints; the settings an exported model carries."""
    n = len(st.revolute)
    return settings_from_dvrk(st.arm.gc_controller) if n == 6 else default_settings(n)


def at_rest(pos, neg, s: GCSettings) -> np.ndarray:
    """The command of a released arm: eq. 23 with dq = 0 (so xi = 0), i.e. tau_c = (tau+ + tau-) / 2
    (eq. 21) clamped to the safe torque limits of ``s``; batched over leading axes."""
    pos = np.asarray(pos, np.float32)
    return np.asarray(command(pos, np.asarray(neg, np.float32), np.zeros_like(pos), s))


def _row_sets(st: RealStudy) -> dict:
    """Every row set of a cell: the test splits and the two validation parts."""
    return {**st.tests, VALID: st.valid, SELECT: st.select}


def both_directions(st: RealStudy, cells: list[Cell], out: Path) -> dict:
    """{cell: {split: (tau+, tau-)}}, each (seeds, G, N, n): both directions of every member of every
    learner cell (not the ablation's) on every row set, from the members' stored parameters
    (:func:`load_members`), a residual member with its teacher's two directions added."""
    res = {}
    for c in cells:
        if c.key.startswith("PKD_norm_"):
            continue
        params, stats = load_members(members_path(out, c.key), c.spec[0])
        shape = (st.rc.seeds, len(c.spec[2]))
        res[c.key] = {}
        for k, s in _row_sets(st).items():
            off = ptm_both(st.theta, jnp.asarray(s.q), st.psi) if c.learner.residual else None
            pos, neg = predict_both_runs(params, stats, s.q, st.revolute, off)
            res[c.key][k] = (pos.reshape(*shape, *pos.shape[1:]), neg.reshape(*shape, *neg.shape[1:]))
    return res


def rest_predictions(st: RealStudy, cells: list[Cell], done: dict, both: dict, row: str, split: str) -> np.ndarray:
    """(M, N, n) commands at rest (:func:`at_rest`) behind one row on one split: M seeds for a
    per-seed row, 1 for the PTM and for an ensemble, whose command is that of its members' mean
    tau+ and tau- (the mean is what the exported file predicts; the clamp acts on it)."""
    s = _row_sets(st)[split]
    settings, _ = controller_settings(st)
    if row == "PTM":
        return at_rest(*ptm_both(st.theta, jnp.asarray(s.q), st.psi), settings)[None]
    if row == COMBINED:   # the mean of the two ensembles (equal member counts: the mean of all members)
        parts = [_members_both(st, cells, done, both, r, split) for r in ("ensemble", "residual-ensemble")]
        return at_rest(*(np.mean([p[i].mean(0) for p in parts], 0) for i in (0, 1)), settings)[None]
    pos, neg = _members_both(st, cells, done, both, row, split)
    c, rk = row_source(st, cells, row)
    if rk.endswith("_ens"):
        return at_rest(pos.mean(0), neg.mean(0), settings)[None]
    return at_rest(pos, neg, settings)


def _members_both(st, cells, done, both, row, split):
    """(tau+, tau-), each (M, N, n), of the members behind a learner row (:func:`runs_of`)."""
    c, rk = row_source(st, cells, row)
    pos, neg = both[c.key][split]
    runs, _ = runs_of(rk, done[c.key]["valid_rrmse_runs"])
    flat = lambda a: a.reshape(-1, *a.shape[2:])[runs]  # noqa: E731
    return flat(pos), flat(neg)


def rest_table(st: RealStudy, cells: list[Cell], done: dict, both: dict, split: str) -> dict:
    """{row: summary} at rest on one split (:func:`rest_predictions` against the measured
    holding torque): every row of the direction table but the ablation's, per-seed rows as mean
    +- std over seeds, ensembles as one predictor."""
    s = _row_sets(st)[split]
    rows = ["PTM"] + [name for c in cells if c.key in both for name in c.learner.row_names(st.rc.beyond).values()]
    if st.rc.beyond and {"PKD", "residual"} <= set(both):
        rows.append(COMBINED)
    return {r: summarise(np.asarray(rrmse_runs(jnp.asarray(rest_predictions(st, cells, done, both, r, split)),
                                               s.tau, s.mask))) for r in rows}


def rest_intervals(st: RealStudy, cells: list[Cell], done: dict, both: dict, chosen: str) -> dict:
    """Per test split at rest: bootstrap intervals of the PTM, PKD and ``selected`` rows and of
    PKD - PTM and selected - PTM."""
    heads = list(dict.fromkeys(r for r in ("PTM", "PKD", chosen) if r == "PTM" or r == COMBINED
                               or row_source(st, cells, r)))
    res = {}
    for k, s in st.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:
            res[k] = {"rows": {}, "differences": {}, "note": "no row to score"}
            continue
        errs = {r: row_errors(rest_predictions(st, cells, done, both, r, k), np.asarray(s.tau), np.asarray(s.mask))
                for r in heads}
        diffs = {f"{a} - PTM": bootstrap_difference(errs[a], errs["PTM"], st.rc.draws, seed=2)
                 for a in ("PKD", chosen) if a in errs and a != "PTM"}
        res[k] = {"rows": {r: bootstrap_row(e, st.rc.draws, seed=1) for r, e in errs.items()}, "differences": diffs}
    return res
