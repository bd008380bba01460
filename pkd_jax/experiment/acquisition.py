"""Which rows to record next for test poses spread uniformly over the joint space: greedy
integrated-variance reduction (ALC / IMSE) from an ensemble's joint covariance, with a share of
space-filling rows.

The criterion. The test error the RRMSE measures is an average over poses spread over the
joint space, so a row is worth recording by how much it lowers the predictive variance
integrated over such poses, not by its own variance (Cohn's ALC; the IMSE design criterion,
Sacks et al. 1989). Per joint j the ensemble's predictions f_mj(q, u_j) (member m, the net of
direction u_j, paper eq. 5) give a covariance over (pose, direction) points,

    C_j(a, b) = sum_m d_mj(a) d_mj(b) / (M - 1) * k(a, b),     d_mj = f_mj - mean_m f_mj,

the members' sample covariance localised by k(a, b) = exp(-|x_a - x_b|^2 / (2 l^2)), x = (q
range-normalised, ``direction_distance`` * u_j), l = ``localisation`` (a Schur product with a
positive definite kernel: the covariance stays positive semi-definite and loses the spurious
long-range correlations of M members, as in ensemble Kalman filtering, Houtekamer & Mitchell
2001). Recording the row x (all joints, joint j through its direction) with noise variance
s_j^2 lowers the variance at a reference point r by C_j(x, r)^2 / (C_j(x, x) + s_j^2), so the
gain of x is

    G(x) = sum_j w_j^2 mean_r C_j(x, r)^2 / (C_j(x, x) + s_j^2),

r over a uniform reference sample inside the limits with both directions, w_j = 1 / RMS torque
of joint j (joints count as in the RRMSE, sqrt(mean err^2 / mean tau^2)). A free direction is
chosen per joint as the one of the larger term. After each pick every C_j is conditioned on it
(the Gaussian update C' = C - C(., x) C(x, .) / (C(x, x) + s^2), kept as a rank-one update of the
candidate x reference block), so a batch spreads itself out without a distance penalty.

The space-filling share. Evenly through the batch, a share ``fill_share`` of the picks is the
candidate farthest from every recorded and chosen row (maximin in range-normalised q, plus
``direction_distance`` * u where the candidates' directions are fixed); its free directions
keep each joint's count of u = 1 nearest half. Without an ensemble every pick is such a row.

The members should disagree because of the data: members trained on bootstrap resamples of
the recorded rows (:func:`bootstrap_masks`), not only on other initialisations. Batches are
bounded (:data:`MAX_BATCH`): the ensemble is retrained between batches.

:func:`select` is the greedy loop on predictions; :func:`plan_batch` evaluates an ensemble
(``predict(q, u) -> (M, N, n)``) at the candidates and the reference and runs it: the one
planner of the pose-efficiency study (:mod:`pkd_jax.studies.pose_efficiency`) and of
``sweeps/plan_poses.py`` (:mod:`pkd_jax.studies.plan_poses`). Host numpy: the block is float32,
the rest float64.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy.linalg.blas import sger
from scipy.spatial import cKDTree

from pkd_jax.core.types import JointLimits
from pkd_jax.experiment.pose_planning import candidate_pool, normalise, torque_weight

REFERENCE_POSES = 512
"""Uniform reference poses inside the limits over which the variance is integrated (each with
both directions per joint)."""
LOCALISATION = 0.5
"""l of the localisation kernel, range-normalised (half of each joint's travel)."""
DIRECTION_DISTANCE = 0.2
"""The distance one joint's change of direction counts for, range-normalised (a fifth of a
joint's travel): the two directions of one pose are near, not the same point."""
FILL_SHARE = 0.25
"""Share of each batch chosen space-filling."""
MAX_BATCH = 128
"""The most rows one batch (one trained ensemble) plans."""


class Acquired(NamedTuple):
    """A batch in pick order (:func:`select`, :func:`plan_batch`)."""

    index: np.ndarray                 # (k,) rows of the candidates
    u: np.ndarray                     # (k, n) the direction of each joint, 1 positive / 0 negative
    kind: np.ndarray                  # (k,) "ivr" (integrated variance reduction) or "fill"
    gain: np.ndarray                  # (k,) the weighted integrated variance the pick removes
    integrated_variance: np.ndarray   # (k + 1,) sum_j w_j^2 mean_r C_j(r, r) before and after each pick
    weight: np.ndarray                # (n,) w_j
    noise: np.ndarray                 # (n,) s_j^2


def _kernel(xa: np.ndarray, xb: np.ndarray, length: float) -> np.ndarray:
    d2 = (xa ** 2).sum(-1)[:, None] + (xb ** 2).sum(-1)[None, :] - 2.0 * xa @ xb.T
    return np.exp(-np.maximum(d2, 0.0) / (2.0 * length ** 2))


def _fill_schedule(k: int, share: float) -> np.ndarray:
    """(k,) True where pick i is a space-filling one: floor((i + 1) share) > floor(i share)."""
    i = np.arange(k)
    return np.floor((i + 1) * share + 1e-9) > np.floor(i * share + 1e-9)


def _check(name: str, a, shape: tuple) -> np.ndarray:
    a = np.asarray(a, np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def select(pred_cand, pred_ref, z_cand, z_ref, u_options, k: int, *, weight, noise, fill_z=None,
           fill_recorded=None, recorded_u=None, fill_share: float = FILL_SHARE,
           localisation: float = LOCALISATION, direction_distance: float = DIRECTION_DISTANCE) -> Acquired:
    """k candidates, greedily (the module's criterion).

    ``pred_cand`` (M, Nc, n, D): the members' torques at every candidate and direction option
    (D = 2: u_j = 0 and 1, chosen per joint; D = 1: the candidate's own, fixed);
    ``u_options`` (Nc, n, D) those directions; ``pred_ref`` (M, Nr, n, 2) at the reference
    poses with u_j = 0 and 1; ``z_cand`` (Nc, n), ``z_ref`` (Nr, n) range-normalised poses;
    ``weight``, ``noise`` (n,): w_j and s_j^2 (> 0). The fill picks take the candidate of the
    largest distance to ``fill_recorded`` (N0, f) and the rows chosen, in ``fill_z`` (Nc, f)
    (default ``z_cand``); ``recorded_u`` (N0, n) counts into their direction balance.
    M = 1 (no spread) allows only ``fill_share`` = 1.
    """
    pc = np.asarray(pred_cand, np.float64)
    if pc.ndim != 4 or pc.shape[-1] not in (1, 2):
        raise ValueError(f"select: pred_cand must have shape (M, Nc, n, 1 or 2), got {pc.shape}")
    m, nc, n, dd = pc.shape
    pr = _check("pred_ref", pred_ref, (m, np.shape(pred_ref)[1] if np.ndim(pred_ref) == 4 else -1, n, 2))
    nr = pr.shape[1]
    zc, zr = _check("z_cand", z_cand, (nc, n)), _check("z_ref", z_ref, (nr, n))
    uo = _check("u_options", u_options, (nc, n, dd))
    w, s2 = _check("weight", weight, (n,)), _check("noise", noise, (n,))
    if np.any(w < 0) or np.any(s2 <= 0):
        raise ValueError("select: weight must be >= 0 and noise > 0")
    if isinstance(k, bool) or int(k) != k or not 1 <= k <= nc:
        raise ValueError(f"select: k must be an integer in [1, {nc}] (the candidates), got {k}")
    if not 0 <= fill_share <= 1:
        raise ValueError(f"select: fill_share must be in [0, 1], got {fill_share}")
    if m < 2 and fill_share < 1:
        raise ValueError(f"select: {m} member gives no covariance; give 2 members at least, or fill_share = 1")
    if not localisation > 0 or not direction_distance >= 0:
        raise ValueError("select: localisation must be > 0 and direction_distance >= 0")
    k = int(k)
    fz = zc if fill_z is None else _check("fill_z", fill_z, (nc, np.shape(fill_z)[-1]))
    fill = _fill_schedule(k, fill_share)
    d2 = np.full(nc, np.inf)
    counts, taken_n = np.zeros(n), 0
    if fill_recorded is not None and len(fill_recorded):
        fr = _check("fill_recorded", fill_recorded, (len(fill_recorded), fz.shape[1]))
        d2 = cKDTree(fr).query(fz, k=1)[0] ** 2
        if recorded_u is not None:
            ru = _check("recorded_u", recorded_u, (len(recorded_u), n))
            counts, taken_n = ru.sum(0), len(ru)

    # per joint: the candidate options (Nc * D points, option p = c * D + d) and the reference (Nr * 2)
    scale = 1.0 / np.sqrt(max(m - 1, 1))
    xr = [np.concatenate([np.repeat(zr, 2, 0), direction_distance * np.tile([[0.0], [1.0]], (nr, 1))], 1)] * n
    dev_c, dev_r, xc, block, var_c, var_r, sq = [], [], [], [], [], [], []
    for j in range(n):
        dc = (pc[:, :, j, :] - pc[:, :, j, :].mean(0)).reshape(m, nc * dd).T * scale       # (Nc D, M)
        dr = (pr[:, :, j, :] - pr[:, :, j, :].mean(0)).reshape(m, nr * 2).T * scale        # (Nr 2, M)
        x = np.concatenate([np.repeat(zc, dd, 0), direction_distance * uo[:, j, :].reshape(-1, 1)], 1)
        b = np.asfortranarray((dc @ dr.T) * _kernel(x, xr[j], localisation), np.float32)   # C_j(cand, ref)
        dev_c.append(dc)
        dev_r.append(dr)
        xc.append(x)
        block.append(b)
        var_c.append((dc ** 2).sum(1))
        var_r.append((dr ** 2).sum(1))
        sq.append((b.astype(np.float64) ** 2).sum(1))
    hist = [np.zeros((nc * dd, k)) for _ in range(n)]
    w2 = w ** 2
    iv = [float(sum(w2[j] * var_r[j].mean() for j in range(n)))]
    taken = np.zeros(nc, bool)
    idx, us, kinds, gains = np.empty(k, np.int64), np.empty((k, n)), [], np.empty(k)
    for i in range(k):
        per = np.stack([(w2[j] * sq[j] / (np.maximum(var_c[j], 0.0) + s2[j]) / (2 * nr)).reshape(nc, dd)
                        for j in range(n)], 1)                                               # (Nc, n, D)
        if fill[i]:
            c = int(np.argmax(np.where(taken, -np.inf, d2)))
            if dd == 2:
                half = 0.5 * (taken_n + 1)
                d = np.where(np.abs(counts + 1 - half) <= np.abs(counts - half), 1, 0)
            else:
                d = np.zeros(n, np.int64)
            kinds.append("fill")
        else:
            score = per.max(-1).sum(-1)
            score[taken] = -np.inf
            c = int(np.argmax(score))
            d = per[c].argmax(-1)
            kinds.append("ivr")
        u = uo[c, np.arange(n), d]
        for j in range(n):
            p = c * dd + int(d[j])
            col = (dev_c[j] @ dev_c[j][p]) * _kernel(xc[j], xc[j][p:p + 1], localisation)[:, 0]
            col -= hist[j][:, :i] @ hist[j][p, :i]
            den = np.sqrt(max(var_c[j][p], 0.0) + s2[j])
            lc, lr = col / den, block[j][p].astype(np.float64) / den
            lc32, lr32 = lc.astype(np.float32), lr.astype(np.float32)
            sq[j] += -2.0 * lc * (block[j] @ lr32) + lc ** 2 * (lr ** 2).sum()
            block[j] = sger(-1.0, lc32, lr32, a=block[j], overwrite_a=True)   # in place: C -= lc lr^T
            var_c[j] -= lc ** 2
            var_r[j] -= lr ** 2
            hist[j][:, i] = lc
        iv.append(float(sum(w2[j] * var_r[j].mean() for j in range(n))))
        idx[i], us[i], taken[c], gains[i] = c, u, True, iv[-2] - iv[-1]
        d2 = np.minimum(d2, ((fz - fz[c]) ** 2).sum(-1))
        counts, taken_n = counts + u, taken_n + 1
    return Acquired(idx, us, np.asarray(kinds), gains, np.asarray(iv), w, s2)


def plan_batch(cand, k: int, limits: JointLimits, predict: Callable | None = None, *, cand_u=None, recorded=None,
               recorded_u=None, weight=None, noise=None, reference=None, n_reference: int = REFERENCE_POSES,
               seed: int = 0, fill_share: float = FILL_SHARE, localisation: float = LOCALISATION,
               direction_distance: float = DIRECTION_DISTANCE) -> Acquired:
    """The next k of the candidates ``cand`` (Nc, n, radians) for an ensemble
    ``predict(q, u) -> (M, N, n)`` (e.g. :func:`pkd_jax.experiment.pose_planning.member_predictions`
    of bootstrap members), by :func:`select`.

    ``cand_u`` (Nc, n): the candidates' fixed directions (the rows of a recording); None: chosen
    per joint. ``recorded`` / ``recorded_u`` (N0, n): rows already measured (the fill picks keep
    away from them). ``reference`` (Nr, n): the poses the variance is integrated over (default
    ``n_reference`` drawn uniformly inside the limits with ``seed``,
    :func:`pkd_jax.experiment.pose_planning.candidate_pool`). ``weight`` (n,): default 1 / RMS of
    the ensemble mean over the reference; ``noise`` (n,): s_j^2, default the members' mean
    variance over the reference (a row at an average place halves its own variance).
    ``predict`` None: every pick space-filling (``fill_share`` 1).
    """
    n = limits.lower.size
    c = _check("cand", cand, (len(np.asarray(cand)), n))
    ref = candidate_pool(limits, n_reference, seed) if reference is None else _check(
        "reference", reference, (len(np.asarray(reference)), n))
    zc, zr = normalise(c, limits), normalise(ref, limits)
    fixed = cand_u is not None
    if fixed:
        cu = _check("cand_u", cand_u, c.shape)
        u_opt = cu[..., None]
    else:
        u_opt = np.stack([np.zeros_like(c), np.ones_like(c)], -1)
    rec = None if recorded is None or not len(recorded) else _check("recorded", recorded, (len(recorded), n))
    ru = None if rec is None or recorded_u is None else _check("recorded_u", recorded_u, rec.shape)
    if fixed:
        fz = np.concatenate([zc, direction_distance * cu], 1)
        fr = None if rec is None else np.concatenate(
            [normalise(rec, limits), direction_distance * (ru if ru is not None else np.full(rec.shape, 0.5))], 1)
    else:
        fz, fr = zc, None if rec is None else normalise(rec, limits)
    if predict is None:
        ones = np.ones((1, len(c), n, u_opt.shape[-1]))
        return select(ones, np.ones((1, len(ref), n, 2)), zc, zr, u_opt, k,
                      weight=np.ones(n) if weight is None else weight, noise=np.ones(n) if noise is None else noise,
                      fill_z=fz, fill_recorded=fr, recorded_u=ru, fill_share=1.0, localisation=localisation,
                      direction_distance=direction_distance)
    zeros, ones = np.zeros_like(ref), np.ones_like(ref)
    p_ref = np.stack([np.asarray(predict(ref, zeros), np.float64), np.asarray(predict(ref, ones), np.float64)], -1)
    if fixed:
        p_c = np.asarray(predict(c, cu), np.float64)[..., None]
    else:
        p_c = np.stack([np.asarray(predict(c, np.zeros_like(c)), np.float64),
                        np.asarray(predict(c, np.ones_like(c)), np.float64)], -1)
    if weight is None:
        weight = 1.0 / np.maximum(np.sqrt((p_ref.mean(0) ** 2).mean((0, 2))), 1e-12)
    if noise is None:
        noise = np.maximum(p_ref.var(0, ddof=1).mean((0, 2)), 1e-12)
    return select(p_c, p_ref, zc, zr, u_opt, k, weight=weight, noise=noise, fill_z=fz, fill_recorded=fr,
                  recorded_u=ru, fill_share=fill_share, localisation=localisation,
                  direction_distance=direction_distance)


def next_rows(predict: Callable | None, cand, k: int, limits: JointLimits, *, teacher=None, valid=None, cand_u=None,
              recorded=None, recorded_u=None, seed: int = 0, psi=None) -> Acquired:
    """The next k rows for an ensemble ``predict(q, u) -> (M, N, n)`` as the pose-efficiency
    study and ``sweeps/plan_poses.py`` both plan them (:func:`plan_batch` with the module's
    settings): the reference is :data:`REFERENCE_POSES` poses drawn inside the limits with
    ``seed``; the joint weight 1 / RMS over the reference (both directions) of the physical
    ``teacher``'s torque (:func:`pkd_jax.experiment.pose_planning.torque_weight`; None: of the
    ensemble mean); the noise s_j^2 the ensemble's residual on the rows ``valid`` (Samples,
    :func:`residual_noise`; None: the members' mean variance). ``psi``: the teacher's basis
    (None: the MTM's)."""
    ref = candidate_pool(limits, REFERENCE_POSES, seed)
    weight = noise = None
    if teacher is not None:
        both_q, both_u = np.concatenate([ref, ref]), np.concatenate([np.zeros_like(ref), np.ones_like(ref)])
        weight = (torque_weight(teacher, both_q, both_u) if psi is None else
                  torque_weight(teacher, both_q, both_u, psi))
    if valid is not None and predict is not None:
        noise = residual_noise(predict(np.asarray(valid.q), np.asarray(valid.u)), np.asarray(valid.tau),
                               np.asarray(valid.mask))
    return plan_batch(cand, k, limits, predict, cand_u=cand_u, recorded=recorded, recorded_u=recorded_u,
                      weight=weight, noise=noise, reference=ref)


def bootstrap_masks(mask, members: int, seed) -> np.ndarray:
    """(members, N) bootstrap weights of the rows with ``mask`` > 0 (N,): member m's counts of a
    resample with replacement of those rows (``numpy.random.default_rng([*seed, m])``), times
    the row's mask; rows of mask 0 stay 0. Used as the training mask, the counts weight the
    loss and the normalisation statistics (:func:`pkd_jax.core.losses.masked_loss`)."""
    mk = np.asarray(mask, np.float64)
    row = mk if mk.ndim == 1 else mk.max(-1)
    ok = np.flatnonzero(row > 0)
    if not len(ok):
        raise ValueError("bootstrap_masks: no row has mask > 0")
    words = np.atleast_1d(np.asarray(seed, np.int64)).tolist()
    out = np.zeros((members, len(row)))
    for i in range(members):
        draw = np.random.default_rng(words + [i]).integers(0, len(ok), len(ok))
        out[i, ok] = np.bincount(draw, minlength=len(ok))
    return out if mk.ndim == 1 else out[..., None] * mk


def residual_noise(pred, tau, mask) -> np.ndarray:
    """(n,) s_j^2: the mean squared residual of the ensemble mean of ``pred`` (M, N, n) against
    ``tau`` (N, n) over the rows (or entries) of ``mask`` > 0: the part of a recorded torque the
    ensemble does not explain (its early-stopping rows)."""
    p, t = np.asarray(pred, np.float64), np.asarray(tau, np.float64)
    mk = np.asarray(mask, np.float64)
    mk = np.broadcast_to(mk[:, None] if mk.ndim == 1 else mk, t.shape) > 0
    r2 = np.where(mk, (p.mean(0) - t) ** 2, 0.0)
    return np.maximum(r2.sum(0) / np.maximum(mk.sum(0), 1), 1e-12)


__all__ = ["Acquired", "DIRECTION_DISTANCE", "FILL_SHARE", "LOCALISATION", "MAX_BATCH", "REFERENCE_POSES",
           "bootstrap_masks", "next_rows", "plan_batch", "residual_noise", "select"]
