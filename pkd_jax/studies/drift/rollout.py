"""Online drift test of gravity-compensation controllers on the simulated MTM (MJX).

The paper's "Drift Test" (Tables I, II): move the arm from a ready pose to a test pose,
switch to feed-forward gravity compensation (eq. 21-23, :mod:`pkd_jax.deploy.controller`) with no
other input, and measure how far the arm moves. Here, for every test point and every
controller (:mod:`pkd_jax.studies.drift.controllers`) at once, in ONE jitted, vmapped rollout:

1. approach (shared by all controllers of a point): a joint PD servo with the exact static
   model as feed-forward tracks a cosine profile from the ready pose to the test pose
   (``approach_s``), then holds it (``settle_s``);
2. test: the controller under test runs at 500 Hz (command held for two 1 kHz physics
   steps) for ``duration`` s; dq is the change of the measured position since the last
   control tick (the first tick uses the last tick of the approach);
3. metrics: joint drift |q(T) - q(0)|, tip translation / rotation from the DH forward
   kinematics (:func:`pkd_jax.arms.kinematics.tip_motion`), and a safety stop: a point whose joint
   speed exceeds ``vel_limit`` or that leaves its joint range by more than ``range_margin`` is
   stopped there (frozen, as the real test was) and flagged.

The physics (semi-implicit Euler with exact Coulomb friction of magnitude d(q), the
direction-dependent term of the study's holding torque) is :mod:`pkd_jax.arms.dynamics`: every
command inside [g + eps_c - d, g + eps_c + d] holds the arm still, so the "exact model"
controller does not drift.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import mjxutil
from pkd_jax.arms.dynamics import Dynamics, make_dynamics, physics_step, terms
from pkd_jax.arms.kinematics import tip_motion
from pkd_jax.arms.mtm import MTM_DH
from pkd_jax.arms.sim import SimArm
from pkd_jax.core.jaxutil import compile_and_run
from pkd_jax.core.sampling import make_limits, sample_q
from pkd_jax.core.types import JointLimits
from pkd_jax.deploy import controller
from pkd_jax.studies.drift.controllers import Controller, controller_torques, stack_payloads
from pkd_jax.teacher.mlse4pol import psi_mtm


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
    static_factor: float | tuple = 1.0  # Coulomb friction = static_factor * d(q) (one value or per joint)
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
    if np.any(np.asarray(cfg.static_factor) < 0):
        raise ValueError(f"DriftConfig.static_factor must be >= 0, got {cfg.static_factor}")
    if cfg.ticks < 1:
        raise ValueError(f"DriftConfig.duration {cfg.duration} s is shorter than one control tick")


def _env_map(f, env_batch: int | None):
    """Map ``f`` over the leading (environment) axis: ``vmap`` (env_batch None, the default) or
    ``lax.map`` in chunks of ``env_batch``. (Before the rollout was compiled with
    :func:`pkd_jax.arms.mjxutil.mjx_compiler_options`, a CPU ran MJX's small-array code faster one
    environment at a time; with the fusion emitters off vmap is 4x faster than that there,
    docs/drift.md.)"""
    if env_batch is None:
        return jax.vmap(f)
    return lambda *xs: jax.lax.map(lambda x: f(*x), xs, batch_size=int(env_batch))


# -------------------------------------------------------------------------------- rollout
class _State(NamedTuple):
    """Carry of the rollout scan, one row per environment."""

    q: jnp.ndarray         # (E, n) position
    v: jnp.ndarray         # (E, n) velocity
    q_prev: jnp.ndarray    # (E, n) position at the last control tick
    q0: jnp.ndarray        # (E, n) position at the switch to the controller under test
    tau: jnp.ndarray       # (E, n) motor torque, latched at control ticks
    kd: jnp.ndarray        # (E, n) implicit servo damping (approach only)
    stopped: jnp.ndarray   # (E,) safety stop happened
    t_stop: jnp.ndarray    # (E,) physics step of the stop after the switch, -1 if none
    vmax: jnp.ndarray      # (E,) largest joint speed in the test before any stop


class _Phases(NamedTuple):
    sub: int        # physics steps per control tick
    tick_s: float   # control period, s
    n_move: int     # ticks of the cosine move
    n_app: int      # ticks before the switch (move + settle)
    n_steps: int    # physics steps in all


def _phases(cfg: DriftConfig) -> _Phases:
    sub = int(cfg.substeps)
    tick_s = cfg.control_period
    n_move = int(round(cfg.approach_s / tick_s))
    n_app = n_move + int(round(cfg.settle_s / tick_s))
    return _Phases(sub, tick_s, n_move, n_app, (n_app + cfg.ticks) * sub)


def _approach_command(T, q, q_ready, q_test, k, ph: _Phases, omega: float):
    """(u_pd, kd) of the approach servo at tick k: exact static feed-forward g + eps_c plus a PD
    on the cosine profile q_ready -> q_test, gains scaled with the diagonal of M (bandwidth omega)."""
    s = jnp.clip(k.astype(q.dtype) / max(ph.n_move, 1), 0.0, 1.0)
    ramp = 0.5 - 0.5 * jnp.cos(jnp.pi * s)
    dramp = jnp.where(k < ph.n_move, 0.5 * jnp.pi * jnp.sin(jnp.pi * s) / max(ph.n_move * ph.tick_s, 1e-9), 0.0)
    inertia = jnp.diagonal(T.M, axis1=-2, axis2=-1)
    kp_k, kd_k = inertia * omega ** 2, 2.0 * inertia * omega
    u_pd = T.g + T.eps_c + kp_k * (q_ready + (q_test - q_ready) * ramp - q) + kd_k * (q_test - q_ready) * dramp
    return u_pd, kd_k


def _out_of_range_fn(cfg: DriftConfig, limits: JointLimits, dtype):
    """(E, n) -> (E,) bool: outside the joint (or coupling) limits by more than ``range_margin``."""
    lo = jnp.asarray(limits.lower - cfg.range_margin, dtype)
    hi = jnp.asarray(limits.upper + cfg.range_margin, dtype)
    cpl = limits.coupling

    def out_of_range(q):
        bad = jnp.any((q < lo) | (q > hi), axis=-1)
        if cpl is not None:
            s = q[:, cpl[0]] + q[:, cpl[1]]
            bad |= (s < limits.coupling_lower - cfg.range_margin) | (s > limits.coupling_upper + cfg.range_margin)
        return bad

    return out_of_range


def _safety(st: _State, qn, vn, in_test, i, ph: _Phases, cfg: DriftConfig, out_of_range) -> _State:
    """The state after the physics step (qn, vn): frozen where a safety stop happened (before or now)."""
    unsafe = in_test & (jnp.any(jnp.abs(vn) > cfg.vel_limit, axis=-1) | out_of_range(qn)
                        | ~jnp.all(jnp.isfinite(qn), -1))
    new_stop = unsafe & ~st.stopped
    keep = st.stopped[:, None]
    return st._replace(
        q=jnp.where(keep, st.q, qn), v=jnp.where(keep, 0.0, vn), stopped=st.stopped | unsafe,
        t_stop=jnp.where(new_stop, i + 1 - ph.n_app * ph.sub, st.t_stop),
        vmax=jnp.where(st.stopped | ~in_test, st.vmax, jnp.maximum(st.vmax, jnp.max(jnp.abs(vn), -1))))


def _rollout_fn(dyn: Dynamics, cfg: DriftConfig, controllers: Sequence[Controller], n_points: int,
                settings: controller.GCSettings, limits: JointLimits, revolute, env_batch: int | None,
                psi=psi_mtm):
    """Jitted (payloads, q_ready (E, n), q_test (E, n)) -> final state and flags, E = sum(members) * P.

    One scan over physics steps: approach (PD servo + exact feed-forward along the cosine
    profile, then hold), the switch, then the controllers under test. Commands are computed at
    every control tick (every ``substeps`` physics steps) and held in between.
    """
    ph = _phases(cfg)
    out_of_range = _out_of_range_fn(cfg, limits, dyn.dtype)
    vterms = _env_map(lambda q, v: terms(dyn, q, v), env_batch)
    vstep = jax.vmap(lambda T_, q_, v_, t_, k_: physics_step(
        dyn, T_, q_, v_, t_, cfg.physics_dt, cfg.static_factor, cfg.friction_iters, kd=k_))

    def run(payloads, q_ready, q_test):
        def step(st: _State, i):
            k = i // ph.sub                          # control tick
            on_tick = (i % ph.sub) == 0
            in_test = k >= ph.n_app
            T = vterms(st.q, st.v)
            # --- commands (latched at control ticks) ---
            tp, tn = controller_torques(controllers, payloads, T, st.q, n_points, revolute, psi)
            u_gc = controller.command(tp, tn, st.q - st.q_prev, settings)
            u_pd, kd_k = _approach_command(T, st.q, q_ready, q_test, k, ph, cfg.pd_omega)
            tau = jnp.where(on_tick, jnp.where(in_test, u_gc, u_pd), st.tau)
            kd = jnp.where(on_tick, jnp.where(in_test, 0.0, kd_k), st.kd)
            st = st._replace(tau=tau, kd=kd, q0=jnp.where(on_tick & (k == ph.n_app), st.q, st.q0),
                             q_prev=jnp.where(on_tick, st.q, st.q_prev))
            # --- physics, then the safety stop ---
            qn, vn = vstep(T, st.q, st.v, tau, kd)
            return _safety(st, qn, vn, in_test, i, ph, cfg, out_of_range), None

        e, n = q_test.shape
        z = jnp.zeros((e, n), q_test.dtype)
        init = _State(q_ready, z, q_ready, q_ready, z, z, jnp.zeros((e,), bool), jnp.full((e,), -1, jnp.int32),
                      jnp.zeros((e,), q_test.dtype))
        st, _ = jax.lax.scan(step, init, jnp.arange(ph.n_steps))
        return st.q0, st.q, st.stopped, st.t_stop, st.vmax

    return jax.jit(run, compiler_options=mjxutil.mjx_compiler_options())   # MJX steps: fusion emitters off on a CPU


# ---------------------------------------------------------------------------- test points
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


# -------------------------------------------------------------------------------- results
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


def _check_inputs(arm: SimArm, q_ready, q_test, controllers: Sequence[Controller]):
    q_ready = np.asarray(q_ready, np.float64)
    q_test = np.asarray(q_test, np.float64)
    if q_ready.shape != q_test.shape or q_test.ndim != 2 or q_test.shape[1] != arm.n:
        raise ValueError(f"run_drift: q_ready {q_ready.shape} and q_test {q_test.shape} must both be (P, {arm.n})")
    if not (np.all(np.isfinite(q_ready)) and np.all(np.isfinite(q_test))):
        raise ValueError("run_drift: q_ready / q_test contain NaN or inf")
    names = [c.name for c in controllers]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"run_drift: controller names must be unique and non-empty, got {names}")
    return q_ready, q_test


def _compile_and_run(run, args, cfg: DriftConfig, env_batch) -> tuple:
    """(outputs of the rollout as numpy, timing)."""
    out, t_comp, t_run = compile_and_run(run, *args)
    envs, n_steps = int(args[1].shape[0]), _phases(cfg).n_steps
    timing = {"compile_s": t_comp, "run_s": t_run, "envs": envs, "physics_steps": n_steps,
              "us_per_env_step": 1e6 * t_run / (envs * n_steps), "env_batch": env_batch,
              "backend": jax.default_backend()}
    return tuple(np.asarray(x) for x in out), timing


def _per_controller(controllers: Sequence[Controller], reps, p: int, outputs, cfg: DriftConfig, dh) -> dict:
    """Split the rollout's rows (controller-major, then member, then point) into DriftResult fields."""
    q0_all, q_end, stopped, t_stop, vmax = outputs
    q0_all, q_end, vmax = (np.asarray(x, np.float64) for x in (q0_all, q_end, vmax))
    tip_mm, tip_deg = tip_motion(q0_all, q_end, dh)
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
    return out


