"""Joint-space dynamics of a simulated arm for the drift test (MJX), with exact Coulomb friction.

Semi-implicit Euler with a fixed step h, joint space of the used joints:

    M(q) (v' - v) / h = tau - c(q, v) - eps_c(q) - b v' + F,    q' = q + h v'

- M(q) from MJX's composite rigid body algorithm (``mjx.crb``) with realistic inertias
  (:func:`dynamics_model`; the MJCF's placeholder inertias are for statics only);
- c(q, v) = ``qfrc_bias`` (gravity + Coriolis / centrifugal, ``mjx.rne``); eps_c(q) the joint
  springs and cable tendons (-``qfrc_passive`` at rest, ``mjx.passive``): exactly the terms of
  :func:`pkd_jax.arms.sim.holding_torque` (the same MJX steps, :mod:`pkd_jax.arms.mjxutil`);
- b v': the MJCF's joint damping, implicit;
- F: Coulomb joint friction of magnitude ``static_factor`` * d(q), d(q) the friction magnitude
  of the study (:func:`pkd_jax.arms.friction.magnitude`, the direction-dependent term of the
  holding torque, paper eq. 6), as a set-valued law (|F_i| <= d_i when joint i sticks,
  F_i = -d_i sgn(v'_i) when it slides), solved per step as the convex problem
  min_x 0.5 x'Ax - r'x + sum_i d_i |x_i| (A = M/h + diag(b), r = M v / h + tau - c - eps_c) by
  coordinate descent (:func:`coulomb_solve`: exact sticking, no creep). So the holding torque
  of the training data g + eps_c +- d (u = 1 / 0) is precisely the edge of the friction cone
  after a positive / negative motion, and every command inside [g + eps_c - d, g + eps_c + d]
  holds the arm still.
"""
from __future__ import annotations

import copy
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pkd_jax.arms import friction as fric
from pkd_jax.arms import mjxutil
from pkd_jax.arms.mtm import MTM_ARMATURE, MTM_LINK_INERTIA
from pkd_jax.arms.sim import SimArm
from pkd_jax.arms.twin import coupled_torque


class Dynamics(NamedTuple):
    """The dynamics model of an arm on the device (:func:`make_dynamics`)."""

    mj_model: mujoco.MjModel
    mjx_model: object
    data0: object
    qpos0: jnp.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    damping: jnp.ndarray
    friction: fric.FrictionParams
    dtype: object
    coupling: object = None   # the twin MTM's multi-joint cable term (pkd_jax.arms.twin), or None


def dynamics_model(arm: SimArm, link_inertia=MTM_LINK_INERTIA, armature=MTM_ARMATURE) -> mujoco.MjModel:
    """A modified copy of the arm's MjModel for dynamics: body inertias and joint armature
    replaced (masses, COMs, kinematics, springs, tendons, damping unchanged). Defaults: the
    MTM's (``pkd_jax.arms.mtm.MTM_LINK_INERTIA``, ``MTM_ARMATURE``)."""
    m = copy.deepcopy(arm.mj_model)
    link_inertia = np.asarray(link_inertia, np.float64)
    armature = np.asarray(armature, np.float64)
    if link_inertia.shape != (arm.n, 3) or armature.shape != (arm.n,):
        raise ValueError(f"dynamics_model: link_inertia must be ({arm.n}, 3) and armature ({arm.n},), "
                         f"got {link_inertia.shape}, {armature.shape}")
    if np.any(link_inertia <= 0) or np.any(armature < 0):
        raise ValueError("dynamics_model: inertias must be > 0 and armature >= 0")
    bodies = m.jnt_bodyid[[int(np.nonzero(m.jnt_qposadr == a)[0][0]) for a in arm.qpos_adr]]
    m.body_inertia[bodies] = link_inertia
    m.dof_armature[arm.dof_adr] = armature
    return m


