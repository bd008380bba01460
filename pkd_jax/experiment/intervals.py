"""How sure a test figure is: bootstrap intervals of RRMSE rows and of differences between rows.

A row of a results table is the mean over M members (seeds) of the average-over-joints RRMSE,
RRMSE_j = sqrt(sum_i e_ij^2 / sum_i tau_ij^2) over the test poses i (M = 1 for one predictor:
the PTM, or a seed ensemble's mean prediction). The spread over seeds (the tables' +-) says how
much the figure moves with the initialisation and the teacher samples; it says nothing of how
much it would move on other test poses of the same arm. A bootstrap over both does: each
replicate draws the test poses with replacement and, for a row of several members, the members
with replacement, and recomputes the row. A difference "A - B" is bootstrapped paired: the same
poses (and, where both rows have the same members, the same member draw) in A and B, so what the
two rows share cancels. The 95 % interval is the 2.5 and 97.5 % percentiles of the replicates.

A row may also be the mean over R replicates, each its own set of members (the same study
cell trained on another random draw of the training rows): :func:`bootstrap_replicates` draws
the replicates with replacement as well, then the poses (shared by all replicates) and the
members within each replicate, so that the interval includes the randomness of the draw.

A claim "A beats B" is made only when the interval of A - B lies below 0.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

DEFAULT_DRAWS = 2000
LEVEL = 0.95


class RowErrors(NamedTuple):
    """The squared errors of one row on one test split: ``e2`` (M, N, n) per member, pose and
    joint, ``tau2`` (N, n) the squared measured torques; rows with ``mask`` 0 do not count."""

    e2: np.ndarray
    tau2: np.ndarray
    mask: np.ndarray


def row_errors(pred, tau, mask=None) -> RowErrors:
    """:class:`RowErrors` of predictions ``pred`` (M, N, n) or (N, n) of measured ``tau`` (N, n).
    ``mask``: a row mask (N,) or a per-joint mask (N, n) (:class:`pkd_jax.core.types.Samples`),
    whose zero entries leave both sums of that joint (their squared error and torque are 0); a
    pose then counts where any of its joints does."""
    pred = np.asarray(pred, np.float64)
    tau = np.asarray(tau, np.float64)
    if pred.ndim == 2:
        pred = pred[None]
    if pred.ndim != 3 or pred.shape[1:] != tau.shape:
        raise ValueError(f"row_errors: predictions of shape {pred.shape} do not match torques {tau.shape} "
                         f"(expected (M, N, n) or (N, n))")
    if mask is not None and np.shape(mask) == tau.shape:
        jm = (np.asarray(mask) > 0).astype(np.float64)
        return RowErrors((pred - tau[None]) ** 2 * jm, tau ** 2 * jm, jm.max(1))
    m = np.ones(tau.shape[0]) if mask is None else np.asarray(mask, np.float64).reshape(-1)
    if m.shape[0] != tau.shape[0]:
        raise ValueError(f"row_errors: mask has {m.shape[0]} rows, the torques {tau.shape[0]}")
    return RowErrors((pred - tau[None]) ** 2, tau ** 2, m)


def row_value(r: RowErrors) -> float:
    """The row's figure in percent: mean over members of the joints' average RRMSE."""
    w = r.mask[:, None]
    rr = np.sqrt((r.e2 * w).sum(1) / np.maximum((r.tau2 * w).sum(0), 1e-300))   # (M, n)
    return float(100.0 * rr.mean())


def _draws(n_poses: int, mask: np.ndarray, draws: int, rng: np.random.Generator) -> np.ndarray:
    """(draws, N) how often each pose is drawn per replicate (only poses of mask 1 are drawn)."""
    idx = np.flatnonzero(mask > 0)
    if idx.size == 0:
        raise ValueError("bootstrap: the test split has no unmasked row")
    pick = rng.integers(0, idx.size, size=(draws, idx.size))
    counts = np.zeros((draws, n_poses))
    np.add.at(counts, (np.arange(draws)[:, None], idx[pick]), 1.0)
    return counts


def _member_weights(m: int, draws: int, rng: np.random.Generator) -> np.ndarray:
    """(draws, M) how often each member is drawn per replicate, divided by M."""
    if m == 1:
        return np.ones((draws, 1))
    w = np.zeros((draws, m))
    np.add.at(w, (np.arange(draws)[:, None], rng.integers(0, m, size=(draws, m))), 1.0)
    return w / m


def _replicates(r: RowErrors, counts: np.ndarray, members: np.ndarray) -> np.ndarray:
    """(draws,) the row's figure in every replicate (percent)."""
    m, n_p, n = r.e2.shape
    se = (counts @ r.e2.transpose(1, 0, 2).reshape(n_p, m * n)).reshape(-1, m, n)   # (draws, M, n)
    st = counts @ r.tau2                                                             # (draws, n)
    rr = np.sqrt(se / np.maximum(st[:, None, :], 1e-300)).mean(-1)                   # (draws, M)
    return 100.0 * (rr * members).sum(-1)


def _interval(x: np.ndarray, level: float) -> list[float]:
    a = 0.5 * (1.0 - level)
    lo, hi = np.quantile(x, [a, 1.0 - a])
    return [round(float(lo), 3), round(float(hi), 3)]


def _check(level: float, draws: int) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap: level must lie in (0, 1), got {level}")
    if draws < 100:
        raise ValueError(f"bootstrap: at least 100 draws are needed, got {draws}")


