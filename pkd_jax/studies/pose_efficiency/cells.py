"""The cells of a pose study: one cell is one policy, teacher, replicate and budget (key
``<policy>_<teacher>_r<r>_<B>``; the full grid ``full_<teacher>``), a planning round one more
(``plan_<teacher>_r<r>_<size>``). Each is stored by :func:`pkd_jax.experiment.store.run_cells`,
keyed by the training setting, the teacher's parameters and the rows' digest; the store reuses a
cell only with the same inputs and its members file intact."""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from pkd_jax.experiment.acquisition import MAX_BATCH
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import CellStore, provenance, run_cells
from pkd_jax.studies.pose_efficiency import training
from pkd_jax.studies.pose_efficiency.config import POLICIES
from pkd_jax.studies.pose_efficiency.planning import ACQUISITION, plan_round, round_seeds
from pkd_jax.studies.pose_efficiency.policies import (
    grid_order_rows,
    planned_rows,
    random_rows,
    replicates_of,
    spacefill_rows,
)
from pkd_jax.studies.pose_efficiency.sources import Rows, distinct_rows, first, usable
from pkd_jax.studies.pose_efficiency.training import Prepared, cell_teacher, rows_digest, theta_digest


class CellBook:
    """The cells of one study in the order they are asked for, each read from or written to the
    study's :class:`~pkd_jax.experiment.store.CellStore` (which judges whether a stored cell and
    its members file can be reused)."""

    def __init__(self, prep: Prepared, out: Path, recompute: bool, pad_to: int = 0):
        self.prep, self.out, self.recompute, self.pad_to = prep, Path(out), recompute, pad_to
        self.store = CellStore(out, prep.src.inputs)
        self.prov = provenance()       # the code this process loaded, for every cell it computes
        self.done: dict = {}
        self.order: list = []

    def cell(self, key: str, policy: str, teacher: str, replicate: int, budget: int, rows: Rows,
             after: Callable | None = None) -> dict:
        """The cell ``key`` trained on ``rows`` under ``teacher``; ``after(res, theta)`` adds
        to a freshly computed cell."""
        n = distinct_rows(rows)
        if n != int(budget):
            raise ValueError(f"{key}: the rows hold {n} distinct rows, not the budget {budget}")
        theta, info = cell_teacher(self.prep.src, rows, teacher)
        meta = {"policy": policy, "teacher": teacher, "replicate": int(replicate), "budget": int(budget)}
        conf = {**self.prep.setting, **meta, "rows": rows_digest(rows), "teacher_params": theta_digest(theta),
                "teacher_info": info}

        def compute(_k):
            cell, res = training.train_cell(self.prep, rows, theta, self.out, key,
                                            self.pad_to if policy != "full" else 0)
            cell.update({**meta, "distinct_rows": n, "teacher_info": info})
            if after is not None:
                cell.update(after(res, theta))
            return cell

        got = run_cells(self.store, [(key, conf)], compute,
                        lambda _k: (f"{self.prep.pc.seeds} seeds on the same {n} {policy} rows, teacher {teacher}, "
                                    f"in one jitted call"),
                        recompute=self.recompute, prov=self.prov)
        self.done.update(got)
        self.order.append(key)
        return got[key]

    def plan(self, key: str, teacher: str, replicate: int, size: int, rows: Rows, k: int) -> dict:
        """The planning round ``key`` (:func:`pkd_jax.studies.pose_efficiency.planning.plan_round`):
        its next ``k`` rows, stored like a cell (keyed by the setting, the teacher, the rows and
        the acquisition's settings)."""
        theta, info = cell_teacher(self.prep.src, rows, teacher)
        boot, reference = round_seeds(self.prep.pc.seed, replicate, size, teacher)
        conf = {**self.prep.setting, "policy": "plan", "teacher": teacher, "replicate": int(replicate),
                "size": int(size), "k": int(k), "rows": rows_digest(rows), "teacher_params": theta_digest(theta),
                "bootstrap_seed": boot, "reference_seed": reference, "acquisition": ACQUISITION}
        got = run_cells(self.store, [(key, conf)],
                        lambda _k: {**plan_round(self.prep, rows, theta, k, boot, reference, self.pad_to),
                                    "teacher_info": info},
                        lambda _k: (f"{self.prep.pc.seeds} bootstrap members on the {size} planned rows, teacher "
                                    f"{teacher}; the next {k} rows"),
                        recompute=self.recompute, prov=self.prov)
        return got[key]

    def alias(self, key: str, same_as: str, teacher: str, info: dict, **meta) -> dict:
        """``key`` is the cell ``same_as`` (the same rows and the same teacher parameters);
        ``meta`` overrides its policy or replicate."""
        self.done[key] = {**self.done[same_as], "teacher": teacher, "teacher_info": info, "same_as": same_as, **meta}
        progress(f"{key}: the same rows and teacher parameters as {same_as}; its cell is reused")
        return self.done[key]


