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
from pathlib import Path

from pkd_jax.experiment.benchmark import (
    ALONE_MEMBERS,
    epoch_parts,
    evaluation_times,
    per_member_epoch,
    synthetic_cell,
)
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import atomic_write_json, provenance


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
        print(json.dumps(per_member_epoch(synthetic_cell(ALONE_MEMBERS, a.sys_rows, a.teacher_samples), a.epochs, group=1)))
        return {}
    if not a.out:
        ap.error("--out is required")
    out = {"provenance": provenance(argv), "members": a.members, "epochs": a.epochs, "sys_rows": a.sys_rows,
           "teacher_samples": a.teacher_samples, "modes": {}}
    progress("evaluation of the members on the test set")
    out["evaluation"] = ev = evaluation_times(a.members)
    line = (f"evaluation, {ev['members']} members x {ev['rows']} rows: predict_runs {ev['predict_runs_ms']:.1f} ms, "
            f"vmapped {ev['vmapped_ms']:.1f} ms (largest difference {ev['max_abs_difference']:.2g})")
    if a.eval_only:
        atomic_write_json(Path(a.out) / "profile.json", out)
        print(line)
        return out
    cell = synthetic_cell(a.members, a.sys_rows, a.teacher_samples)
    for name, kw in [("vmap (all in lock-step)", dict(group=None)), ("groups of 1", dict(group=1)),
                     ("groups of 2", dict(group=2))] + [
                    (f"groups of 1, teacher batch {n}", dict(group=1, teacher_batch=n)) for n in a.teacher_batch]:
        progress(f"training: {name}")
        out["modes"][name] = per_member_epoch(cell, a.epochs, **kw)
    progress("parts of one member-epoch")
    out["parts_ms"] = epoch_parts(a.sys_rows + a.teacher_samples)
    progress("two processes at once")
    one = ["--single", "--epochs", str(a.epochs), "--sys-rows", str(a.sys_rows), "--teacher-samples", str(a.teacher_samples)]
    alone = synthetic_cell(ALONE_MEMBERS, a.sys_rows, a.teacher_samples)
    out["alone_ms_per_member_epoch"] = per_member_epoch(alone, a.epochs, group=1)["ms_per_member_epoch"]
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
