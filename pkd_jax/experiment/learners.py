"""The learners, one entry each: how a learner's targets, teacher samples, statistics, loss,
training flags and grid of settings are built, and which rows it reports (paper Sec. III and
docs/beyond.md).

A :class:`Learner` is structure (which objective, residual or not, which static flags, which
grid, which rows); a :class:`Profile` holds the numbers of one study (the simulated arm's or
the real arms' learning rates, lambda schedules and grids). :func:`cell_spec` joins the two
into the (TrainConfig, Hyper fields, grid) of one vmapped training call, and
:func:`train_grid` runs it. Adding a learner = one entry of :data:`LEARNERS` (+ its tests);
see docs/architecture.md.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.train import OBJECTIVES, TrainConfig, hyper
from pkd_jax.core.types import Samples
from pkd_jax.experiment.results import predict_runs, rrmse_runs, valid_rrmse_runs
from pkd_jax.experiment.runner import stack_hyper, train_many
from pkd_jax.teacher.mlse4pol import psi_mtm, ptm_predict, residual_samples


class Learner(NamedTuple):
    """One learner of the studies.

    - ``objective``: the training objective (:data:`pkd_jax.core.train.OBJECTIVES`): "lfs" (eq. 17,
      measured data only) or "pkd" (eq. 24, measured data and teacher samples).
    - ``residual``: tau_hat = PTM + net; the net fits the targets minus the teacher (teacher
      samples become zero targets) and its prediction gets the teacher added back.
    - ``flags``: static :class:`~pkd_jax.core.train.TrainConfig` overrides.
    - ``grid``: "paper" (the profile's entry 0 only), "beyond" (the whole grid with --beyond,
      entry 0 without) or "always" (the whole grid); every entry is trained in the same call
      and chosen per seed on validation.
    - ``rows``: row name per key of :func:`pkd_jax.experiment.results.grid_rows` ("base": grid entry 0,
      "val": the entry chosen on validation, "base_ens" / "val_ens": their seed ensembles);
      ``beyond_rows`` only with --beyond.
    - ``beyond``: the learner exists only with --beyond.
    - ``test_informed``: why the learner's design was chosen after looking at test numbers
      (empty if it was not). Its rows are reported but are no candidates of a study's
      ``selected`` row until a test set drawn after that choice confirms them.
    - ``confirmed``: where such a test confirmed the design (empty if none did): a confirmed
      learner's rows compete for ``selected`` on real arms again, and results.json keeps both
      the fence's reason and the confirmation.
    """

    name: str
    objective: str
    residual: bool = False
    flags: tuple = ()
    grid: str = "paper"
    rows: tuple = ()
    beyond_rows: tuple = ()
    beyond: bool = False
    test_informed: str = ""
    confirmed: str = ""

    def row_names(self, beyond: bool) -> dict:
        """``{grid_rows key: row name}`` of this learner in a study with or without --beyond."""
        return dict(self.rows) | (dict(self.beyond_rows) if beyond else {})


ROBUST = (("robust_stats", True), ("loss", "huber"))
"""Robust training: z-scores from (median, IQR / 1.349) and the Huber loss (its scale
in normalised units, :data:`pkd_jax.core.losses.HUBER_DELTA`), so a single row's pull is bounded."""

CONFIRMED_BLIND = ("confirmed on two independent real arms never given to the project, scored blind with the "
                   "same commands: below the `ensemble` row on both (random/N400)")
"""The confirmation of the residual student and its combination with PKD (the real-arm rows
``residual``, ``residual-ensemble``, ``PKD+residual-ensemble``)."""

