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
from pathlib import Path

import jax

from pkd_jax.arms import sim
from pkd_jax.experiment.benchmark import STUDY_CELL, gravity_throughput, training_modes
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import check_group
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import atomic_write_json
from pkd_jax.studies.data_efficiency import make_study_sets, n_valid, stack_runs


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
    a.group = check_group(a.group)
    arm = sim.load_arm()
    out = {"device": str(jax.devices()[0]), "backend": jax.default_backend()}
    progress("gravity throughput")
    out["gravity"] = gravity_throughput(arm, a.batches, a.mujoco_configs)
    if not a.skip_training:
        progress("simulating the study data")
        c, sizes = STUDY_CELL, tuple(a.sizes)
        data = make_study_sets(arm, jax.random.PRNGKey(c.seed), a.seeds, max(sizes),
                               n_valid(max(sizes), c.valid_frac, c.valid_min), c.dense, c.test, sim.NoiseLevels())
        sys_runs, val_runs = stack_runs(data.pools, data.valids, sizes, c.valid_frac, c.valid_min)
        progress(f"training {a.seeds} seeds x {len(sizes)} sizes, vmapped and in a loop")
        out["training"] = training_modes(sys_runs, val_runs, data.dense, arm.limits, sizes=sizes, method=a.method,
                                         max_epochs=a.max_epochs, teacher_samples=a.teacher_samples, chunk=a.chunk,
                                         group=a.group)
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
