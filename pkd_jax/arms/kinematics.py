"""Standard-DH forward kinematics of serial revolute arms, for JAX and for numpy from one code
path (``xp``: the array module, ``jax.numpy`` or ``numpy``, as in ``teacher.psi_mtm``).

Convention (``pkd_jax.arms.mtm``): one DH row per joint ``[alpha, a, d, theta_offset]`` (rad, m,
m, rad); frame i = frame i-1 * Rz(q_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i); frame 0 is the
world (z up). Used by the DH gravity potential (:func:`pkd_jax.arms.sim.potential_dh`), the
teacher's potential basis (:mod:`pkd_jax.teacher.dh_basis`) and the drift test's tip motion.
"""
from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np


def dh_transform(alpha, a, d, theta, xp=jnp):
    """(..., 4, 4) standard DH transform Rz(theta) Tz(d) Tx(a) Rx(alpha); ``theta`` of any shape
    (...), ``alpha``, ``a``, ``d`` scalars (or broadcastable)."""
    ca, sa, ct, st = xp.cos(alpha), xp.sin(alpha), xp.cos(theta), xp.sin(theta)
    zero, one = xp.zeros_like(ct), xp.ones_like(ct)
    rows = [
        [ct, -st * ca, st * sa, a * ct],
        [st, ct * ca, -ct * sa, a * st],
        [zero, sa * one, ca * one, d * one],
        [zero, zero, zero, one],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def dh_frames(q, dh, xp=jnp) -> list:
    """Poses T_1(q) .. T_n(q) (each (..., 4, 4), world <- frame i) for configurations q (..., n).

    Computes in q's floating dtype (numpy: float64 unless q is floating)."""
    q = xp.asarray(q)
    if not xp.issubdtype(q.dtype, xp.floating):
        q = q.astype(xp.float64 if xp is np else xp.float32)
    rows = xp.asarray(dh, dtype=q.dtype)
    if rows.ndim != 2 or rows.shape[1] != 4 or q.shape[-1] != rows.shape[0]:
        raise ValueError(f"dh_frames: dh must be (n, 4) and q (..., n); got dh {tuple(rows.shape)}, "
                         f"q {tuple(q.shape)}")
    T = xp.broadcast_to(xp.eye(4, dtype=q.dtype), q.shape[:-1] + (4, 4))
    frames = []
    for i in range(rows.shape[0]):
        alpha, a, d, off = rows[i]
        T = T @ dh_transform(alpha, a, d, q[..., i] + off, xp)
        frames.append(T)
    return frames


def forward_kinematics(q, dh, xp=jnp):
    """(..., n) -> tip position (..., 3) in m and rotation (..., 3, 3) of the last DH frame."""
    T = dh_frames(q, dh, xp)[-1]
    return T[..., :3, 3], T[..., :3, :3]


def tip_motion(q0, q1, dh) -> tuple[np.ndarray, np.ndarray]:
    """Tip translation (mm) and rotation angle (deg) of the last DH frame between
    configurations q0 and q1 (..., n); float64 numpy (no XLA compiles). ``dh``: a DH table, or
    a callable ``fk(q (M, n)) -> (p (M, 3) m, R (M, 3, 3))`` (e.g. :func:`tip_pose_fn`
    for an arm known only by its MJCF)."""
    q0, q1 = np.asarray(q0, np.float64), np.asarray(q1, np.float64)
    lead = q0.shape[:-1]
    fk = dh if callable(dh) else (lambda q: forward_kinematics(q, dh, np))
    p0, R0 = fk(q0.reshape(-1, q0.shape[-1]))
    p1, R1 = fk(q1.reshape(-1, q1.shape[-1]))
    dp = 1000.0 * np.linalg.norm(p1 - p0, axis=-1)
    rel = np.einsum("mji,mjk->mik", R0, R1)
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return dp.reshape(lead), np.degrees(np.arccos(cos)).reshape(lead)


def tip_pose_fn(arm) -> Callable:
    """``fk(q) -> (p (N, 3) m, R (N, 3, 3))``: the centre of mass and orientation of the body
    moved by the arm's last used joint, from plain MuJoCo on the CPU (``mj_kinematics`` loop,
    float64): the tip of an arm known only by its MJCF, for the drift test's tip motion (the
    MTM's uses its DH table). The centre of mass, not the body origin, which sits on the last
    joint's axis and would not move when that joint drifts. ``arm``: a :class:`pkd_jax.arms.sim.SimArm`."""
    import mujoco

    body = int(arm.mj_model.jnt_bodyid[int(np.flatnonzero(arm.mj_model.jnt_qposadr == arm.qpos_adr[-1])[0])])

    def fk(q):
        q = np.asarray(q, dtype=np.float64).reshape(-1, arm.n)
        data = mujoco.MjData(arm.mj_model)
        p, r = np.empty((len(q), 3)), np.empty((len(q), 3, 3))
        for i, qi in enumerate(q):
            data.qpos[:] = arm.mj_model.qpos0
            data.qpos[arm.qpos_adr] = qi
            mujoco.mj_kinematics(arm.mj_model, data)
            p[i], r[i] = data.xipos[body], data.xmat[body].reshape(3, 3)
        return p, r

    return fk


__all__ = ["dh_frames", "dh_transform", "forward_kinematics", "tip_motion", "tip_pose_fn"]
