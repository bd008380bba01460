"""Helpers shared by the sweep scripts: padding and stacking data sets, one vmapped training
call with compile/run timing, evaluation, and a resumable store of finished cells."""
from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from pkd_jax.metrics import rrmse
from pkd_jax.model import predict
from pkd_jax.teacher import psi_mtm, ptm_predict, residual_samples
from pkd_jax.train import Hyper, TrainConfig, check_samples, hyper, make_stepper, make_train, validate_hyper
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


def _run_mesh(shard: bool | None):
    """A 1-D mesh ("runs") over all devices when sharding is asked for (None: if > 1 device)."""
    devices = jax.devices()
    if shard is None:
        shard = len(devices) > 1
    if not shard or len(devices) == 1:
        return None
    return Mesh(np.asarray(devices), ("runs",))


def _shard_args(mesh, args, axes, n_runs: int):
    """Pad the run axis to a multiple of the device count (repeating the last run) and place
    every mapped argument split over the mesh, every shared one replicated.

    Built with ``jax.make_array_from_callback`` from host copies, so the same code serves one
    host or several under ``jax.distributed`` (every process builds the same inputs)."""
    nd = mesh.devices.size
    n_pad = -(-n_runs // nd) * nd
    split, repl = NamedSharding(mesh, P("runs")), NamedSharding(mesh, P())

    def place(x, ax):
        if x is None:
            return None
        x = np.asarray(x)
        if ax is None:
            return jax.make_array_from_callback(x.shape, repl, lambda idx: x[idx])
        if n_pad > n_runs:
            x = np.concatenate([x, np.repeat(x[-1:], n_pad - n_runs, axis=0)])
        return jax.make_array_from_callback(x.shape, split, lambda idx: x[idx])

    return [jax.tree.map(lambda x, ax=ax: place(x, ax), a) if a is not None else None
            for a, ax in zip(args, axes)]


def _gather(tree, n_runs: int):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        tree = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[:n_runs]), tree)


