"""Helpers shared by the sweep scripts: padding and stacking data sets, one vmapped training
call with compile/run timing, evaluation, and a resumable store of finished cells."""
from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.metrics import rrmse
from pkd_jax.model import predict
from pkd_jax.train import Hyper, TrainConfig, check_samples, make_train, validate_hyper
from pkd_jax.types import Samples


def pad(s: Samples, n: int) -> Samples:
    """Pad a data set to ``n`` rows with mask 0 (rows copy row 0, so every value stays finite)."""
    m = int(s.q.shape[0])
    if n < m:
        raise ValueError(f"pad: cannot pad {m} rows down to {n}")
    idx = jnp.concatenate([jnp.arange(m), jnp.zeros((n - m,), jnp.int32)])
    mask = jnp.concatenate([s.mask, jnp.zeros((n - m,), s.mask.dtype)])
    return Samples(s.q[idx], s.u[idx], s.tau[idx], mask)


def stack(sets: Sequence[Samples]) -> Samples:
    """Stack data sets along a new leading axis (padding each to the largest first)."""
    n = max(int(s.q.shape[0]) for s in sets)
    return Samples(*(jnp.stack(a) for a in zip(*(pad(s, n) for s in sets))))


def take(s: Samples, n: int) -> Samples:
    """The first ``n`` rows; ValueError if the set has fewer."""
    if n > s.q.shape[0]:
        raise ValueError(f"asked for {n} rows of a set of {s.q.shape[0]}")
    return Samples(*(a[:n] for a in s))


def stack_hyper(hs: Sequence[Hyper]) -> Hyper:
    return Hyper(*(jnp.stack([jnp.asarray(v, jnp.float32) for v in vs]) for vs in zip(*hs)))


def train_many(cfg: TrainConfig, keys, hp: Hyper, sys: Samples, ptm: Samples | None, valid: Samples,
               axes=(0, None, None, None, None)):
    """One ``jit(vmap(train))`` call. ``axes`` are vmap in_axes for (key, hyper, sys, ptm, valid).

    Returns ``(TrainResult, timing)`` with timing = {"compile_s", "run_s", "runs"}.
    """
    dof = len(cfg.revolute)
    for name, s in (("sys", sys), ("ptm", ptm), ("valid", valid)):
        if s is not None and not (name == "ptm" and cfg.method == "lfs"):
            check_samples(s, dof, f"train_many: {name}")
    validate_hyper(cfg, hp)
    if cfg.method == "lfs":
        ptm, axes = None, axes[:3] + (None,) + axes[4:]
    f = jax.jit(jax.vmap(make_train(cfg), in_axes=axes))
    t0 = time.perf_counter()
    compiled = f.lower(keys, hp, sys, ptm, valid).compile()
    t1 = time.perf_counter()
    res = jax.block_until_ready(compiled(keys, hp, sys, ptm, valid))
    t2 = time.perf_counter()
    return res, {"compile_s": t1 - t0, "run_s": t2 - t1, "runs": int(keys.shape[0])}


def evaluate(res, test: Samples, revolute) -> np.ndarray:
    """RRMSE per member and joint, (R, n), of a vmapped TrainResult on one (unbatched) test set."""
    f = jax.jit(jax.vmap(lambda p, s: rrmse(predict(p, s, test.q, test.u, revolute), test.tau, test.mask)))
    return np.asarray(f(res.params, res.stats))


def summarise(err: np.ndarray) -> dict:
    """{per_joint_mean, per_joint_std, avg_mean, avg_std} over members (axis 0), in percent."""
    err = 100.0 * np.asarray(err, np.float64)
    avg = err.mean(-1)
    return {"per_joint_mean": err.mean(0).round(3).tolist(), "per_joint_std": err.std(0).round(3).tolist(),
            "avg_mean": round(float(avg.mean()), 3), "avg_std": round(float(avg.std()), 3)}


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write via a temporary file and rename, so a killed run never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: str | Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


class CellStore:
    """Finished cells of a sweep, one JSON file each under ``out/cells/``; resuming skips them.

    A cell's key names its configuration; if the stored configuration differs from the one
    asked for (other flags), the cell is recomputed rather than silently reused.
    """

    def __init__(self, out: str | Path):
        self.dir = Path(out) / "cells"
        self.dir.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        return self.dir / (key.replace("/", "_") + ".json")

    def get(self, key: str, config: dict | None = None):
        p = self._path(key)
        if not p.exists():
            return None
        d = json.loads(p.read_text())
        if config is not None and d.get("config") != json.loads(json.dumps(config)):
            return None
        return d

    def put(self, key: str, value: dict, config: dict | None = None) -> None:
        atomic_write_json(self._path(key), {"config": config, **value})


def progress(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)