LEARNERS = (
    Learner("LfS", "lfs", grid="beyond", rows=(("base", "LfS"),),
            beyond_rows=(("base_ens", "LfS-ensemble"), ("val", "LfS-val"), ("val_ens", "LfS-val-ensemble"),
                         ("val2_ens", "LfS-val2-ensemble"))),
    Learner("PKD", "pkd", grid="beyond", rows=(("base", "PKD"),),
            beyond_rows=(("val", "PKD-val"), ("val_ens", "ensemble"))),
    Learner("residual", "pkd", residual=True, grid="always", beyond=True,
            flags=(("zero_output_layer", True), ("stop_after_ramp", True)),
            rows=(("val", "residual"), ("val_ens", "residual-ensemble")),
            test_informed="its zero output layer was adopted after comparing simulated test RRMSE",
            confirmed=CONFIRMED_BLIND),
    Learner("PKD-gravity", "pkd", grid="beyond", beyond=True, flags=(("net", "gravity+friction"),),
            rows=(("base", "PKD-gravity"),),
            beyond_rows=(("val", "PKD-gravity-val"), ("val_ens", "PKD-gravity-ensemble"))),
    Learner("residual-gravity", "pkd", residual=True, grid="always", beyond=True,
            flags=(("net", "gravity+friction"), ("zero_output_layer", True), ("stop_after_ramp", True)),
            rows=(("val", "residual-gravity"), ("val_ens", "residual-gravity-ensemble")),
            test_informed="the residual student's zero output layer, adopted after comparing simulated test RRMSE; "
                          "the blind confirmation was of the dual net's residual student, not of this net"),
    Learner("LfS-robust", "lfs", beyond=True, flags=ROBUST, rows=(("base", "LfS-robust"),)),
    Learner("PKD-robust", "pkd", beyond=True, flags=ROBUST, rows=(("base", "PKD-robust"),)),
    Learner("potential", "lfs", beyond=True, flags=(("net", "potential"),), rows=(("base", "potential"),)),
    Learner("potential-PKD", "pkd", beyond=True, flags=(("net", "potential"),), rows=(("base", "potential-PKD"),)),
    Learner("potential+free", "lfs", beyond=True, flags=(("net", "potential+free"),),
            rows=(("base", "potential+free"),)),
    Learner("potential+free-PKD", "pkd", beyond=True, flags=(("net", "potential+free"),),
            rows=(("base", "potential+free-PKD"),)),
)
"""The registry. ``LfS`` with --beyond: the profile's LfS grid (learning rate x weight decay, as
many entries as PKD's lambda grid), chosen per seed on validation ("LfS-val"), so the learners
with new ideas and the baseline get the same tuning budget; "LfS-val2-ensemble" (the two best
entries of every seed, 2 x seeds members) has as many members as a combination of two
ensembles. ``residual``: output layers start at 0 (the student starts as its teacher) and no
early stop before the lambda ramp ends: with lambda near 1 the first epochs pull the
correction towards 0, so the validation loss first gets worse, and with the plain patience of
30, 22-31 % of the simulated residual runs stopped at epoch 30 with their initial nets.
``PKD-gravity``: PKD (its lambda grid, chosen per seed on validation: PKD's tuning budget and
members) with the gravity + friction net tau = g(q) + (2u - 1) f(q) (:mod:`pkd_jax.core.gravity`):
g, the tau_c the controller applies at rest, is fitted on every row whatever its direction, and
the direction part f_k sees joint k's own angle only. ``residual-gravity``: the residual student
(as ``residual``) with the same net on tau - PTM.
``LfS-robust`` / ``PKD-robust``: the paper's settings with :data:`ROBUST` training.
``potential``: LfS with the physics-structured net tau = dV/dq + (2u - 1) d (:mod:`pkd_jax.core.potential`,
after Lutter et al. 2019): a conservative gravity part by construction, which no data can bend
towards a non-conservative disturbance.
``potential-PKD``: the same net trained with PKD's teacher samples and lambda schedule.
``potential+free``: LfS with tau = dV/dq + f + (2u - 1) d, an unconstrained MLP f beside the
potential for the non-conservative disturbance.
``potential+free-PKD``: the same net trained with PKD."""


def learner(name: str) -> Learner:
    """The registry entry called ``name`` (ValueError naming the known ones)."""
    for ln in LEARNERS:
        if ln.name == name:
            return ln
    raise ValueError(f"unknown learner {name!r}; known: {[ln.name for ln in LEARNERS]}")


def uses_teacher(ln: Learner) -> bool:
    """The learner needs a teacher: its objective fits teacher samples, or it is residual."""
    return OBJECTIVES[ln.objective].teacher or ln.residual


def learners(beyond: bool, names=()) -> list[Learner]:
    """The learners of a study, in registry order; ``names`` (a ``--learners`` option) keeps
    only those (ValueError naming an unknown one and the known ones)."""
    lns = [ln for ln in LEARNERS if beyond or not ln.beyond]
    unknown = [n for n in names if n not in [ln.name for ln in lns]]
    if unknown:
        raise ValueError(f"unknown learner(s) {unknown} for this study (with --beyond: {beyond}); "
                         f"known: {[ln.name for ln in lns]}")
    return [ln for ln in lns if not names or ln.name in names]


LFS_GRID = [{}, dict(lr=0.02), dict(lr=0.006), dict(weight_decay=1e-3), dict(lr=0.02, weight_decay=1e-3)]
"""LfS's grid with --beyond ("LfS-val"): learning rate x weight decay around the paper's LfS setting
(entry 0: lr 0.06, weight decay 1e-4), as many entries as PKD's lambda grid; fixed before any run
of it, the same for the simulated and the real arms."""


