"""The simulated arm: ground-truth static holding torques of the dVRK MTM (MuJoCo MJX).

Torque model (paper eq. 4-6; Lin et al., RA-L 2021). For joint positions q and the direction
u in {0, 1} of each joint's last motion (eq. 5: 1 positive, 0 negative), the holding torque is

    tau(q, u) = g(q) + eps_c(q) + u * eps_d_plus(q) + (1 - u) * eps_d_minus(q)
              = g(q) + eps_c(q) + (2u - 1) * d(q),      eps_d_plus = +d, eps_d_minus = -d

Sign convention: tau is the motor torque that holds the arm static. With MuJoCo's equation of
motion M qacc + qfrc_bias = qfrc_passive + qfrc_actuator (+ constraints), an arm at rest with
zero acceleration needs qfrc_actuator = qfrc_bias - qfrc_passive. So

- ``g(q)``     = ``qfrc_bias`` at zero velocity: the gravity torque (:func:`gravity`);
- ``eps_c(q)`` = ``-qfrc_passive`` at zero velocity: the load of the joint springs and of the
  stiff spatial tendons ("cables") of ``mtm.xml`` (:func:`passive`). The tendons cross several
  joints, so eps_c of one joint changes when another joint moves: no per-joint polynomial of the
  joint's own angle (the teacher's disturbance model) can represent it;
- ``d(q) >= 0`` the magnitude of a friction-like, direction-dependent torque
  (:func:`friction_magnitude`; the law and its parameters in :mod:`pkd_jax.arms.friction`, the MTM's
  in ``pkd_jax.arms.mtm.MTM_FRICTION``). After a motion in the positive direction friction opposed
  that motion, so the motor holds ``+d`` more; after a negative motion ``d`` less. Any static
  friction of magnitude >= d(q) then keeps the arm at rest under tau(q, u) (the residual load
  ``+-d`` lies inside the friction cone), which is what a drift simulation needs.

Precision: every function computes in the dtype of its ``q`` (float32 by default; float64 when
JAX's x64 mode is on, e.g. ``with jax.enable_x64(True):`` or
``jax.config.update("jax_enable_x64", True)``, and q is float64). The MJX model used for a
dtype is put on the device with x64 on, so float64 results carry the MJCF's full precision.
The package does not switch x64 on by itself.

Batching: q of shape (N, n) is padded to a bucket of max(256, next power of two >= N) rows and
evaluated by one jitted call (``jax.lax.map`` over chunks of at most 1024 ``vmap``-ed
configurations), so each (arm, dtype, bucket) compiles once (about 10 s on a laptop CPU): the
compiled functions are cached by the MjModel's content (its binary image), not by object.

All functions are pure and deterministic; random ones take an explicit PRNG key.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pkd_jax.arms import friction as fric
from pkd_jax.arms import mjxutil
from pkd_jax.arms.friction import FrictionParams
from pkd_jax.arms.kinematics import dh_frames
from pkd_jax.arms.mtm import (
    MTM_COMS,
    MTM_DH,
    MTM_FRICTION,
    MTM_JOINTS,
    MTM_LIMITS,
    MTM_MASSES,
    MTM_Q_STD,
    MTM_TAU_STD,
    mtm_xml_path,
)
from pkd_jax.arms.twin import coupled_torque
from pkd_jax.core.constants import GRAVITY
from pkd_jax.core.jaxutil import CompileCache, is_tracer
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.core.types import JointLimits, Samples

if TYPE_CHECKING:
    from mujoco import mjx as _mjx

_MIN_BUCKET = 256
_CHUNK = 1024


# ----------------------------------------------------------------------------------- parameters
class NoiseLevels(NamedTuple):
    """Gaussian measurement noise per joint: q_std in rad, tau_std in N*m.

    Defaults: the MTM's (``pkd_jax.arms.mtm.MTM_Q_STD``, ``MTM_TAU_STD``; their source is given
    there)."""

    q_std: tuple[float, ...] = MTM_Q_STD
    tau_std: tuple[float, ...] = MTM_TAU_STD


class SimArm(NamedTuple):
    """A simulated arm: the MuJoCo model and the joints it is used through.

    mj_model:    mujoco.MjModel (host)
    mjx_model:   mjx.Model, put in the precision active at :func:`load_arm` (the computations use
                 a copy put in q's dtype, cached by model content)
    qpos_adr:    (n,) int, qpos address of each used joint (other joints stay at qpos0)
    dof_adr:     (n,) int, dof address of each used joint
    limits:      JointLimits of the used joints, radians
    joint_names: names of the used joints, in column order
    friction:    FrictionParams of d(q)
    coupling:    None, or the twin MTM's multi-joint cable term added to eps_c
                 (:class:`pkd_jax.arms.twin.Coupling`; d's load includes it)
    """

    mj_model: mujoco.MjModel
    mjx_model: _mjx.Model
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    limits: JointLimits
    joint_names: tuple[str, ...]
    friction: FrictionParams
    coupling: object = None

    @property
    def n(self) -> int:
        return len(self.joint_names)


def load_arm(
    xml_path: str | Path | None = None,
    joint_names: Sequence[str] = MTM_JOINTS,
    limits: JointLimits = MTM_LIMITS,
    friction: FrictionParams | None = None,
    coupling=None,
) -> SimArm:
    """Load an MJCF arm (default: the packaged MTM) and select the joints used, in order.

    ``friction`` defaults to ``MTM_FRICTION`` for the packaged MTM and to no friction for any
    other MJCF. Raises ValueError if a joint is missing or not a hinge, or if the limits or the
    friction do not match the number of joints.
    """
    path = mtm_xml_path() if xml_path is None else Path(xml_path)
    if not path.is_file():
        raise FileNotFoundError(f"load_arm: no MJCF file at {path}")
    joint_names = tuple(str(j) for j in joint_names)
    if not joint_names:
        raise ValueError("load_arm: joint_names is empty")
    if len(set(joint_names)) != len(joint_names):
        raise ValueError(f"load_arm: joint_names has duplicates: {joint_names}")
    mj_model = mujoco.MjModel.from_xml_path(str(path))
    present = [mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(mj_model.njnt)]
    qpos_adr, dof_adr = [], []
    for name in joint_names:
        jid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise ValueError(f"load_arm: {path.name} has no joint named {name!r} (its joints: {present})")
        if mj_model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            kind = mujoco.mjtJoint(int(mj_model.jnt_type[jid])).name
            raise ValueError(f"load_arm: joint {name!r} of {path.name} is {kind}, not a hinge")
        qpos_adr.append(int(mj_model.jnt_qposadr[jid]))
        dof_adr.append(int(mj_model.jnt_dofadr[jid]))
    n = len(joint_names)
    if np.asarray(limits.lower).size != n:
        raise ValueError(f"load_arm: the limits have {np.asarray(limits.lower).size} joints, "
                         f"joint_names has {n}")
    if friction is None:
        friction = MTM_FRICTION if xml_path is None else FrictionParams.zeros(n)
    friction = fric.check_friction(friction, n)
    try:
        mjx_model = mjxutil.mjx().put_model(mj_model)
    except NotImplementedError as e:
        raise ValueError(f"load_arm: MJX cannot simulate {path.name}: {e}") from e
    if coupling is not None and np.asarray(coupling.amp).shape != (n,):
        raise ValueError(f"load_arm: the coupling term has {np.asarray(coupling.amp).size} joints, the arm {n}")
    return SimArm(mj_model, mjx_model, np.asarray(qpos_adr, np.int64), np.asarray(dof_adr, np.int64),
                  limits, joint_names, friction, coupling)


# ------------------------------------------------------------------------------ input checking
def _as_q(arm: SimArm, q, what: str = "q") -> jnp.ndarray:
    """q as a floating (N, n) array; ValueError naming the problem otherwise."""
    q = jnp.asarray(q)
    if q.ndim != 2:
        raise ValueError(f"{what} must have shape (N, {arm.n}), got shape {tuple(q.shape)}")
    if q.shape[1] != arm.n:
        raise ValueError(f"{what} has {q.shape[1]} columns, the arm has {arm.n} joints "
                         f"{arm.joint_names}")
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.float32)
    if not is_tracer(q) and not bool(jnp.all(jnp.isfinite(q))):
        bad = np.argwhere(~np.isfinite(np.asarray(q)))[0]
        raise ValueError(f"{what} must be finite: row {int(bad[0])}, joint {int(bad[1]) + 1} is "
                         f"{float(np.asarray(q)[bad[0], bad[1]])}")
    return q


def _as_u(u, q: jnp.ndarray) -> jnp.ndarray:
    u = jnp.asarray(u)
    if u.shape != q.shape:
        raise ValueError(f"u must have the shape of q {tuple(q.shape)}, got {tuple(u.shape)}")
    if not is_tracer(u) and not bool(jnp.all((u == 0) | (u == 1))):
        raise ValueError("u must contain only 0 (negative direction) and 1 (positive direction)")
    return u.astype(q.dtype)


# ------------------------------------------------------------------------------ MJX evaluation
TERMS_CACHE = CompileCache()
"""The jitted per-configuration terms of :func:`_terms_fn`, keyed by
(model digest, dtype, qpos / dof addresses, backend)."""


def _build_terms_fn(mj_model: mujoco.MjModel, qpos_adr, dof_adr, dtype, coupled: bool = False) -> Callable:
    mx, d0 = mjxutil.put(mj_model, dtype)
    qpos0 = jnp.asarray(mj_model.qpos0, dtype)
    qpos_adr = jnp.asarray(qpos_adr)
    dof_adr = jnp.asarray(dof_adr)

    def one(qi):
        return mjxutil.static_load(mx, mjxutil.posed(mx, d0, qpos0, qpos_adr, qi), dof_adr)

    def terms(q, fr, k=None):
        if coupled:   # per configuration inside the map (a batched (N, n, n) sin miscompiled on the CPU)
            f = lambda qi: (lambda ge: (ge[0], ge[1] + coupled_torque(qi, k)))(one(qi))
        g, eps_c = jax.lax.map(f if coupled else one, q, batch_size=min(q.shape[0], _CHUNK))
        return g, eps_c, fric.magnitude(fr, q, g + eps_c)

    return jax.jit(terms, compiler_options=mjxutil.mjx_compiler_options())   # fusion emitters off on a CPU


def _terms_fn(arm: SimArm, dtype) -> Callable:
    """Jitted ``(q_padded, friction arrays) -> (g, eps_c, d)`` for this arm and dtype (cached)."""
    dtype = jnp.dtype(dtype)
    key = (mjxutil.model_digest(arm.mj_model), dtype.name, tuple(arm.qpos_adr.tolist()), tuple(arm.dof_adr.tolist()),
           jax.default_backend()) + (("coupled",) if arm.coupling is not None else ())
    return TERMS_CACHE.get(key, lambda: _build_terms_fn(arm.mj_model, arm.qpos_adr, arm.dof_adr, dtype,
                                                        arm.coupling is not None))


def _bucket(n: int) -> int:
    return max(_MIN_BUCKET, 1 << max(0, int(n - 1).bit_length()))


def _terms(arm: SimArm, q, what: str = "q"):
    q = _as_q(arm, q, what)
    n_rows = q.shape[0]
    if n_rows == 0:
        z = jnp.zeros((0, arm.n), q.dtype)
        return q, z, z, z
    pad = _bucket(n_rows) - n_rows
    qp = jnp.pad(q, ((0, pad), (0, 0))) if pad else q
    extra = () if arm.coupling is None else (jax.tree.map(lambda x: jnp.asarray(x, q.dtype), arm.coupling),)
    g, eps_c, d = _terms_fn(arm, q.dtype)(qp, fric.as_arrays(arm.friction, q.dtype), *extra)
    return q, g[:n_rows], eps_c[:n_rows], d[:n_rows]


def gravity(arm: SimArm, q) -> jnp.ndarray:
    """(N, n) gravity torques g(q) = MJX ``qfrc_bias`` at zero velocity (N*m), batched and jitted.

    The gravity term of the holding torque, paper eq. 4. Positive = the motor torque holding the
    arm against gravity.
    """
    return _terms(arm, q)[1]


def passive(arm: SimArm, q) -> jnp.ndarray:
    """(N, n) configuration-dependent disturbance eps_c(q) = -MJX ``qfrc_passive`` at rest (N*m).

    Joint springs plus the multi-joint spatial-tendon "cables" of the MJCF: the motor torque that
    holds them (part of the disturbance epsilon of paper eq. 4-6 that does not depend on u).
    """
    return _terms(arm, q)[2]


def friction_magnitude(arm: SimArm, q) -> jnp.ndarray:
    """(N, n) magnitude d(q) >= 0 of the direction-dependent disturbance (N*m).

    eps_d_plus = +d, eps_d_minus = -d (paper eq. 6). A static friction of magnitude >= d(q) holds
    the arm at rest under :func:`holding_torque`.
    """
    return _terms(arm, q)[3]


def static_terms(arm: SimArm, q) -> tuple:
    """(g, eps_c, d), each (N, n): the three terms of :func:`holding_torque` in one MJX call."""
    return _terms(arm, q)[1:]


def holding_torque(arm: SimArm, q, u) -> jnp.ndarray:
    """(N, n) ground-truth holding torque tau(q, u), paper eq. 4-6.

    tau = g(q) + eps_c(q) + u * d(q) + (1 - u) * (-d(q)), u in {0, 1} per joint (eq. 5).
    """
    q = _as_q(arm, q)
    u = _as_u(u, q)
    _, g, eps_c, d = _terms(arm, q)
    return g + eps_c + u * d - (1 - u) * d


# ------------------------------------------------------------------------- independent checks
def _mujoco_loop(arm: SimArm, q, field: str, sign: float) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)  # not through jnp: keep float64 without x64 mode
    if q.ndim != 2 or q.shape[1] != arm.n:
        raise ValueError(f"q must have shape (N, {arm.n}), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("q must be finite")
    data = mujoco.MjData(arm.mj_model)
    out = np.empty_like(q)
    for i, qi in enumerate(q):
        data.qpos[:] = arm.mj_model.qpos0
        data.qpos[arm.qpos_adr] = qi
        data.qvel[:] = 0.0
        mujoco.mj_forward(arm.mj_model, data)
        out[i] = sign * getattr(data, field)[arm.dof_adr]
    return out


def gravity_mujoco(arm: SimArm, q) -> np.ndarray:
    """(N, n) float64 gravity torques from plain MuJoCo on the CPU (``mj_forward`` loop)."""
    return _mujoco_loop(arm, q, "qfrc_bias", 1.0)


def passive_mujoco(arm: SimArm, q) -> np.ndarray:
    """(N, n) float64 eps_c(q) = -qfrc_passive from plain MuJoCo on the CPU (``mj_forward`` loop)."""
    return _mujoco_loop(arm, q, "qfrc_passive", -1.0)


def potential_dh(q, dh, masses, coms, g: float = GRAVITY):
    """Gravitational potential sum_i m_i g z_com_i(q) of one configuration q (n,), standard DH
    (:func:`pkd_jax.arms.kinematics.dh_frames`)."""
    U = jnp.zeros((), q.dtype)
    for i, T in enumerate(dh_frames(q, dh)):
        z = T[2, :3] @ coms[i] + T[2, 3]
        U = U + masses[i] * g * z
    return U


@jax.jit
def _gravity_dh(q, dh, masses, coms, g):
    return jax.vmap(jax.grad(potential_dh), in_axes=(0, None, None, None, None))(q, dh, masses, coms, g)


def gravity_dh(q, dh=MTM_DH, masses=MTM_MASSES, coms=MTM_COMS, g: float = GRAVITY) -> jnp.ndarray:
    """(N, n) gravity torques dU/dq from a pure-JAX forward kinematics of the DH table.

    U(q) = sum_i m_i g z_com_i(q) with world z up (frame 0), so dU/dq is the motor torque that
    holds the arm: the same sign as MuJoCo's ``qfrc_bias``. Computes in q's dtype.
    dh: (n, 4) rows [alpha, a, d, theta_offset]; masses: (n,); coms: (n, 3) in the link frames.
    """
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.float32)
    dh, masses, coms = (jnp.asarray(x, q.dtype) for x in (dh, masses, coms))
    n = dh.shape[0]
    if dh.shape != (n, 4) or masses.shape != (n,) or coms.shape != (n, 3):
        raise ValueError(f"gravity_dh: dh {dh.shape}, masses {masses.shape}, coms {coms.shape} "
                         f"must be (n, 4), (n,), (n, 3)")
    if q.ndim != 2 or q.shape[1] != n:
        raise ValueError(f"gravity_dh: q must have shape (N, {n}), got {tuple(q.shape)}")
    return _gravity_dh(q, dh, masses, coms, jnp.asarray(g, q.dtype))


# --------------------------------------------------------------------------------- data sets
def add_noise(key: jax.Array, q, tau, q_std, tau_std):
    """Gaussian measurement noise: (q + q_std * N(0, 1), tau + tau_std * N(0, 1)).

    q_std (rad) and tau_std (N*m) are scalars or one value per joint (>= 0). Deterministic in key.
    """
    q, tau = jnp.asarray(q), jnp.asarray(tau)
    if q.shape != tau.shape or q.ndim != 2:
        raise ValueError(f"add_noise: q {tuple(q.shape)} and tau {tuple(tau.shape)} must be the "
                         f"same (N, n) shape")
    n = q.shape[1]
    stds = []
    for name, s in (("q_std", q_std), ("tau_std", tau_std)):
        s = np.broadcast_to(np.asarray(s, dtype=np.float64), (n,)) if np.ndim(s) == 0 else np.asarray(s, np.float64)
        if s.shape != (n,):
            raise ValueError(f"add_noise: {name} has {s.size} entries, q has {n} joints")
        if not np.all(np.isfinite(s)) or np.any(s < 0):
            raise ValueError(f"add_noise: {name} must be finite and >= 0, got {s}")
        stds.append(s)
    kq, kt = jax.random.split(key)
    qn = q + jnp.asarray(stds[0], q.dtype) * jax.random.normal(kq, q.shape, q.dtype)
    tn = tau + jnp.asarray(stds[1], tau.dtype) * jax.random.normal(kt, tau.shape, tau.dtype)
    return qn, tn


def measure_sets(arm: SimArm, poses, noise: NoiseLevels | None = None, keys=None) -> list[Samples]:
    """Pose sets ``[(q, u), ...]`` (each (N_i, n)) of a simulated arm measured as recordings would
    measure them: the ground truth tau(q, u) of paper eq. 4-6 for all sets in ONE MJX call, then
    ``noise`` on each set's recorded q and tau with that set's key (:func:`add_noise`; a set
    whose key is None, or every set with ``noise`` None, stays noiseless). Float32, mask 1.
    The one home of a simulated data set: the studies' builders draw poses and keys, this
    measures them."""
    qs = [jnp.asarray(np.asarray(q, np.float32)) for q, _ in poses]
    us = [jnp.asarray(np.asarray(u, np.float32)) for _, u in poses]
    for q, u in zip(qs, us):
        if q.ndim != 2 or q.shape != u.shape or q.shape[1] != arm.n:
            raise ValueError(f"measure_sets: q {tuple(q.shape)} and u {tuple(u.shape)} must both be (N, {arm.n})")
    keys = [None] * len(qs) if keys is None else list(keys)
    if len(keys) != len(qs):
        raise ValueError(f"measure_sets: {len(keys)} noise keys for {len(qs)} pose sets")
    tau = np.asarray(holding_torque(arm, jnp.concatenate(qs), jnp.concatenate(us)), np.float32) if qs else None
    out, start = [], 0
    for q, u, k in zip(qs, us, keys):
        n = q.shape[0]
        t = jnp.asarray(tau[start:start + n])
        start += n
        if noise is not None and k is not None:
            q, t = add_noise(k, q, t, noise.q_std, noise.tau_std)
        out.append(Samples(q, u, t, jnp.ones((n,), jnp.float32)))
    return out


def measure_poses(arm: SimArm, noise: NoiseLevels | None, key: jax.Array, q, u) -> Samples:
    """One pose set (q, u) measured: :func:`measure_sets` of that set with ``key``."""
    return measure_sets(arm, [(q, u)], noise, [key])[0]


def make_samples(arm: SimArm, key: jax.Array, n: int, noise: NoiseLevels | None = None) -> Samples:
    """n simulated measurements: q uniform in the arm's limits, random u, tau(q, u), noise.

    tau is the ground truth of paper eq. 4-6 at the true q; ``noise`` (if given) is then added
    to the recorded q and tau (:func:`measure_sets`). Outputs are float32; mask is all ones.
    Deterministic in key.
    """
    n = int(n)
    if n < 0:
        raise ValueError(f"make_samples: n must be >= 0, got {n}")
    kq, ku, kn = jax.random.split(key, 3)
    q = sample_q(kq, n, arm.limits, dtype=jnp.float32)
    u = sample_u(ku, n, arm.n, dtype=jnp.float32)
    return measure_poses(arm, noise, kn, q, u)


__all__ = [
    "FrictionParams", "NoiseLevels", "SimArm", "add_noise", "friction_magnitude", "gravity", "gravity_dh",
    "gravity_mujoco", "holding_torque", "load_arm", "make_samples", "measure_poses", "measure_sets", "passive", "passive_mujoco",
    "potential_dh", "static_terms",
]
