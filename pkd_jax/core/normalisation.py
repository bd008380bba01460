"""Z-score normalisation of inputs and outputs (paper eq. 11-14), fitted with a sample mask.

:func:`fit_stats` is the paper's (mean, std); :func:`fit_stats_robust` uses (median,
IQR / IQR_TO_SIGMA) instead, which a few gross outliers (a 1000x spike) barely move.
"""
from __future__ import annotations

import jax.numpy as jnp

from pkd_jax.core.types import Stats

_EPS = 1e-6
IQR_TO_SIGMA = 1.349   # interquartile range of a normal distribution, in standard deviations


def masked_mean_std(x: jnp.ndarray, mask: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Weighted mean and (population) std over the leading axis; mask (N,) of 0/1 weights, or
    (N, columns) weights per column.

    A column with (near) zero spread gets sigma = 1, so it maps to 0 instead of inf.
    """
    if mask.ndim == 2:
        w = mask.astype(x.dtype)
        n = jnp.maximum(w.sum(0), 1.0)
    else:
        w = mask.astype(x.dtype)[:, None]
        n = jnp.maximum(w.sum(), 1.0)
    mu = (w * x).sum(0) / n
    var = (w * (x - mu) ** 2).sum(0) / n
    sd = jnp.sqrt(var)
    return mu, jnp.where(sd > _EPS, sd, 1.0)


def fit_stats(x: jnp.ndarray, y: jnp.ndarray, mask: jnp.ndarray,
              normalise_inputs: bool = True, normalise_outputs: bool = True) -> Stats:
    """Fit :class:`Stats` on rows with mask 1 (eq. 11-14).

    A part that is switched off gets mu = 0, sigma = 1 (identity), which is how the paper's
    normalisation ablation (Fig. 5b: none / input / output / both) is expressed.
    """
    return _fit(masked_mean_std, x, y, mask, normalise_inputs, normalise_outputs)


def _fit(centre_scale, x, y, mask, normalise_inputs: bool, normalise_outputs: bool) -> Stats:
    """Stats from ``centre_scale(a, mask) -> (mu, sigma)``; a switched-off part is the identity.
    A per-joint mask (N, n): the inputs use every row where any joint counts (q is known for
    all joints), each torque column the rows where it counts."""
    mi, si = centre_scale(x, mask.max(-1) if mask.ndim == 2 else mask)
    mo, so = centre_scale(y, mask)
    if not normalise_inputs:
        mi, si = jnp.zeros_like(mi), jnp.ones_like(si)
    if not normalise_outputs:
        mo, so = jnp.zeros_like(mo), jnp.ones_like(so)
    return Stats(mi, si, mo, so)


def _sorted_real(x: jnp.ndarray, mask: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Columns sorted with masked rows (mask 0) pushed to +inf, and the count of real rows
    (per column for a per-column mask (N, columns))."""
    real = (mask > 0) if mask.ndim == 2 else (mask > 0)[:, None]
    return jnp.sort(jnp.where(real, x, jnp.inf), axis=0), jnp.broadcast_to(real.sum(0), x.shape[1:])


def _pick(s: jnp.ndarray, n: jnp.ndarray, p: float) -> jnp.ndarray:
    """Quantile p of the n real rows of sorted ``s`` (n per column): the order statistic at p (n - 1),
    interpolated linearly (numpy's default); 0 when n = 0."""
    top = jnp.maximum(n - 1, 0)
    pos = p * top
    lo = jnp.floor(pos).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, top)
    at = lambda i: jnp.take_along_axis(s, i[None], axis=0)[0]  # row i[c] of column c
    q = at(lo) + (pos - lo).astype(s.dtype) * (at(hi) - at(lo))
    return jnp.where(n > 0, q, 0.0)


def masked_quantile(x: jnp.ndarray, mask: jnp.ndarray, p: float) -> jnp.ndarray:
    """Quantile ``p`` per column over rows with mask > 0 (linear interpolation, as numpy's
    default). jit/vmap-able: masked rows are pushed to +inf before sorting and the order
    statistic is picked by the count of real rows. An all-masked column gives 0."""
    return _pick(*_sorted_real(x, mask), p)


def masked_median_scale(x: jnp.ndarray, mask: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Median and IQR / IQR_TO_SIGMA per column over rows with mask > 0 (one sort); a (near)
    zero scale gives 1, as in :func:`masked_mean_std`."""
    s, n = _sorted_real(x, mask)
    sd = (_pick(s, n, 0.75) - _pick(s, n, 0.25)) / IQR_TO_SIGMA
    return _pick(s, n, 0.5), jnp.where(sd > _EPS, sd, 1.0)


def fit_stats_robust(x: jnp.ndarray, y: jnp.ndarray, mask: jnp.ndarray,
                     normalise_inputs: bool = True, normalise_outputs: bool = True) -> Stats:
    """:func:`fit_stats` with mu = median and sigma = IQR / 1.349 (masked rows ignored)."""
    return _fit(masked_median_scale, x, y, mask, normalise_inputs, normalise_outputs)


def normalise_in(stats: Stats, x: jnp.ndarray) -> jnp.ndarray:
    """Eq. 11-12: (x - mu_in) / sigma_in."""
    return (x - stats.mu_in) / stats.sigma_in


def normalise_out(stats: Stats, y: jnp.ndarray) -> jnp.ndarray:
    """Eq. 13: (tau - mu_out) / sigma_out."""
    return (y - stats.mu_out) / stats.sigma_out


def denormalise_out(stats: Stats, na: jnp.ndarray) -> jnp.ndarray:
    """Inverse of eq. 13 (eq. 14): tau = na * sigma_out + mu_out.

    The paper prints this inverse with a typo; this is the inverse of ``normalise_out``.
    """
    return na * stats.sigma_out + stats.mu_out