class Profile(NamedTuple):
    """The numbers of one study: per objective its TrainConfig and Hyper fields, and its grid
    of settings (dicts of Hyper fields; entry 0 is the paper's setting)."""

    cfg: dict
    hp: dict
    grid: dict


def with_teacher_sizes(grid: Sequence[dict], t_p: Sequence[int], full: int) -> list[dict]:
    """The grid crossed with teacher sample counts: ``grid`` itself (all ``full`` teacher
    samples; entry 0 stays the baseline), then every entry again for each T^p in ``t_p`` other
    than ``full`` (``{**entry, "T_p": n}``, see :func:`train_grid`)."""
    extra = sorted({int(n) for n in t_p} - {int(full)})
    if extra and (extra[0] < 1 or extra[-1] > full):
        raise ValueError(f"with_teacher_sizes: T^p values {extra} must be in [1, {full}] (the teacher samples drawn)")
    return list(grid) + [{**g, "T_p": n} for n in extra for g in grid]


def cell_spec(ln: Learner, prof: Profile, *, revolute: tuple, max_epochs: int, beyond: bool,
              T_p: int = 0, choose_tp: Sequence[int] = (), teacher_batch: int = 0) -> tuple[TrainConfig, dict, list[dict]]:
    """(TrainConfig, Hyper fields, grid) of learner ``ln`` in a study of profile ``prof``.
    A teacher objective's grid (more than the paper's entry) is crossed with ``choose_tp``
    (:func:`with_teacher_sizes`); ``teacher_batch`` > 0 sets ``TrainConfig.teacher_batch`` of
    teacher objectives (teacher minibatches, off by default)."""
    cfg = prof.cfg[ln.objective]._replace(revolute=tuple(revolute), max_epochs=int(max_epochs), **dict(ln.flags))
    if teacher_batch and OBJECTIVES[ln.objective].teacher:
        cfg = cfg._replace(teacher_batch=int(teacher_batch))
    full = list(prof.grid[ln.objective])
    grid = full if (ln.grid == "always" or (ln.grid == "beyond" and beyond)) else full[:1]
    if OBJECTIVES[ln.objective].teacher and len(grid) > 1:
        grid = with_teacher_sizes(grid, choose_tp, T_p)
    return cfg, dict(prof.hp[ln.objective]), grid


class GridResult(NamedTuple):
    """What :func:`train_grid` returns: per test name ``err[name]`` (R0, G, n) RRMSE and
    ``pred[name]`` (R0, G, N, n) predictions; ``verr`` (R0, G) the avg validation RRMSE; the
    vmapped :class:`~pkd_jax.core.train.TrainResult` of all R0 x G runs; the call's timing."""

    err: dict
    verr: np.ndarray
    pred: dict
    res: object
    timing: dict


def train_grid(cfg: TrainConfig, hp0: dict, grid: Sequence[dict], keys, sys: Samples, valid: Samples,
               tests: dict, revolute, ptm: Samples | None = None, residual_theta=None, psi=psi_mtm,
               chunk: int | None = None, group="auto") -> GridResult:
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
    the registry's ``residual`` learner does: with lambda near 1 its validation loss first gets
    worse, so without the wait early stopping ends many runs at their initial nets.
    ``chunk``: compaction every ``chunk`` epochs; ``group``: members in lock-step groups
    (:func:`train_many`).
    ``tests`` maps names to test sets. Returns a :class:`GridResult`.
    """
    n_g = len(grid)
    r0 = int(keys.shape[0])
    rep = lambda tree: None if tree is None else jax.tree.map(lambda x: jnp.repeat(x, n_g, axis=0), tree)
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
    res, t = train_many(cfg, keys_r, hp, sys_r, ptm_r, val_r, axes=(0, 0, 0, 0, 0), chunk=chunk, group=group)
    err, pred = {}, {}
    for name, test in tests.items():
        off = None if residual_theta is None else ptm_predict(residual_theta, test.q, test.u, psi)
        p = predict_runs(res, test.q, test.u, revolute, off)
        err[name] = np.asarray(rrmse_runs(p, test.tau, test.mask)).reshape(r0, n_g, -1)
        pred[name] = np.asarray(p).reshape(r0, n_g, *p.shape[1:])
    verr = valid_rrmse_runs(res, val_true, revolute, off_val).reshape(r0, n_g)
    return GridResult(err, verr, pred, res, t)
