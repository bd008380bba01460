"""Where the time of one full-study PKD cell goes (docs/performance.md).

    python sweeps/profile_cell.py --out results/profile [--epochs 20 --members 60]

A cell of the shape of the full default simulated study's PKD cells (members = 10 seeds x 6
T^s, D_sys padded to 5000 rows, T^p = 30000 teacher samples, 1000 validation rows; synthetic
values: only the shapes set the cost) is trained for a fixed number of epochs (no early stop),
so every mode does the same member-epochs:

- per member-epoch: the vmapped call (all members in lock-step), members in groups of 1 and 2
  (``train_many(group=...)``), and teacher minibatches (``--teacher-batch``) in groups of 1;
- the parts of one member-epoch, timed alone (one member, 35000 rows): the forward pass of both
  nets, the loss's value and gradient, and each matrix product of the forward pass;
- the same training in two processes at once (does the second core add throughput?);
- the evaluation of every member on a 20000-row test set (``results.predict_runs``, members one
  after another on a CPU, against the members vmapped); ``--eval-only`` measures just that.

XLA's CPU runtime records no per-operation events in ``jax.profiler`` traces (jax 0.10), so
the parts are timed as separate jitted functions. Writes ``OUT/profile.json`` and prints a table.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.losses import masked_loss
from pkd_jax.core.nets import dual_both, dual_init, select
from pkd_jax.core.train import TrainConfig, hyper
from pkd_jax.core.types import Samples
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.runner import stack_hyper, train_many
from pkd_jax.experiment.store import atomic_write_json, progress, provenance

SIZES = (10, 50, 100, 500, 1000, 5000)


def _samples(key, r, n, real=None, dof=6):
    k1, k2, k3 = jax.random.split(key, 3)
    q = jax.random.uniform(k1, (r, n, dof), minval=-1.5, maxval=1.5)
    u = (jax.random.uniform(k2, (r, n, dof)) > 0.5).astype(jnp.float32)
    tau = jnp.sin(q) @ jnp.ones((dof, dof)) * 0.1 + 0.01 * u + 0.001 * jax.random.normal(k3, (r, n, dof))
    m = jnp.ones((r, n)) if real is None else (jnp.arange(n)[None] < jnp.asarray(real)[:, None]).astype(jnp.float32)
    return Samples(q, u, tau, m)


def cell(members: int, n_sys: int, n_p: int):
    t_s = np.tile(SIZES, members // len(SIZES) + 1)[:members]
    return (jax.random.split(jax.random.PRNGKey(3), members), stack_hyper([hyper(lr=0.01)] * members),
            _samples(jax.random.PRNGKey(0), members, n_sys, np.minimum(t_s, n_sys)),
            _samples(jax.random.PRNGKey(1), members, n_p),
            _samples(jax.random.PRNGKey(2), members, 1000, np.maximum(2, np.minimum(t_s, 1000) // 5)))


def per_member_epoch(args, epochs: int, **kw) -> dict:
    """ms per member-epoch of ``train_many(**kw)`` for ``epochs`` epochs (no early stop)."""
    cfg = TrainConfig(method="pkd", max_epochs=epochs, patience=10 ** 6, teacher_batch=kw.pop("teacher_batch", 0))
    _, t = train_many(cfg, *args, axes=(0, 0, 0, 0, 0), **kw)
    n = int(args[0].shape[0])
    return {"ms_per_member_epoch": 1000 * t["run_s"] / (n * epochs), "compile_s": t["compile_s"],
            "run_s": t["run_s"], "group": t.get("group")}


def _best(f, *a, repeat=7):
    jax.block_until_ready(f(*a))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        best = min(best, time.perf_counter() - t0)
    return 1000 * best


def parts(rows: int) -> dict:
    """ms of the pieces of one member-epoch on ``rows`` rows (one member, 6 joints, 12 inputs)."""
    p = dual_init(jax.random.PRNGKey(0), (12, 30, 30, 30, 6))
    x = jax.random.normal(jax.random.PRNGKey(1), (rows, 12))
    y = jax.random.normal(jax.random.PRNGKey(2), (rows, 6))
    u = (jax.random.uniform(jax.random.PRNGKey(3), (rows, 6)) > 0.5).astype(jnp.float32)
    m = jnp.ones((rows,))

    def loss(p, x, y, u, m):
        return masked_loss("smooth_l1", select(u, *dual_both(p, x)), y, m)

    out = {"forward_both_nets": _best(jax.jit(lambda p, x: dual_both(p, x)), p, x),
           "loss": _best(jax.jit(loss), p, x, y, u, m),
           "value_and_grad": _best(jax.jit(jax.value_and_grad(loss)), p, x, y, u, m)}
    dot = jax.jit(lambda a, b: a @ b)
    for k, n in ((12, 30), (30, 30), (30, 6)):
        a = jax.random.normal(jax.random.PRNGKey(4), (rows, k))
        ms = _best(dot, a, jnp.ones((k, n)))
        out[f"dot_{rows}x{k}x{n}"] = ms
        out[f"dot_{rows}x{k}x{n}_gflops"] = 2 * rows * k * n / ms / 1e6
    h = jax.random.normal(jax.random.PRNGKey(5), (rows, 30))
    ms = _best(jax.jit(lambda a, b: a.T @ b), h, h)
    out["dot_weight_grad_30x30"], out["dot_weight_grad_30x30_gflops"] = ms, 2 * rows * 900 / ms / 1e6
    # forward + backward of both nets: 2 x (12*30 + 30*30 + 30*30 + 30*6) multiply-adds per row,
    # three times (forward, weight gradients, input gradients but those of the first layer)
    fl = 2 * rows * 2 * (12 * 30 + 900 + 900 + 180) * 3 - 2 * rows * 2 * 12 * 30
    out["gflop_per_member_epoch"] = fl / 1e9
    return out


def evaluation(members: int, rows: int = 20000) -> dict:
    """ms to predict ``rows`` test configurations with every member of a cell (the study's test
    set), after compilation: ``results.predict_runs`` (members one after another on a CPU,
    ``jaxutil.map_members``) against the members vmapped (the former way), same numbers."""
    from pkd_jax.core.model import predict
    from pkd_jax.core.normalisation import Stats
    from pkd_jax.core.train import TrainResult
    from pkd_jax.experiment.results import predict_runs
    k = jax.random.split(jax.random.PRNGKey(7), members)
    params = jax.vmap(lambda kk: dual_init(kk, (12, 30, 30, 30, 6)))(k)
    stats = Stats(jnp.zeros((members, 12)), jnp.ones((members, 12)), jnp.zeros((members, 6)), jnp.ones((members, 6)))
    res = TrainResult(params, stats, None, None, None, None)
    q = jax.random.uniform(jax.random.PRNGKey(8), (rows, 6), minval=-1.5, maxval=1.5)
    u = (q > 0).astype(jnp.float32)
    rev = (True,) * 6
    vm = jax.jit(lambda p, s, q, u: jax.vmap(lambda pp, ss: predict(pp, ss, q, u, rev))(p, s))
    a, b = predict_runs(res, q, u, rev), vm(params, stats, q, u)
    return {"members": members, "rows": rows, "predict_runs_ms": _best(lambda: predict_runs(res, q, u, rev), repeat=3),
            "vmapped_ms": _best(vm, params, stats, q, u, repeat=3),
            "max_abs_difference": float(jnp.max(jnp.abs(a - b)))}


def two_processes(argv_one: list[str]) -> list[float]:
    """ms per member-epoch of two ``--single`` runs of this script started together."""
    cmd = [sys.executable, __file__, *argv_one]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    return [json.loads(p.communicate()[0].strip().splitlines()[-1])["ms_per_member_epoch"] for p in procs]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--members", type=int, default=60)
    ap.add_argument("--sys-rows", type=int, default=5000)
    ap.add_argument("--teacher-samples", type=int, default=30000)
    ap.add_argument("--teacher-batch", type=int, nargs="*", default=[4096])
    ap.add_argument("--eval-only", action="store_true",
                    help="only the evaluation of the members on a 20000-row test set (predict_runs vs vmap)")
    ap.add_argument("--single", action="store_true", help=argparse.SUPPRESS)   # one group=1 timing, as JSON
    a = ap.parse_args(argv)
    if a.epochs < 1 or a.members < 2:
        ap.error("--epochs must be >= 1 and --members >= 2")
    if a.single:
        print(json.dumps(per_member_epoch(cell(4, a.sys_rows, a.teacher_samples), a.epochs, group=1)))
        return {}
    if not a.out:
        ap.error("--out is required")
    out = {"provenance": provenance(argv), "members": a.members, "epochs": a.epochs, "sys_rows": a.sys_rows,
           "teacher_samples": a.teacher_samples, "modes": {}}
    progress("evaluation of the members on the test set")
    out["evaluation"] = ev = evaluation(a.members)
    line = (f"evaluation, {ev['members']} members x {ev['rows']} rows: predict_runs {ev['predict_runs_ms']:.1f} ms, "
            f"vmapped {ev['vmapped_ms']:.1f} ms (largest difference {ev['max_abs_difference']:.2g})")
    if a.eval_only:
        atomic_write_json(Path(a.out) / "profile.json", out)
        print(line)
        return out
    args = cell(a.members, a.sys_rows, a.teacher_samples)
    for name, kw in [("vmap (all in lock-step)", dict(group=None)), ("groups of 1", dict(group=1)),
                     ("groups of 2", dict(group=2))] + [
                    (f"groups of 1, teacher batch {n}", dict(group=1, teacher_batch=n)) for n in a.teacher_batch]:
        progress(f"training: {name}")
        out["modes"][name] = per_member_epoch(args, a.epochs, **kw)
    progress("parts of one member-epoch")
    out["parts_ms"] = parts(a.sys_rows + a.teacher_samples)
    progress("two processes at once")
    one = ["--single", "--epochs", str(a.epochs), "--sys-rows", str(a.sys_rows), "--teacher-samples", str(a.teacher_samples)]
    out["alone_ms_per_member_epoch"] = per_member_epoch(cell(4, a.sys_rows, a.teacher_samples), a.epochs, group=1)[
        "ms_per_member_epoch"]
    out["two_processes_ms_per_member_epoch"] = two_processes(one)
    atomic_write_json(Path(a.out) / "profile.json", out)

    print(f"device: {out['provenance']['device']}; {a.members} members x {a.epochs} epochs, "
          f"{a.sys_rows} + {a.teacher_samples} rows")
    print(f"{'mode':<34} {'ms/member-epoch':>16} {'compile s':>10}")
    for name, r in out["modes"].items():
        print(f"{name:<34} {r['ms_per_member_epoch']:16.2f} {r['compile_s']:10.1f}")
    p = out["parts_ms"]
    print(f"one member, {a.sys_rows + a.teacher_samples} rows ({p['gflop_per_member_epoch']:.2f} GFLOP per epoch):")
    for k, v in p.items():
        if k != "gflop_per_member_epoch" and not k.endswith("gflops"):
            extra = f"  ({p[k + '_gflops']:.0f} GFLOP/s)" if k + "_gflops" in p else ""
            print(f"  {k:<28} {v:8.2f} ms{extra}")
    print(line)
    print(f"one process alone: {out['alone_ms_per_member_epoch']:.2f} ms/member-epoch; two at once: "
          + ", ".join(f"{v:.2f}" for v in out["two_processes_ms_per_member_epoch"]))
    return out


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
