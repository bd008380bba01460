"""Online drift test of gravity-compensation controllers on the simulated MTM (MJX).

The paper's "Drift Test" (Tables I, II): move the arm from a ready pose to a test pose,
switch to feed-forward gravity compensation (eq. 21-23, :mod:`pkd_jax.controller`) with no
other input, and measure how far the arm moves. Here, for every test point and every
controller at once, in ONE jitted, vmapped rollout:

1. approach (shared by all controllers of a point): a joint PD servo with the exact static
   model as feed-forward tracks a cosine profile from the ready pose to the test pose
   (``approach_s``), then holds it (``settle_s``);
2. test: the controller under test runs at 500 Hz (command held for two 1 kHz physics
   steps) for ``duration`` s; dq is the change of the measured position since the last
   control tick (the first tick uses the last tick of the approach);
3. metrics: joint drift |q(T) - q(0)|, tip translation / rotation from the DH forward
   kinematics, and a safety stop: a point whose joint speed exceeds ``vel_limit`` or that
   leaves its joint range by more than ``range_margin`` is stopped there (frozen, as the
   real test was) and flagged.

Dynamics (semi-implicit Euler, fixed step ``physics_dt``), joint space of the six joints:

    M(q) (v' - v) / h = tau - c(q, v) - eps_c(q) - b v' + F,    q' = q + h v'

- M(q) from MJX's composite rigid body algorithm (``mjx.crb``) with realistic inertias
  (:func:`dynamics_model`; the MJCF's placeholder inertias are for statics only);
- c(q, v) = ``qfrc_bias`` (gravity + Coriolis / centrifugal, ``mjx.rne``); eps_c(q) the joint
  springs and cable tendons (-``qfrc_passive`` at rest, ``mjx.passive``): exactly the terms of
  :func:`pkd_jax.sim.holding_torque`;
- b v': the MJCF's joint damping, implicit;
- F: Coulomb joint friction of magnitude ``static_factor`` * d(q), d(q) =
  :func:`pkd_jax.sim.friction_magnitude` (the direction-dependent term of the study's
  holding torque), as a set-valued law (|F_i| <= d_i when joint i sticks, F_i = -d_i sgn(v'_i)
  when it slides), solved per step as the convex problem
  min_x 0.5 x'Ax - r'x + sum_i d_i |x_i| (A = M/h + diag(b), r = M v / h + tau - c - eps_c) by
  coordinate descent (exact sticking, no creep). So the holding torque of the training data
  g + eps_c +- d (u = 1 / 0) is precisely the edge of the friction cone after a positive /
  negative motion, and every command inside [g + eps_c - d, g + eps_c + d] holds the arm
  still: the "exact model" controller does not drift.
"""
from __future__ import annotations

import contextlib
import copy
import io
import time
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

from pkd_jax import controller as gc
from pkd_jax import sim
from pkd_jax.model import predict_both
from pkd_jax.nets import DualNet
from pkd_jax.normalisation import Stats
from pkd_jax.robots import MTM_DH
from pkd_jax.sampling import make_limits, sample_q
from pkd_jax.teacher import PTMParams, ptm_both
from pkd_jax.types import JointLimits

# Realistic inertias for the dynamics (kg m^2), not identified: order-of-magnitude values.
# Link inertia about the body's principal axes at its COM (link 2 and 3 thin rods along x,
# mass and COM unchanged, so gravity is unchanged), and the armature = reflected rotor
# inertia of the capstan-driven motors (large on joints 1-3, small on the wrist).
LINK_INERTIA = np.array([
    [2e-4, 2e-4, 2e-4],
    [5e-5, 4.2e-3, 4.2e-3],
    [1e-5, 4.4e-4, 4.4e-4],
    [3e-4, 3e-4, 3e-4],
    [5e-5, 5e-5, 5e-5],
    [5e-5, 5e-5, 5e-5],
])
ARMATURE = np.array([4e-3, 3e-3, 3e-3, 1e-4, 6e-5, 6e-5])

KIND_EXACT, KIND_GRAVITY, KIND_PTM, KIND_NET = "exact", "gravity", "ptm", "net"


