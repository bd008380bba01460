"""Z-score normalisation of inputs and outputs (paper eq. 11-14), fitted with a sample mask."""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

_EPS = 1e-6


class Stats(NamedTuple):
    """mu, sigma of the encoded inputs (eq. 11-12) and of the torques (eq. 13-14)."""

    mu_in: jnp.ndarray
    sigma_in: jnp.ndarray
    mu_out: jnp.ndarray
    sigma_out: jnp.ndarray


def masked_mean_std(x: jnp.ndarray, mask: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Weighted mean and (population) std over the leading axis; mask (N,) of 0/1 weights.

    A column with (near) zero spread gets sigma = 1, so it maps to 0 instead of inf.
    """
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
    mi, si = masked_mean_std(x, mask)
    mo, so = masked_mean_std(y, mask)
    if not normalise_inputs:
        mi, si = jnp.zeros_like(mi), jnp.ones_like(si)
    if not normalise_outputs:
        mo, so = jnp.zeros_like(mo), jnp.ones_like(so)
    return Stats(mi, si, mo, so)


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
