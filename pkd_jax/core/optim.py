"""Adam in plain JAX as an (init, update) pair, on any pytree of parameters."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class AdamState(NamedTuple):
    step: jnp.ndarray
    m: object
    v: object


def adam_init(params) -> AdamState:
    zeros = jax.tree.map(jnp.zeros_like, params)
    return AdamState(jnp.zeros((), jnp.int32), zeros, jax.tree.map(jnp.zeros_like, params))


def adam_update(grads, state: AdamState, params, lr, weight_decay=0.0, decoupled: bool = False,
                b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8):
    """One Adam step (Kingma & Ba 2015) -> (new_params, new_state).

    ``weight_decay`` is coupled by default (gradient + wd * param, as ``torch.optim.Adam``
    used by the paper's reference code: that is the L2 term of the loss); with
    ``decoupled=True`` it is AdamW's decay, param -= lr * wd * param. ``lr`` and
    ``weight_decay`` may be traced scalars (so a grid of them vmaps); ``decoupled`` is static.
    """
    if not decoupled:
        grads = jax.tree.map(lambda g, p: g + weight_decay * p, grads, params)
    step = state.step + 1
    m = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, state.m, grads)
    v = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, state.v, grads)
    t = step.astype(jnp.float32)
    a = lr * jnp.sqrt(1 - b2 ** t) / (1 - b1 ** t)

    def upd(p, m, v):
        new = p - a * m / (jnp.sqrt(v) + eps * jnp.sqrt(1 - b2 ** t))
        return new - lr * weight_decay * p if decoupled else new

    return jax.tree.map(upd, params, m, v), AdamState(step, m, v)