class DriftConfig(NamedTuple):
    """Timing, safety and solver settings of the drift test (seconds, rad, rad/s)."""

    physics_dt: float = 0.001       # physics step (1 kHz)
    substeps: int = 2               # physics steps per control tick (500 Hz controller)
    duration: float = 2.0           # controller-only test phase
    approach_s: float = 0.3         # ready -> test pose, cosine profile
    settle_s: float = 0.3           # hold at the test pose before the switch (servo settles)
    pd_omega: float = 60.0          # approach servo bandwidth, rad/s (gains scale with M_ii)
    vel_limit: float = 1.0          # safety stop: any |qdot| above this, rad/s
    range_margin: float = float(np.radians(5.0))  # safety stop: this far outside the limits
    static_factor: float = 1.0      # Coulomb friction = static_factor * d(q)
    friction_iters: int = 12        # coordinate-descent sweeps per physics step

    @property
    def control_period(self) -> float:
        return self.physics_dt * self.substeps

    @property
    def ticks(self) -> int:
        return int(round(self.duration / self.control_period))


def check_config(cfg: DriftConfig) -> None:
    for name in ("physics_dt", "duration", "pd_omega", "vel_limit"):
        v = getattr(cfg, name)
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"DriftConfig.{name} must be > 0, got {v}")
    for name in ("approach_s", "settle_s", "range_margin"):
        v = getattr(cfg, name)
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"DriftConfig.{name} must be >= 0, got {v}")
    if int(cfg.substeps) < 1 or int(cfg.friction_iters) < 1:
        raise ValueError("DriftConfig.substeps and friction_iters must be >= 1")
    if cfg.static_factor < 0:
        raise ValueError(f"DriftConfig.static_factor must be >= 0, got {cfg.static_factor}")
    if cfg.ticks < 1:
        raise ValueError(f"DriftConfig.duration {cfg.duration} s is shorter than one control tick")


# ------------------------------------------------------------------------------ controllers
class Controller(NamedTuple):
    """One controller under test: ``kind`` in exact / gravity / ptm / net.

    ``ptm``: a PTMParams (one member). ``net``: DualNet and Stats with a leading member axis
    (R seeds, all of one architecture). ``combine="members"``: each member is tested on every
    point (R x P environments); ``"mean"``: the seed ensemble, tau+- = the mean of the R
    members' tau+- (P environments). ``base`` (a PTMParams): a residual learner,
    tau+- = PTM+-(q) + net+-(q).
    """

    name: str
    kind: str
    params: object = None
    stats: object = None
    base: object = None
    combine: str = "members"

    @property
    def models(self) -> int:
        """Trained nets in the controller (R), 1 for the others."""
        if self.kind == KIND_NET:
            return int(np.shape(self.params.pos[0][0])[0])
        return 1

    @property
    def members(self) -> int:
        """Environments per point: R for the members of a net, 1 for an ensemble and the rest."""
        return self.models if self.kind == KIND_NET and self.combine == "members" else 1

    @property
    def plain(self) -> bool:
        """A net controller evaluated member by member without a PTM base (grouped with others)."""
        return self.kind == KIND_NET and self.combine == "members" and self.base is None


def exact_model(name: str = "exact model") -> Controller:
    """Reference: the ground-truth tau+- = g + eps_c +- d of the simulated arm."""
    return Controller(name, KIND_EXACT)


def gravity_only(name: str = "gravity only") -> Controller:
    """Reference: tau+ = tau- = g(q), no disturbance model."""
    return Controller(name, KIND_GRAVITY)


def ptm_controller(theta: PTMParams, name: str = "PTM") -> Controller:
    return Controller(name, KIND_PTM, theta)


def net_controller(params: DualNet, stats: Stats, name: str, base: PTMParams | None = None,
                   combine: str = "members") -> Controller:
    """Dual nets with a leading member axis (e.g. ``TrainResult.params`` of a vmapped run).

    ``combine="mean"``: the seed ensemble (one controller, the members' mean tau+-);
    ``base``: the teacher of a residual learner (tau+- = PTM+- + net+-)."""
    if np.ndim(params.pos[0][0]) != 3:
        raise ValueError(f"net_controller {name!r}: params need a leading member axis (R, m, k), "
                         f"got W0 of shape {np.shape(params.pos[0][0])}")
    if combine not in ("members", "mean"):
        raise ValueError(f"net_controller {name!r}: combine must be 'members' or 'mean', got {combine!r}")
    if base is not None and not isinstance(base, PTMParams):
        raise ValueError(f"net_controller {name!r}: base must be a PTMParams, got {type(base).__name__}")
    return Controller(name, KIND_NET, params, stats, base, combine)


