"""How many poses to record, and which: test RRMSE against the number of distinct recorded rows
for four recording policies and two teachers (docs/pose-efficiency.md).

A budget B is the number of distinct rows recorded: every member (seed) of a cell trains on the
same B rows. The package, one idea a module:

- :mod:`.config`: :class:`PoseConfig`, the policies, teachers and budgets;
- :mod:`.sources`: a real arm's grid recording as a pool (:class:`PoolSource`,
  :func:`real_source`) or a simulated MTM (:class:`SimSource`, :func:`twin_source`);
- :mod:`.policies`: the ``grid``, ``random``, ``spacefill`` and ``planned`` rows, each draw from
  a named random stream of the master seed;
- :mod:`.training`: a cell's teacher and its training (PKD, every seed on the same rows) and
  the planner's bootstrap members;
- :mod:`.planning`: a planning round of the ``planned`` policy;
- :mod:`.cells`: every cell of a study, resumable (:func:`pkd_jax.experiment.store.run_cells`);
- :mod:`.report`: intervals, targets, figures and report files;
- :mod:`.study`: :func:`run_on` (one source) and :func:`run` (a Config's arms).

    from pkd_jax.studies import pose_efficiency as pe
    summary = pe.run(pe.PoseConfig(arms=("twin", "MTML_34863")), "results/pose_efficiency")   # every arm
    src = pe.real_source("../shared/data/dfnn4gcc/MTML_34863")                                 # one source
    results = pe.run_on(src, pe.PoseConfig(), "results/pose_efficiency/MTML_34863")
"""
from pkd_jax.studies.pose_efficiency.cells import CellBook, cells, planned_chain
from pkd_jax.studies.pose_efficiency.config import (
    BUDGETS,
    DATA_DIR,
    PAIRS,
    POLICIES,
    SECONDS_PER_ROW,
    TEACHERS,
    PoseConfig,
    real_references,
)
from pkd_jax.studies.pose_efficiency.planning import plan_round, round_seeds
from pkd_jax.studies.pose_efficiency.policies import (
    grid_order_rows,
    planned_rows,
    random_rows,
    replicates_of,
    spacefill_rows,
)
from pkd_jax.studies.pose_efficiency.report import assemble, plot_budgets, reference_from_results, report, targets
from pkd_jax.studies.pose_efficiency.sources import (
    PoolSource,
    Rows,
    SimSource,
    Source,
    distinct_rows,
    first,
    real_source,
    twin_source,
    walk_pattern,
)
from pkd_jax.studies.pose_efficiency.study import run, run_on, study_arms
from pkd_jax.studies.pose_efficiency.training import (
    Prepared,
    bootstrap_members,
    cell_teacher,
    prepare,
    teacher_samples,
    train_cell,
)

__all__ = ["BUDGETS", "CellBook", "DATA_DIR", "PAIRS", "POLICIES", "PoolSource", "PoseConfig", "Prepared", "Rows",
           "SECONDS_PER_ROW", "SimSource", "Source", "TEACHERS", "assemble", "bootstrap_members", "cell_teacher",
           "cells", "distinct_rows", "first", "grid_order_rows", "plan_round", "planned_chain", "planned_rows",
           "plot_budgets", "prepare", "random_rows", "real_references", "real_source", "reference_from_results",
           "replicates_of", "report", "round_seeds", "run", "run_on", "spacefill_rows", "study_arms", "targets",
           "teacher_samples", "train_cell", "twin_source", "walk_pattern"]