def bootstrap_row(r: RowErrors, draws: int = DEFAULT_DRAWS, seed: int = 0, level: float = LEVEL) -> dict:
    """{"value", "ci95"} of one row: its figure and the bootstrap interval over poses and members."""
    _check(level, draws)
    rng = np.random.default_rng(seed)
    counts = _draws(r.e2.shape[1], r.mask, draws, rng)
    rep = _replicates(r, counts, _member_weights(r.e2.shape[0], draws, rng))
    return {"value": round(row_value(r), 3), "ci95": _interval(rep, level), "draws": draws}


def bootstrap_difference(a: RowErrors, b: RowErrors, draws: int = DEFAULT_DRAWS, seed: int = 0,
                         level: float = LEVEL) -> dict:
    """{"value", "ci95", "excludes_0"} of row a minus row b on the same test split, paired over the
    poses (and over the members where a and b have as many: members of the same index share their
    seed's initialisation and teacher samples)."""
    _check(level, draws)
    if a.tau2.shape != b.tau2.shape or not np.array_equal(a.mask, b.mask):
        raise ValueError("bootstrap_difference: the rows are not on the same test split")
    rng = np.random.default_rng(seed)
    counts = _draws(a.e2.shape[1], a.mask, draws, rng)
    wa = _member_weights(a.e2.shape[0], draws, rng)
    wb = wa if b.e2.shape[0] == a.e2.shape[0] else _member_weights(b.e2.shape[0], draws, rng)
    d = _replicates(a, counts, wa) - _replicates(b, counts, wb)
    ci = _interval(d, level)
    return {"value": round(row_value(a) - row_value(b), 3), "ci95": ci, "draws": draws,
            "excludes_0": bool(ci[0] > 0 or ci[1] < 0)}


def _replicate_values(reps, counts: np.ndarray, weights: list) -> np.ndarray:
    """(draws, R) every replicate's figure in every draw."""
    return np.stack([_replicates(r, counts, w) for r, w in zip(reps, weights)], axis=-1)


def _check_replicates(reps, what: str) -> list:
    reps = [reps] if isinstance(reps, RowErrors) else list(reps)
    if not reps:
        raise ValueError(f"{what}: no replicate")
    if any(r.tau2.shape != reps[0].tau2.shape or not np.array_equal(r.mask, reps[0].mask) for r in reps):
        raise ValueError(f"{what}: the replicates are not on the same test split")
    return reps


def bootstrap_replicates(reps, draws: int = DEFAULT_DRAWS, seed: int = 0, level: float = LEVEL) -> dict:
    """{"value", "ci95", "draws", "replicates"} of a row that is the mean over replicates
    ``reps`` (a sequence of :class:`RowErrors` on one test split, each with its own members).
    Each draw takes the replicates with replacement, the poses, and the members within each
    replicate; one replicate gives :func:`bootstrap_row`'s figures."""
    _check(level, draws)
    reps = _check_replicates(reps, "bootstrap_replicates")
    rng = np.random.default_rng(seed)
    counts = _draws(reps[0].e2.shape[1], reps[0].mask, draws, rng)
    wr = _member_weights(len(reps), draws, rng)
    wm = [_member_weights(r.e2.shape[0], draws, rng) for r in reps]
    rep = (_replicate_values(reps, counts, wm) * wr).sum(-1)
    value = float(np.mean([row_value(r) for r in reps]))
    return {"value": round(value, 3), "ci95": _interval(rep, level), "draws": draws, "replicates": len(reps)}


def bootstrap_replicates_difference(a, b, draws: int = DEFAULT_DRAWS, seed: int = 0, level: float = LEVEL) -> dict:
    """{"value", "ci95", "draws", "excludes_0"} of row a minus row b, each a mean over its
    replicates (:func:`bootstrap_replicates`), on the same test split: paired over the poses,
    over the replicates where a and b have as many (replicate r of both drew the same rows), and
    over the members of a replicate where both have as many; one replicate each gives
    :func:`bootstrap_difference`'s figures."""
    _check(level, draws)
    a = _check_replicates(a, "bootstrap_replicates_difference")
    b = _check_replicates(b, "bootstrap_replicates_difference")
    if a[0].tau2.shape != b[0].tau2.shape or not np.array_equal(a[0].mask, b[0].mask):
        raise ValueError("bootstrap_replicates_difference: the rows are not on the same test split")
    rng = np.random.default_rng(seed)
    counts = _draws(a[0].e2.shape[1], a[0].mask, draws, rng)
    wra = _member_weights(len(a), draws, rng)
    wrb = wra if len(b) == len(a) else _member_weights(len(b), draws, rng)
    wma = [_member_weights(r.e2.shape[0], draws, rng) for r in a]
    paired = len(b) == len(a)
    wmb = [wma[i] if paired and r.e2.shape[0] == a[i].e2.shape[0] else _member_weights(r.e2.shape[0], draws, rng)
           for i, r in enumerate(b)]
    d = (_replicate_values(a, counts, wma) * wra).sum(-1) - (_replicate_values(b, counts, wmb) * wrb).sum(-1)
    ci = _interval(d, level)
    value = float(np.mean([row_value(r) for r in a]) - np.mean([row_value(r) for r in b]))
    return {"value": round(value, 3), "ci95": ci, "draws": draws, "excludes_0": bool(ci[0] > 0 or ci[1] < 0)}


__all__ = ["DEFAULT_DRAWS", "LEVEL", "RowErrors", "bootstrap_difference", "bootstrap_replicates",
           "bootstrap_replicates_difference", "bootstrap_row", "row_errors", "row_value"]