# ------------------------------------------------------------------------------- dynamics
class Dynamics(NamedTuple):
    mj_model: mujoco.MjModel
    mjx_model: object
    data0: object
    qpos0: jnp.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    damping: jnp.ndarray
    friction: sim.FrictionParams
    dtype: object


def dynamics_model(arm: sim.SimArm, link_inertia=LINK_INERTIA, armature=ARMATURE) -> mujoco.MjModel:
    """A modified copy of the arm's MjModel for dynamics: body inertias and joint armature
    replaced (masses, COMs, kinematics, springs, tendons, damping unchanged)."""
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


def _cast_host(tree, dtype):
    """Floating leaves to ``dtype`` through the host (a device_put per leaf, no XLA compiles)."""
    def f(x):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(np.asarray(x).astype(jnp.dtype(dtype)))
        return x

    return jax.tree_util.tree_map(f, tree)


def make_dynamics(arm: sim.SimArm, mj_model: mujoco.MjModel | None = None, dtype=jnp.float32) -> Dynamics:
    """Put the dynamics model (default :func:`dynamics_model`) on the device in ``dtype``."""
    mj_model = dynamics_model(arm) if mj_model is None else mj_model
    with jax.enable_x64(True):
        mx = mjx.put_model(mj_model)
        d0 = mjx.make_data(mj_model)
    mx = _cast_host(mx, dtype)
    d0 = _cast_host(d0, dtype)
    return Dynamics(mj_model, mx, d0, jnp.asarray(mj_model.qpos0, dtype), np.asarray(arm.qpos_adr),
                    np.asarray(arm.dof_adr), jnp.asarray(mj_model.dof_damping[arm.dof_adr], dtype),
                    arm.friction, jnp.dtype(dtype))


class Terms(NamedTuple):
    M: jnp.ndarray       # (n, n) joint-space inertia (armature included)
    bias: jnp.ndarray    # (n,) qfrc_bias at (q, v): gravity + Coriolis / centrifugal
    g: jnp.ndarray       # (n,) gravity torque (qfrc_bias at v = 0)
    eps_c: jnp.ndarray   # (n,) spring / cable load, -qfrc_passive at rest
    d: jnp.ndarray       # (n,) friction magnitude d(q) of the study


def terms(dyn: Dynamics, q: jnp.ndarray, v: jnp.ndarray) -> Terms:
    """MJX terms of one configuration (n,) and joint velocity (n,)."""
    mx, dt = dyn.mjx_model, dyn.dtype
    qa, da = jnp.asarray(dyn.qpos_adr), jnp.asarray(dyn.dof_adr)
    d = dyn.data0.replace(qpos=dyn.qpos0.at[qa].set(q.astype(dt)), qvel=jnp.zeros_like(dyn.data0.qvel))
    d = mjx.kinematics(mx, d)
    d = mjx.com_pos(mx, d)
    d = mjx.tendon(mx, d)
    d = mjx.crb(mx, d)
    M = mjx.full_m(mx, d)[da][:, da]
    d0 = mjx.com_vel(mx, d)
    d0 = mjx.rne(mx, d0)
    d0 = mjx.passive(mx, d0)
    g, eps_c = d0.qfrc_bias[da], -d0.qfrc_passive[da]
    dv = d.replace(qvel=jnp.zeros_like(d.qvel).at[da].set(v.astype(dt)))
    dv = mjx.com_vel(mx, dv)
    dv = mjx.rne(mx, dv)
    fr = dyn.friction
    load = g + eps_c
    f0, a, phi, mu = (jnp.asarray(x, dt) for x in (fr.f0, fr.a, fr.phi, fr.mu))
    s = jnp.asarray(fr.s, dt)
    dmag = f0 * (1 + a * jnp.cos(q - phi)) + mu * (jnp.sqrt(load ** 2 + s ** 2) - s)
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


def physics_step(dyn: Dynamics, cfg: DriftConfig, T: Terms, q, v, tau, kd=None):
    """One semi-implicit step: (q', v') from the terms at (q, v) and the motor torque ``tau``.

    ``kd`` (n,) adds an implicit joint damping (the approach servo's D term).
    """
    h = jnp.asarray(cfg.physics_dt, q.dtype)
    c = dyn.damping if kd is None else dyn.damping + kd
    A = T.M / h + jnp.diag(c)
    f = tau - T.bias - T.eps_c
    r = T.M @ v / h + f
    v1 = coulomb_solve(A, r, cfg.static_factor * T.d, v, int(cfg.friction_iters))
    return q + h * v1, v1


