"""Prediction with a trained dual net: encoding -> normalisation -> nets -> inverse."""
from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp

from pkd_jax.encoding import encode
from pkd_jax.nets import DualNet, dual_both, select
from pkd_jax.normalisation import Stats, denormalise_out, normalise_in


def predict_both(params: DualNet, stats: Stats, q: jnp.ndarray, revolute: Sequence[bool]):
    """(tau+, tau-) in N*m for configurations q (..., n): both directions of eq. 19."""
    x = normalise_in(stats, encode(q, revolute))
    pos, neg = dual_both(params, x)
    return denormalise_out(stats, pos), denormalise_out(stats, neg)


def predict(params: DualNet, stats: Stats, q: jnp.ndarray, u: jnp.ndarray,
            revolute: Sequence[bool]) -> jnp.ndarray:
    """tau_hat(q, u) in N*m (eq. 19 followed by the inverse normalisation, eq. 14)."""
    return select(u, *predict_both(params, stats, q, revolute))
