"""Benchmark: one vmapped training call vs the chunked call (stopped members dropped every
``--chunk`` epochs) vs the grouped call (members in lock-step groups, ``--group``, the groups
one after another in one jitted call: the default on a CPU) vs the same trainings one at a time
in a Python loop, and the
throughput of the ground-truth gravity (MJX vs plain MuJoCo vs the pure-JAX DH gradient).

    python sweeps/benchmark.py --out results/bench [--seeds 3 --sizes 10 100 1000 --max-epochs 200]

All three modes train the same cells of the simulated data-efficiency study (same data, keys,
early stopping); the loop compiles once (all cells share padded shapes) and calls ``jit(train)``
per cell. Times are wall seconds on this machine, split into compile and run; quote the ratio,
not the absolute numbers (noisy machines). Writes ``OUT/benchmark.json`` and prints a table.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.core.sampling import sample_q
from pkd_jax.core.train import hyper, make_train
from pkd_jax.experiment.cli import parse_group, run_cli
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.runner import train_many
from pkd_jax.experiment.store import atomic_write_json, progress
from pkd_jax.studies.data_efficiency import make_study_sets, n_valid, stack_runs
from pkd_jax.teacher.mlse4pol import identify, sample_ptm


def _time(f, *args, repeat=3):
    jax.block_until_ready(f(*args))  # warm-up / compile
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def bench_training(a, arm, data):
    sizes, seeds = tuple(a.sizes), a.seeds
    sys_runs, val_runs = stack_runs(data.pools, data.valids, sizes, 0.2, 10)
    r = seeds * len(sizes)
    keys = jax.random.split(jax.random.PRNGKey(1), r)
    cfg = SIM.cfg[a.method]._replace(max_epochs=a.max_epochs)
    hp = hyper(**SIM.hp[a.method])
    theta = identify(data.dense.q, data.dense.u, data.dense.tau)
    ptm = None
    if a.method == "pkd":
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, a.teacher_samples, arm.limits))(keys)
    res, tv = train_many(cfg, keys, hp, sys_runs, ptm, val_runs, axes=(0, None, 0, 0, 0), group=None)
    res_c, tc = train_many(cfg, keys, hp, sys_runs, ptm, val_runs, axes=(0, None, 0, 0, 0), chunk=a.chunk)
    res_g, tg = train_many(cfg, keys, hp, sys_runs, ptm, val_runs, axes=(0, None, 0, 0, 0), group=a.group)

    one = jax.jit(make_train(cfg))
    at = lambda tree, i: None if tree is None else jax.tree.map(lambda x: x[i], tree)
    t0 = time.perf_counter()
    compiled = one.lower(keys[0], hp, at(sys_runs, 0), at(ptm, 0), at(val_runs, 0)).compile()
    t1 = time.perf_counter()
    stops, best_loop, curves_loop = [], [], []
    for i in range(r):
        out = jax.block_until_ready(compiled(keys[i], hp, at(sys_runs, i), at(ptm, i), at(val_runs, i)))
        stops.append(int(out.stop_epoch))
        best_loop.append(float(np.nanmin(np.asarray(out.valid_curve))))
        curves_loop.append(np.asarray(out.valid_curve, np.float64))
    t2 = time.perf_counter()
    same = bool(np.array_equal(np.asarray(res.stop_epoch), np.asarray(stops)))
    # float32 sums in another order (batched vs single products) can move a near-tie of the
    # validation loss, and so the stop epoch; the best validation losses show how far apart
    best_vmap = np.nanmin(np.asarray(res.valid_curve, np.float64), axis=1)
    rel = np.abs(best_vmap - np.asarray(best_loop)) / np.maximum(np.abs(best_vmap), 1e-12)
    curves_loop = np.stack(curves_loop)
    gap = {m: _divergence(np.asarray(x.valid_curve, np.float64), curves_loop) for m, x in (("vmap", res), ("grouped", res_g))}
    return {"method": a.method, "runs": r, "T_s": list(sizes), "T_p": a.teacher_samples if ptm is not None else 0,
            "max_epochs": a.max_epochs,
            "vmap": {"compile_s": tv["compile_s"], "run_s": tv["run_s"]},
            "loop": {"compile_s": t1 - t0, "run_s": t2 - t1},
            "chunked": {"compile_s": tc["compile_s"], "run_s": tc["run_s"], "chunk": a.chunk,
                        "batch_sizes": tc["batch_sizes"]},
            "grouped": {"compile_s": tg["compile_s"], "run_s": tg["run_s"], "group": tg.get("group"),
                        "requested": a.group},
            "ratio_loop_over_grouped_run": (t2 - t1) / tg["run_s"],
            "ratio_loop_over_grouped_total": (t2 - t0) / (tg["compile_s"] + tg["run_s"]),
            "ratio_chunked_run": tc["run_s"] / tv["run_s"],
            "ratio_chunked_total": (tc["compile_s"] + tc["run_s"]) / (tv["compile_s"] + tv["run_s"]),
            "chunked_same_stop_epochs": bool(np.array_equal(np.asarray(res_c.stop_epoch), np.asarray(res.stop_epoch))),
            "ratio_total": (t1 - t0 + t2 - t1) / (tv["compile_s"] + tv["run_s"]),
            "ratio_run": (t2 - t1) / tv["run_s"],
            "epochs_vmap_max": int(np.max(res.stop_epoch)), "epochs_loop_sum": int(np.sum(stops)),
            "same_stop_epochs": same, "stop_epochs_vmap": np.asarray(res.stop_epoch).tolist(),
            "stop_epochs_loop": stops, "best_valid_loss_max_rel_diff": float(rel.max()),
            "grouped_same_stop_epochs_as_loop": bool(np.array_equal(np.asarray(res_g.stop_epoch), np.asarray(stops))),
            "valid_curve_vs_loop": gap}


def _divergence(curves: np.ndarray, ref: np.ndarray, tol: float = 1e-3) -> dict:
    """How a mode's validation curves (members x epochs) drift from the loop's: the largest
    relative difference at epochs 1, 10 and the last epoch both ran, and per member the first
    epoch where it exceeds ``tol`` (None: never). A difference that starts near float32
    rounding and grows over the epochs is the summation order amplified by training (chaotic,
    not a bug); one that is large from epoch 1 would be a different computation."""
    n = min(curves.shape[1], ref.shape[1])
    both = np.isfinite(curves[:, :n]) & np.isfinite(ref[:, :n])
    rel = np.where(both, np.abs(curves[:, :n] - ref[:, :n]) / np.maximum(np.abs(ref[:, :n]), 1e-12), 0.0)
    last = int(np.max(np.where(both.any(0))[0])) if both.any() else 0
    first = [int(np.argmax(r > tol)) + 1 if (r > tol).any() else None for r in rel]
    return {"max_rel_epoch_1": float(rel[:, 0].max()), "max_rel_epoch_10": float(rel[:, min(9, n - 1)].max()),
            "max_rel_last": float(rel[:, last].max()), "first_epoch_over_1e-3": first}


def bench_gravity(a, arm):
    rows = []
    for n in a.batches:
        q = sample_q(jax.random.PRNGKey(0), n, arm.limits)
        t_mjx = _time(lambda x: sim.gravity(arm, x), q)
        t_dh = _time(sim.gravity_dh, q)
        n_cpu = min(n, a.mujoco_configs)
        t0 = time.perf_counter()
        sim.gravity_mujoco(arm, np.asarray(q[:n_cpu]))
        t_mj = time.perf_counter() - t0
        rows.append({"batch": n, "mjx_per_s": n / t_mjx, "dh_jax_per_s": n / t_dh,
                     "mujoco_cpu_per_s": n_cpu / t_mj, "mujoco_configs_timed": n_cpu})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--method", choices=("pkd", "lfs"), default="pkd")
    ap.add_argument("--teacher-samples", type=int, default=30000)
    ap.add_argument("--max-epochs", type=int, default=200)
    ap.add_argument("--batches", type=int, nargs="+", default=[1024, 30000])
    ap.add_argument("--mujoco-configs", type=int, default=5000, help="configurations timed with plain mujoco")
    ap.add_argument("--skip-training", action="store_true")
    ap.add_argument("--chunk", type=int, default=50, help="epochs between compactions in the chunked mode")
    ap.add_argument("--group", default="auto",
                    help="lock-step group size of the grouped mode: 'auto' (pkd_jax.experiment.runner.resolve_group) or a number")
    a = ap.parse_args(argv)
    a.group = parse_group(ap, a.group)
    arm = sim.load_arm()
    out = {"device": str(jax.devices()[0]), "backend": jax.default_backend()}
    progress("gravity throughput")
    out["gravity"] = bench_gravity(a, arm)
    if not a.skip_training:
        progress("simulating the study data")
        data = make_study_sets(arm, jax.random.PRNGKey(0), a.seeds, max(a.sizes),
                               n_valid(max(a.sizes), 0.2, 10), 5000, 100, sim.NoiseLevels())
        progress(f"training {a.seeds} seeds x {len(a.sizes)} sizes, vmapped and in a loop")
        out["training"] = bench_training(a, arm, data)
    atomic_write_json(Path(a.out) / "benchmark.json", out)

    print(f"device: {out['device']}")
    print(f"{'batch':>9} {'MJX cfg/s':>12} {'DH-JAX cfg/s':>13} {'mujoco cfg/s':>13}")
    for r in out["gravity"]:
        print(f"{r['batch']:>9} {r['mjx_per_s']:12.3g} {r['dh_jax_per_s']:13.3g} {r['mujoco_cpu_per_s']:13.3g}")
    if "training" in out:
        t = out["training"]
        print(f"training {t['method']}: {t['runs']} runs (T^s {t['T_s']}, T^p {t['T_p']}, <= {t['max_epochs']} epochs)")
        print(f"  {'mode':<6} {'compile s':>10} {'run s':>8} {'total s':>8}")
        for m in ("vmap", "chunked", "grouped", "loop"):
            c, r = t[m]["compile_s"], t[m]["run_s"]
            print(f"  {m:<7} {c:10.1f} {r:8.1f} {c + r:8.1f}")
        print(f"  chunked (every {t['chunked']['chunk']} epochs, batch sizes {t['chunked']['batch_sizes']}) / vmap: "
              f"total {t['ratio_chunked_total']:.2f}x, run {t['ratio_chunked_run']:.2f}x; "
              f"same stop epochs: {t['chunked_same_stop_epochs']}")
        print(f"  loop / grouped (groups of {t['grouped']['group'] or 'all'} members): total "
              f"{t['ratio_loop_over_grouped_total']:.2f}x, run {t['ratio_loop_over_grouped_run']:.2f}x")
        print(f"  loop / vmap: total {t['ratio_total']:.2f}x, run {t['ratio_run']:.2f}x; "
              f"epochs: vmap max {t['epochs_vmap_max']} x {t['runs']} members, loop sum {t['epochs_loop_sum']}; "
              f"same stop epochs: {t['same_stop_epochs']}; best validation loss max rel. diff "
              f"{t['best_valid_loss_max_rel_diff']:.1e}")
        for m, g in t["valid_curve_vs_loop"].items():
            print(f"  validation curve, {m} vs loop: max rel. diff at epoch 1 {g['max_rel_epoch_1']:.1e}, "
                  f"epoch 10 {g['max_rel_epoch_10']:.1e}, last {g['max_rel_last']:.1e}; first epoch over 1e-3 "
                  f"per member {g['first_epoch_over_1e-3']}")
    return out


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