# -------------------------------------------------------------------------------- rollout
def _env_map(f, env_batch: int | None):
    """Map ``f`` over the leading (environment) axis: ``vmap`` (env_batch None, the right choice
    on a GPU) or ``lax.map`` in chunks of ``env_batch`` (on a CPU, XLA runs MJX's small-array
    code several times faster one environment at a time than vmapped)."""
    if env_batch is None:
        return jax.vmap(f)
    return lambda *xs: jax.lax.map(lambda x: f(*x), xs, batch_size=int(env_batch))


def default_env_batch() -> int | None:
    return 1 if jax.default_backend() == "cpu" else None


def _groups(controllers: Sequence[Controller]) -> dict:
    """{(kind, leaf shapes): [controller indices]} of the model-based controllers (PTM, nets)."""
    groups: dict = {}
    for i, c in enumerate(controllers):
        if c.kind == KIND_PTM:
            sig = tuple(np.shape(x) for x in jax.tree.leaves(c.params))
        elif c.kind == KIND_NET and not c.plain:
            sig = ("single", i)                       # ensembles and residual learners: alone
        elif c.kind == KIND_NET:
            sig = tuple(np.shape(x)[1:] for x in jax.tree.leaves((c.params, c.stats)))
        elif c.kind in (KIND_EXACT, KIND_GRAVITY):
            continue
        else:
            raise ValueError(f"controller {c.name!r}: unknown kind {c.kind!r}")
        groups.setdefault((c.kind, sig), []).append(i)
    return groups


def _payloads(controllers: Sequence[Controller], dtype) -> tuple:
    """Stacked parameters per group of :func:`_groups` (PTMs along a new axis, nets along
    their member axis); stacked on the host."""
    out = []
    dt = jnp.dtype(dtype)
    host = lambda tree: jax.tree.map(lambda x: np.asarray(x, dt), tree)  # noqa: E731
    dev = lambda tree: jax.tree.map(jnp.asarray, tree)  # noqa: E731
    for (kind, _), idx in _groups(controllers).items():
        if kind == KIND_PTM:
            out.append(dev(jax.tree.map(lambda *x: np.stack(x), *[host(controllers[i].params) for i in idx])))
        elif not controllers[idx[0]].plain:
            c = controllers[idx[0]]
            out.append(dev((host(c.params), host(c.stats), None if c.base is None else host(c.base))))
        else:
            out.append(dev((jax.tree.map(lambda *x: np.concatenate(x), *[host(controllers[i].params) for i in idx]),
                            jax.tree.map(lambda *x: np.concatenate(x), *[host(controllers[i].stats) for i in idx]))))
    return tuple(out)