def make_dynamics(arm: SimArm, mj_model: mujoco.MjModel | None = None, dtype=jnp.float32) -> Dynamics:
    """Put the dynamics model (default :func:`dynamics_model`) on the device in ``dtype``."""
    mj_model = dynamics_model(arm) if mj_model is None else mj_model
    mx, d0 = mjxutil.put(mj_model, dtype)
    return Dynamics(mj_model, mx, d0, jnp.asarray(mj_model.qpos0, dtype), np.asarray(arm.qpos_adr),
                    np.asarray(arm.dof_adr), jnp.asarray(mj_model.dof_damping[arm.dof_adr], dtype),
                    arm.friction, jnp.dtype(dtype),
                    None if arm.coupling is None else jax.tree.map(lambda x: jnp.asarray(x, dtype), arm.coupling))


class Terms(NamedTuple):
    M: jnp.ndarray       # (n, n) joint-space inertia (armature included)
    bias: jnp.ndarray    # (n,) qfrc_bias at (q, v): gravity + Coriolis / centrifugal
    g: jnp.ndarray       # (n,) gravity torque (qfrc_bias at v = 0)
    eps_c: jnp.ndarray   # (n,) spring / cable load, -qfrc_passive at rest
    d: jnp.ndarray       # (n,) friction magnitude d(q) of the study


def terms(dyn: Dynamics, q: jnp.ndarray, v: jnp.ndarray) -> Terms:
    """MJX terms of one configuration (n,) and joint velocity (n,)."""
    mx, dt, mjx = dyn.mjx_model, dyn.dtype, mjxutil.mjx()
    qa, da = jnp.asarray(dyn.qpos_adr), jnp.asarray(dyn.dof_adr)
    d = mjxutil.posed(mx, dyn.data0, dyn.qpos0, qa, q.astype(dt))
    M = mjx.full_m(mx, mjx.crb(mx, d))[da][:, da]
    g, eps_c = mjxutil.static_load(mx, d, da)
    if dyn.coupling is not None:
        eps_c = eps_c + coupled_torque(q.astype(dt), dyn.coupling)
    dv = d.replace(qvel=jnp.zeros_like(d.qvel).at[da].set(v.astype(dt)))
    dv = mjx.com_vel(mx, dv)
    dv = mjx.rne(mx, dv)
    dmag = fric.magnitude(fric.as_arrays(dyn.friction, dt), q, g + eps_c)
    return Terms(M, dv.qfrc_bias[da], g, eps_c, dmag)


def coulomb_solve(A: jnp.ndarray, r: jnp.ndarray, fmax: jnp.ndarray, x0: jnp.ndarray, iters: int) -> jnp.ndarray:
    """argmin_x 0.5 x'Ax - r'x + sum_i fmax_i |x_i| (A symmetric positive definite) by cyclic
    coordinate descent (soft thresholding), ``iters`` sweeps from ``x0``.

    Its optimality conditions are the implicit Coulomb-friction step: for each joint either
    x_i = 0 and |r_i - (A x)_i| <= fmax_i (stick), or r_i - (A x)_i = fmax_i sgn(x_i) (slide).
    """
    n = A.shape[0]
    diag = jnp.diagonal(A)

    def sweep(x, _):
        for i in range(n):
            z = r[i] - A[i] @ x + diag[i] * x[i]
            xi = jnp.sign(z) * jnp.maximum(jnp.abs(z) - fmax[i], 0.0) / diag[i]
            x = x.at[i].set(xi)
        return x, None

    x, _ = jax.lax.scan(sweep, x0, None, length=iters)
    return x


def physics_step(dyn: Dynamics, T: Terms, q, v, tau, dt: float, static_factor: float = 1.0,
                 iters: int = 12, kd=None):
    """One semi-implicit step of ``dt`` s: (q', v') from the terms at (q, v) and the motor torque
    ``tau``; Coulomb friction ``static_factor`` * d(q), ``iters`` coordinate-descent sweeps.

    ``kd`` (n,) adds an implicit joint damping (the approach servo's D term).
    """
    h = jnp.asarray(dt, q.dtype)
    c = dyn.damping if kd is None else dyn.damping + kd
    A = T.M / h + jnp.diag(c)
    f = tau - T.bias - T.eps_c
    r = T.M @ v / h + f
    v1 = coulomb_solve(A, r, jnp.asarray(static_factor, T.d.dtype) * T.d, v, int(iters))
    return q + h * v1, v1


__all__ = ["Dynamics", "Terms", "coulomb_solve", "dynamics_model", "make_dynamics", "physics_step", "terms"]
