"""Results of vmapped trainings: per-run RRMSE and predictions, choices on validation, seed
ensembles and summaries (mean +- std over members, in percent)."""
from __future__ import annotations

from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.files import read_json
from pkd_jax.core.jaxutil import map_members
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.model import predict, predict_both
from pkd_jax.core.types import Samples


@partial(jax.jit, static_argnums=4)
def _predict_members(params, stats, q, u, revolute: tuple) -> jnp.ndarray:
    """(R, N, n) predictions of R members at one (q, u) set, jitted once per shape: q and u are
    arguments, not constants folded into a fresh program at every call."""
    return map_members(lambda p, s: predict(p, s, q, u, revolute), params, stats)


@partial(jax.jit, static_argnums=3)
def _predict_own(params, stats, valid: Samples, revolute: tuple) -> jnp.ndarray:
    """(R, N, n) predictions of member r on its own (stacked) set valid[r]."""
    return map_members(lambda p, s, v: predict(p, s, v.q, v.u, revolute), params, stats, valid)


@partial(jax.jit, static_argnums=3)
def _predict_members_both(params, stats, q, revolute: tuple) -> tuple[jnp.ndarray, jnp.ndarray]:
    """((R, N, n), (R, N, n)): tau+ and tau- of R members at one q set (eq. 19, both nets)."""
    return map_members(lambda p, s: predict_both(p, s, q, revolute), params, stats)


def predict_both_runs(params, stats, q, revolute, offset=None) -> tuple[np.ndarray, np.ndarray]:
    """(tau+, tau-), each (R, N, n), of R stacked members (params, stats with a leading member
    axis) at configurations q (N, n). ``offset``: a (tau+, tau-) pair (N, n) added to both, e.g.
    the teacher's of a residual learner."""
    pos, neg = _predict_members_both(params, stats, jnp.asarray(q), tuple(bool(r) for r in revolute))
    pos, neg = np.asarray(pos), np.asarray(neg)
    if offset is not None:
        pos, neg = pos + np.asarray(offset[0]), neg + np.asarray(offset[1])
    return pos, neg


