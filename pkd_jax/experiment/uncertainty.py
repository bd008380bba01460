"""Per-pose, per-joint predictive uncertainty of an ensemble, and its calibration.

An ensemble (seeds and / or grid members, :func:`pkd_jax.experiment.results.predict_runs`)
gives M predictions of the holding torque at every pose. Their disagreement says where the
data do not pin the model down; the student–teacher gap (ensemble mean minus the physical
teacher's prediction) says where the learned model has left the physics it was distilled
from, which is where the teacher's samples stopped being trustworthy. The spread combines both:

    s = sqrt(var_m(pred) + w * (mean_m(pred) - ptm)^2)          (N, n), N*m

with the unbiased member variance (M >= 2) and a fixed weight ``w`` (:data:`GAP_WEIGHT`, the
gap counted as one standard deviation; set a priori, never tuned on a test split).

A spread is a ranking, not yet a band. :func:`calibrate` turns it into one per joint with a
split-conformal quantile on the SELECTION split only (the split the study already chooses
settings on, never a test split): the scale c_j such that |err| <= c_j * s covers ``level``
of the selection rows. :func:`coverage` and :func:`sharpness` then report, on any split,
how often the band holds and how wide it is relative to the torques (the paper's RRMSE
normalisation). Plain numpy in float64; every function checks its shapes and raises a
ValueError naming the bad argument.
"""
from __future__ import annotations

import numpy as np

GAP_WEIGHT = 1.0
"""Weight w of the squared student–teacher gap in the spread (the gap as one standard deviation)."""