def cells(prep: Prepared, out: Path, recompute: bool = False) -> tuple[dict, list, dict]:
    """Every cell of the study: per teacher the full grid, then per policy its replicates,
    teachers and budgets (the planned chain in order). Returns (cells by key, keys in order,
    {teacher: {budget: {"q", "u"} of the planned rows of replicate 0}})."""
    src, pc = prep.src, prep.pc
    n_full = len(usable(src.grid))
    budgets = sorted({int(b) for b in pc.budgets if 0 < int(b) < n_full})
    if not budgets:
        raise ValueError(f"{src.name}: no budget of {list(pc.budgets)} is below the {n_full} usable grid rows")
    b_max = max(budgets)
    book = CellBook(prep, out, recompute, b_max)
    full = grid_order_rows(src, n_full)
    fulls = {}
    for t in pc.teachers:
        theta, info = cell_teacher(src, full, t)
        same = next((k for k, d in fulls.items() if d == theta_digest(theta)), None)
        if same is not None:
            book.alias(f"full_{t}", same, t, info)
        else:
            book.cell(f"full_{t}", "full", t, 0, n_full, full)
            fulls[f"full_{t}"] = theta_digest(theta)
    planned = {}
    for policy in pc.policies:
        if policy in ("grid", "random", "spacefill"):
            for r in range(replicates_of(src, pc, policy)):
                design = (grid_order_rows(src, b_max) if policy == "grid" else
                          random_rows(src, b_max, r, pc.seed) if policy == "random" else
                          spacefill_rows(src, b_max, r, pc.seed))
                for t in pc.teachers:
                    for b in budgets:
                        book.cell(f"{policy}_{t}_r{r}_{b}", policy, t, r, b, first(design, b))
        elif policy == "planned":
            for r in range(replicates_of(src, pc, policy)):
                for t in pc.teachers:
                    planned.setdefault(t, {}).update(planned_chain(book, t, budgets, r))
        else:
            raise ValueError(f"unknown policy {policy!r}; known: {list(POLICIES)}")
    return book.done, book.order, planned


def planned_chain(book: CellBook, teacher: str, budgets: list, replicate: int) -> dict:
    """The planned policy's cells of one teacher and replicate: the space-filling start (the
    ``spacefill`` cell of that replicate, reused where it ran), then rounds of at most
    :data:`pkd_jax.experiment.acquisition.MAX_BATCH` rows (:meth:`CellBook.plan`) up to each
    budget, whose cell trains on the rows planned so far. Returns {budget: {"q", "u"} of the rows
    recorded} for the first replicate (the plan's CSV and PNG)."""
    src, pc = book.prep.src, book.prep.pc
    b_max = max(budgets)
    plan = {"start": budgets[0], **src.no_plan()}
    size, planned = budgets[0], {}
    while True:
        rows = planned_rows(src, plan, pc.seed, replicate, b_max)
        if size in budgets:
            key, same = f"planned_{teacher}_r{replicate}_{size}", f"spacefill_{teacher}_r{replicate}_{size}"
            if size == budgets[0] and same in book.done:
                book.alias(key, same, teacher, book.done[same]["teacher_info"], policy="planned")
            else:
                book.cell(key, "planned", teacher, replicate, size, rows)
            if replicate == 0:
                planned[size] = {"q": np.asarray(rows.sys.q, np.float64).tolist(),
                                 "u": np.asarray(rows.sys.u, np.float64).tolist()}
        if size >= b_max:
            return planned
        k = min(MAX_BATCH, min(b for b in budgets if b > size) - size)
        nxt = book.plan(f"plan_{teacher}_r{replicate}_{size}", teacher, replicate, size, rows, k)
        plan = {"start": plan["start"], **src.add_round(plan, nxt)}
        size += k


__all__ = ["CellBook", "cells", "planned_chain"]
