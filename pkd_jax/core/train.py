"""``make_train(config)`` -> a pure ``train(key, hyper, sys, ptm, valid)`` (paper Sec. III).

``TrainConfig`` holds the static choices that fix shapes, loop bounds and code paths;
``Hyper`` holds traced numbers (learning rate, weight decay, lambda schedule), so a grid of
them vmaps like seeds. One call of ``jax.jit(jax.vmap(train))`` trains many seeds x training
set sizes (padded, with masks) x hyper-parameters.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.encoding import encode
from pkd_jax.core.losses import LOSSES, MIXES, lam_schedule, masked_loss, pkd_mix
from pkd_jax.core.model import ARCHITECTURES
from pkd_jax.core.nets import DualNet, l2_norm, select
from pkd_jax.core.normalisation import Stats, fit_stats, fit_stats_robust, normalise_out
from pkd_jax.core.optim import adam_init, adam_update
from pkd_jax.core.types import Samples, joint_mask, row_mask


class Objective(NamedTuple):
    """A training objective: which data sets enter the normalisation statistics and the loss.

    ``teacher``: the teacher samples D_PTM enter both (eq. 11-14 over D_sys and D_PTM), and the
    loss is ``pkd_mix(L_sys, L_ptm, lambda(epoch))`` (eq. 24); otherwise the loss is L_sys
    alone (eq. 17). A lambda ramp exists only for teacher objectives."""

    teacher: bool


OBJECTIVES = {"lfs": Objective(teacher=False), "pkd": Objective(teacher=True)}
"""``TrainConfig.objective`` -> its :class:`Objective`; the learners built on them live in
:mod:`pkd_jax.experiment.learners`."""


class TrainConfig(NamedTuple):
    """Static configuration (hashable; changing it recompiles)."""

    objective: str = "pkd"              # what is fitted (OBJECTIVES): "lfs" (eq. 17) or "pkd" (eq. 24)
    revolute: tuple = (True,) * 6       # per joint: sin/cos encoding (eq. 9-10) or pass-through
    hidden: tuple = (30, 30, 30)        # hidden layer widths of each of the two nets (eq. 15)
    max_epochs: int = 2000
    patience: int = 30                  # early stopping on the validation loss
    loss: str = "smooth_l1"             # per-sample loss: "smooth_l1" or "mse"
    mix: str = "convex"                 # PKD: "convex" (1-l)L_sys + l L_ptm, or "additive"
    normalise_inputs: bool = True       # eq. 11-12
    normalise_outputs: bool = True      # eq. 13-14
    robust_stats: bool = False          # z-scores from (median, IQR / 1.349) instead of (mean, std)
    decoupled_wd: bool = False          # AdamW-style decay instead of coupled L2 in the gradient
    zero_output_layer: bool = False     # output layers start at 0: the net starts at the target mean
                                        # (the residual student then starts as its teacher)
    stop_after_ramp: bool = False       # PKD: no early stop before epoch lam_steps (the lambda ramp's end)
    net: str = "dual"                   # architecture (pkd_jax.core.model.ARCHITECTURES): "dual" (eq. 19),
                                        # "potential" / "potential+free" (pkd_jax.core.potential),
                                        # "gravity+friction" (pkd_jax.core.gravity)
    teacher_batch: int = 0              # PKD: L_ptm on a fresh subset of this many teacher samples per
                                        # epoch (0: all of them, the paper); a change of the algorithm


def config_record(cfg: TrainConfig) -> dict:
    """The fields of ``cfg`` that differ from :class:`TrainConfig`'s defaults: what a stored
    result records, so that adding a field (with a default that keeps the old behaviour) does
    not invalidate results stored before it existed."""
    d = TrainConfig._field_defaults
    return {k: v for k, v in cfg._asdict().items() if v != d[k]}


class Hyper(NamedTuple):
    """Traced hyper-parameters (scalars, or arrays with a leading axis under vmap)."""

    lr: float = 0.06
    weight_decay: float = 1e-4          # coupled: the L2 term of eq. 17 / 24 via the gradient
    l2: float = 0.0                     # explicit L2 term added to the loss: l2 * sum ||W||^2
    lam0: float = 1.0                   # lambda at epoch 0 (PKD)
    lam1: float = 0.5                   # lambda after lam_steps epochs
    lam_steps: float = 100.0


def hyper(**kw) -> Hyper:
    """A :class:`Hyper` with float32 array leaves (so it stacks and vmaps)."""
    return Hyper(**{k: jnp.asarray(v, jnp.float32) for k, v in Hyper(**kw)._asdict().items()})


class TrainResult(NamedTuple):
    params: DualNet        # best parameters on the validation set
    stats: Stats           # normalisation fitted on the training inputs (teacher samples included)
    train_curve: jnp.ndarray  # (max_epochs,) training loss per epoch, NaN after the stop
    valid_curve: jnp.ndarray  # (max_epochs,) validation loss per epoch, NaN after the stop
    best_epoch: jnp.ndarray   # epoch (0-based) of the best validation loss
    stop_epoch: jnp.ndarray   # number of epochs trained


def validate_config(cfg: TrainConfig) -> None:
    """Raise ValueError naming the field of an impossible static configuration."""
    if cfg.objective not in OBJECTIVES:
        raise ValueError(f"TrainConfig.objective={cfg.objective!r}; choose one of {tuple(OBJECTIVES)}")
    if cfg.loss not in LOSSES:
        raise ValueError(f"TrainConfig.loss={cfg.loss!r}; choose one of {LOSSES}")
    if cfg.mix not in MIXES:
        raise ValueError(f"TrainConfig.mix={cfg.mix!r}; choose one of {MIXES}")
    if int(cfg.patience) < 1:
        raise ValueError(f"TrainConfig.patience={cfg.patience}: must be >= 1")
    if int(cfg.max_epochs) < 1:
        raise ValueError(f"TrainConfig.max_epochs={cfg.max_epochs}: must be >= 1")
    if len(cfg.hidden) < 1 or min(int(h) for h in cfg.hidden) < 1:
        raise ValueError(f"TrainConfig.hidden={cfg.hidden}: need at least one layer, widths >= 1")
    if len(cfg.revolute) < 1:
        raise ValueError("TrainConfig.revolute is empty")
    if cfg.net not in ARCHITECTURES:
        raise ValueError(f"TrainConfig.net={cfg.net!r}; choose one of {tuple(ARCHITECTURES)}")
    if int(cfg.teacher_batch) < 0:
        raise ValueError(f"TrainConfig.teacher_batch={cfg.teacher_batch}: must be >= 0 (0: full batch)")
    if cfg.zero_output_layer and cfg.net not in ("dual", "gravity+friction"):
        raise ValueError(f"TrainConfig.zero_output_layer is implemented for net='dual' and 'gravity+friction' only, "
                         f"not {cfg.net!r}")


def validate_hyper(cfg: TrainConfig, h: Hyper) -> None:
    """Raise ValueError for impossible traced values (checked on the host, before jit)."""
    for name in ("lr", "weight_decay", "l2", "lam0", "lam1", "lam_steps"):
        v = np.asarray(getattr(h, name), dtype=np.float64)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"Hyper.{name} must be finite, got {v}")
    if np.any(np.asarray(h.lr) <= 0):
        raise ValueError(f"Hyper.lr must be > 0, got {np.asarray(h.lr)}")
    for name in ("weight_decay", "l2"):
        if np.any(np.asarray(getattr(h, name)) < 0):
            raise ValueError(f"Hyper.{name} must be >= 0, got {np.asarray(getattr(h, name))}")
    for name in ("lam0", "lam1"):
        v = np.asarray(getattr(h, name))
        if OBJECTIVES[cfg.objective].teacher and cfg.mix == "convex" and np.any((v < 0) | (v > 1)):
            raise ValueError(f"Hyper.{name}={v}: the convex PKD loss (eq. 24) needs lambda in [0, 1]")
        if np.any(v < 0):
            raise ValueError(f"Hyper.{name}={v}: lambda must be >= 0")


def check_samples(s: Samples, dof: int, what: str) -> None:
    """Shapes and finiteness of one (possibly stacked) data set; raise naming ``what``."""
    q, u, tau, m = (np.asarray(a) for a in s)
    if q.ndim < 2 or q.shape[-1] != dof:
        raise ValueError(f"{what}: q must be (..., N, {dof}), got shape {q.shape}")
    for name, a in (("u", u), ("tau", tau)):
        if a.shape != q.shape:
            raise ValueError(f"{what}: {name} has shape {a.shape}, q has {q.shape}")
    if m.shape not in (q.shape[:-1], q.shape):
        raise ValueError(f"{what}: mask has shape {m.shape}, expected {q.shape[:-1]} (rows) or {q.shape} (per joint)")
    for name, a in (("q", q), ("u", u), ("tau", tau), ("mask", m)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{what}: {name} contains NaN or inf")
    if np.any((u != 0) & (u != 1)):
        raise ValueError(f"{what}: u must be 0 or 1")
    if np.any(row_mask(m, q.ndim).sum(-1) < 1):
        raise ValueError(f"{what}: a data set has no rows with mask 1")


def init_params(key: jax.Array, cfg: TrainConfig):
    """The initial net of ``cfg`` (``ARCHITECTURES[cfg.net].init``; the dual net: the paper's
    uniform init, :func:`pkd_jax.core.nets.dual_init`); with ``cfg.zero_output_layer`` (dual and gravity+friction)
    the last layer's weights and biases of both nets (gravity+friction: of g and of every f_k) are
    0 (same hidden layers), so the prediction starts at the target mean in physical units."""
    params = ARCHITECTURES[cfg.net].init(key, cfg.revolute, cfg.hidden)
    if cfg.zero_output_layer:
        params = type(params)(*[net[:-1] + [tuple(jnp.zeros_like(a) for a in net[-1])] for net in params])
    return params


class TrainState(NamedTuple):
    """The training loop's carry (a pytree; a leading axis per member under vmap)."""

    epoch: jnp.ndarray       # epochs trained so far
    params: DualNet          # current parameters
    opt: tuple               # Adam state (:func:`pkd_jax.core.optim.adam_init`)
    best: DualNet            # parameters of the best validation loss so far
    best_loss: jnp.ndarray
    best_epoch: jnp.ndarray  # -1: the initial parameters are still the best
    wait: jnp.ndarray        # epochs since the last new best
    tc: jnp.ndarray          # (max_epochs,) training loss per epoch, NaN after the stop
    vc: jnp.ndarray          # (max_epochs,) validation loss per epoch
    stats: Stats             # normalisation statistics (fixed at the start)
    min_epochs: jnp.ndarray  # no early stop before this epoch (``stop_after_ramp``)
    key: jax.Array           # the run's key (``teacher_batch``: the order of the teacher samples)


