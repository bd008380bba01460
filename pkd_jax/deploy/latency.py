"""Per-call latency of the deployable predictor for a 500 Hz loop: the numpy predictor
(:class:`pkd_jax.deploy.numpy_model.NumpyModel`) against ``jax.jit`` of the same model, one
sample (q of shape (6,)) per call, and of 10-member ensembles (random members; latency does
not depend on the weights).

The timed calls are ``predict_both`` and ``command`` (eq. 21-23, clamped) of one dual net,
the same in JAX (each ending in the transfer back to numpy a control loop needs, or in
``block_until_ready`` on the device), the residual ensemble's ``command``, and the mean
``predict_both`` and ``predict_with_spread`` of the PKD ensemble with its teacher and of the
residual ensemble whose teacher is its base.
"""
from __future__ import annotations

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
from pkd_jax.deploy.export import export_ensemble, export_model
from pkd_jax.deploy.numpy_model import NumpyModel, load_model
from pkd_jax.deploy.settings import GCSettings
from pkd_jax.experiment.benchmark import time_calls
from pkd_jax.teacher.mlse4pol import PTMParams

REV = (True,) * 6
"""The MTM's joints, all revolute."""
HIDDEN = (30, 30, 30)
"""The paper's hidden layers (the dual net 12-30-30-30-6, twice)."""
ENSEMBLE_MEMBERS = 10
COMPARED_CALLS = 200
"""Timed inputs on which numpy's and JAX's commands are compared."""


def _widths() -> tuple:
    return (encoded_dim(REV), *HIDDEN, len(REV))


def random_model_file(path: str | Path, settings: GCSettings) -> Path:
    """A randomly initialised single dual net (key 0) exported to ``path`` with the MTM's
    limits and ``settings``; output statistics of a plausible torque scale (0.1 N*m)."""
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    params = dual_init(k1, _widths())
    d_in, d_out = encoded_dim(REV), len(REV)
    stats = Stats(jnp.zeros(d_in), jnp.ones(d_in), 0.1 * jax.random.normal(k2, (d_out,)), jnp.full((d_out,), 0.1))
    return export_model(path, params, stats, REV, MTM_LIMITS, settings, {"note": "random init, latency only"})


def _jax_net(m: NumpyModel) -> tuple:
    """(params, stats, revolute) of ``m``'s single dual net as float32 JAX arrays."""
    if m.members != 1 or m.ptm is not None:
        raise ValueError("the JAX comparison needs a model file of one member without a PTM")
    params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), m.params)
    stats = Stats(*(jnp.asarray(x, jnp.float32) for x in m.stats))
    return params, stats, tuple(bool(r) for r in m.revolute)


def random_ensembles(folder: str | Path, m: NumpyModel, settings: GCSettings) -> dict[str, NumpyModel]:
    """Three exported ensembles of :data:`ENSEMBLE_MEMBERS` random members (key 2), every member
    with the normalisation statistics of ``m`` (a single dual net), over one random PTM (eq.
    20), with ``settings``, written to ``folder`` and loaded: "residual"
    (the members correct the PTM, the best learner of docs/beyond.md), "with_teacher" (the PKD
    ensemble with its teacher, ``real_arm.export_selected``'s ``ensemble`` row) and
    "residual_with_teacher" (the residual ensemble whose teacher is its base)."""
    folder = Path(folder)
    stats = _jax_net(m)[1]
    ks = jax.random.split(jax.random.PRNGKey(2), ENSEMBLE_MEMBERS)
    members = [dual_init(k, _widths()) for k in ks]
    params = jax.tree.map(lambda *x: jnp.stack(x), *members)
    st = jax.tree.map(lambda x: jnp.broadcast_to(x, (ENSEMBLE_MEMBERS,) + x.shape), stats)
    theta = PTMParams(0.05 * jax.random.normal(ks[0], (10,)), 0.02 * jax.random.normal(ks[1], (6, 5)),
                      0.02 * jax.random.normal(ks[2], (6, 5)))

    def one(name, note, **kw):
        return load_model(export_ensemble(folder / name, params, st, REV, MTM_LIMITS, settings, {"note": note}, **kw))

    return {"residual": one("ens.npz", "random residual-ensemble, latency only", base=theta),
            "with_teacher": one("ens_t.npz", "random PKD ensemble with its teacher, latency only", teacher=theta),
            "residual_with_teacher": one("res_t.npz", "random residual-ensemble, teacher = base, latency only",
                                         base=theta, teacher=theta)}


