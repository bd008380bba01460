"""Error measures: relative RMSE per joint (the paper's metric) and absolute RMS."""
from __future__ import annotations

import jax.numpy as jnp

from pkd_jax.core.types import joint_mask


def _w(mask, err):
    """Weights broadcasting against err (..., N, n): all ones, a row mask (..., N) or a
    per-joint mask (..., N, n) (:class:`pkd_jax.core.types.Samples`)."""
    if mask is None:
        return jnp.ones(err.shape[:-1] + (1,), err.dtype)
    return joint_mask(jnp.asarray(mask), err.ndim).astype(err.dtype)


def rms(pred: jnp.ndarray, target: jnp.ndarray, mask: jnp.ndarray | None = None) -> jnp.ndarray:
    """Per joint sqrt(mean(err^2)) over rows with mask 1 (N*m); a per-joint mask counts joint
    j's entries where it is 1."""
    err = pred - target
    w = _w(mask, err)
    return jnp.sqrt((w * err ** 2).sum(-2) / w.sum(-2))


def rrmse(pred: jnp.ndarray, target: jnp.ndarray, mask: jnp.ndarray | None = None) -> jnp.ndarray:
    """Per joint sqrt(mean(err^2) / mean(tau^2)) over rows with mask 1 (a fraction, not %); a
    per-joint mask counts joint j's entries where it is 1."""
    err = pred - target
    w = _w(mask, err)
    return jnp.sqrt((w * err ** 2).sum(-2) / (w * target ** 2).sum(-2))