def controller_torques(controllers: Sequence[Controller], payloads: tuple, T: Terms, q: jnp.ndarray,
                       n_points: int, revolute=(True,) * 6) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(tau+, tau-) (E, n) of every environment: rows of controller i are
    ``[offs_i, offs_i + members_i * n_points)`` in controller order, member-major. The PTMs (and
    the nets) of all controllers are evaluated as one vmapped group each (``payloads`` from
    :func:`_payloads`), so a rollout traces each model once. ``T`` holds the batched terms."""
    offs = np.concatenate([[0], np.cumsum([c.members * n_points for c in controllers])])
    tps, tns = [None] * len(controllers), [None] * len(controllers)
    for i, c in enumerate(controllers):
        a, b = offs[i], offs[i + 1]
        if c.kind == KIND_EXACT:
            base = T.g[a:b] + T.eps_c[a:b]
            tps[i], tns[i] = base + T.d[a:b], base - T.d[a:b]
        elif c.kind == KIND_GRAVITY:
            tps[i] = tns[i] = T.g[a:b]
    for gi, ((kind, _), idx) in enumerate(_groups(controllers).items()):
        pl = payloads[gi]
        if kind == KIND_NET and not controllers[idx[0]].plain:
            i = idx[0]
            tps[i], tns[i] = _single_net_torques(controllers[i], pl, q[offs[i]:offs[i + 1]], n_points, revolute)
            continue
        m = sum(controllers[i].members for i in idx)
        qq = jnp.concatenate([q[offs[i]:offs[i + 1]] for i in idx]).reshape(m, n_points, -1)
        if kind == KIND_PTM:
            tp, tn = jax.vmap(ptm_both)(pl, qq)
        else:
            tp, tn = jax.vmap(lambda p_, s_, x: predict_both(p_, s_, x, revolute))(pl[0], pl[1], qq)
        tp, tn = tp.reshape(m * n_points, -1), tn.reshape(m * n_points, -1)
        start = 0
        for i in idx:
            size = offs[i + 1] - offs[i]
            tps[i], tns[i] = tp[start:start + size], tn[start:start + size]
            start += size
    return jnp.concatenate(tps).astype(q.dtype), jnp.concatenate(tns).astype(q.dtype)


def _single_net_torques(c: Controller, payload, q: jnp.ndarray, n_points: int, revolute):
    """(tau+, tau-) of an ensemble or residual net controller on its rows ``q``
    (members * n_points, n)."""
    params, stats, base = payload
    both = jax.vmap(lambda p_, s_, x: predict_both(p_, s_, x, revolute))
    if c.combine == "mean":                          # every model on the same P points, averaged
        r = c.models
        tp, tn = both(params, stats, jnp.broadcast_to(q, (r,) + q.shape))
        tp, tn = tp.mean(0), tn.mean(0)
    else:
        tp, tn = both(params, stats, q.reshape(c.models, n_points, -1))
        tp, tn = tp.reshape(q.shape[0], -1), tn.reshape(q.shape[0], -1)
    if base is not None:
        bp, bn = ptm_both(base, q)
        tp, tn = tp + bp, tn + bn
    return tp, tn


def _rollout_fn(dyn: Dynamics, cfg: DriftConfig, controllers: Sequence[Controller], n_points: int,
                settings: gc.GCSettings, limits: JointLimits, revolute, env_batch: int | None):
    """Jitted (payloads, q_ready (E, n), q_test (E, n)) -> final state and flags, E = sum(members) * P.

    One scan over physics steps: approach (PD servo + exact feed-forward along the cosine
    profile, then hold), the switch, then the controllers under test. Commands are computed at
    every control tick (every ``substeps`` physics steps) and held in between.
    """
    sub = int(cfg.substeps)
    tick_s = cfg.control_period
    n_move = int(round(cfg.approach_s / tick_s))
    n_app = n_move + int(round(cfg.settle_s / tick_s))
    n_ticks = n_app + cfg.ticks
    n_steps = n_ticks * sub
    w = cfg.pd_omega
    lo = jnp.asarray(limits.lower - cfg.range_margin, dyn.dtype)
    hi = jnp.asarray(limits.upper + cfg.range_margin, dyn.dtype)
    cpl = limits.coupling
    vterms = _env_map(lambda q, v: terms(dyn, q, v), env_batch)

    def vstep(T, q, v, tau, kd):
        return jax.vmap(lambda T_, q_, v_, t_, k_: physics_step(dyn, cfg, T_, q_, v_, t_, kd=k_))(T, q, v, tau, kd)

    def out_of_range(q):
        bad = jnp.any((q < lo) | (q > hi), axis=-1)
        if cpl is not None:
            s = q[:, cpl[0]] + q[:, cpl[1]]
            bad |= (s < limits.coupling_lower - cfg.range_margin) | (s > limits.coupling_upper + cfg.range_margin)
        return bad

    def both(payloads, T, q):
        return controller_torques(controllers, payloads, T, q, n_points, revolute)

    def run(payloads, q_ready, q_test):
        e, n = q_test.shape
        dt = q_test.dtype

        def step(carry, i):
            q, v, q_prev, q0, tau, kd, stopped, t_stop, vmax = carry
            k = i // sub                          # control tick
            on_tick = (i % sub) == 0
            in_test = k >= n_app
            T = vterms(q, v)
            # --- commands (latched at control ticks) ---
            tp, tn = both(payloads, T, q)
            u_gc = gc.command(tp, tn, q - q_prev, settings)
            s = jnp.clip(k.astype(dt) / max(n_move, 1), 0.0, 1.0)
            ramp = 0.5 - 0.5 * jnp.cos(jnp.pi * s)
            dramp = jnp.where(k < n_move, 0.5 * jnp.pi * jnp.sin(jnp.pi * s) / max(n_move * tick_s, 1e-9), 0.0)
            inertia = jnp.diagonal(T.M, axis1=-2, axis2=-1)
            kp_k, kd_k = inertia * w ** 2, 2.0 * inertia * w
            u_pd = T.g + T.eps_c + kp_k * (q_ready + (q_test - q_ready) * ramp - q) + kd_k * (q_test - q_ready) * dramp
            tau = jnp.where(on_tick, jnp.where(in_test, u_gc, u_pd), tau)
            kd = jnp.where(on_tick, jnp.where(in_test, 0.0, kd_k), kd)
            q0 = jnp.where(on_tick & (k == n_app), q, q0)
            q_prev = jnp.where(on_tick, q, q_prev)
            # --- physics ---
            qn, vn = vstep(T, q, v, tau, kd)
            unsafe = in_test & (jnp.any(jnp.abs(vn) > cfg.vel_limit, axis=-1) | out_of_range(qn)
                                | ~jnp.all(jnp.isfinite(qn), -1))
            new_stop = unsafe & ~stopped
            keep = stopped[:, None]
            q1 = jnp.where(keep, q, qn)
            v1 = jnp.where(keep, 0.0, vn)
            t_stop = jnp.where(new_stop, i + 1 - n_app * sub, t_stop)
            vmax = jnp.where(stopped | ~in_test, vmax, jnp.maximum(vmax, jnp.max(jnp.abs(vn), -1)))
            return (q1, v1, q_prev, q0, tau, kd, stopped | unsafe, t_stop, vmax), None

        z = jnp.zeros((e, n), dt)
        init = (q_ready, z, q_ready, q_ready, z, z, jnp.zeros((e,), bool), jnp.full((e,), -1, jnp.int32),
                jnp.zeros((e,), dt))
        (q, _, _, q0, _, _, stopped, t_stop, vmax), _ = jax.lax.scan(step, init, jnp.arange(n_steps))
        return q0, q, stopped, t_stop, vmax

    return jax.jit(run)


def forward_kinematics(q: jnp.ndarray, dh=MTM_DH) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(..., n) -> tip position (..., 3) in m and rotation (..., 3, 3) of the last DH frame."""
    dh = jnp.asarray(dh, q.dtype)

    def one(qi):
        T = jnp.eye(4, dtype=q.dtype)
        for i in range(dh.shape[0]):
            alpha, a, d, off = dh[i]
            T = T @ sim.dh_transform(alpha, a, d, qi[i] + off)
        return T[:3, 3], T[:3, :3]

    flat = q.reshape(-1, q.shape[-1])
    p, R = jax.vmap(one)(flat)
    return p.reshape(q.shape[:-1] + (3,)), R.reshape(q.shape[:-1] + (3, 3))


