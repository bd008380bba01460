"""Input encoding Phi(q) of the paper (eq. 9-10) and its inverse with joint-range unwrapping."""
from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from pkd_jax.core.types import encoded_dim, revolute_mask


def encode(q: jnp.ndarray, revolute: Sequence[bool]) -> jnp.ndarray:
    """Phi(q) = [sin(q_r), cos(q_r), q_p] (eq. 9-10), along the last axis.

    ``revolute`` is a static boolean per joint (True = revolute: sin/cos; False = prismatic:
    passed through). For the MTM all six joints are revolute and Phi has 12 entries, ordered
    like the DFNN4GCC ``input_mat`` (sin q1..q6, cos q1..q6).
    """
    m = revolute_mask(revolute)
    if q.shape[-1] != m.size:
        raise ValueError(f"encode: q has {q.shape[-1]} joints, the revolute mask has {m.size}")
    r = np.nonzero(m)[0]
    p = np.nonzero(~m)[0]
    parts = [jnp.sin(q[..., r]), jnp.cos(q[..., r])]
    if p.size:
        parts.append(q[..., p])
    return jnp.concatenate(parts, axis=-1)


def unwrap(q: np.ndarray, lower: np.ndarray, margin: float = np.radians(5.0)) -> np.ndarray:
    """Bring angles into the joint's own range: q = lo + mod(q - lo, 2 pi), lo = lower - margin.

    ``atan2`` returns (-pi, pi], but a joint can travel more than that (MTML joint 4:
    -190..80 deg). Non-periodic models (the teacher's polynomials) need the angle in the
    joint's range (see the data README, "angle wrapping").
    """
    lo = np.asarray(lower) - margin
    return lo + np.mod(np.asarray(q) - lo, 2 * np.pi)


def decode(x: np.ndarray, revolute: Sequence[bool], lower: np.ndarray | None = None,
           margin: float = np.radians(5.0)) -> np.ndarray:
    """Inverse of :func:`encode`: q from [sin, cos, prismatic], unwrapped when ``lower`` given.

    ``lower`` holds one lower limit per joint (radians); prismatic entries are ignored.
    """
    m = revolute_mask(revolute)
    x = np.asarray(x)
    if x.shape[-1] != encoded_dim(m):
        raise ValueError(f"decode: encoded width {x.shape[-1]} != {encoded_dim(m)} for mask {m.tolist()}")
    nr = int(m.sum())
    s, c, p = x[..., :nr], x[..., nr:2 * nr], x[..., 2 * nr:]
    qr = np.arctan2(s, c)
    if lower is not None:
        qr = unwrap(qr, np.asarray(lower)[m], margin)
    q = np.zeros(x.shape[:-1] + (m.size,), dtype=np.result_type(x.dtype, np.float32))
    q[..., m] = qr
    q[..., ~m] = p
    return q
