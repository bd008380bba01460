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

A band that covers is not yet a useful one: a constant width, scaled on the same selection
rows (:func:`constant_band_scale`, the conformal quantile of |err| itself), covers as well.
:func:`compare_bands` sets the learned band beside two constant ones, around the ensemble
mean and around the teacher (the simplest tool doing the same job), with coverage and width
on a test split and bootstrap intervals over its poses. Two diagnostics say whether the
spread carries information: the Spearman rank correlation of spread and |error|, and the
width at equal coverage, each band rescaled on the TEST rows to cover exactly ``level``
there. The latter is an oracle read-out that compares sharpness at one coverage; it chooses
nothing and no scale reported elsewhere comes from it.
"""
from __future__ import annotations

import warnings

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
    scale (tests/experiment/test_uncertainty.py checks it by scrambling the test torques).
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


def constant_band_scale(err_sel, level: float = 0.9, mask=None) -> np.ndarray:
    """(n,) half-width per joint of a CONSTANT band scaled on the SELECTION split: the
    ceil((N + 1) level)-th smallest |err| of each joint, the rank of :func:`calibrate` (which it
    equals with a spread of 1 everywhere). ``err_sel`` (N, n) the selection errors (prediction -
    measurement), ``mask`` (N,) keeps rows with mask > 0. Raises a ValueError for a level outside
    (0, 1) or fewer rows than :func:`min_rows`.
    """
    lv = _level(level)
    e = _arr(err_sel, "err_sel", 2)
    e = e[_mask(mask, e.shape[0])]
    n_rows = e.shape[0]
    rank = _rank(n_rows, lv)
    if rank > n_rows:
        raise ValueError(f"constant_band_scale: {n_rows} selection rows are too few for level {lv} "
                         f"(need at least {min_rows(lv)})")
    return np.sort(np.abs(e), axis=0)[rank - 1]


def _named_mask(mask, n_rows: int, name: str) -> np.ndarray:
    if mask is not None and np.shape(mask) != (n_rows,):
        raise ValueError(f"{name} must have shape ({n_rows},), got {np.shape(mask)}")
    try:
        return _mask(mask, n_rows)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None


def _spearman(x: np.ndarray, y: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(D,) Spearman rank correlations of ``x``, ``y`` (N,) in D resamples of their rows, each
    given by how often it takes every row, ``counts`` (D, N) (all ones: the rows themselves).

    The ranks are those of the resample (tied values, repeated rows included, share the
    average of their ranks), so a row drawn k times counts k times; a resample in which either
    variable is constant has no correlation (NaN).
    """
    d = counts.shape[0]
    total = counts.sum(1, keepdims=True).astype(np.float64)
    ranks = []
    for v in (x, y):
        _, group = np.unique(v, return_inverse=True)       # equal values, one group, in value order
        group = group.reshape(-1)
        g = int(group.max()) + 1
        flat = (np.arange(d)[:, None] * g + group[None, :]).reshape(-1)
        size = np.bincount(flat, weights=counts.reshape(-1), minlength=d * g).reshape(d, g)
        avg = np.cumsum(size, 1) - size + 0.5 * (size + 1.0)      # the group's average rank
        ranks.append(avg[:, group] - 0.5 * (total + 1.0))         # centred: the mean rank is (N + 1) / 2
    rx, ry = ranks
    num = (counts * rx * ry).sum(1)
    den = np.sqrt((counts * rx ** 2).sum(1) * (counts * ry ** 2).sum(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)   # ranks are exact halves


def _round(x):
    """JSON-ready: floats rounded to 4 decimals (NaN as None), arrays as lists, bools kept."""
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v) for v in x]
    if isinstance(x, np.ndarray):
        return _round(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return None if not np.isfinite(x) else round(float(x), 4)
    return x


def compare_bands(preds_sel, tau_sel, preds_test, tau_test, ptm_sel, ptm_test, *, level: float = 0.9,
                  mask_sel=None, mask_test=None, draws: int = 2000, seed: int = 0) -> dict:
    """The learned band beside two constant bands on one test split, each scaled on the
    SELECTION rows alone:

    - ``learned``: centre the ensemble mean, half-width scale * spread (:func:`ensemble_spread`
      with the teacher gap, the scale from :func:`calibrate`);
    - ``constant``: centre the ensemble mean, half-width :func:`constant_band_scale` of the
      mean's selection errors;
    - ``teacher``: centre the teacher's prediction ``ptm``, half-width
      :func:`constant_band_scale` of the teacher's selection errors.

    ``preds_*`` (M, N, n) member predictions (the same M members on both splits), ``tau_*``
    (N, n) the measured torques, ``ptm_*`` (N, n) the teacher's predictions; ``mask_*`` (N,)
    keeps rows with mask > 0. Per band: the scale, coverage per joint and averaged with a 95 %
    bootstrap interval over the test poses (``draws`` resamples of the rows with replacement,
    ``np.random.default_rng(seed)``, the same resamples for every band; the scales stay fixed),
    and the width per joint over the RMS torque (:func:`sharpness`) and averaged. Also the
    width ratio learned / constant (same centre) per joint and its mean over joints.

    ``equal_coverage`` is an ORACLE diagnostic: each band is rescaled on the TEST rows so that
    it covers exactly ``level`` there (the ceil(N level)-th smallest |err| / spread, resp.
    |err|, per joint), and the widths / RMS torque are compared at that common coverage, ratio
    learned / constant; < 1 means the spread puts width where the errors are. It selects
    nothing and feeds no scale. ``ranking``: the Spearman rank correlation (average ranks for
    ties) of the spread and |error of the ensemble mean| per joint on the test rows and its
    mean over joints, with bootstrap intervals. Returns a JSON-serialisable dict (floats
    rounded to 4 decimals, an undefined correlation as None).
    """
    lv = _level(level)
    ps = _arr(preds_sel, "preds_sel", 3)
    pt = _arr(preds_test, "preds_test", 3)
    if ps.shape[0] < 1:
        raise ValueError("preds_sel has no members (M = 0)")
    if pt.shape[0] != ps.shape[0] or pt.shape[2] != ps.shape[2]:
        raise ValueError(f"preds_test has shape {pt.shape}, preds_sel {ps.shape}; they must have the same "
                         f"members and joints")
    ts = _arr(tau_sel, "tau_sel", 2)
    tt = _arr(tau_test, "tau_test", 2)
    ks = _arr(ptm_sel, "ptm_sel", 2)
    kt = _arr(ptm_test, "ptm_test", 2)
    _same(ts, ps[0], "tau_sel", "one member of preds_sel")
    _same(ks, ps[0], "ptm_sel", "one member of preds_sel")
    _same(tt, pt[0], "tau_test", "one member of preds_test")
    _same(kt, pt[0], "ptm_test", "one member of preds_test")
    keep_s = _named_mask(mask_sel, ts.shape[0], "mask_sel")
    keep_t = _named_mask(mask_test, tt.shape[0], "mask_test")
    if isinstance(draws, bool) or not isinstance(draws, (int, np.integer)) or draws < 1:
        raise ValueError(f"draws must be an integer >= 1, got {draws!r}")

    mean_s, sp_s = ensemble_spread(ps, ks)
    mean_t, sp_t = ensemble_spread(pt[:, keep_t], kt[keep_t])
    tt, kt = tt[keep_t], kt[keep_t]
    n_test, n = tt.shape
    if np.any(sp_t <= 0):
        r, j = np.argwhere(sp_t <= 0)[0]
        raise ValueError(f"compare_bands: the spread is 0 on test row {r}, joint {j + 1} (preds_test, ptm_test)")
    rms = np.sqrt((tt ** 2).mean(0))
    if np.any(rms <= 0):
        raise ValueError(f"compare_bands: tau_test has RMS torque 0 on joint {int(np.argmax(rms <= 0)) + 1}")

    c_learned = calibrate(sp_s, mean_s - ts, lv, keep_s)
    c_const = constant_band_scale(mean_s - ts, lv, keep_s)
    c_teacher = constant_band_scale(ks - ts, lv, keep_s)
    err_m = mean_t - tt
    err_k = kt - tt
    ones = np.ones_like(tt)
    bands = {"learned": (err_m, sp_t, c_learned), "constant": (err_m, ones, c_const),
             "teacher": (err_k, ones, c_teacher)}

    # the bootstrap: the same resampled rows for every band, each resample as how often it
    # takes every test row; chunks of resamples keep memory bounded
    rng = np.random.default_rng(seed)
    inside = {k: (np.abs(e) <= c * s).astype(np.float64) for k, (e, s, c) in bands.items()}
    abs_err = np.abs(err_m)
    boot_cov = {k: np.empty((draws, n)) for k in bands}
    boot_rho = np.empty((draws, n))
    chunk = max(1, 1_000_000 // n_test)
    for start in range(0, draws, chunk):
        stop = min(draws, start + chunk)
        idx = rng.integers(0, n_test, (stop - start, n_test))
        counts = np.bincount((np.arange(stop - start)[:, None] * n_test + idx).reshape(-1),
                             minlength=(stop - start) * n_test).reshape(stop - start, n_test).astype(np.float64)
        for k in bands:
            boot_cov[k][start:stop] = counts @ inside[k] / n_test
        for j in range(n):
            boot_rho[start:stop, j] = _spearman(sp_t[:, j], abs_err[:, j], counts)

    def ci(samples: np.ndarray) -> list:
        """95 % percentile interval along axis 0 ([lo, hi], or per column [[lo, hi], ...]); NaN
        draws (an undefined correlation) are left out."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # a column of NaN only: NaN
            lo, hi = np.nanpercentile(samples, [2.5, 97.5], axis=0)
        return np.stack([lo, hi], -1).tolist()

    out_bands = {}
    for k, (e, s, c) in bands.items():
        cov, cov_avg = coverage(e, s, c)
        width, width_avg = sharpness(s, c, tt)
        out_bands[k] = {"scale": c, "coverage_per_joint": cov, "coverage_per_joint_ci95": ci(boot_cov[k]),
                        "coverage_avg": cov_avg, "coverage_avg_ci95": ci(boot_cov[k].mean(1)),
                        "width_per_joint": width, "width_avg": width_avg}
    ratio = np.asarray(out_bands["learned"]["width_per_joint"]) / np.asarray(out_bands["constant"]["width_per_joint"])

    # the oracle: each band rescaled on the test rows to cover exactly `level` there
    k_eq = max(1, int(np.ceil(n_test * lv - 1e-9)))
    q_learned = np.sort(abs_err / sp_t, axis=0)[k_eq - 1]
    q_const = np.sort(abs_err, axis=0)[k_eq - 1]
    q_teacher = np.sort(np.abs(err_k), axis=0)[k_eq - 1]
    w_learned = 2.0 * q_learned * sp_t.mean(0) / rms
    w_const = 2.0 * q_const / rms
    w_teacher = 2.0 * q_teacher / rms
    with np.errstate(invalid="ignore", divide="ignore"):
        eq_ratio = np.where(w_const > 0, w_learned / np.where(w_const > 0, w_const, 1.0), np.nan)
    eq_ratio_avg = float(np.mean(eq_ratio))

    rho = np.array([_spearman(sp_t[:, j], abs_err[:, j], np.ones((1, n_test)))[0] for j in range(n)])
    with np.errstate(invalid="ignore"):
        rho_avg = float(np.mean(rho))
        boot_rho_avg = boot_rho.mean(1)

    return _round({
        "level": lv, "gap_weight": GAP_WEIGHT, "n_selection": int(keep_s.sum()), "n_test": n_test,
        "draws": int(draws), "seed": int(seed),
        "bands": out_bands,
        "width_ratio_learned_over_constant_per_joint": ratio,
        "width_ratio_learned_over_constant_avg": float(ratio.mean()),
        "equal_coverage": {
            "coverage": k_eq / n_test,
            "scale_learned": q_learned, "scale_constant": q_const, "scale_teacher": q_teacher,
            "width_learned_per_joint": w_learned, "width_learned_avg": float(w_learned.mean()),
            "width_constant_per_joint": w_const, "width_constant_avg": float(w_const.mean()),
            "width_teacher_per_joint": w_teacher, "width_teacher_avg": float(w_teacher.mean()),
            "ratio_learned_over_constant_per_joint": eq_ratio,
            "ratio_learned_over_constant_avg": eq_ratio_avg,
        },
        "learned_sharper_at_equal_coverage": {"per_joint": [bool(r < 1) for r in eq_ratio],
                                              "overall": bool(eq_ratio_avg < 1)},
        "ranking": {"spearman_per_joint": rho, "spearman_per_joint_ci95": ci(boot_rho),
                    "spearman_avg": rho_avg, "spearman_avg_ci95": ci(boot_rho_avg)},
        "note": ("every scale under 'bands' comes from the selection rows alone; 'equal_coverage' is an "
                 "oracle diagnostic that rescales each band on the test rows to cover exactly the level "
                 "there, to compare widths at one coverage; it chooses nothing"),
    })


__all__ = ["GAP_WEIGHT", "band", "calibrate", "calibration_report", "compare_bands", "constant_band_scale", "coverage",
           "ensemble_spread", "min_rows", "sharpness"]
