"""The trained side of the drift test (paper Tables I, II): the training data as on the real arms,
the teacher and the trained members, each a resumable cell (:func:`pkd_jax.experiment.store.run_cells`).

Training data: the 4-points-per-joint grid (:func:`pkd_jax.core.sampling.grid_configurations`, 4^6
configurations) x 2 directions of noisy simulated holding torques (paper eq. 4-6,
``sim.NoiseLevels``) and a random validation set per seed; the teacher is the least-squares PTM
(eq. 20) perturbed to a set bias (``pkd_jax.teacher.bias.teacher_of_bias``); the learners are those of the
registry (:mod:`pkd_jax.experiment.learners`) with the simulated study's settings (``pkd_jax.experiment.protocols.SIM``).
"""
from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.core.sampling import grid_configurations, sample_q, sample_u
from pkd_jax.core.train import OBJECTIVES, config_record, hyper
from pkd_jax.core.types import Samples
from pkd_jax.deploy.export import export_model
from pkd_jax.deploy.settings import default_settings
from pkd_jax.experiment.learners import cell_spec, learner, train_grid
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.results import choose_on_valid
from pkd_jax.experiment.runner import describe_timing, stack, train_many
from pkd_jax.experiment.store import CellStore, run_cells, side_files
from pkd_jax.teacher.bias import avg_rrmse, teacher_of_bias
from pkd_jax.teacher.mlse4pol import PTMParams, identify, psi_mtm, sample_ptm

REVOLUTE = (True,) * 6
"""The simulated MTM's encoding (every joint revolute); an --mjcf arm has (True,) * arm.n."""
LEARNERS = ("LfS", "PKD")
"""The trained learners of the drift test (registry names); ``beyond`` adds :data:`BEYOND`."""
BEYOND = ("residual", "potential", "potential-PKD", "potential+free", "potential+free-PKD")
"""The learners ``beyond`` adds: the residual student and the physics-structured nets."""


class TrainSetup(NamedTuple):
    """What the trained cells depend on (the drift study's options of the same names)."""

    seed: int = 0
    seeds: int = 5                  # trained members per learner
    valid: int = 160                # random validation samples per seed
    dense: int = 15000              # noiseless samples to identify the PTM
    bias_set: int = 15000           # noiseless samples to set the teacher's bias on
    low_bias: float = 9.0           # teacher avg RRMSE, %
    T_p: int = 30000                # teacher samples T^p
    max_epochs: int = 2000
    beyond: bool = False            # also the residual student
    arm: str = "ideal"              # the simulated MTM (pkd_jax.arms.mtm.ARMS), or "mjcf" (an --mjcf arm)
    noise: object = None            # its measurement (sim.NoiseLevels); None: the ideal MTM's
    grid_per_joint: int = 4         # training grid: this many values per joint (the real arms' 4)
    arm_id: dict | None = None      # an --mjcf arm's identity (file, model digest, joints, basis)


def revolute_of(arm) -> tuple:
    """The encoding mask of a simulated arm: every hinge joint revolute (sin / cos, eq. 9-10)."""
    return (True,) * int(arm.n)


def make_data(arm, key, ts: TrainSetup, grid):
    """Noiseless ground truth of the grid (both directions) in one MJX call (8192 rows, one
    bucket), and of the validation, dense and bias sets in a second (:func:`pkd_jax.arms.sim.measure_sets`);
    then noise per seed on the same grid."""
    n_g = grid.shape[0]
    g32 = jnp.asarray(grid, jnp.float32)
    q_grid = jnp.concatenate([g32, g32])
    u_grid = jnp.concatenate([jnp.ones_like(g32), jnp.zeros_like(g32)])
    tau_grid = sim.measure_sets(arm, [(q_grid, u_grid)])[0].tau
    kv, kd, kt = jax.random.split(jax.random.fold_in(key, 1), 3)
    qs = [sample_q(jax.random.fold_in(kv, s), ts.valid, arm.limits) for s in range(ts.seeds)]
    n = int(arm.n)
    us = [sample_u(jax.random.fold_in(jax.random.fold_in(kv, s), 1), ts.valid, n) for s in range(ts.seeds)]
    qs += [sample_q(kd, ts.dense, arm.limits), sample_q(kt, ts.bias_set, arm.limits)]
    us += [sample_u(jax.random.fold_in(kd, 1), ts.dense, n), sample_u(jax.random.fold_in(kt, 1), ts.bias_set, n)]
    rest = sim.measure_sets(arm, list(zip(qs, us)))   # noiseless here; the noise per seed below
    q_rest, u_rest = jnp.concatenate(qs), jnp.concatenate(us)
    tau_rest = jnp.concatenate([r.tau for r in rest])
    noise = ts.noise or sim.NoiseLevels()
    ones = lambda m: jnp.ones((m,), jnp.float32)
    trains, valids = [], []
    for s in range(ts.seeds):
        k = jax.random.fold_in(jax.random.fold_in(key, 2), s)
        qn, tn = sim.add_noise(k, q_grid, tau_grid, noise.q_std, noise.tau_std)
        trains.append(Samples(qn, u_grid, tn, ones(2 * n_g)))
        sl = slice(s * ts.valid, (s + 1) * ts.valid)
        qn, tn = sim.add_noise(jax.random.fold_in(k, 1), q_rest[sl], tau_rest[sl], noise.q_std, noise.tau_std)
        valids.append(Samples(qn, u_rest[sl], tn, ones(ts.valid)))
    b0 = ts.seeds * ts.valid
    c0 = b0 + ts.dense
    dense = Samples(q_rest[b0:c0], u_rest[b0:c0], tau_rest[b0:c0], ones(ts.dense))
    bias_set = Samples(q_rest[c0:], u_rest[c0:], tau_rest[c0:], ones(ts.bias_set))
    return trains, valids, dense, bias_set