class Stepper(NamedTuple):
    """:func:`make_train` in three pure pieces, so training can pause and resume (and a
    sweep can drop members that stopped, :func:`pkd_jax.experiment.runner.train_many` ``chunk``):
    ``finish(advance(start(key, hp, sys, ptm, valid), hp, sys, ptm, valid, until))`` trains
    to epoch ``until`` (or the stop); with ``until >= max_epochs`` it is ``train``."""

    start: Callable[..., TrainState]             # (key, hp, sys, ptm, valid) -> state
    advance: Callable[..., TrainState]           # (state, hp, sys, ptm, valid, until) -> state
    finish: Callable[[TrainState], TrainResult]  # state -> result
    running: Callable[[TrainState], jnp.ndarray]  # state -> bool: not yet stopped


def teacher_windows(key: jax.Array, ptm: Samples, n: int):
    """Teacher minibatches (``TrainConfig.teacher_batch`` = n < T^p): epoch -> the teacher
    samples of that epoch, a window of n rows of one random permutation of D_PTM (from the run's
    key), moving n rows an epoch and wrapping around, so every teacher sample is used once per
    T^p / n epochs. Padding rows (mask 0, e.g. a smaller T^p of the grid) stay masked."""
    n_p = int(ptm.q.shape[0])
    perm = jax.random.permutation(jax.random.fold_in(key, 0x7EAC), n_p)
    ring = jax.tree.map(lambda a: jnp.concatenate([a[perm], a[perm[:n]]]), ptm)
    return lambda epoch: jax.tree.map(lambda a: jax.lax.dynamic_slice_in_dim(a, (epoch * n) % n_p, n), ring)