def _buckets(n: int, levels: int = 6) -> list[int]:
    """Batch sizes a chunked call compiles for: n, n/2, n/4, ... (``levels`` of them)."""
    return sorted({max(1, -(-n // 2 ** i)) for i in range(levels)})


def _train_chunked(cfg: TrainConfig, args, axes, chunk: int):
    """:func:`train_many` with compaction: every ``chunk`` epochs, members that stopped leave
    the batch (their state is kept), so the cost follows the sum of the members' epochs, not
    their count times the slowest one's. The running members are padded to the next of
    :func:`_buckets` (repeating one of them), so at most six batch sizes are compiled."""
    st = make_stepper(cfg)
    n_runs = int(args[0].shape[0])
    t_comp, t_run = 0.0, 0.0
    t0 = time.perf_counter()
    start = jax.jit(jax.vmap(st.start, in_axes=axes)).lower(*args).compile()
    t_comp += time.perf_counter() - t0
    t0 = time.perf_counter()
    state = jax.block_until_ready(start(*args))
    t_run += time.perf_counter() - t0
    adv_axes = (0,) + tuple(axes[1:]) + (None,)
    adv = jax.jit(jax.vmap(st.advance, in_axes=adv_axes))
    running = jax.jit(jax.vmap(st.running))
    compiled = {}
    sizes = _buckets(n_runs)
    active = np.flatnonzero(np.asarray(running(state)))
    until, chunks, computed = 0, 0, 0
    while active.size:
        until += int(chunk)
        size = next(b for b in sizes if b >= active.size)
        idx = np.concatenate([active, np.full(size - active.size, active[0])])
        sub = [jax.tree.map(lambda x: x[idx], a) if (a is not None and ax == 0) else a
               for a, ax in zip([state] + list(args[1:]), adv_axes)]
        until_a = jnp.int32(until)
        if size not in compiled:
            t0 = time.perf_counter()
            compiled[size] = adv.lower(*sub, until_a).compile()
            t_comp += time.perf_counter() - t0
        t0 = time.perf_counter()
        new = jax.block_until_ready(compiled[size](*sub, until_a))
        t_run += time.perf_counter() - t0
        state = jax.tree.map(lambda x, y: x.at[active].set(y[:active.size]), state, new)
        active = active[np.asarray(running(new))[:active.size]]
        chunks += 1
        computed += size * min(int(chunk), cfg.max_epochs - (until - int(chunk)))
        if until % (10 * int(chunk)) == 0 or not active.size:
            progress(f"  epoch {until}: {active.size} of {n_runs} members still training "
                     f"({t_run:.0f} s run, {t_comp:.0f} s compile)")
    res = st.finish(state)
    until_max = int(np.max(np.asarray(res.stop_epoch)))   # what one lock-step call would have run
    return res, {"compile_s": t_comp, "run_s": t_run, "runs": n_runs, "devices": 1, "chunk": int(chunk),
                 "chunks": chunks, "batch_sizes": sorted(compiled),
                 "member_epochs_at_most": computed,            # batch size x chunk length, summed
                 "member_epochs_one_call": n_runs * until_max,  # runs x the slowest run's epochs
                 "member_epochs_useful": int(np.sum(np.asarray(res.stop_epoch)))}


def train_many(cfg: TrainConfig, keys, hp: Hyper, sys: Samples, ptm: Samples | None, valid: Samples,
               axes=(0, None, None, None, None), shard: bool | None = None, chunk: int | None = None):
    """One ``jit(vmap(train))`` call. ``axes`` are vmap in_axes for (key, hyper, sys, ptm, valid).

    ``chunk``: instead of one call, advance all members ``chunk`` epochs at a time and drop the
    members that stopped between the chunks (:func:`_train_chunked`; one device). Same
    trainings, same result up to float32 summation order; worth it when stop epochs differ
    a lot and the batch is compute-bound (the CPU). None (default): one call.

    ``shard``: split the runs over all local devices (a ``jax.sharding.Mesh`` with one axis,
    "runs"; the run count is padded to a multiple of the device count and the padding dropped
    from the result, so the result equals the one-device call). None (default): shard when
    there is more than one device. The training code does not change: vmap over the leading
    axis is embarrassingly parallel and XLA partitions it.

    Returns ``(TrainResult, timing)`` with timing = {"compile_s", "run_s", "runs", "devices"}.
    """
    dof = len(cfg.revolute)
    for name, s in (("sys", sys), ("ptm", ptm), ("valid", valid)):
        if s is not None and not (name == "ptm" and cfg.method == "lfs"):
            check_samples(s, dof, f"train_many: {name}")
    validate_hyper(cfg, hp)
    if cfg.method == "lfs":
        ptm, axes = None, axes[:3] + (None,) + axes[4:]
    n_runs = int(keys.shape[0])
    args = [keys, hp, sys, ptm, valid]
    if chunk is not None:
        if int(chunk) < 1:
            raise ValueError(f"train_many: chunk must be >= 1 epochs (or None), got {chunk}")
        if _run_mesh(shard) is not None:
            raise ValueError("train_many: chunk (compaction) runs on one device; pass shard=False or chunk=None")
        return _train_chunked(cfg, args, axes, int(chunk))
    mesh = _run_mesh(shard)
    if mesh is not None:
        args = _shard_args(mesh, args, axes, n_runs)
    f = jax.jit(jax.vmap(make_train(cfg), in_axes=axes))
    t0 = time.perf_counter()
    compiled = f.lower(*args).compile()
    t1 = time.perf_counter()
    res = jax.block_until_ready(compiled(*args))
    t2 = time.perf_counter()
    if mesh is not None:
        res = _gather(res, n_runs)
    return res, {"compile_s": t1 - t0, "run_s": t2 - t1, "runs": n_runs,
                 "devices": 1 if mesh is None else int(mesh.devices.size)}


def evaluate(res, test: Samples, revolute) -> np.ndarray:
    """RRMSE per member and joint, (R, n), of a vmapped TrainResult on one (unbatched) test set."""
    f = jax.jit(jax.vmap(lambda p, s: rrmse(predict(p, s, test.q, test.u, revolute), test.tau, test.mask)))
    return np.asarray(f(res.params, res.stats))


def predict_runs(res, q, u, revolute, offset=None) -> jnp.ndarray:
    """(R, N, n) predictions of every member of a vmapped TrainResult at one (q, u) set.
    ``offset`` (N, n), e.g. the teacher's prediction of a residual learner, is added."""
    f = jax.jit(jax.vmap(lambda p, s: predict(p, s, q, u, revolute)))
    pred = f(res.params, res.stats)
    return pred if offset is None else pred + offset


def valid_rrmse_runs(res, valid: Samples, revolute, offset=None) -> np.ndarray:
    """(R,) avg RRMSE of each member on its own (stacked, masked) validation set, in N*m
    space, so members trained with different teacher sets / statistics compare fairly.
    ``offset`` (R, N, n) is added to the predictions (residual learners)."""
    f = jax.jit(jax.vmap(lambda p, s, v: predict(p, s, v.q, v.u, revolute)))
    pred = f(res.params, res.stats, valid)
    if offset is not None:
        pred = pred + offset
    return np.asarray(jax.vmap(lambda a, v: rrmse(a, v.tau, v.mask).mean())(pred, valid))


def choose_on_valid(valid_err: np.ndarray) -> np.ndarray:
    """Index of the lowest validation error along the last axis (the grid of settings)."""
    return np.argmin(np.asarray(valid_err), axis=-1)


def ensemble_rrmse(pred: np.ndarray, target, mask=None) -> np.ndarray:
    """(n,) RRMSE of the mean prediction over members (axis 0): one predictor from many seeds."""
    return np.asarray(rrmse(jnp.mean(jnp.asarray(pred), axis=0), target, mask))


def train_grid(cfg: TrainConfig, hp0: dict, grid: Sequence[dict], keys, sys: Samples, valid: Samples,
               tests: dict, revolute, ptm: Samples | None = None, residual_theta=None, psi=psi_mtm,
               chunk: int | None = None):
    """Train every member of a group (leading axis R0 of keys, sys, valid, ptm) with every
    setting of ``grid`` (dicts of Hyper fields over ``hp0``) in ONE vmapped call.

    A grid entry may also hold ``"T_p"``: that run uses only the first T_p of the member's
    teacher samples (the others get mask 0, also in the normalisation statistics), so T^p is
    chosen on validation like lambda (:func:`with_teacher_sizes`).

    Run r = member * len(grid) + g; the settings of a member share its data, teacher samples
    and initialisation. ``residual_theta``: train a residual student tau_hat = PTM + net on
    targets minus the teacher (its teacher samples become zero targets); ``psi`` is that
    teacher's potential basis (default the MTM's). Give a residual student
    ``cfg.stop_after_ramp=True`` and ``cfg.zero_output_layer=True``, as
    :data:`pkd_jax.simstudy.RESIDUAL` does: with lambda near 1 its validation loss first gets
    worse, so without the wait early stopping ends many runs at their initial nets.
    ``chunk``: compaction every ``chunk`` epochs (:func:`train_many`).
    ``tests`` maps names to test sets. Returns (err, verr, pred, TrainResult, timing): per test
    name err[name] (R0, G, n) RRMSE and pred[name] (R0, G, N, n) predictions; verr (R0, G) the
    avg validation RRMSE in N*m.
    """
    n_g = len(grid)
    r0 = int(keys.shape[0])
    rep = lambda tree: None if tree is None else jax.tree.map(lambda x: jnp.repeat(x, n_g, axis=0), tree)  # noqa: E731
    sys_r, val_r, ptm_r, keys_r = rep(sys), rep(valid), rep(ptm), rep(keys)
    hp = stack_hyper([hyper(**{**hp0, **{k: v for k, v in g.items() if k != "T_p"}}) for _ in range(r0) for g in grid])
    if any("T_p" in g for g in grid):
        if ptm_r is None:
            raise ValueError("train_grid: a grid entry sets T_p but there are no teacher samples (ptm=None)")
        n_p = int(ptm_r.q.shape[1])
        tps = [int(g.get("T_p", n_p)) for g in grid]
        if min(tps) < 1 or max(tps) > n_p:
            raise ValueError(f"train_grid: grid T_p values {tps} must be in [1, {n_p}] (the teacher samples given)")
        keep = jnp.asarray(np.tile(np.asarray(tps), r0))[:, None] > jnp.arange(n_p)[None, :]
        ptm_r = ptm_r._replace(mask=ptm_r.mask * keep.astype(ptm_r.mask.dtype))
    off_val = None
    val_true = val_r
    if residual_theta is not None:
        sys_r, val_r = residual_samples(residual_theta, sys_r, psi), residual_samples(residual_theta, val_r, psi)
        ptm_r = None if ptm_r is None else residual_samples(residual_theta, ptm_r, psi)
        off_val = ptm_predict(residual_theta, val_true.q, val_true.u, psi)
    res, t = train_many(cfg, keys_r, hp, sys_r, ptm_r, val_r, axes=(0, 0, 0, 0, 0), chunk=chunk)
    err, pred = {}, {}
    for name, test in tests.items():
        off = None if residual_theta is None else ptm_predict(residual_theta, test.q, test.u, psi)
        p = predict_runs(res, test.q, test.u, revolute, off)
        err[name] = np.asarray(jax.vmap(lambda x: rrmse(x, test.tau, test.mask))(p)).reshape(r0, n_g, -1)
        pred[name] = np.asarray(p).reshape(r0, n_g, *p.shape[1:])
    verr = valid_rrmse_runs(res, val_true, revolute, off_val).reshape(r0, n_g)
    return err, verr, pred, res, t


def add_run_options(ap, chunk_default: int | None = 50) -> None:
    """``--chunk`` and ``--choose-tp`` of the study scripts (checked by :func:`check_run_options`)."""
    ap.add_argument("--chunk", type=int, default=chunk_default,
                    help="drop stopped members from the vmapped batch every CHUNK epochs (0: one call; "
                         f"default {chunk_default if chunk_default is not None else '50, with --quick 0'})")
    ap.add_argument("--choose-tp", type=int, nargs="+", default=(), metavar="T_P",
                    help="with --beyond: also these T^p (<= --teacher-samples) for every schedule, chosen on validation")


def check_run_options(ap, a) -> None:
    """``ap.error`` naming a bad ``--chunk`` / ``--choose-tp`` (needs ``a.beyond``, ``a.teacher_samples``)."""
    if a.choose_tp and not a.beyond:
        ap.error("--choose-tp needs --beyond")
    if a.choose_tp and not all(1 <= t <= a.teacher_samples for t in a.choose_tp):
        ap.error(f"--choose-tp values must be in [1, --teacher-samples = {a.teacher_samples}], got {list(a.choose_tp)}")
    if a.chunk < 0:
        ap.error(f"--chunk must be >= 0 epochs (0: one call), got {a.chunk}")


def with_teacher_sizes(grid: Sequence[dict], t_p: Sequence[int], full: int) -> list[dict]:
    """The grid crossed with teacher sample counts: ``grid`` itself (all ``full`` teacher
    samples; entry 0 stays the baseline), then every entry again for each T^p in ``t_p`` other
    than ``full`` (``{**entry, "T_p": n}``, see :func:`train_grid`)."""
    extra = sorted({int(n) for n in t_p} - {int(full)})
    if extra and (extra[0] < 1 or extra[-1] > full):
        raise ValueError(f"with_teacher_sizes: T^p values {extra} must be in [1, {full}] (the teacher samples drawn)")
    return list(grid) + [{**g, "T_p": n} for n in extra for g in grid]


def grid_rows(err: np.ndarray, verr: np.ndarray, pred: np.ndarray, test: Samples) -> dict:
    """Rows of one group of seeds (axis 0) trained over a grid (axis 1): "base" (grid entry 0),
    "val" (the entry with the lowest validation error, per seed; the test set is never used to
    choose), "base_ens" / "val_ens" (the mean prediction of the seeds as one predictor), and
    the chosen entries."""
    pick = choose_on_valid(verr)
    seeds = np.arange(err.shape[0])
    return {"base": summarise(err[:, 0]), "val": summarise(err[seeds, pick]),
            "base_ens": summarise(ensemble_rrmse(pred[:, 0], test.tau, test.mask)[None]),
            "val_ens": summarise(ensemble_rrmse(pred[seeds, pick], test.tau, test.mask)[None]),
            "choice": pick.tolist()}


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


def atomic_write_csv(path: str | Path, rows) -> None:
    """Rows (a header first) as CSV, written atomically like :func:`atomic_write_text`."""
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    atomic_write_text(path, buf.getvalue())


def write_table(out: str | Path, lines) -> str:
    """Join, save as ``out/table.txt`` (atomically) and print a sweep's summary table."""
    text = "\n".join(lines)
    atomic_write_text(Path(out) / "table.txt", text + "\n")
    print(text)
    return text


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