def theta_json(th: PTMParams) -> dict:
    """PTMParams as JSON lists (float64)."""
    return {k: np.asarray(v, np.float64).tolist() for k, v in th._asdict().items()}


def theta_from(d: dict) -> PTMParams:
    """PTMParams (float32) from :func:`theta_json`'s dict."""
    return PTMParams(*(jnp.asarray(d[k], jnp.float32) for k in PTMParams._fields))


def safe_limits(dense: Samples, margin: float = 0.1):
    """Safe torque limits of the simulated arm: the range of its noiseless holding torques on
    the dense set (random directions), widened by ``margin`` N*m (the dVRK json's limits are arm
    specific, so a real arm's would not fit the simulated one)."""
    tau = np.asarray(dense.tau, np.float64)
    return tau.min(0) - margin, tau.max(0) + margin


def cell_configs(ts: TrainSetup, revolute: tuple = REVOLUTE):
    """(teacher cell config, {learner: (TrainConfig, hyper, grid)}, {learner: training cell config}).

    LfS and PKD (and with --beyond the potential nets) at the paper's setting (grid entry 0), the
    residual student (--beyond) over its whole grid: ``methods.cell_spec`` of the registry with the simulated study's profile
    ``pkd_jax.experiment.protocols.SIM``."""
    # the cells' stored key of the bias set is "test" (kept, so that the stored cells match)
    shared = {"seed": ts.seed, "seeds": ts.seeds, "valid": ts.valid, "dense": ts.dense, "test": ts.bias_set,
              "grid": f"{ts.grid_per_joint} per joint x 2 directions", "noise": (ts.noise or sim.NoiseLevels())._asdict(),
              **({} if ts.arm == "ideal" else {"arm": ts.arm}), **({} if ts.arm_id is None else {"arm_id": ts.arm_id})}
    t_conf = {**shared, "low_bias": ts.low_bias}
    names = LEARNERS + (BEYOND if ts.beyond else ())
    specs = {n: cell_spec(learner(n), SIM, revolute=revolute, max_epochs=ts.max_epochs, beyond=False) for n in names}
    confs = {n: {**t_conf, "T_p": ts.T_p, "cfg": config_record(c), "hyper": hp,
                 **({"residual": True, "grid": grid} if learner(n).residual else {})}
             for n, (c, hp, grid) in specs.items()}
    return t_conf, specs, confs


def teacher_cell(data, key, ts: TrainSetup, psi=psi_mtm) -> dict:
    """The least-squares PTM (gravity basis ``psi``, eq. 20) on the dense set, perturbed to
    ``--low-bias`` % avg RRMSE on the bias set (``--bias-set``), and the simulated arm's safe
    torque limits."""
    _, _, dense, test = data
    theta_best = identify(dense.q, dense.u, dense.tau, psi=psi)
    th, scale, got = teacher_of_bias(theta_best, ts.low_bias / 100, test, jax.random.fold_in(key, 3), iters=30,
                                     psi=psi)
    lo, hi = safe_limits(dense)
    best = 100 * avg_rrmse(theta_best, test, psi)
    progress(f"teacher: LSQ PTM {best:.1f} %, perturbed (scale {scale:.4f}) to {100 * got:.1f} % avg RRMSE")
    return {"theta": theta_json(th), "theta_lsq": theta_json(theta_best), "scale": scale, "avg_rrmse": 100 * got,
            "best_lsq_avg_rrmse": best, "safe_lower": lo.tolist(), "safe_upper": hi.tolist()}