def make_stepper(cfg: TrainConfig) -> Stepper:
    """The pure pieces of :func:`make_train` (see :class:`Stepper`), for the objective
    ``OBJECTIVES[cfg.objective]``."""
    validate_config(cfg)
    obj = OBJECTIVES[cfg.objective]

    def fit_sets(sys, ptm):
        return [sys, ptm] if obj.teacher else [sys]

    def prepare(sys, ptm):
        sets = fit_sets(sys, ptm)
        q, tau = (jnp.concatenate([getattr(s, f) for s in sets]) for f in ("q", "tau"))
        per_joint = any(s.mask.ndim == s.q.ndim for s in sets)   # then every set's mask per joint
        mask = jnp.concatenate([jnp.broadcast_to(joint_mask(s.mask, s.q.ndim), s.q.shape) if per_joint else s.mask
                                for s in sets])
        fit = fit_stats_robust if cfg.robust_stats else fit_stats
        return fit(encode(q, cfg.revolute), tau, mask, cfg.normalise_inputs, cfg.normalise_outputs)

    def set_loss(stats, s):
        both, y = ARCHITECTURES[cfg.net].bind(stats, s.q, cfg.revolute), normalise_out(stats, s.tau)
        return lambda params: masked_loss(cfg.loss, select(s.u, *both(params)), y, s.mask)

    def losses(stats, hp, sys, ptm, valid, key=None):
        window = None
        if obj.teacher and 0 < int(cfg.teacher_batch) < int(ptm.q.shape[0]):
            window = teacher_windows(key, ptm, int(cfg.teacher_batch))
        terms = [set_loss(stats, s) for s in (fit_sets(sys, ptm) if window is None else [sys])]
        valid_loss = set_loss(stats, valid)

        def data_loss(params, epoch):
            l_sys = terms[0](params)
            if obj.teacher:
                l_ptm = terms[1](params) if window is None else set_loss(stats, window(epoch))(params)
                l_sys = pkd_mix(l_sys, l_ptm, lam_schedule(epoch, hp.lam0, hp.lam1, hp.lam_steps), cfg.mix)
            return l_sys + hp.l2 * l2_norm(params)

        return data_loss, valid_loss

    def start(key, hp: Hyper, sys: Samples, ptm: Samples | None, valid: Samples) -> TrainState:
        stats = prepare(sys, ptm)
        _, valid_loss = losses(stats, hp, sys, ptm, valid, key)
        params = init_params(key, cfg)
        nan = jnp.full((cfg.max_epochs,), jnp.nan, jnp.float32)
        ramp = obj.teacher and cfg.stop_after_ramp
        min_epochs = jnp.ceil(hp.lam_steps).astype(jnp.int32) if ramp else jnp.int32(0)
        return TrainState(jnp.int32(0), params, adam_init(params), params, valid_loss(params), jnp.int32(-1),
                          jnp.int32(0), nan, nan, stats, min_epochs, key)

    def running(c: TrainState):
        patient = (c.wait < cfg.patience) | (c.epoch < c.min_epochs)
        return (c.epoch < cfg.max_epochs) & patient

    def advance(c: TrainState, hp: Hyper, sys: Samples, ptm: Samples | None, valid: Samples, until) -> TrainState:
        data_loss, valid_loss = losses(c.stats, hp, sys, ptm, valid, c.key)

        def body(c: TrainState) -> TrainState:
            e = c.epoch
            loss, g = jax.value_and_grad(data_loss)(c.params, e)
            p, o = adam_update(g, c.opt, c.params, hp.lr, hp.weight_decay, cfg.decoupled_wd)
            vl = valid_loss(p)
            better = vl < c.best_loss
            best = jax.tree.map(lambda a, b: jnp.where(better, a, b), p, c.best)
            return c._replace(epoch=e + 1, params=p, opt=o, best=best,
                              best_loss=jnp.where(better, vl, c.best_loss),
                              best_epoch=jnp.where(better, e, c.best_epoch),
                              wait=jnp.where(better, 0, c.wait + 1),
                              tc=c.tc.at[e].set(loss), vc=c.vc.at[e].set(vl))

        return jax.lax.while_loop(lambda c: running(c) & (c.epoch < until), body, c)

    def finish(c: TrainState) -> TrainResult:
        return TrainResult(c.best, c.stats, c.tc, c.vc, c.best_epoch, c.epoch)

    return Stepper(start, advance, finish, running)


def make_train(cfg: TrainConfig):
    """Return ``train(key, hyper, sys, ptm, valid) -> TrainResult``, pure and jit/vmap-able.

    - ``sys``: measured data D_sys; ``ptm``: teacher samples D_PTM (ignored by LfS, may then
      be None); ``valid``: early-stopping set. Rows with mask 0 are padding.
    - Full-batch Adam, one step per epoch; lambda(epoch) from ``hyper`` (PKD).
    - Early stopping: stop after ``patience`` epochs without a new best validation loss,
      return the best parameters (with ``cfg.stop_after_ramp``, PKD never stops before epoch
      ``lam_steps``: while lambda ramps the objective is still moving). Under vmap, members
      that stopped stay frozen.
    """
    st = make_stepper(cfg)

    def train(key, hp: Hyper, sys: Samples, ptm: Samples | None, valid: Samples) -> TrainResult:
        c = st.start(key, hp, sys, ptm, valid)
        return st.finish(st.advance(c, hp, sys, ptm, valid, cfg.max_epochs))

    return train
