"""Measurements of the training's cost (docs/performance.md): timing helpers, the training
modes of :func:`pkd_jax.experiment.runner.train_many` against a Python loop over ``jit(train)``
with how far their validation curves drift apart, the ground-truth gravity's throughput, and a
synthetic cell of the full simulated study's PKD shape with the parts of one member-epoch and
the evaluation of its members.

Times are wall seconds (or ms per member-epoch) on the machine at hand: compare ratios on one
machine, not absolute numbers across machines.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.core.losses import masked_loss
from pkd_jax.core.model import predict
from pkd_jax.core.nets import dual_both, dual_init, select
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.sampling import sample_q
from pkd_jax.core.train import TrainConfig, TrainResult, hyper, make_train
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.experiment.cost_model import PAPER_WIDTHS, matmul_flops, train_epoch_flops
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.results import predict_runs
from pkd_jax.experiment.runner import stack_hyper, train_many
from pkd_jax.teacher.mlse4pol import identify, sample_ptm


# ------------------------------------------------------------------ timing
def best_seconds(f: Callable, *args, repeat: int = 3) -> float:
    """The fastest of ``repeat`` calls ``f(*args)`` (seconds, each to ``block_until_ready``),
    after one untimed call that compiles and warms up."""
    jax.block_until_ready(f(*args))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def time_calls(f: Callable, args_list: Sequence[tuple], warmup: int) -> np.ndarray:
    """Seconds of each call ``f(*args)`` over ``args_list``, one ``perf_counter`` pair around
    each, after ``warmup`` untimed calls cycling through the same arguments."""
    k = len(args_list)
    for i in range(warmup):
        f(*args_list[i % k])
    out = np.empty(k)
    for i, a in enumerate(args_list):
        t0 = time.perf_counter()
        f(*a)
        out[i] = time.perf_counter() - t0
    return out


# ------------------------------------------------------------------ agreement of two modes
DIVERGENCE_TOL = 1e-3
"""The relative difference of a validation loss counted as the start of a drift."""


def divergence(curves: np.ndarray, ref: np.ndarray, tol: float = DIVERGENCE_TOL) -> dict:
    """How a mode's validation curves (members x epochs) drift from the reference's (the
    loop's): the largest relative difference at epochs 1, 10 and the last epoch both ran, and
    per member the first epoch (1-based) where it exceeds ``tol`` (None: never). Epochs where
    either curve is NaN (after its stop) are not compared. A difference that starts near
    float32 rounding and grows over the epochs is the summation order amplified by training
    (chaotic, not a bug); one that is large from epoch 1 would be a different computation."""
    n = min(curves.shape[1], ref.shape[1])
    both = np.isfinite(curves[:, :n]) & np.isfinite(ref[:, :n])
    rel = np.where(both, np.abs(curves[:, :n] - ref[:, :n]) / np.maximum(np.abs(ref[:, :n]), 1e-12), 0.0)
    last = int(np.max(np.where(both.any(0))[0])) if both.any() else 0
    first = [int(np.argmax(r > tol)) + 1 if (r > tol).any() else None for r in rel]
    return {"max_rel_epoch_1": float(rel[:, 0].max()), "max_rel_epoch_10": float(rel[:, min(9, n - 1)].max()),
            "max_rel_last": float(rel[:, last].max()), "first_epoch_over_1e-3": first}


def best_loss_rel_diff(curves: np.ndarray, ref_best: Sequence[float]) -> float:
    """The largest relative difference, over the members, between the best (lowest) validation
    loss of each member's curve in ``curves`` (members x epochs, NaN after the stop) and
    ``ref_best``, relative to the former. float32 sums in another
    order (batched vs single products) can move a near-tie of the validation loss, and so the
    stop epoch; the best losses show how far apart the trainings ended."""
    best = np.nanmin(np.asarray(curves, np.float64), axis=1)
    rel = np.abs(best - np.asarray(ref_best)) / np.maximum(np.abs(best), 1e-12)
    return float(rel.max())


# ------------------------------------------------------------------ the training modes
class StudyCell(NamedTuple):
    """The data of the benchmark's cells: the simulated data-efficiency study's
    (``studies.data_efficiency.make_study_sets`` and ``stack_runs``, with these sizes; the
    data key is ``jax.random.PRNGKey(seed)``, the arm's noise levels are added)."""

    seed: int = 0
    valid_frac: float = 0.2
    valid_min: int = 10
    dense: int = 5000       # noiseless rows the teacher is identified on
    test: int = 100         # test rows (the benchmark evaluates none)


STUDY_CELL = StudyCell()
RUN_KEY = 1
"""The members' training keys: ``jax.random.split(jax.random.PRNGKey(RUN_KEY), runs)``."""


def _member(tree, i):
    return None if tree is None else jax.tree.map(lambda x: x[i], tree)


def loop_training(cfg: TrainConfig, keys, hp, sys_runs: Samples, ptm: Samples | None, val_runs: Samples):
    """The members trained one at a time with ``jit(train)`` in a Python loop (one compilation:
    every member has the same padded shapes). Returns (stop epochs, best validation losses,
    validation curves as members x epochs float64, compile seconds, run seconds)."""
    one = jax.jit(make_train(cfg))
    t0 = time.perf_counter()
    compiled = one.lower(keys[0], hp, _member(sys_runs, 0), _member(ptm, 0), _member(val_runs, 0)).compile()
    t1 = time.perf_counter()
    stops, best, curves = [], [], []
    for i in range(int(keys.shape[0])):
        out = jax.block_until_ready(compiled(keys[i], hp, _member(sys_runs, i), _member(ptm, i), _member(val_runs, i)))
        stops.append(int(out.stop_epoch))
        best.append(float(np.nanmin(np.asarray(out.valid_curve))))
        curves.append(np.asarray(out.valid_curve, np.float64))
    return stops, best, np.stack(curves), t1 - t0, time.perf_counter() - t1


def training_modes(sys_runs: Samples, val_runs: Samples, dense: Samples, limits: JointLimits, *, sizes: Sequence[int],
                   method: str, max_epochs: int, teacher_samples: int, chunk: int, group) -> dict:
    """The same members (stacked ``sys_runs`` / ``val_runs``, run r = seed * len(sizes) + i)
    trained four ways: one vmapped call (``group=None``), the chunked call (stopped members
    dropped every ``chunk`` epochs), the grouped call (``group``: lock-step groups one after
    another) and a Python loop (:func:`loop_training`); the SIM protocol's settings of
    ``method`` with ``max_epochs``. PKD's teacher is identified on ``dense`` and each member
    draws ``teacher_samples`` of it within ``limits`` (eq. 20). Returns the times, their ratios,
    the stop epochs and the agreement of the modes (:func:`divergence` of the validation curves
    against the loop's)."""
    r = int(sys_runs.q.shape[0])
    keys = jax.random.split(jax.random.PRNGKey(RUN_KEY), r)
    cfg = SIM.cfg[method]._replace(max_epochs=max_epochs)
    hp = hyper(**SIM.hp[method])
    ptm = None
    if method == "pkd":
        theta = identify(dense.q, dense.u, dense.tau)
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, teacher_samples, limits))(keys)
    axes = (0, None, 0, 0, 0)
    res, tv = train_many(cfg, keys, hp, sys_runs, ptm, val_runs, axes=axes, group=None)
    res_c, tc = train_many(cfg, keys, hp, sys_runs, ptm, val_runs, axes=axes, chunk=chunk)
    res_g, tg = train_many(cfg, keys, hp, sys_runs, ptm, val_runs, axes=axes, group=group)
    stops, best_loop, curves_loop, loop_compile, loop_run = loop_training(cfg, keys, hp, sys_runs, ptm, val_runs)

    stop_vmap = np.asarray(res.stop_epoch)
    gap = {m: divergence(np.asarray(x.valid_curve, np.float64), curves_loop) for m, x in (("vmap", res), ("grouped", res_g))}
    return {"method": method, "runs": r, "T_s": list(sizes), "T_p": teacher_samples if ptm is not None else 0,
            "max_epochs": max_epochs,
            "vmap": {"compile_s": tv["compile_s"], "run_s": tv["run_s"]},
            "loop": {"compile_s": loop_compile, "run_s": loop_run},
            "chunked": {"compile_s": tc["compile_s"], "run_s": tc["run_s"], "chunk": chunk,
                        "batch_sizes": tc["batch_sizes"]},
            "grouped": {"compile_s": tg["compile_s"], "run_s": tg["run_s"], "group": tg.get("group"),
                        "requested": group},
            "ratio_loop_over_grouped_run": loop_run / tg["run_s"],
            "ratio_loop_over_grouped_total": (loop_compile + loop_run) / (tg["compile_s"] + tg["run_s"]),
            "ratio_chunked_run": tc["run_s"] / tv["run_s"],
            "ratio_chunked_total": (tc["compile_s"] + tc["run_s"]) / (tv["compile_s"] + tv["run_s"]),
            "chunked_same_stop_epochs": bool(np.array_equal(np.asarray(res_c.stop_epoch), stop_vmap)),
            "ratio_total": (loop_compile + loop_run) / (tv["compile_s"] + tv["run_s"]),
            "ratio_run": loop_run / tv["run_s"],
            "epochs_vmap_max": int(np.max(stop_vmap)), "epochs_loop_sum": int(np.sum(stops)),
            "same_stop_epochs": bool(np.array_equal(stop_vmap, np.asarray(stops))),
            "stop_epochs_vmap": stop_vmap.tolist(),
            "stop_epochs_loop": stops, "best_valid_loss_max_rel_diff": best_loss_rel_diff(res.valid_curve, best_loop),
            "grouped_same_stop_epochs_as_loop": bool(np.array_equal(np.asarray(res_g.stop_epoch), np.asarray(stops))),
            "valid_curve_vs_loop": gap}


