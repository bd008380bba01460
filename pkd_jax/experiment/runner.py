"""The training runner: padding and stacking data sets, and ONE vmapped (optionally chunked
or sharded) training call with compile / run timing (:func:`train_many`)."""
from __future__ import annotations

import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from pkd_jax.core.jaxutil import compile_and_run
from pkd_jax.core.samples import pad, repeat, stack, take  # noqa: F401  (the runner's data helpers)
from pkd_jax.core.train import (
    OBJECTIVES,
    Hyper,
    TrainConfig,
    check_samples,
    make_stepper,
    make_train,
    validate_config,
    validate_hyper,
)
from pkd_jax.core.types import Samples, row_mask
from pkd_jax.experiment.progress import progress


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


GROUP_ROWS = 15000
"""``group="auto"`` on a CPU: about this many training rows (D_sys + D_PTM, padded) per
lock-step group. Measured (docs/performance.md, ``sweeps/benchmark.py``): on the 2-core CPU
one member of 35000 rows per group trains fastest (a batched product of many members is
slower per member than one member's plain product, and every member then stops on its own),
while members of a few thousand rows gain from being vmapped in twos to fives."""


def auto_group(rows: int) -> int:
    """``group="auto"`` on a CPU: members per lock-step group for members of ``rows`` rows."""
    return max(1, GROUP_ROWS // max(int(rows), 1))


def resolve_group(group, n_runs: int, rows: int, chunk=None, mesh=None) -> int | None:
    """The lock-step group size of :func:`train_many`: None = all members in one vmapped call.

    ``group``: "auto" (a CPU: ``max(1, GROUP_ROWS // rows)`` members per group, all of them
    when that is at least ``n_runs``; other backends, a chunked call or a mesh: all), None, or
    an int >= 1."""
    if group == "auto":
        if chunk is not None or mesh is not None or jax.default_backend() != "cpu":
            return None
        b = auto_group(rows)
        return None if b >= n_runs else b
    if group is None:
        return None
    if isinstance(group, str) or int(group) < 1:
        raise ValueError(f"train_many: group must be 'auto', None or an int >= 1, got {group!r}")
    if chunk is not None or mesh is not None:
        raise ValueError("train_many: group (members in sequence) works with one device and no chunk; "
                         "pass group=None to chunk or shard")
    return None if int(group) >= n_runs else int(group)


def row_buckets(n_sys: np.ndarray, other_rows: int, max_buckets: int = 3, tol: float = 0.05,
                min_saved: int = 30000) -> list[np.ndarray]:
    """Members grouped by their real D_sys rows, so that each group is padded only to its own
    largest T^s (not the cell's): start with one bucket per distinct row count, then merge the
    neighbours whose merge costs least (extra padded rows, relative to the bucket's rows incl.
    ``other_rows`` = the teacher samples) until at most ``max_buckets`` remain and every further
    merge would cost >= ``tol`` and >= ``min_saved`` member-rows per epoch. Returns index arrays,
    smallest rows first. Each bucket is one more compiled training loop (about 3 s on the 2-core
    CPU, the time of some 6e6 row-epochs there), hence the small ``max_buckets`` and ``min_saved``."""
    n_sys = np.asarray(n_sys, np.int64)
    sizes = sorted(set(n_sys.tolist()))
    buckets = [[v] for v in sizes]
    count = {v: int((n_sys == v).sum()) for v in sizes}

    def cost(i):   # merging bucket i into i + 1: its members padded to the next bucket's rows
        lo, hi = buckets[i], buckets[i + 1]
        n = sum(count[v] for v in lo)
        return n * (max(hi) - max(lo)) / max(1, sum(count[v] for v in lo + hi) * (max(hi) + other_rows))

    def saved(i):
        return sum(count[v] for v in buckets[i]) * (max(buckets[i + 1]) - max(buckets[i]))

    while len(buckets) > 1:
        costs = [cost(i) for i in range(len(buckets) - 1)]
        i = int(np.argmin(costs))
        small = [j for j in range(len(costs)) if saved(j) < min_saved]
        if small:
            i = small[0]
        elif len(buckets) <= max_buckets and costs[i] >= tol:
            break
        buckets[i:i + 2] = [buckets[i] + buckets[i + 1]]
    return [np.flatnonzero(np.isin(n_sys, b)) for b in buckets]


KEY, HYPER, SYS, PTM, VALID = range(5)
"""Positions of the arguments of ``train(key, hyper, sys, ptm, valid)`` in :func:`train_many`'s
``args`` and ``axes``."""


def _rows_used(s: Samples) -> np.ndarray:
    """Per member of a stacked set: 1 + the index of its last row with mask 1."""
    m = np.asarray(row_mask(np.asarray(s.mask), np.ndim(s.q))) > 0
    return np.where(m.any(-1), m.shape[-1] - np.argmax(m[..., ::-1], axis=-1), 1)


def _train_grouped(cfg: TrainConfig, args, axes, group: int, auto: bool = False):
    """:func:`train_many` with the members in lock-step groups of ``group``, the groups one
    after another inside ONE jitted call (``jax.lax.map(..., batch_size=group)``): a group
    runs until its slowest member stops, so with ``group=1`` every member trains exactly its own
    epochs. With a per-member D_sys, members are first split by their real D_sys
    rows (:func:`row_buckets`) and each bucket's D_sys and validation sets are cut to the bucket's
    last real row: padding rows (mask 0) change nothing but cost time. ``auto``: each bucket's
    group size follows its own rows (``GROUP_ROWS``). A bucket's member count is padded to a
    multiple of its group by repeating its last member (dropped from the result), so each
    bucket compiles one training loop. Same trainings as the vmapped call, up to float32
    summation order."""
    train = make_train(cfg)
    n_runs = int(args[KEY].shape[0])
    mapped = [i for i, (a, ax) in enumerate(zip(args, axes)) if a is not None and ax == 0]
    other = int(args[PTM].q.shape[-2]) if args[PTM] is not None else 0
    buckets = [np.arange(n_runs)]
    if axes[SYS] == 0:
        buckets = row_buckets(_rows_used(args[SYS]), other)
    plan = []                                  # per bucket: member indices (padded), group, rows kept
    for b in buckets:
        cut = {i: int(_rows_used(args[i])[b].max()) for i in (SYS, VALID) if args[i] is not None and axes[i] == 0}
        rows = cut.get(SYS, int(args[SYS].q.shape[-2])) + other
        g = auto_group(rows) if auto else int(group)
        g = min(g, len(b))
        if auto:                                         # as many groups, as even as possible
            g = -(-len(b) // -(-len(b) // g))
        idx = np.concatenate([b, np.repeat(b[-1:], -len(b) % g)])
        plan.append((b, idx, g, cut))

    def run(*xs):
        outs = []
        for b, idx, g, cut in plan:
            part = {i: jax.tree.map(lambda x: x[idx], xs[i]) for i in mapped}
            for i, n in cut.items():
                part[i] = jax.tree.map(lambda x, n=n: x[:, :n], part[i])

            def one(z):
                full = list(xs)
                for i, zi in zip(mapped, z):
                    full[i] = zi
                return train(*full)
            res = jax.lax.map(one, tuple(part[i] for i in mapped), batch_size=None if g == 1 else g)
            outs.append(jax.tree.map(lambda x, n=len(b): x[:n], res))
        order = np.argsort(np.concatenate(buckets))
        return jax.tree.map(lambda *o: jnp.concatenate(o)[order], *outs)

    res, t_comp, t_run = compile_and_run(jax.jit(run), *args)
    stops = np.asarray(res.stop_epoch)
    at_most = 0
    for b, idx, g, _ in plan:
        sb = stops[idx]
        at_most += sum(g * sb[i:i + g].max() for i in range(0, len(sb), g))
    return res, {"compile_s": t_comp, "run_s": t_run, "runs": n_runs, "devices": 1,
                 "group": max(g for _, _, g, _ in plan),
                 "row_buckets": [{"members": int(len(b)), "group": int(g),
                                  **{("sys_rows" if i == SYS else "valid_rows"): n for i, n in c.items()}}
                                 for b, _, g, c in plan],
                 "member_epochs_at_most": int(at_most),
                 "member_epochs_one_call": int(n_runs * stops.max()), "member_epochs_useful": int(stops.sum())}


def describe_timing(t: dict) -> str:
    """One line of how :func:`train_many` executed a call, from its timing dict: compile and run
    seconds, then the plan: the row buckets (members x D_sys rows, lock-step group), the chunked
    call's batch sizes, or the devices of a sharded call; and the member-epochs run / useful."""
    s = f"compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s"
    if t.get("row_buckets"):
        s += "; " + ", ".join(f"{b['members']} members x {b.get('sys_rows', '?')} rows in groups of {b['group']}"
                              for b in t["row_buckets"])
    elif "chunks" in t:
        s += f"; {t['chunks']} chunks, batch sizes {t.get('batch_sizes')}"
    elif t.get("devices", 1) > 1:
        s += f"; sharded over {t['devices']} devices"
    if "member_epochs_useful" in t and "member_epochs_at_most" in t:
        s += f"; member-epochs {t['member_epochs_at_most']} run, {t['member_epochs_useful']} useful"
    return s


def train_many(cfg: TrainConfig, keys, hp: Hyper, sys: Samples, ptm: Samples | None, valid: Samples,
               axes=(0, None, None, None, None), shard: bool | None = None, chunk: int | None = None,
               group="auto"):
    """One ``jit(vmap(train))`` call. ``axes`` are vmap in_axes for (key, hyper, sys, ptm, valid).

    ``group``: members trained in lock-step (:func:`resolve_group`): "auto" (default) picks
    groups of about ``GROUP_ROWS`` training rows on a CPU, one group of all members (the plain
    vmapped call) elsewhere; an int: groups of that many members, run one after another in the
    same jitted call (:func:`_train_grouped`); None: one vmapped call. A change of execution,
    not of the trainings (same results up to float32 summation order).

    ``chunk``: instead of one call, advance all members ``chunk`` epochs at a time and drop the
    members that stopped between the chunks (:func:`_train_chunked`; one device). Same
    trainings, same result up to float32 summation order; worth it when stop epochs differ
    a lot and the batch is compute-bound (the CPU). None (default): one call.

    ``shard``: split the runs over all local devices (a ``jax.sharding.Mesh`` with one axis,
    "runs"; the run count is padded to a multiple of the device count and the padding dropped
    from the result, so the result equals the one-device call). None (default): shard when
    there is more than one device. The training code does not change: vmap over the leading
    axis is embarrassingly parallel and XLA partitions it.

    Returns ``(TrainResult, timing)`` with timing = {"compile_s", "run_s", "runs", "devices"}
    (plus the member-epoch counts and "group" or "chunk" where those modes ran).
    """
    validate_config(cfg)
    dof = len(cfg.revolute)
    teacher = OBJECTIVES[cfg.objective].teacher
    for name, s in (("sys", sys), ("ptm", ptm), ("valid", valid)):
        if s is not None and not (name == "ptm" and not teacher):
            check_samples(s, dof, f"train_many: {name}")
    validate_hyper(cfg, hp)
    if not teacher:
        ptm, axes = None, axes[:3] + (None,) + axes[4:]
    n_runs = int(keys.shape[0])
    args = [keys, hp, sys, ptm, valid]
    rows = sum(int(s.q.shape[-2]) for s in (sys, ptm) if s is not None)
    g = resolve_group(group, n_runs, rows, chunk, _run_mesh(shard))
    if g is not None:
        return _train_grouped(cfg, args, axes, g, auto=group == "auto")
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
    res, t_comp, t_run = compile_and_run(f, *args)
    if mesh is not None:
        res = _gather(res, n_runs)
    return res, {"compile_s": t_comp, "run_s": t_run, "runs": n_runs,
                 "devices": 1 if mesh is None else int(mesh.devices.size)}
