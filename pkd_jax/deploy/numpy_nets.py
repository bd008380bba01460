"""Plain-numpy evaluation of exported nets for :class:`pkd_jax.deploy.numpy_model.NumpyModel`: member-
stacked layers, the ReLU MLP of eq. 15, the potential net's V and dV/dq by reverse mode through
its softplus MLP and the sin/cos encoding (eq. 9-10), and the folding of the normalisation
(eq. 11-14) into a potential net's layers. Float64, one sample at a time, no JAX."""
from __future__ import annotations

import numpy as np


def _layer(a: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ W + b per member: a (E,) or (K, m), W (K, m, k), b (K, k) -> (K, k)."""
    return np.matmul(a[..., None, :], w)[..., 0, :] + b


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """d softplus / dz = 1 / (1 + exp(-z)), as 0.5 (1 + tanh(z / 2)): no overflow for any z."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _relu_mlp_members(layers: list, x: np.ndarray) -> np.ndarray:
    """Eq. 15 for member-stacked layers ((K, m, k), (K, k)) at one input x (E,): every member's
    output (K, out), in one batched product per layer."""
    for w, b in layers[:-1]:
        x = np.maximum(_layer(x, w, b), 0.0)
    return _layer(x, *layers[-1])


def _relu_mlp(layers: list, x: np.ndarray) -> np.ndarray:
    """:func:`_relu_mlp_members` summed over the members (K, out) -> (out,) (a folded 1/K
    makes it their mean)."""
    return _relu_mlp_members(layers, x).sum(0)


def _softplus_mlp_grad_members(layers: list, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V (K,), dV/dx (K, E)) of every member of member-stacked scalar MLPs with softplus hidden
    layers (the V of :mod:`pkd_jax.core.potential`) at one input x (E,).

    Forward z_l = a_{l-1} W_l + b_l, a_l = softplus(z_l); backward (reverse mode, exact):
    g_L = W_L[:, 0], g_{l-1} = W_l (sigmoid(z_l) * g_l), with d softplus / dz = sigmoid."""
    zs, a = [], x
    for w, b in layers[:-1]:
        z = _layer(a, w, b)
        zs.append(z)
        a = np.logaddexp(z, 0.0)
    w, b = layers[-1]
    v = _layer(a, w, b)[:, 0]                              # (K,)
    g = w[:, :, 0]                                         # dV / da_{L-1}, (K, m)
    for z, (w, _) in zip(reversed(zs), reversed(layers[:-1])):
        g = np.matmul(w, (_sigmoid(z) * g)[:, :, None])[:, :, 0]
    return v, g


def _softplus_mlp_grad(layers: list, x: np.ndarray) -> tuple[float, np.ndarray]:
    """(V, dV/dx (E,)) of :func:`_softplus_mlp_grad_members` summed over the members."""
    v, g = _softplus_mlp_grad_members(layers, x)
    return float(v.sum()), g.sum(0)


def _encoding_vjp(g: np.ndarray, s: np.ndarray, c: np.ndarray, rev: np.ndarray, pri: np.ndarray) -> np.ndarray:
    """g^T dPhi/dq (..., n) for Phi(q) = [sin q_r, cos q_r, q_p] (eq. 9-10, the column order of
    :func:`pkd_jax.core.encoding.encode`) and g (..., E) (one gradient or one per member):
    cos q_j g_sin - sin q_j g_cos for a revolute joint j, g_p for a prismatic one; ``s``,
    ``c``: sin, cos of the revolute q."""
    nr = rev.size
    out = np.empty(g.shape[:-1] + (nr + pri.size,))
    out[..., rev] = c * g[..., :nr] - s * g[..., nr:2 * nr]
    out[..., pri] = g[..., 2 * nr:]
    return out


def _fold_potential(f: dict) -> dict:
    """Format-3 nets, members stacked (K, m, k), with the input normalisation folded into each
    first layer (x_n W + b = x (W / sigma_in) + (b - (mu_in / sigma_in) W), eq. 11-12) and the
    output scale and the ensemble mean into each last layer: V by s_k / K (s = mean sigma_out),
    d and f by sigma_out_k / K. Then, summed over members, V is the members' mean potential in
    N*m*rad and d, f are in N*m, so tau+- = dV/dq + f +- d is :func:`pkd_jax.core.potential.potential_both`
    followed by eq. 14 (the mu_out of the normalised dV/dq and of eq. 14 cancel)."""
    k = f["members"]
    mu, sd, so = f["mu_in"], f["sigma_in"], f["sigma_out"]          # (K, E), (K, E), (K, n)
    scale = {"pot": so.mean(1, keepdims=True) / k, "dir": so / k, "free": so / k}
    out = {}
    for tag, layers in f["nets"].items():
        if not layers:
            out[tag] = []
            continue
        ls = [[w.copy(), b.copy()] for w, b in layers]
        w0, b0 = ls[0]
        ls[0] = [w0 / sd[:, :, None], b0 - np.matmul((mu / sd)[:, None, :], w0)[:, 0, :]]
        wl, bl = ls[-1]
        ls[-1] = [wl * scale[tag][:, None, :], bl * scale[tag]]
        out[tag] = [(np.ascontiguousarray(w), np.ascontiguousarray(b)) for w, b in ls]
    return out
