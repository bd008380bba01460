"""Error measures: relative RMSE per joint (the paper's metric) and absolute RMS."""
from __future__ import annotations

import jax.numpy as jnp


def _w(mask, err):
    if mask is None:
        return jnp.ones(err.shape[:-1], err.dtype)
    return mask.astype(err.dtype)


def rms(pred: jnp.ndarray, target: jnp.ndarray, mask: jnp.ndarray | None = None) -> jnp.ndarray:
    """Per joint sqrt(mean(err^2)) over rows with mask 1 (N*m)."""
    err = pred - target
    w = _w(mask, err)[..., None]
    return jnp.sqrt((w * err ** 2).sum(-2) / w.sum(-2))


def rrmse(pred: jnp.ndarray, target: jnp.ndarray, mask: jnp.ndarray | None = None) -> jnp.ndarray:
    """Per joint sqrt(mean(err^2) / mean(tau^2)) over rows with mask 1 (a fraction, not %)."""
    err = pred - target
    w = _w(mask, err)[..., None]
    return jnp.sqrt((w * err ** 2).sum(-2) / (w * target ** 2).sum(-2))
