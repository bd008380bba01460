"""The teacher's potential basis psi(q) derived from an MJCF model itself (no DH table).

The teacher (:mod:`pkd_jax.teacher.mlse4pol`) models gravity as ``G * dpsi/dq(q) @ theta_g`` (G = 9.81).
For any tree of rigid bodies the gravitational potential is linear in each body's mass m_b and
first moment m_b c_b (c_b: the centre of mass in the body frame, MuJoCo's ``body_ipos``;
Atkeson, An and Hollerbach 1986). With x_b(q), R_b(q) the body frame's world pose and gravity
``gvec = -|g| e`` (e: the unit "up" vector, z for MuJoCo's default gravity),

    V(q) = -sum_b m_b gvec . (x_b + R_b c_b) = |g| sum_b [ m_b e . x_b + (R_b^T e) . (m_b c_b) ],

so per moving body b the 4 functions

    psi_b(q) = [ e . x_b(q),  e . R_b[:, 0](q),  e . R_b[:, 1](q),  e . R_b[:, 2](q) ]

(for e = z: ``xpos[b, 2]`` and the third row of ``xmat[b]``) are a potential basis, and
``theta_b = |g| / G * [m_b, m_b c_b]`` gives ``G * dpsi/dq @ theta = dV/dq``,
the gravity torque (MuJoCo's ``qfrc_bias`` at rest, :func:`pkd_jax.arms.sim.gravity`) exactly.
x_b, R_b are MuJoCo's forward kinematics (``mj_kinematics``: x_b = x_p + R_p pos_b,
R_b = R_p R(quat_b), then each hinge turns the frame by q - qpos0 about its axis through its
anchor) written out in JAX from the compiled model (:meth:`MjcfPotentialBasis.body_poses`; tests check it
against ``mj_kinematics``): pure and differentiable, so ``teacher.gravity_regressor`` (which
takes ``jax.jacfwd`` of psi) works on it. Not ``mjx.kinematics``: jacfwd of that compiles for
about 10 s per input shape on a CPU (and about 45 s without ``sim``'s compiler option, e.g.
inlined in a training program), this one in about 1 s.

Identifiability, as :func:`pkd_jax.teacher.dh_basis.basis_columns` does it for DH tables: columns whose
gradient vanishes at every probe configuration (bodies turned only about a vertical axis) are
dropped, and with ``independent=True`` only the pivot columns of a pivoted QR of the stacked,
column-normalised probe jacobians are kept (a set of base parameters). The true parameters of
such a basis are the full ones mapped onto the kept columns (:func:`mjcf_true_parameters`).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.teacher import mlse4pol as teacher
from pkd_jax.teacher.dh_basis import select_columns


@functools.cache
def _teacher_g() -> float:
    """The constant g that ``teacher.gravity_regressor`` multiplies dpsi/dq by (its regressor
    of psi(q) = q), so that the parameters match the teacher whatever constant it uses."""
    with jax.enable_x64(True):
        return float(teacher.gravity_regressor(jnp.zeros((1, 1), jnp.float64), psi=lambda q: q)[0, 0, 0])


PER_BODY = ("m", "mcx", "mcy", "mcz")
"""Names of a body's 4 lumped parameters, in the order of its 4 psi columns."""


def _parts(model_or_arm) -> tuple[mujoco.MjModel, np.ndarray]:
    """(MjModel, qpos addresses of the used joints): a SimArm's, or every hinge of a model."""
    if isinstance(model_or_arm, sim.SimArm):
        return model_or_arm.mj_model, np.asarray(model_or_arm.qpos_adr, np.int64)
    if not isinstance(model_or_arm, mujoco.MjModel):
        raise TypeError(f"mjcf_potential_basis: expected a sim.SimArm or mujoco.MjModel, "
                        f"got {type(model_or_arm).__name__}")
    m = model_or_arm
    hinges = np.nonzero(np.asarray(m.jnt_type) == int(mujoco.mjtJoint.mjJNT_HINGE))[0]
    if hinges.size == 0:
        raise ValueError("mjcf_potential_basis: the model has no hinge joints")
    return m, np.asarray(m.jnt_qposadr[hinges], np.int64)


def _moving_bodies(m: mujoco.MjModel, qpos_adr: np.ndarray) -> np.ndarray:
    """Ids of the bodies at or below a used joint (their pose depends on q)."""
    used = {int(m.jnt_bodyid[j]) for j in range(m.njnt) if int(m.jnt_qposadr[j]) in set(qpos_adr.tolist())}
    moving = []
    for b in range(1, m.nbody):
        a = b
        while a > 0 and a not in used:
            a = int(m.body_parentid[a])
        if a > 0:
            moving.append(b)
    return np.asarray(moving, np.int64)


