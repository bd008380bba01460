"""Per-call latency of the deployable predictor for a 500 Hz loop: numpy vs jitted JAX.

    python sweeps/latency.py --out results/latency [--calls 20000] [--model FILE.npz]

One sample per call (q of shape (6,)), the paper's dual net (12-30-30-30-6, twice). Times
``NumpyModel.predict_both`` and ``NumpyModel.command`` (eq. 21-23, clamped) against
``jax.jit`` of :func:`pkd_jax.core.model.predict_both` and of the same plus the controller, each
call ending in ``block_until_ready`` (and, for JAX, the transfer back to numpy that a control
loop needs). Beside them, 10-member ensembles (random members): the residual ensemble's
``command``, and for the deployed PKD ensemble with its teacher (the file
``real_arm.export_selected`` writes for the ``ensemble`` row) its mean ``predict_both`` and
``NumpyModel.predict_with_spread`` (torque and spread at one (q, u)), also for the residual
ensemble whose teacher is its own base. Reports the median, 10th and 99th percentile in
microseconds over ``--calls`` timed calls after a warm-up; writes ``OUT/latency.json`` and prints a table. Without
``--model`` a randomly initialised net is exported first (latency does not depend on the
weights).
"""
from __future__ import annotations

import argparse
import platform
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

from pkd_jax.deploy import controller
from pkd_jax.deploy.export import load_model
from pkd_jax.deploy.latency import (
    call_inputs,
    jax_predictors,
    latency_rows,
    max_command_difference,
    random_ensembles,
    random_model_file,
)
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.machine import cpu_name
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import atomic_write_json


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--calls", type=int, default=20000, help="timed calls per predictor")
    ap.add_argument("--warmup", type=int, default=2000)
    ap.add_argument("--model", default=None, help="an exported .npz (default: a random net)")
    a = ap.parse_args(argv)
    if a.calls < 10 or a.warmup < 1:
        ap.error("--calls must be >= 10 and --warmup >= 1")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    settings, defaulted = controller.settings_from_dvrk(None)
    tmp = Path(tempfile.mkdtemp())
    path = random_model_file(tmp / "random.npz", settings) if a.model is None else Path(a.model)
    m = load_model(path)
    if m.members != 1 or m.ptm is not None:
        ap.error(f"--model {path}: an ensemble / residual file; the JAX comparison needs one member "
                 f"(ensembles are timed by the built-in residual-ensemble row)")
    jx = jax_predictors(m)
    ensembles = random_ensembles(tmp, m, settings)
    qs, dqs, us = call_inputs(m, a.calls)

    cpu = cpu_name()
    progress(f"timing {a.calls} single-sample calls per predictor on {cpu}, "
             f"JAX {jax.default_backend()}")
    rows = latency_rows(m, ensembles, jx, qs, dqs, us, a.warmup)
    diff = max_command_difference(m, jx["command"], qs, dqs)
    res = {"rows": rows, "numpy_vs_jax_max_abs_diff_Nm": diff, "model": str(path) if a.model else "random init",
           "device": str(jax.devices()[0]), "backend": jax.default_backend(),
           "machine": {"cpu": cpu, "processor": platform.processor(), "machine": platform.machine(),
                       "python": platform.python_version(),
                       "numpy": np.__version__, "jax": jax.__version__},
           "controller_defaulted": defaulted, "target_us": 50.0, "period_us": 1e6 * m.period}
    atomic_write_json(out / "latency.json", res)
    print(f"{'predictor (one sample)':<50} {'median us':>10} {'p10 us':>8} {'p99 us':>8}")
    for r in rows:
        print(f"{r['name']:<50} {r['median_us']:10.1f} {r['p10_us']:8.1f} {r['p99_us']:8.1f}")
    print(f"max |numpy - jax| command: {diff:.2e} N*m; target <= 50 us, control period {1e6 * m.period:.0f} us")
    return res


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
