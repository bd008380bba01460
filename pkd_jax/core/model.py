"""Prediction with a trained net: encoding -> normalisation -> nets -> inverse, for every
architecture of :data:`ARCHITECTURES` (the dual net of eq. 19, the potential nets of
:mod:`pkd_jax.core.potential`, the gravity + friction net of :mod:`pkd_jax.core.gravity`)."""
from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import NamedTuple

import jax.numpy as jnp

from pkd_jax.core.encoding import encode, encoded_dim
from pkd_jax.core.gravity import gravity_both, gravity_init
from pkd_jax.core.nets import DualNet, dual_both, dual_init, select
from pkd_jax.core.normalisation import Stats, denormalise_out, normalise_in
from pkd_jax.core.potential import PotentialNet, potential_both, potential_init
from pkd_jax.core.types import GravityNet


class Architecture(NamedTuple):
    """One learner net (``TrainConfig.net``).

    - ``init(key, revolute, hidden, dtype=float32) -> params``
    - ``bind(stats, q, revolute) -> (params -> (pos, neg))``: (tau+, tau-) at fixed inputs q in
      normalised output space (eq. 13); what does not depend on the params (the dual net's
      encoded inputs) is computed once, outside the training loss's gradient.
    """

    init: Callable
    bind: Callable


def _dual_init(key, revolute, hidden, dtype=jnp.float32) -> DualNet:
    return dual_init(key, (encoded_dim(revolute), *hidden, len(revolute)), dtype)


def _dual_bind(stats: Stats, q, revolute):
    x = normalise_in(stats, encode(q, revolute))
    return lambda params: dual_both(params, x)


def _gravity_bind(stats: Stats, q, revolute):
    x = normalise_in(stats, encode(q, revolute))
    return lambda params: gravity_both(params, x, revolute)


def _potential_bind(stats: Stats, q, revolute):
    return lambda params: potential_both(params, stats, q, revolute)


ARCHITECTURES = {
    "dual": Architecture(_dual_init, _dual_bind),
    "potential": Architecture(partial(potential_init, free=False), _potential_bind),
    "potential+free": Architecture(partial(potential_init, free=True), _potential_bind),
    "gravity+friction": Architecture(gravity_init, _gravity_bind),
}
"""``TrainConfig.net`` -> :class:`Architecture`. "dual": the paper's two MLPs (eq. 15, 19);
"potential": tau = dV/dq + (2u - 1) d; "potential+free": tau = dV/dq + f + (2u - 1) d
(:mod:`pkd_jax.core.potential`); "gravity+friction": tau = g(q) + (2u - 1) f(q), f_k of joint k's
own angle (:mod:`pkd_jax.core.gravity`)."""


def architecture_of(params) -> str:
    """The :data:`ARCHITECTURES` name of trained ``params`` (from their pytree type)."""
    return params.architecture if isinstance(params, (PotentialNet, GravityNet)) else "dual"


def both_normalised(params, stats: Stats, q: jnp.ndarray, revolute: Sequence[bool]):
    """(tau+, tau-) in normalised output space for configurations q (..., n), any architecture."""
    return ARCHITECTURES[architecture_of(params)].bind(stats, q, revolute)(params)


def predict_both(params, stats: Stats, q: jnp.ndarray, revolute: Sequence[bool]):
    """(tau+, tau-) in N*m for configurations q (..., n): both directions of eq. 19."""
    pos, neg = both_normalised(params, stats, q, revolute)
    return denormalise_out(stats, pos), denormalise_out(stats, neg)


def predict(params, stats: Stats, q: jnp.ndarray, u: jnp.ndarray,
            revolute: Sequence[bool]) -> jnp.ndarray:
    """tau_hat(q, u) in N*m (eq. 19 followed by the inverse normalisation, eq. 14)."""
    return select(u, *predict_both(params, stats, q, revolute))