def _arr(x, name: str, ndim: int) -> np.ndarray:
    a = np.asarray(x, np.float64)
    if a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _same(a: np.ndarray, b: np.ndarray, na: str, nb: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{na} has shape {a.shape}, {nb} {b.shape}; they must match")


def _scale(scale, n: int) -> np.ndarray:
    c = np.asarray(scale, np.float64)
    if c.shape not in ((), (n,)):
        raise ValueError(f"scale must be a scalar or have shape ({n},) (one per joint), got {c.shape}")
    if not np.all(np.isfinite(c)) or np.any(c < 0):
        raise ValueError(f"scale must be finite and >= 0, got {c.tolist()}")
    return np.broadcast_to(c, (n,))


def _mask(mask, n_rows: int) -> np.ndarray:
    if mask is None:
        return np.ones(n_rows, bool)
    m = np.asarray(mask)
    if m.shape != (n_rows,):
        raise ValueError(f"mask must have shape ({n_rows},), got {m.shape}")
    keep = m > 0
    if not keep.any():
        raise ValueError("mask keeps no rows")
    return keep


def _level(level: float) -> float:
    lv = float(level)
    if not 0.0 < lv < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    return lv


def _rank(n_rows: int, level: float) -> int:
    """ceil((N + 1) level), robust to the level's binary rounding (0.9 is 0.9000000000000000222)."""
    return int(np.ceil((n_rows + 1) * level - 1e-9))


def min_rows(level: float = 0.9) -> int:
    """The fewest selection rows :func:`calibrate` accepts at ``level`` (9 at 0.9)."""
    lv = _level(level)
    n = 1
    while _rank(n, lv) > n:
        n += 1
    return n


def ensemble_spread(preds, ptm=None, gap_weight: float = GAP_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """(mean, spread), each (N, n) in N*m, of member predictions ``preds`` (M, N, n).

    spread = sqrt(var + w gap^2): ``var`` the unbiased variance over the M members (0 for one
    member), ``gap`` = mean - ``ptm`` (N, n), the teacher's prediction at the same (q, u),
    omitted when ``ptm`` is None. One member without a teacher has no spread (ValueError).
    """
    p = _arr(preds, "preds", 3)
    m = p.shape[0]
    if m < 1:
        raise ValueError("preds has no members (M = 0)")
    w = float(gap_weight)
    if not (np.isfinite(w) and w >= 0):
        raise ValueError(f"gap_weight must be finite and >= 0, got {gap_weight}")
    mean = p.mean(0)
    var = p.var(0, ddof=1) if m >= 2 else np.zeros_like(mean)
    if ptm is not None:
        t = _arr(ptm, "ptm", 2)
        _same(t, mean, "ptm", "one member's preds")
        var = var + w * (mean - t) ** 2
    elif m < 2:
        raise ValueError("ensemble_spread: one member and no teacher prediction (ptm) give no spread")
    return mean, np.sqrt(var)


def calibrate(spread_sel, err_sel, level: float = 0.9, mask=None) -> np.ndarray:
    """(n,) scale per joint from the SELECTION split: the split-conformal quantile of |err|/spread.

    ``spread_sel``, ``err_sel`` (N, n): the spread and the error (prediction - measurement) of
    the selection split; ``mask`` (N,) keeps rows with mask > 0. The scale is the
    ceil((N + 1) level)-th smallest ratio r = |err| / spread of each joint, so that a fresh
    pose exchangeable with the selection rows is covered, |err| <= scale * spread, with
    probability >= level, and at least ``level`` of the selection rows are covered. Raises a
    ValueError for a level outside (0, 1), a spread <= 0, or too few rows for the level
    (fewer than :func:`min_rows`).
    """
    lv = _level(level)
    s = _arr(spread_sel, "spread_sel", 2)
    e = _arr(err_sel, "err_sel", 2)
    _same(s, e, "spread_sel", "err_sel")
    keep = _mask(mask, s.shape[0])
    s, e = s[keep], e[keep]
    if np.any(s <= 0):
        r, j = np.argwhere(s <= 0)[0]
        raise ValueError(f"calibrate: spread_sel must be > 0 (row {r}, joint {j + 1} is {s[r, j]})")
    n_rows = s.shape[0]
    rank = _rank(n_rows, lv)
    if rank > n_rows:
        raise ValueError(f"calibrate: {n_rows} selection rows are too few for level {lv} "
                         f"(need at least {min_rows(lv)})")
    ratio = np.sort(np.abs(e) / s, axis=0)
    return ratio[rank - 1]


def band(mean, spread, scale) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper), each (N, n): mean -+ scale * spread, ``scale`` per joint (n,) or a scalar."""
    mu = _arr(mean, "mean", 2)
    s = _arr(spread, "spread", 2)
    _same(mu, s, "mean", "spread")
    half = _scale(scale, mu.shape[1]) * s
    return mu - half, mu + half


def coverage(err, spread, scale, mask=None) -> tuple[np.ndarray, float]:
    """(per joint (n,), average over joints): the fraction of rows with |err| <= scale * spread.

    ``err``, ``spread`` (N, n); ``mask`` (N,) keeps rows with mask > 0.
    """
    e = _arr(err, "err", 2)
    s = _arr(spread, "spread", 2)
    _same(e, s, "err", "spread")
    keep = _mask(mask, e.shape[0])
    inside = np.abs(e[keep]) <= _scale(scale, e.shape[1]) * s[keep]
    per = inside.mean(0)
    return per, float(per.mean())


def sharpness(spread, scale, tau, mask=None) -> tuple[np.ndarray, float]:
    """(per joint (n,), average over joints): mean band width 2 * scale * spread over the RMS
    torque sqrt(mean(tau^2)) of the same rows (a fraction, the RRMSE's normalisation: a band
    of width 0.2 is 20 % of the joint's typical torque). ``mask`` (N,) keeps rows with mask > 0.
    """
    s = _arr(spread, "spread", 2)
    t = _arr(tau, "tau", 2)
    _same(s, t, "spread", "tau")
    keep = _mask(mask, s.shape[0])
    s, t = s[keep], t[keep]
    rms = np.sqrt((t ** 2).mean(0))
    if np.any(rms <= 0):
        raise ValueError(f"sharpness: joint {int(np.argmax(rms <= 0)) + 1} has RMS torque 0")
    per = (2.0 * _scale(scale, s.shape[1]) * s).mean(0) / rms
    return per, float(per.mean())


def calibration_report(preds_sel, tau_sel, preds_test, tau_test, ptm_sel=None, ptm_test=None,
                       level: float = 0.9, gap_weight: float = GAP_WEIGHT, mask_sel=None,
                       mask_test=None) -> dict:
    """The whole protocol on one ensemble: spread on both splits, the scale from the selection
    split alone, then coverage and sharpness on each split.

    ``preds_*`` (M, N, n) member predictions at the split's (q, u), ``tau_*`` (N, n) the
    measured torques, ``ptm_*`` (N, n) the teacher's predictions (or None: members only).
    Returns {"level", "gap_weight", "scale": [n], "selection": {...}, "test": {...}}, each split
    with coverage and sharpness per joint and averaged. Nothing of the test split enters the
    scale (tests/test_uncertainty.py checks it by scrambling the test torques).
    """
    mean_s, sp_s = ensemble_spread(preds_sel, ptm_sel, gap_weight)
    mean_t, sp_t = ensemble_spread(preds_test, ptm_test, gap_weight)
    tau_s = _arr(tau_sel, "tau_sel", 2)
    tau_t = _arr(tau_test, "tau_test", 2)
    _same(tau_s, mean_s, "tau_sel", "the selection predictions")
    _same(tau_t, mean_t, "tau_test", "the test predictions")
    scale = calibrate(sp_s, mean_s - tau_s, level, mask_sel)

    def split(mean, sp, tau, mask) -> dict:
        cov, cov_avg = coverage(mean - tau, sp, scale, mask)
        sh, sh_avg = sharpness(sp, scale, tau, mask)
        return {"coverage_per_joint": cov.tolist(), "coverage_avg": cov_avg,
                "sharpness_per_joint": sh.tolist(), "sharpness_avg": sh_avg}

    return {"level": float(level), "gap_weight": float(gap_weight), "scale": scale.tolist(),
            "selection": split(mean_s, sp_s, tau_s, mask_sel),
            "test": split(mean_t, sp_t, tau_t, mask_test)}


__all__ = ["GAP_WEIGHT", "band", "calibrate", "calibration_report", "coverage", "ensemble_spread", "min_rows",
           "sharpness"]