# ------------------------------------------------------------------ ground-truth gravity
GRAVITY_KEY = 0
"""The configurations timed: ``sample_q(jax.random.PRNGKey(GRAVITY_KEY), batch, arm.limits)``."""


def gravity_throughput(arm: sim.SimArm, batches: Sequence[int], mujoco_configs: int) -> list[dict]:
    """Configurations per second of the ground-truth gravity per batch size: MJX
    (:func:`sim.gravity`), the pure-JAX DH gradient (:func:`sim.gravity_dh`, best of 3 after a
    compile) and plain MuJoCo on the CPU (:func:`sim.gravity_mujoco`, one pass over at most
    ``mujoco_configs`` of the configurations)."""
    rows = []
    for n in batches:
        q = sample_q(jax.random.PRNGKey(GRAVITY_KEY), n, arm.limits)
        t_mjx = best_seconds(lambda x: sim.gravity(arm, x), q)
        t_dh = best_seconds(sim.gravity_dh, q)
        n_cpu = min(n, mujoco_configs)
        t0 = time.perf_counter()
        sim.gravity_mujoco(arm, np.asarray(q[:n_cpu]))
        t_mj = time.perf_counter() - t0
        rows.append({"batch": n, "mjx_per_s": n / t_mjx, "dh_jax_per_s": n / t_dh,
                     "mujoco_cpu_per_s": n_cpu / t_mj, "mujoco_configs_timed": n_cpu})
    return rows


