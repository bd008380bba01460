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
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms.mtm import MTM_LIMITS
from pkd_jax.core.encoding import encoded_dim
from pkd_jax.core.model import predict_both
from pkd_jax.core.nets import dual_init
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.sampling import sample_q
from pkd_jax.deploy import controller
from pkd_jax.deploy.export import export_ensemble, export_model, load_model
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.store import atomic_write_json, progress
from pkd_jax.teacher.mlse4pol import PTMParams

REV = (True,) * 6


def _time_calls(f, args_list, warmup: int) -> np.ndarray:
    """Seconds per call, one perf_counter pair around each call."""
    k = len(args_list)
    for i in range(warmup):
        f(*args_list[i % k])
    out = np.empty(k)
    for i, a in enumerate(args_list):
        t0 = time.perf_counter()
        f(*a)
        out[i] = time.perf_counter() - t0
    return out


def _row(name: str, t: np.ndarray) -> dict:
    us = 1e6 * t
    return {"name": name, "median_us": float(np.median(us)), "p10_us": float(np.percentile(us, 10)),
            "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean()), "calls": int(t.size)}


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
    if a.model is None:
        k1, k2 = jax.random.split(jax.random.PRNGKey(0))
        params = dual_init(k1, (encoded_dim(REV), 30, 30, 30, 6))
        stats = Stats(jnp.zeros(12), jnp.ones(12), 0.1 * jax.random.normal(k2, (6,)), jnp.full((6,), 0.1))
        tmp = Path(tempfile.mkdtemp()) / "random.npz"
        path = export_model(tmp, params, stats, REV, MTM_LIMITS, settings, {"note": "random init, latency only"})
    else:
        path = Path(a.model)
    m = load_model(path)
    if m.members != 1 or m.ptm is not None:
        ap.error(f"--model {path}: an ensemble / residual file; the JAX comparison needs one member "
                 f"(ensembles are timed by the built-in residual-ensemble row)")
    params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), m.params)
    stats = Stats(*(jnp.asarray(x, jnp.float32) for x in m.stats))
    rev = tuple(bool(r) for r in m.revolute)
    s = m.settings

    rng = np.random.default_rng(0)
    qs = np.asarray(sample_q(jax.random.PRNGKey(1), min(a.calls, 4096), m.limits), np.float64)
    qs = qs[rng.integers(0, len(qs), a.calls)]
    dqs = rng.normal(size=qs.shape) * np.asarray(s.dq_sat)

    jit_pred = jax.jit(lambda q: predict_both(params, stats, q, rev))
    jit_cmd = jax.jit(lambda q, dq: controller.command(*predict_both(params, stats, q, rev), dq, s))

    def jax_pred(q):
        tp, tn = jit_pred(q)
        return np.asarray(tp), np.asarray(tn)   # the loop needs host values

    def jax_cmd(q, dq):
        return np.asarray(jit_cmd(q, dq))

    def jax_pred_device(q):
        return jax.block_until_ready(jit_pred(q))

    # the best learner of docs/beyond.md as one file: 10 residual members on a PTM (random values)
    ks = jax.random.split(jax.random.PRNGKey(2), 10)
    members = [dual_init(k, (encoded_dim(REV), 30, 30, 30, 6)) for k in ks]
    ens_params = jax.tree.map(lambda *x: jnp.stack(x), *members)
    ens_stats = jax.tree.map(lambda x: jnp.broadcast_to(x, (10,) + x.shape), stats)
    theta = PTMParams(0.05 * jax.random.normal(ks[0], (10,)), 0.02 * jax.random.normal(ks[1], (6, 5)),
                      0.02 * jax.random.normal(ks[2], (6, 5)))
    me = load_model(export_ensemble(Path(tempfile.mkdtemp()) / "ens.npz", ens_params, ens_stats, REV, MTM_LIMITS,
                                    settings, {"note": "random residual-ensemble, latency only"}, base=theta))
    # the spread: the PKD ensemble with its teacher (the exported ``ensemble`` row), and the
    # residual ensemble whose teacher is its base
    mt = load_model(export_ensemble(Path(tempfile.mkdtemp()) / "ens_t.npz", ens_params, ens_stats, REV, MTM_LIMITS,
                                    settings, {"note": "random PKD ensemble with its teacher, latency only"},
                                    teacher=theta))
    mr = load_model(export_ensemble(Path(tempfile.mkdtemp()) / "res_t.npz", ens_params, ens_stats, REV, MTM_LIMITS,
                                    settings, {"note": "random residual-ensemble, teacher = base, latency only"},
                                    base=theta, teacher=theta))
    us = rng.integers(0, 2, qs.shape).astype(np.float64)

    progress(f"timing {a.calls} single-sample calls per predictor on {platform.processor() or platform.machine()}, "
             f"JAX {jax.default_backend()}")
    rows = [
        _row("numpy predict_both", _time_calls(m.predict_both, [(q,) for q in qs], a.warmup)),
        _row("numpy command (eq. 21-23)", _time_calls(m.command, list(zip(qs, dqs)), a.warmup)),
        _row("jax.jit predict_both -> numpy", _time_calls(jax_pred, [(q,) for q in qs], a.warmup)),
        _row("jax.jit predict_both (device)", _time_calls(jax_pred_device, [(q,) for q in qs], a.warmup)),
        _row("jax.jit command -> numpy", _time_calls(jax_cmd, list(zip(qs, dqs)), a.warmup)),
        _row("numpy residual-ensemble (10) command", _time_calls(me.command, list(zip(qs, dqs)), a.warmup)),
        _row("numpy ensemble (10) + teacher predict_both", _time_calls(mt.predict_both, [(q,) for q in qs], a.warmup)),
        _row("numpy ensemble (10) + teacher predict_with_spread",
             _time_calls(mt.predict_with_spread, list(zip(qs, us)), a.warmup)),
        _row("numpy residual-ensemble (10) predict_with_spread",
             _time_calls(mr.predict_with_spread, list(zip(qs, us)), a.warmup)),
    ]
    # agreement of the two on the timed inputs (sanity)
    diff = max(float(np.max(np.abs(m.command(q, dq) - jax_cmd(q, dq)))) for q, dq in zip(qs[:200], dqs[:200]))
    res = {"rows": rows, "numpy_vs_jax_max_abs_diff_Nm": diff, "model": str(path) if a.model else "random init",
           "device": str(jax.devices()[0]), "backend": jax.default_backend(),
           "machine": {"processor": platform.processor(), "machine": platform.machine(), "python": platform.python_version(),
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