def _fk_numpy(q: np.ndarray, dh) -> tuple[np.ndarray, np.ndarray]:
    """float64 numpy twin of :func:`forward_kinematics` (no XLA compiles), q (M, n)."""
    dh = np.asarray(dh, np.float64)
    T = np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).copy()
    for i in range(dh.shape[0]):
        alpha, a, d, off = dh[i]
        th = q[:, i] + off
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(alpha), np.sin(alpha)
        A = np.zeros((q.shape[0], 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, d
        A[:, 3, 3] = 1.0
        T = T @ A
    return T[:, :3, 3], T[:, :3, :3]


def tip_motion(q0: np.ndarray, q1: np.ndarray, dh=MTM_DH) -> tuple[np.ndarray, np.ndarray]:
    """Tip translation (mm) and rotation angle (deg) between configurations q0 and q1 (..., n)."""
    q0, q1 = np.asarray(q0, np.float64), np.asarray(q1, np.float64)
    lead = q0.shape[:-1]
    p0, R0 = _fk_numpy(q0.reshape(-1, q0.shape[-1]), dh)
    p1, R1 = _fk_numpy(q1.reshape(-1, q1.shape[-1]), dh)
    dp = 1000.0 * np.linalg.norm(p1 - p0, axis=-1)
    rel = np.einsum("mji,mjk->mik", R0, R1)
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return dp.reshape(lead), np.degrees(np.arccos(cos)).reshape(lead)


# ------------------------------------------------------------------------- test points
MTML_TO_SIM = np.array([-1.0, 1.0, 1.0, -1.0, 1.0, -1.0])
"""Mirror map of a left MTM configuration into the simulated (right-hand) MTM: q -> q * MTML_TO_SIM
(joints 1, 4, 6 change sign). The MTML joint-4 range -190..80 deg becomes the MTMR -80..190."""


def grid_configurations(limits: JointLimits, per_joint: int = 4) -> np.ndarray:
    """(per_joint^n, n) systematic grid inside the limits, like the real arms' ``uniform/N4``.

    ``per_joint`` evenly spaced values from lower to upper limit per joint; for the coupled
    pair (i, j) the values of joint j are spread over the part of its range that keeps
    q_i + q_j inside the coupling limit for that q_i (as in the recorded grids). Row order:
    the last joint varies fastest.
    """
    lo, hi = np.asarray(limits.lower, np.float64), np.asarray(limits.upper, np.float64)
    n = lo.size
    if per_joint < 1:
        raise ValueError(f"grid_configurations: per_joint must be >= 1, got {per_joint}")
    lin = lambda a, b: np.linspace(a, b, per_joint) if per_joint > 1 else np.array([0.5 * (a + b)])  # noqa: E731
    axes = [lin(lo[j], hi[j]) for j in range(n)]
    idx = np.stack(np.meshgrid(*[np.arange(per_joint)] * n, indexing="ij"), -1).reshape(-1, n)
    q = np.stack([axes[j][idx[:, j]] for j in range(n)], -1)
    if limits.coupling is not None:
        i, j = limits.coupling
        a = np.maximum(lo[j], limits.coupling_lower - q[:, i])
        b = np.minimum(hi[j], limits.coupling_upper - q[:, i])
        if np.any(a > b):
            raise ValueError("grid_configurations: the coupling limit leaves no room for some grid values")
        t = idx[:, j] / max(per_joint - 1, 1) if per_joint > 1 else np.full(len(q), 0.5)
        q[:, j] = a + t * (b - a)
    return q


def random_drift_points(key: jax.Array, n: int, limits: JointLimits, offset_deg: float = 5.0):
    """(ready_q, q), each (n, dof): test poses uniform inside the limits shrunk by the offset
    (coupling by twice it), ready poses offset by +-offset_deg per joint (random sign), so
    every ready pose is inside the limits too (as the real tests' ``testing_points.mat``)."""
    off = np.radians(offset_deg)
    inner = make_limits(limits.lower + off, limits.upper - off, limits.coupling,
                        limits.coupling_lower + 2 * off, limits.coupling_upper - 2 * off, degrees=False)
    kq, ks = jax.random.split(key)
    q = np.asarray(sample_q(kq, n, inner, dtype=jnp.float32), np.float64)
    sign = np.where(np.asarray(jax.random.bernoulli(ks, 0.5, q.shape)), 1.0, -1.0)
    return q + off * sign, q


class DriftResult(NamedTuple):
    """Per controller name: arrays over (members, points)."""

    q0: dict            # (R, P, n) position at the switch, rad
    q_end: dict         # (R, P, n) position at the end (or at the safety stop), rad
    drift_deg: dict     # (R, P, n) |q_end - q0| in degrees
    tip_mm: dict        # (R, P)
    tip_deg: dict       # (R, P)
    unsafe: dict        # (R, P) bool
    t_stop: dict        # (R, P) time of the safety stop, s (NaN if none)
    vmax: dict          # (R, P) largest joint speed before any stop, rad/s
    timing: dict = {}   # compile_s, run_s, envs, physics_steps, us_per_env_step


def run_drift(arm: sim.SimArm, q_ready, q_test, controllers: Sequence[Controller], settings: gc.GCSettings,
              cfg: DriftConfig = DriftConfig(), limits: JointLimits | None = None, dyn: Dynamics | None = None,
              revolute=(True,) * 6, env_batch: int | None | str = "auto") -> DriftResult:
    """Drift test of every controller at every (ready, test) pair in one jitted rollout over
    all members x points (``env_batch``: see :func:`_env_map`; "auto" picks by backend)."""
    check_config(cfg)
    q_ready = np.asarray(q_ready, np.float64)
    q_test = np.asarray(q_test, np.float64)
    if q_ready.shape != q_test.shape or q_test.ndim != 2 or q_test.shape[1] != arm.n:
        raise ValueError(f"run_drift: q_ready {q_ready.shape} and q_test {q_test.shape} must both be (P, {arm.n})")
    if not (np.all(np.isfinite(q_ready)) and np.all(np.isfinite(q_test))):
        raise ValueError("run_drift: q_ready / q_test contain NaN or inf")
    names = [c.name for c in controllers]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"run_drift: controller names must be unique and non-empty, got {names}")
    limits = arm.limits if limits is None else limits
    dyn = make_dynamics(arm) if dyn is None else dyn
    dt = dyn.dtype
    p = q_test.shape[0]
    settings = gc.check_settings(settings, arm.n)

    payloads = _payloads(controllers, dt)
    reps = [c.members for c in controllers]
    tile = lambda x: jnp.asarray(np.concatenate([np.tile(np.asarray(x, dt), (r, 1)) for r in reps]))  # noqa: E731
    env_batch = default_env_batch() if env_batch == "auto" else env_batch
    run = _rollout_fn(dyn, cfg, controllers, p, settings, limits, tuple(revolute), env_batch)
    args = (payloads, tile(q_ready), tile(q_test))
    t0 = time.perf_counter()
    compiled = run.lower(*args).compile()
    t1 = time.perf_counter()
    q0, q_end, stopped, t_stop, vmax = jax.block_until_ready(compiled(*args))
    t2 = time.perf_counter()
    n_steps = int(round((cfg.approach_s + cfg.settle_s) / cfg.control_period) + cfg.ticks) * int(cfg.substeps)
    timing = {"compile_s": t1 - t0, "run_s": t2 - t1, "envs": int(args[1].shape[0]), "physics_steps": n_steps,
              "us_per_env_step": 1e6 * (t2 - t1) / (args[1].shape[0] * n_steps), "env_batch": env_batch,
              "backend": jax.default_backend()}
    q0_all = np.asarray(q0, np.float64)
    q_end = np.asarray(q_end, np.float64)
    stopped, t_stop, vmax = np.asarray(stopped), np.asarray(t_stop), np.asarray(vmax, np.float64)
    tip_mm, tip_deg = tip_motion(q0_all, q_end)
    out = {k: {} for k in DriftResult._fields if k != "timing"}
    a = 0
    for c, r in zip(controllers, reps):
        sl = slice(a, a + r * p)
        a += r * p
        shp = (r, p)
        out["q0"][c.name] = q0_all[sl].reshape(shp + (-1,))
        out["q_end"][c.name] = q_end[sl].reshape(shp + (-1,))
        out["drift_deg"][c.name] = np.degrees(np.abs(q_end[sl] - q0_all[sl])).reshape(shp + (-1,))
        out["tip_mm"][c.name] = tip_mm[sl].reshape(shp)
        out["tip_deg"][c.name] = tip_deg[sl].reshape(shp)
        out["unsafe"][c.name] = stopped[sl].reshape(shp)
        ts = t_stop[sl].astype(np.float64) * cfg.physics_dt
        out["t_stop"][c.name] = np.where(t_stop[sl] < 0, np.nan, ts).reshape(shp)
        out["vmax"][c.name] = vmax[sl].reshape(shp)
    return DriftResult(**out, timing=timing)


def summarise_drift(res: DriftResult, name: str, mask: np.ndarray | None = None) -> dict:
    """The results.json entry of one controller, pooled over members and points (or ``mask``ed points)."""
    dd = res.drift_deg[name]
    r, p, n = dd.shape
    m = np.ones(p, bool) if mask is None else np.asarray(mask, bool)
    dd = dd[:, m].reshape(-1, n)
    avg = dd.mean(-1)
    tmm = res.tip_mm[name][:, m].reshape(-1)
    tdg = res.tip_deg[name][:, m].reshape(-1)
    uns = res.unsafe[name][:, m].reshape(-1)
    rnd = lambda x: round(float(x), 4)  # noqa: E731
    return {
        "joint_drift_deg_mean": [rnd(x) for x in dd.mean(0)],
        "joint_drift_deg_std": [rnd(x) for x in dd.std(0)],
        "avg_deg_mean": rnd(avg.mean()), "avg_deg_std": rnd(avg.std()),
        "tip_mm_mean": rnd(tmm.mean()), "tip_mm_std": rnd(tmm.std()),
        "tip_deg_mean": rnd(tdg.mean()), "tip_deg_std": rnd(tdg.std()),
        "unsafe_points": int(uns.sum()),
        "points": int(uns.size), "members": int(r),
        "avg_deg_mean_safe": rnd(avg[~uns].mean()) if (~uns).any() else None,
        "avg_deg_per_member": [rnd(x) for x in res.drift_deg[name][:, m].mean(axis=(1, 2))],
    }


__all__ = [
    "ARMATURE", "Controller", "DriftConfig", "DriftResult", "Dynamics", "LINK_INERTIA", "Terms",
    "check_config", "controller_torques", "coulomb_solve", "dynamics_model", "exact_model", "forward_kinematics",
    "gravity_only", "make_dynamics", "net_controller", "physics_step", "ptm_controller", "run_drift",
    "summarise_drift", "terms", "tip_motion", "grid_configurations", "random_drift_points", "MTML_TO_SIM",
    "default_env_batch",
]