def train_members(name: str, spec, theta: PTMParams, data, key, ts: TrainSetup, arm, psi=psi_mtm):
    """All seeds of one learner in one vmapped call: (TrainResult of the chosen runs, timing,
    grid choice per seed or None). A residual student is trained over its lambda grid on tau - PTM
    (teacher samples: zero targets) and per seed the schedule best on validation is kept
    (docs/beyond.md); the bias set is not used."""
    cfg, hp, grid = spec
    trains, valids, _, _ = data
    keys = jnp.stack([jax.random.fold_in(jax.random.fold_in(key, 4), s) for s in range(ts.seeds)])
    sys_s, val_s = stack(trains), stack(valids)
    ptm = None
    if OBJECTIVES[cfg.objective].teacher:   # the objective fits teacher samples
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, ts.T_p, arm.limits, psi))(
            jnp.stack([jax.random.fold_in(jax.random.fold_in(key, 5), s) for s in range(ts.seeds)]))
    if len(grid) == 1:
        res, t = train_many(cfg, keys, hyper(**{**hp, **grid[0]}), sys_s, ptm, val_s, axes=(0, None, 0, 0, 0))
        return res, t, None
    _, verr, _, res, t = train_grid(cfg, hp, grid, keys, sys_s, val_s, {}, revolute_of(arm), ptm,
                                    residual_theta=theta if learner(name).residual else None, psi=psi)
    choice = choose_on_valid(verr)
    res = jax.tree.map(lambda x: x[np.arange(ts.seeds) * len(grid) + choice], res)
    return res, {**t, "grid_choice": choice.tolist()}, choice


def train_cell(name: str, spec, theta: PTMParams, data, key, ts: TrainSetup, arm, out: Path,
               psi=psi_mtm) -> dict:
    """Train one learner (:func:`train_members`) and export every member as a model file."""
    cfg, hp, grid = spec
    res, t, choice = train_members(name, spec, theta, data, key, ts, arm, psi)
    settings0, _ = default_settings(arm.n)
    files = []
    for s in range(ts.seeds):
        pick = lambda tree: jax.tree.map(lambda x: x[s], tree)
        extra = {} if choice is None else {"grid_entry": grid[int(choice[s])]}
        if learner(name).residual:
            extra["residual_of"] = "teacher PTM theta in OUT/cells (teacher), add PTM+- to the net's tau+-"
        f = export_model(out / "models" / f"{name}_seed{s}.npz", pick(res.params), pick(res.stats),
                         revolute_of(arm), arm.limits, settings0,
                         {"arm": "simulated MTM" if ts.arm_id is None else ts.arm_id, "method": name, "seed": s,
                          "cfg": cfg._asdict(), "hyper": hp,
                          **extra, "best_epoch": int(res.best_epoch[s]), "stop_epoch": int(res.stop_epoch[s])})
        files.append(str(f))
    progress(f"{name}: {describe_timing(t)}, epochs "
             f"{np.asarray(res.stop_epoch).tolist()}")
    return {"files": files, "side_files": side_files(out, files), "timing": t,
            "stop_epoch": np.asarray(res.stop_epoch).tolist(),
            "best_epoch": np.asarray(res.best_epoch).tolist()}


def train_all(store: CellStore, arm, key, ts: TrainSetup, out: Path, timing: dict,
              psi=psi_mtm, recompute: bool = False) -> tuple[dict, dict]:
    """The teacher (gravity basis ``psi``) and the trained members (cells ``teacher``,
    ``train_<learner>``), computed only where missing (the data are simulated only then).
    Returns (teacher cell, member cells)."""
    t_conf, specs, confs = cell_configs(ts, revolute_of(arm))

    @functools.cache
    def data():
        grid = grid_configurations(arm.limits, ts.grid_per_joint)
        progress(f"simulating the grid ({2 * len(grid)}), {ts.seeds} x {ts.valid} validation, {ts.dense} dense and "
                 f"{ts.bias_set} bias-set samples (two MJX calls)")
        t0 = time.time()
        d = make_data(arm, key, ts, grid)
        timing["data_s"] = time.time() - t0
        return d

    def compute(k):
        if k == "teacher":
            return teacher_cell(data(), key, ts, psi)
        n = k.removeprefix("train_")
        theta = theta_from(store.get("teacher", t_conf)["theta"])
        return train_cell(n, specs[n], theta, data(), key, ts, arm, out, psi)

    cells = [("teacher", t_conf)] + [(f"train_{n}", confs[n]) for n in specs]
    what = lambda k: ("teacher" if k == "teacher" else
                      f"{ts.seeds} seeds on the {2 * ts.grid_per_joint ** int(arm.n)}-point grid, one call")
    done = run_cells(store, cells, compute, what, recompute=recompute)
    return done["teacher"], {n: done[f"train_{n}"] for n in specs}