def run_drift(arm: SimArm, q_ready, q_test, controllers: Sequence[Controller], settings: controller.GCSettings,
              cfg: DriftConfig = DriftConfig(), limits: JointLimits | None = None, dyn: Dynamics | None = None,
              revolute=(True,) * 6, env_batch: int | None = None, dh=MTM_DH,
              psi=psi_mtm) -> DriftResult:
    """Drift test of every controller at every (ready, test) pair in one jitted rollout over
    all members x points (``env_batch``: None = vmap, or ``lax.map`` chunks, :func:`_env_map`).
    ``dh``: the arm's DH table (or a forward-kinematics callable, :func:`pkd_jax.arms.kinematics.tip_motion`),
    for the tip motion; ``psi``: the gravity basis of the PTM controllers and residual bases
    (default the MTM's, eq. 20)."""
    check_config(cfg)
    q_ready, q_test = _check_inputs(arm, q_ready, q_test, controllers)
    limits = arm.limits if limits is None else limits
    dyn = make_dynamics(arm) if dyn is None else dyn
    dt = dyn.dtype
    p = q_test.shape[0]
    settings = controller.check_settings(settings, arm.n)
    reps = [c.members for c in controllers]
    tile = lambda x: jnp.asarray(np.concatenate([np.tile(np.asarray(x, dt), (r, 1)) for r in reps]))
    run = _rollout_fn(dyn, cfg, controllers, p, settings, limits, tuple(revolute), env_batch, psi)
    args = (stack_payloads(controllers, dt), tile(q_ready), tile(q_test))
    outputs, timing = _compile_and_run(run, args, cfg, env_batch)
    return DriftResult(**_per_controller(controllers, reps, p, outputs, cfg, dh), timing=timing)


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
    rnd = lambda x: round(float(x), 4)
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
    "DriftConfig", "DriftResult", "check_config", "random_drift_points",
    "run_drift", "summarise_drift",
]