@jax.jit
def rrmse_runs(pred: jnp.ndarray, tau: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
    """(R, n) RRMSE of R members' predictions (R, N, n) on one set (N, n) with row mask (N,)."""
    return jax.vmap(lambda x: rrmse(x, tau, mask))(pred)


def evaluate(res, test: Samples, revolute) -> np.ndarray:
    """RRMSE per member and joint, (R, n), of a vmapped TrainResult on one (unbatched) test set."""
    return np.asarray(rrmse_runs(predict_runs(res, test.q, test.u, revolute), test.tau, test.mask))


def predict_runs(res, q, u, revolute, offset=None) -> jnp.ndarray:
    """(R, N, n) predictions of every member of a vmapped TrainResult at one (q, u) set.
    ``offset`` (N, n), e.g. the teacher's prediction of a residual learner, is added."""
    pred = _predict_members(res.params, res.stats, jnp.asarray(q), jnp.asarray(u), tuple(bool(r) for r in revolute))
    return pred if offset is None else pred + offset


def valid_rrmse_runs(res, valid: Samples, revolute, offset=None) -> np.ndarray:
    """(R,) avg RRMSE of each member on its own (stacked, masked) validation set, in N*m
    space, so members trained with different teacher sets / statistics compare fairly.
    ``offset`` (R, N, n) is added to the predictions (residual learners)."""
    pred = _predict_own(res.params, res.stats, valid, tuple(bool(r) for r in revolute))
    if offset is not None:
        pred = pred + offset
    return np.asarray(jax.vmap(lambda a, v: rrmse(a, v.tau, v.mask).mean())(pred, valid))


def choose_on_valid(valid_err: np.ndarray) -> np.ndarray:
    """Index of the lowest validation error along the last axis (the grid of settings)."""
    return np.argmin(np.asarray(valid_err), axis=-1)


def ensemble_rrmse(pred: np.ndarray, target, mask=None) -> np.ndarray:
    """(n,) RRMSE of the mean prediction over members (axis 0): one predictor from many seeds."""
    return np.asarray(rrmse(jnp.mean(jnp.asarray(pred), axis=0), target, mask))


def grid_rows(err: np.ndarray, verr: np.ndarray, pred: np.ndarray, test: Samples) -> dict:
    """Rows of one group of seeds (axis 0) trained over a grid (axis 1): "base" (grid entry 0),
    "val" (the entry with the lowest validation error, per seed; the test set is never used to
    choose), "base_ens" / "val_ens" (the mean prediction of the seeds as one predictor),
    "val2_ens" (with a grid of two or more: the two best entries of every seed on validation,
    twice as many members: the like-for-like comparator of a two-ensemble combination), and
    the chosen entries."""
    pick = choose_on_valid(verr)
    seeds = np.arange(err.shape[0])
    rows = {"base": summarise(err[:, 0]), "val": summarise(err[seeds, pick]),
            "base_ens": summarise(ensemble_rrmse(pred[:, 0], test.tau, test.mask)[None]),
            "val_ens": summarise(ensemble_rrmse(pred[seeds, pick], test.tau, test.mask)[None]),
            "choice": pick.tolist()}
    if verr.shape[1] >= 2:
        two = np.argsort(np.asarray(verr), axis=-1, kind="stable")[:, :2]
        members = np.concatenate([pred[seeds, two[:, 0]], pred[seeds, two[:, 1]]])
        rows["val2_ens"] = summarise(ensemble_rrmse(members, test.tau, test.mask)[None])
    return rows


DEPLOYED_RULE = ("the mean of two avg RRMSEs on the selection rows: in the pose's direction (tau+ or tau- by u) and at "
                 "rest (tau_c = (tau+ + tau-) / 2, eq. 21, eq. 23 with xi = 0, clamped to the controller's safe torque "
                 "limits, against the measured holding torque)")
"""How the ``selected`` row of a real arm is scored: by the two commands of the controller that
will run it (:func:`deployed_score`)."""


def deployed_score(direction: float, rest: float) -> float:
    """The selection score of :data:`DEPLOYED_RULE`: the mean of the avg RRMSE in the pose's
    direction and the avg RRMSE at rest, both on the selection rows."""
    return round(0.5 * (float(direction) + float(rest)), 3)


def select_on_valid(scores: dict) -> tuple[str, float]:
    """The candidate with the lowest validation score (``{name: score}``; the declared order
    breaks ties). It sees validation scores only, so no test number can enter the choice."""
    order = list(scores)
    name = min(order, key=lambda k: (float(scores[k]), order.index(k)))
    return name, float(scores[name])


def column(rows) -> dict:
    """Summaries of :func:`summarise` (one per T^s, say) as one dict of lists."""
    return {f: [r[f] for r in rows] for f in ("avg_mean", "avg_std", "per_joint_mean", "per_joint_std")}


def summarise(err: np.ndarray) -> dict:
    """{per_joint_mean, per_joint_std, avg_mean, avg_std} over members (axis 0), in percent."""
    err = 100.0 * np.asarray(err, np.float64)
    avg = err.mean(-1)
    return {"per_joint_mean": err.mean(0).round(3).tolist(), "per_joint_std": err.std(0).round(3).tolist(),
            "avg_mean": round(float(avg.mean()), 3), "avg_std": round(float(avg.std()), 3)}


# ------------------------------------------------------------ a real-arm study's results.json
def parse_arm_files(items, option: str = "--real-results", must_exist: bool = False) -> dict:
    """``ARM=FILE`` strings -> {ARM: Path} (a study's results.json per arm); ValueError naming a
    malformed or repeated item, and with ``must_exist`` a file that is not there."""
    out = {}
    for it in items:
        arm, sep, path = str(it).partition("=")
        if not sep or not arm or not path:
            raise ValueError(f"{option} {it!r}: expected ARM=FILE (e.g. MTML_34863=results/real/MTML_34863/results.json)")
        if arm in out:
            raise ValueError(f"{option} names {arm!r} twice")
        if must_exist and not Path(path).is_file():
            raise ValueError(f"{option} {arm}: no file {path}")
        out[arm] = Path(path)
    return out


def read_real_results(path, arm: str | None = None, what: str = "--real-results") -> dict:
    """A real-arm study's results.json (``sweeps/real_arm.py``), read and checked to be one: a
    JSON object with an ``rrmse`` table per test split (and, with ``arm``, of that arm);
    FileNotFoundError / ValueError in one line naming the file otherwise."""
    r = read_json(path, what)
    if not isinstance(r, dict):
        raise ValueError(f"{path}: not a real-arm study's results.json (not a JSON object)")
    if arm is not None and r.get("arm") != arm:
        raise ValueError(f"{path} holds the results of {r.get('arm')!r}, not of {arm!r}")
    if not isinstance(r.get("rrmse"), dict):
        raise ValueError(f"{path}: not a real-arm study's results.json (no 'rrmse' table)")
    return r
