"""The dual feed-forward network of the paper (eq. 15 and 19)."""
from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

from pkd_jax.core.types import MLP, DualNet


def mlp_init(key: jax.Array, sizes: Sequence[int], dtype=jnp.float32) -> MLP:
    """Layers (W, b) for ``sizes`` = (in, hidden..., out).

    Uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases, the PyTorch ``nn.Linear``
    default used by the paper's reference implementation.
    """
    sizes = [int(s) for s in sizes]
    if len(sizes) < 2 or min(sizes) < 1:
        raise ValueError(f"mlp_init: layer sizes must be >= 1 and at least (in, out), got {sizes}")
    params = []
    for k, (m, n) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        kw, kb = jax.random.split(k)
        bound = 1.0 / jnp.sqrt(m)
        params.append((jax.random.uniform(kw, (m, n), dtype, -bound, bound),
                       jax.random.uniform(kb, (n,), dtype, -bound, bound)))
    return params


def mlp_apply(params: MLP, x: jnp.ndarray, act=jax.nn.relu) -> jnp.ndarray:
    """Eq. 15: ReLU hidden layers, linear output. ``act``: another hidden activation (the
    potential net of :mod:`pkd_jax.core.potential` needs a smooth one, it is differentiated in x)."""
    for w, b in params[:-1]:
        x = act(x @ w + b)
    w, b = params[-1]
    return x @ w + b


def dual_init(key: jax.Array, sizes: Sequence[int], dtype=jnp.float32) -> DualNet:
    kp, kn = jax.random.split(key)
    return DualNet(mlp_init(kp, sizes, dtype), mlp_init(kn, sizes, dtype))


def dual_both(params: DualNet, x: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(tau+, tau-) of both nets, normalised output space."""
    return mlp_apply(params.pos, x), mlp_apply(params.neg, x)


def select(u: jnp.ndarray, pos: jnp.ndarray, neg: jnp.ndarray) -> jnp.ndarray:
    """Eq. 19: per joint, u = 1 picks the positive-direction output, u = 0 the negative one."""
    return u * pos + (1.0 - u) * neg


def dual_apply(params: DualNet, x: jnp.ndarray, u: jnp.ndarray) -> jnp.ndarray:
    """Eq. 19: the dual net's prediction for directions u (normalised output space)."""
    return select(u, *dual_both(params, x))


def l2_norm(params) -> jnp.ndarray:
    """Sum of squares of the weight matrices (biases excluded): the L2 term of eq. 17 / 24.

    ``params``: any tuple of MLPs (:class:`DualNet`, :class:`pkd_jax.core.potential.PotentialNet`;
    an empty MLP contributes nothing)."""
    leaves = [w for net in params for (w, _) in net]
    return sum(jnp.sum(w ** 2) for w in leaves)
