"""The real-arm protocol (``sweeps/real_mtm.py``, ``pkd_jax.experiment.protocols.REAL``) replayed on a simulated arm
(issue 15): train on the 4-per-joint grid x 2 directions (8192 measured samples), early-stop on
160 random measured samples, test on 400 random configurations measured the way the real test
splits are (noise and the non-repeatable part) and noiseless. The PTM is the MLSE4POL model
fitted by least squares on the grid (:func:`pkd_jax.studies.twin.calibration.fit_on_valid`); LfS and PKD are
the registry's learners (:mod:`pkd_jax.experiment.learners`) with the real-arm settings, every seed of a
learner in one vmapped call (a seed drives initialisation and teacher samples, as on a real arm:
the data are one measurement of the arm).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.studies.twin import calibration as cal
from pkd_jax.recordings.dfnn4gcc import REVOLUTE
from pkd_jax.experiment.learners import cell_spec, learner, train_grid, uses_teacher
from pkd_jax.core.metrics import rrmse
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.store import progress
from pkd_jax.teacher.mlse4pol import ptm_predict, sample_ptm

TESTS = {"test": "test", "test_noiseless": "test_clean"}
"""The replay's test sets (name -> SimSets field): measured (what a real test split is) and the
ground truth."""


def _per_seed(s, seeds: int):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,) + x.shape), s)


def _row(err: np.ndarray) -> dict:
    """err (seeds, n) fractions -> avg mean / std over seeds and per-joint means, %."""
    e = 100 * np.asarray(err, np.float64)
    return {"avg_mean": float(e.mean(1).mean()), "avg_std": float(e.mean(1).std()),
            "per_joint_mean": e.mean(0).tolist(), "per_joint_std": e.std(0).tolist()}


def replay(sets: cal.SimSets, limits, seeds: int = 10, max_epochs: int = 2000, T_p: int = 30000,
           chunk: int | None = None, learners=("LfS", "PKD")) -> dict:
    """{"PTM": {"avg", "per_joint", "noiseless": {...}, "lsq"}, learner: {"avg_mean", "avg_std",
    "per_joint_mean", ..., "noiseless": {...}, "timing", "stop_epoch"}} on the measured test set
    (RRMSE %, the noiseless one under "noiseless")."""
    fits = cal.lsq_ptm(sets.train, sets.valid)
    x, info = cal.fit_on_valid(fits, np.asarray(sets.train.tau), np.asarray(sets.valid.tau))
    theta = cal.to_params(x, sets.train.q.shape[1])
    out = {}
    tests = {k: getattr(sets, f) for k, f in TESTS.items()}
    ptm = {k: 100 * np.asarray(rrmse(ptm_predict(theta, s.q, s.u), s.tau), np.float64) for k, s in tests.items()}
    out["PTM"] = {"avg": float(ptm["test"].mean()), "per_joint": ptm["test"].tolist(),
                  "noiseless": {"avg": float(ptm["test_noiseless"].mean()), "per_joint": ptm["test_noiseless"].tolist()},
                  "lsq": {"degree": info["degree"], "ridge": info["ridge"]}}
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, T_p, limits))(ptm_keys)
    for name in learners:
        ln = learner(name)
        cfg, hp, grid = cell_spec(ln, REAL, revolute=REVOLUTE, max_epochs=max_epochs, beyond=False, T_p=T_p)
        err, _, _, res, t = train_grid(cfg, hp, grid, init_keys, _per_seed(sets.train, seeds),
                                       _per_seed(sets.valid, seeds), tests, REVOLUTE,
                                       ptm_sets if uses_teacher(ln) else None, chunk=chunk)
        out[name] = {**_row(err["test"][:, 0]), "noiseless": _row(err["test_noiseless"][:, 0]), "timing": t,
                     "stop_epoch": np.asarray(res.stop_epoch).tolist()}
        progress(f"replay {name}: {out[name]['avg_mean']:.1f} +- {out[name]['avg_std']:.1f} % "
                 f"(noiseless {out[name]['noiseless']['avg_mean']:.1f}); compile {t['compile_s']:.1f} s, "
                 f"run {t['run_s']:.1f} s")
    return out


__all__ = ["TESTS", "replay"]