def _up(m: mujoco.MjModel) -> tuple[np.ndarray, float]:
    g = np.asarray(m.opt.gravity, np.float64)
    norm = float(np.linalg.norm(g))
    if norm == 0 or m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY):
        raise ValueError("mjcf_potential_basis: the model has no gravity")
    return -g / norm, norm


class _Link(NamedTuple):
    """One moving body of the kinematic tree, as ``mj_kinematics`` poses it."""

    parent: int          # index of the parent among the moving bodies, -1: a fixed parent
    parent_pos: np.ndarray  # (3,) world position of a fixed parent (at qpos0)
    parent_mat: np.ndarray  # (3, 3) world orientation of a fixed parent
    pos: np.ndarray      # (3,) body_pos: the body frame in the parent frame
    mat: np.ndarray      # (3, 3) rotation of body_quat
    joints: tuple        # ((column of q, qpos0, axis (3,), anchor (3,)), ...) of its used hinges


def _links(m: mujoco.MjModel, qpos_adr: np.ndarray, bodies: np.ndarray) -> tuple[_Link, ...]:
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)  # qpos0: the pose of the fixed bodies and of unused joints
    col = {int(a): i for i, a in enumerate(qpos_adr)}
    index = {int(b): i for i, b in enumerate(bodies)}
    out = []
    for b in bodies:
        p = int(m.body_parentid[b])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(m.body_quat[b], np.float64))
        joints = tuple((col[int(m.jnt_qposadr[j])], float(m.qpos0[m.jnt_qposadr[j]]),
                        np.array(m.jnt_axis[j], np.float64), np.array(m.jnt_pos[j], np.float64))
                       for j in range(m.njnt) if m.jnt_bodyid[j] == b and int(m.jnt_qposadr[j]) in col)
        out.append(_Link(index.get(p, -1), d.xpos[p].copy(), d.xmat[p].reshape(3, 3).copy(),
                         np.array(m.body_pos[b], np.float64), rot.reshape(3, 3), joints))
    return tuple(out)


def _hinge(axis, angle):
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]], angle.dtype)
    return jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * (k @ k)


def _forward_kinematics(links: tuple[_Link, ...], q):
    """World poses (x_b (B, 3), R_b (B, 3, 3)) of the moving bodies at q (n,), in q's dtype:
    MuJoCo's ``mj_kinematics`` for hinge joints (x = x_p + R_p pos, R = R_p mat; each hinge
    turns the frame by q - qpos0 about its axis through its anchor; unused joints at qpos0)."""
    xs, rs = [], []
    for link in links:
        c = lambda a: jnp.asarray(a, q.dtype)
        xp, rp = (c(link.parent_pos), c(link.parent_mat)) if link.parent < 0 else (xs[link.parent], rs[link.parent])
        x, r = xp + rp @ c(link.pos), rp @ c(link.mat)
        for i, q0, axis, anchor in link.joints:
            a = x + r @ c(anchor)
            r = r @ _hinge(axis, q[i] - q0)
            x = a - r @ c(anchor)
        xs.append(x)
        rs.append(r)
    return jnp.stack(xs), jnp.stack(rs)


class _FullBasis:
    """psi_full(q): (n,) -> (4B,), the 4 columns of every moving body (module docstring), in
    q's dtype."""

    def __init__(self, model_or_arm):
        self.mj_model, self.qpos_adr = _parts(model_or_arm)
        self.bodies = _moving_bodies(self.mj_model, self.qpos_adr)
        self.up, self.g = _up(self.mj_model)
        self.n = int(self.qpos_adr.size)
        self.links = _links(self.mj_model, self.qpos_adr, self.bodies)

    def __call__(self, q):
        x, r = _forward_kinematics(self.links, q)
        up = jnp.asarray(self.up, q.dtype)
        z = x @ up                                   # (B,)   e . x_b
        rz = jnp.einsum("bij,i->bj", r, up)          # (B, 3) R_b^T e
        return jnp.concatenate([z[:, None], rz], axis=1).reshape(-1)

    def true_parameters(self) -> np.ndarray:
        """(4B,) |g| / G * [m_b, m_b c_b] of every moving body: G dpsi/dq @ theta = gravity."""
        m = np.asarray(self.mj_model.body_mass, np.float64)[self.bodies]
        c = np.asarray(self.mj_model.body_ipos, np.float64)[self.bodies]
        return (self.g / _teacher_g()) * np.concatenate([m[:, None], m[:, None] * c], axis=1).reshape(-1)

    def body_names(self) -> list[str]:
        return [mujoco.mj_id2name(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, int(b)) or f"body{b}"
                for b in self.bodies]

    def names(self) -> list[str]:
        return [f"{p}[{b}]" for b in self.body_names() for p in PER_BODY]

    def probe_jacobians(self, n_probe: int, seed: int) -> np.ndarray:
        """(n_probe n, 4B) float64 dpsi_full/dq^T at configurations uniform in [-pi, pi]^n."""
        q = np.random.default_rng(seed).uniform(-np.pi, np.pi, (int(n_probe), self.n))
        with jax.enable_x64(True):
            jac = jax.jit(jax.vmap(lambda x: jax.jacfwd(self)(x).T))(jnp.asarray(q, jnp.float64))
            return np.asarray(jac).reshape(-1, 4 * self.bodies.size)