# ------------------------------------------------------------------ a synthetic cell
CELL_SIZES = (10, 50, 100, 500, 1000, 5000)
"""The T^s of the full simulated study, cycled over a synthetic cell's members."""
VALID_ROWS = 1000
"""The padded validation rows of a synthetic cell (the study's largest validation set)."""


def synthetic_samples(key, members: int, rows: int, real=None, dof: int = 6) -> Samples:
    """``members`` x ``rows`` synthetic samples: q uniform in [-1.5, 1.5], u random 0 / 1, a
    smooth torque with noise (only the shapes set the cost); ``real`` (per member) rows have
    mask 1, the rest 0 (padding), None: all rows."""
    k1, k2, k3 = jax.random.split(key, 3)
    q = jax.random.uniform(k1, (members, rows, dof), minval=-1.5, maxval=1.5)
    u = (jax.random.uniform(k2, (members, rows, dof)) > 0.5).astype(jnp.float32)
    tau = jnp.sin(q) @ jnp.ones((dof, dof)) * 0.1 + 0.01 * u + 0.001 * jax.random.normal(k3, (members, rows, dof))
    m = (jnp.ones((members, rows)) if real is None
         else (jnp.arange(rows)[None] < jnp.asarray(real)[:, None]).astype(jnp.float32))
    return Samples(q, u, tau, m)


class SyntheticCell(NamedTuple):
    """The arguments of ``train_many(cfg, *cell, axes=(0, 0, 0, 0, 0))``: one value per member."""

    keys: jax.Array
    hp: object
    sys: Samples
    ptm: Samples
    valid: Samples