def jax_predictors(m: NumpyModel) -> dict:
    """``jax.jit`` of ``m``'s single dual net (float32): "predict_both" and "command" (eq.
    21-23 with ``m``'s settings) returning numpy arrays (host values, as the control loop
    needs), and "predict_both_device" ending in ``block_until_ready``."""
    params, stats, rev = _jax_net(m)
    s = m.settings
    jit_pred = jax.jit(lambda q: predict_both(params, stats, q, rev))
    jit_cmd = jax.jit(lambda q, dq: controller.command(*predict_both(params, stats, q, rev), dq, s))

    def pred(q):
        tp, tn = jit_pred(q)
        return np.asarray(tp), np.asarray(tn)

    return {"predict_both": pred, "predict_both_device": lambda q: jax.block_until_ready(jit_pred(q)),
            "command": lambda q, dq: np.asarray(jit_cmd(q, dq))}


def call_inputs(m: NumpyModel, calls: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``calls`` single-sample inputs (q, dq, u): q drawn from up to 4096 configurations within
    ``m``'s limits (key 1), dq normal scaled by the settings' ``dq_sat``, u random 0 / 1
    (``numpy.random.default_rng(0)``)."""
    rng = np.random.default_rng(0)
    qs = np.asarray(sample_q(jax.random.PRNGKey(1), min(calls, 4096), m.limits), np.float64)
    qs = qs[rng.integers(0, len(qs), calls)]
    dqs = rng.normal(size=qs.shape) * np.asarray(m.settings.dq_sat)
    us = rng.integers(0, 2, qs.shape).astype(np.float64)
    return qs, dqs, us


def call_stats(name: str, seconds: np.ndarray) -> dict:
    """Median, 10th and 99th percentile and mean of per-call times, in microseconds."""
    us = 1e6 * np.asarray(seconds)
    return {"name": name, "median_us": float(np.median(us)), "p10_us": float(np.percentile(us, 10)),
            "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean()), "calls": int(us.size)}


def latency_rows(m: NumpyModel, ensembles: dict[str, NumpyModel], jx: dict, qs, dqs, us, warmup: int) -> list[dict]:
    """:func:`call_stats` of every timed predictor over the inputs, after ``warmup`` calls each
    (``ensembles`` from :func:`random_ensembles`, ``jx`` from :func:`jax_predictors`)."""
    q1 = [(q,) for q in qs]
    qdq = list(zip(qs, dqs))
    qu = list(zip(qs, us))
    me, mt, mr = ensembles["residual"], ensembles["with_teacher"], ensembles["residual_with_teacher"]
    timed = [("numpy predict_both", m.predict_both, q1), ("numpy command (eq. 21-23)", m.command, qdq),
             ("jax.jit predict_both -> numpy", jx["predict_both"], q1),
             ("jax.jit predict_both (device)", jx["predict_both_device"], q1),
             ("jax.jit command -> numpy", jx["command"], qdq),
             (f"numpy residual-ensemble ({me.members}) command", me.command, qdq),
             (f"numpy ensemble ({mt.members}) + teacher predict_both", mt.predict_both, q1),
             (f"numpy ensemble ({mt.members}) + teacher predict_with_spread", mt.predict_with_spread, qu),
             (f"numpy residual-ensemble ({mr.members}) predict_with_spread", mr.predict_with_spread, qu)]
    return [call_stats(name, time_calls(f, args, warmup)) for name, f, args in timed]


def max_command_difference(m: NumpyModel, jax_command, qs, dqs, n: int = COMPARED_CALLS) -> float:
    """The largest |numpy - JAX| command (N*m) over the first ``n`` inputs (float64 numpy
    against float32 JAX: float32 noise)."""
    return max(float(np.max(np.abs(m.command(q, dq) - jax_command(q, dq)))) for q, dq in zip(qs[:n], dqs[:n]))