class MjcfPotentialBasis:
    """A jitted potential basis psi(q) of an MJCF arm, callable like ``teacher.psi_mtm``:
    q indexed on its first axis (q[j] = joint j, any trailing shape) -> (K, *trailing).

    columns: (K,) indices into the 4 columns of each moving body; names: e.g. "mcx[link3]"
    (m c_x of body link3); bodies: names of the moving bodies; n_joints: n;
    theta: (K,) float64 true parameters of the model (G dpsi/dq @ theta = gravity).
    """

    def __init__(self, full: _FullBasis, columns, theta):
        self.columns = np.asarray(columns, np.int64)
        self.names = tuple(np.asarray(full.names(), object)[self.columns].tolist())
        self.bodies = tuple(full.body_names())
        self.n_joints = full.n
        self.theta = np.asarray(theta, np.float64)
        cols = jnp.asarray(self.columns)
        self._fn = jax.jit(lambda q: full(q)[cols])
        self._poses = jax.jit(functools.partial(_forward_kinematics, full.links))

    def body_poses(self, q):
        """World (x_b (B, 3), R_b (B, 3, 3)) of the moving bodies ``bodies`` at q (n,), in q's
        dtype: the forward kinematics psi is made of (MuJoCo's ``xpos``, ``xmat``)."""
        return self._poses(jnp.asarray(q))

    def __call__(self, q):
        q = jnp.asarray(q)
        if not jnp.issubdtype(q.dtype, jnp.floating):
            q = q.astype(jnp.float32)
        if q.ndim < 1 or q.shape[0] != self.n_joints:
            raise ValueError(f"psi: q must have shape ({self.n_joints}, ...), got {tuple(q.shape)}")
        if q.ndim == 1:
            return self._fn(q)
        flat = q.reshape(self.n_joints, -1).T
        return jax.vmap(self._fn)(flat).T.reshape((len(self),) + q.shape[1:])

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"MjcfPotentialBasis({self.n_joints} joints, {len(self)} columns: {', '.join(self.names)})"


def mjcf_potential_basis(model_or_arm, independent: bool = True, drop_constant: bool = True,
                         n_probe: int = 64, seed: int = 0, tol: float = 1e-9) -> MjcfPotentialBasis:
    """The teacher's potential basis of a :class:`sim.SimArm` (its joints, others at qpos0) or
    of a ``mujoco.MjModel`` (every hinge joint): pass it as ``psi=`` to ``teacher.identify``,
    ``ptm_predict``, ``sample_ptm``, ...

    Columns are decided on ``n_probe`` configurations uniform in [-pi, pi]^n: constant ones
    (gradient below ``tol`` everywhere) dropped if ``drop_constant``, and with ``independent``
    a maximal independent set (pivoted QR). ``psi.theta`` holds the model's own parameters in
    this basis (:func:`mjcf_true_parameters`). Build it once per arm and reuse it: each
    instance has its own jitted function.
    """
    full = _FullBasis(model_or_arm)
    jac = full.probe_jacobians(n_probe, seed)
    cols = select_columns(jac, drop_constant, independent, tol)
    return MjcfPotentialBasis(full, cols, _map_parameters(jac, full.true_parameters(), cols))


def _map_parameters(jac: np.ndarray, theta_full: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """theta on the kept columns with J[:, cols] theta = J theta_full on the probes: the dropped
    (dependent) columns' parameters folded into the kept ones (exact: their jacobians are
    combinations of the kept ones)."""
    target = jac @ theta_full
    theta, *_ = np.linalg.lstsq(jac[:, cols], target, rcond=None)
    return theta


def mjcf_true_parameters(psi: MjcfPotentialBasis) -> np.ndarray:
    """(K,) float64 theta_g of the model psi was built from, in psi's columns, so that
    ``teacher.gravity_regressor(q, psi) @ theta`` is the model's gravity torque exactly
    (base parameters when columns were dropped)."""
    return psi.theta.copy()


__all__ = ["MjcfPotentialBasis", "PER_BODY", "mjcf_potential_basis", "mjcf_true_parameters"]