def synthetic_cell(members: int, n_sys: int, n_p: int) -> SyntheticCell:
    """A PKD cell of the full study's shape: ``members`` members with T^s cycling through
    :data:`CELL_SIZES` (capped at ``n_sys``) on ``n_sys`` padded training rows, ``n_p`` teacher
    samples and :data:`VALID_ROWS` validation rows (of which max(2, T^s // 5) are real),
    learning rate 0.01."""
    t_s = np.tile(CELL_SIZES, members // len(CELL_SIZES) + 1)[:members]
    return SyntheticCell(jax.random.split(jax.random.PRNGKey(3), members), stack_hyper([hyper(lr=0.01)] * members),
                synthetic_samples(jax.random.PRNGKey(0), members, n_sys, np.minimum(t_s, n_sys)),
                synthetic_samples(jax.random.PRNGKey(1), members, n_p),
                synthetic_samples(jax.random.PRNGKey(2), members, VALID_ROWS,
                                  np.maximum(2, np.minimum(t_s, VALID_ROWS) // 5)))


ALONE_MEMBERS = 4
"""Members of the synthetic cell that one process trains in the test of two processes at once
(does a second core add throughput?)."""


def per_member_epoch(cell: SyntheticCell, epochs: int, *, group="auto", teacher_batch: int = 0) -> dict:
    """ms per member-epoch of ``train_many(group=group)`` on ``cell`` for exactly ``epochs``
    epochs of PKD (no early stop: every mode does the same member-epochs), with the compile
    and run seconds and the group size used."""
    cfg = TrainConfig(objective="pkd", max_epochs=epochs, patience=10 ** 6, teacher_batch=teacher_batch)
    _, t = train_many(cfg, *cell, axes=(0, 0, 0, 0, 0), group=group)
    n = int(cell.keys.shape[0])
    return {"ms_per_member_epoch": 1000 * t["run_s"] / (n * epochs), "compile_s": t["compile_s"],
            "run_s": t["run_s"], "group": t.get("group")}


def _best_ms(f, *args, repeat: int = 7) -> float:
    return 1000 * best_seconds(f, *args, repeat=repeat)


def epoch_parts(rows: int) -> dict:
    """ms of the pieces of one member-epoch on ``rows`` rows (one member of the paper's dual
    net, 6 joints, 12 inputs), each a separate jitted function (XLA's CPU runtime records no
    per-operation events): the forward pass of both nets, the loss (eq. 17), its value and
    gradient, each matrix product of the forward pass and a weight gradient's, with their
    GFLOP/s (:mod:`pkd_jax.experiment.cost_model`), and the GFLOP of one member-epoch."""
    w = PAPER_WIDTHS
    p = dual_init(jax.random.PRNGKey(0), w)
    x = jax.random.normal(jax.random.PRNGKey(1), (rows, w[0]))
    y = jax.random.normal(jax.random.PRNGKey(2), (rows, w[-1]))
    u = (jax.random.uniform(jax.random.PRNGKey(3), (rows, w[-1])) > 0.5).astype(jnp.float32)
    m = jnp.ones((rows,))

    def loss(p, x, y, u, m):
        return masked_loss("smooth_l1", select(u, *dual_both(p, x)), y, m)

    out = {"forward_both_nets": _best_ms(jax.jit(lambda p, x: dual_both(p, x)), p, x),
           "loss": _best_ms(jax.jit(loss), p, x, y, u, m),
           "value_and_grad": _best_ms(jax.jit(jax.value_and_grad(loss)), p, x, y, u, m)}
    dot = jax.jit(lambda a, b: a @ b)
    for k, n in dict.fromkeys(zip(w[:-1], w[1:])):     # each distinct layer shape once
        a = jax.random.normal(jax.random.PRNGKey(4), (rows, k))
        ms = _best_ms(dot, a, jnp.ones((k, n)))
        out[f"dot_{rows}x{k}x{n}"] = ms
        out[f"dot_{rows}x{k}x{n}_gflops"] = matmul_flops(rows, k, n) / ms / 1e6
    h = jax.random.normal(jax.random.PRNGKey(5), (rows, w[1]))
    ms = _best_ms(jax.jit(lambda a, b: a.T @ b), h, h)
    out[f"dot_weight_grad_{w[1]}x{w[1]}"] = ms
    out[f"dot_weight_grad_{w[1]}x{w[1]}_gflops"] = matmul_flops(w[1], rows, w[1]) / ms / 1e6
    out["gflop_per_member_epoch"] = train_epoch_flops(rows, w) / 1e9
    return out


EVAL_ROWS = 20000
"""The test rows of the full simulated study."""


def evaluation_times(members: int, rows: int = EVAL_ROWS) -> dict:
    """ms to predict ``rows`` test configurations with every member of a cell (random dual
    nets of the paper's widths), after compilation: ``results.predict_runs`` (members one
    after another on a CPU, ``jaxutil.map_members``) against the members vmapped, and the
    largest difference of their predictions (the same arithmetic per member: 0 or float
    noise)."""
    k = jax.random.split(jax.random.PRNGKey(7), members)
    params = jax.vmap(lambda kk: dual_init(kk, PAPER_WIDTHS))(k)
    d_in, d_out = PAPER_WIDTHS[0], PAPER_WIDTHS[-1]
    stats = Stats(jnp.zeros((members, d_in)), jnp.ones((members, d_in)), jnp.zeros((members, d_out)),
                  jnp.ones((members, d_out)))
    res = TrainResult(params, stats, None, None, None, None)
    q = jax.random.uniform(jax.random.PRNGKey(8), (rows, d_out), minval=-1.5, maxval=1.5)
    u = (q > 0).astype(jnp.float32)
    rev = (True,) * d_out
    vm = jax.jit(lambda p, s, q, u: jax.vmap(lambda pp, ss: predict(pp, ss, q, u, rev))(p, s))
    a, b = predict_runs(res, q, u, rev), vm(params, stats, q, u)
    return {"members": members, "rows": rows,
            "predict_runs_ms": _best_ms(lambda: predict_runs(res, q, u, rev), repeat=3),
            "vmapped_ms": _best_ms(vm, params, stats, q, u, repeat=3),
            "max_abs_difference": float(jnp.max(jnp.abs(a - b)))}
