"""The gravity + friction net: the holding torque as one configuration part and one direction
part, tau(q, u) = g(q) + (2u - 1) f(q), so that tau_c = (tau+ + tau-) / 2 = g and
tau_d = (tau+ - tau-) / 2 = f (eq. 21) are what the net learns, not a difference of two nets.

- g is one MLP of the encoded, normalised q (eq. 9-12, 15) with n outputs. Every measured row
  trains it, whatever its direction: at a configuration visited in both directions of a joint
  (the grid's out-and-back visits) the squared loss of g + f and g - f is least at
  g = (tau+ + tau-) / 2 for any f, the hysteresis-free mean that the controller applies at rest
  (eq. 23 with xi = 0).
- f is the prior on the direction part: joint k's f_k depends on joint k's own angle only (its
  two encoded features, sin q_k and cos q_k; a prismatic joint's one feature twice), a small
  ReLU MLP per joint, the learned form of the MLSE4POL direction part, a polynomial of the
  joint's own angle (eq. 20). What f cannot express stays out of g's mean.

Both live in the normalised output space of eq. 13: (tau+-, n) = g_n +- f_n, so the losses,
early stopping and the inverse normalisation (eq. 14) are those of the dual net. With ReLU
hidden layers and as many of them in g and f, the net is exactly a dual net (eq. 19) of wider
layers (:func:`as_dual`: g and the joints' f side by side, block diagonal), which is how it is
exported.
"""
from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.nets import mlp_apply, mlp_init
from pkd_jax.core.types import DualNet, GravityNet, encoded_dim, revolute_mask

FRICTION_WIDTH = 16
"""Hidden width of each joint's friction net f_k (as many hidden layers as g)."""


def own_features(revolute: Sequence[bool]) -> np.ndarray:
    """(n, 2) column indices of joint k's own features in the encoding (eq. 9-10, the order of
    :func:`pkd_jax.core.encoding.encode`: sin of the revolute joints, cos, then the prismatic
    ones): (sin q_k, cos q_k) for a revolute joint, its one column twice for a prismatic one."""
    m = revolute_mask(revolute)
    nr = int(m.sum())
    r_pos = np.cumsum(m) - 1            # position among the revolute joints
    p_pos = np.cumsum(~m) - 1           # among the prismatic ones
    return np.asarray([(r_pos[k], nr + r_pos[k]) if m[k] else (2 * nr + p_pos[k],) * 2 for k in range(m.size)],
                      np.int64)


def gravity_init(key: jax.Array, revolute: Sequence[bool], hidden: Sequence[int], dtype=jnp.float32) -> GravityNet:
    """PyTorch-default uniform init (:func:`pkd_jax.core.nets.mlp_init`) of g (E -> hidden -> n)
    and of every joint's f_k (2 -> FRICTION_WIDTH x len(hidden) -> 1), stacked over joints."""
    e, n = encoded_dim(revolute), len(revolute)
    kg, kf = jax.random.split(key)
    sizes = (2, *[FRICTION_WIDTH] * len(hidden), 1)
    friction = jax.vmap(lambda k: mlp_init(k, sizes, dtype))(jax.random.split(kf, n))
    return GravityNet(mlp_init(kg, (e, *hidden, n), dtype), friction)


def friction_apply(friction, x: jnp.ndarray, revolute: Sequence[bool]) -> jnp.ndarray:
    """f_n (..., n): joint k's net of its own features of the normalised encoding x (..., E)."""
    h = jnp.moveaxis(x[..., own_features(revolute)], -2, 0)   # (n, ..., 2): one batched product per layer
    bias = lambda b: b.reshape(b.shape[0], *([1] * (h.ndim - 2)), b.shape[-1])  # noqa: E731
    for w, b in friction[:-1]:
        h = jax.nn.relu(jnp.matmul(h, w) + bias(b))
    w, b = friction[-1]
    return jnp.moveaxis((jnp.matmul(h, w) + bias(b))[..., 0], 0, -1)


def gravity_both(params: GravityNet, x: jnp.ndarray, revolute: Sequence[bool]) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(tau+, tau-) in normalised output space: (g_n + f_n, g_n - f_n) at the normalised encoding x."""
    g = mlp_apply(params.gravity, x)
    f = friction_apply(params.friction, x, revolute)
    return g + f, g - f


def as_dual(params: GravityNet, revolute: Sequence[bool]) -> DualNet:
    """The same function as a :class:`~pkd_jax.core.types.DualNet` (numpy, float64; any leading
    member axes): hidden layer l of both nets is [g's layer l, f_1's, ..., f_n's] (the first
    layer reads each f_k's features off the encoding, later layers block diagonal), and the
    output layers are g's +- each f_k's in column k. Exact, since every hidden unit is a ReLU of
    its own block's inputs; pos and neg share their hidden layers."""
    g = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in params.gravity]
    f = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in params.friction]
    if len(g) != len(f):
        raise ValueError(f"as_dual: g has {len(g)} layers, f {len(f)}: a dual net needs as many")
    idx = own_features(revolute)
    lead = g[0][0].shape[:-2]
    n = idx.shape[0]
    hidden = []
    for layer, ((wg, bg), (wf, bf)) in enumerate(zip(g[:-1], f[:-1])):
        m_g, k_g = wg.shape[-2:]
        m_f, k_f = wf.shape[-2:]           # per joint
        rows = m_g if layer == 0 else m_g + n * m_f   # the input width: E, or g's and the n f's
        w = np.zeros((*lead, rows, k_g + n * k_f))
        w[..., :m_g, :k_g] = wg
        for k in range(n):
            cols = slice(k_g + k * k_f, k_g + (k + 1) * k_f)
            if layer == 0:
                for i in range(2):
                    w[..., idx[k, i], cols] += wf[..., k, i, :]
            else:
                w[..., m_g + k * m_f: m_g + (k + 1) * m_f, cols] = wf[..., k, :, :]
        hidden.append((w, np.concatenate([bg, bf.reshape(*lead, -1)], axis=-1)))
    (wg, bg), (wf, bf) = g[-1], f[-1]
    m_g, m_f = wg.shape[-2], wf.shape[-2]
    wfo = np.zeros((*lead, n * m_f, n))
    for k in range(n):
        wfo[..., k * m_f:(k + 1) * m_f, k] = wf[..., k, :, 0]
    out = lambda sign: (np.concatenate([wg, sign * wfo], axis=-2), bg + sign * bf[..., 0])  # noqa: E731
    return DualNet(hidden + [out(1.0)], hidden + [out(-1.0)])
