"""The simulated data-efficiency study's entry points: ``run`` (a Config) and ``run_on`` (any
simulated arm), prepare -> cells -> assemble -> report."""
from __future__ import annotations

import time
from pathlib import Path

from pkd_jax.arms import sim
from pkd_jax.experiment.learners import Profile
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.store import CellStore, cell_commits, provenance, run_cells
from pkd_jax.studies.data_efficiency.cells import prepare_study, study_cells, train_cell
from pkd_jax.studies.data_efficiency.config import StudyConfig
from pkd_jax.studies.data_efficiency.results import assemble, report
from pkd_jax.studies.sim_arms import arm_inputs, setup
from pkd_jax.teacher.mlse4pol import psi_mtm


def run_on(arm: sim.SimArm, sc: StudyConfig, out: str | Path, *, psi=psi_mtm, label: str = "simulated MTM",
              config_extra: dict | None = None, results_extra: dict | None = None, prof: Profile = SIM,
              recompute: bool = False, argv=None) -> dict:
    """The simulated data-efficiency study on ``arm`` (all joints revolute), resumable:
    :func:`prepare_study` -> every cell of :func:`study_cells` (one vmapped call each, kept in
    ``out/cells``) -> :func:`assemble` -> :func:`report` (``out/results.json``, ``results.csv``,
    ``table.txt``, ``data_efficiency_<teacher>.png``, learning curves). ``config_extra`` joins
    the cells' configuration (a change recomputes them) and the results' config;
    ``results_extra`` joins the results. ``sc`` is validated here. Returns the results dict."""
    t_start = time.time()
    sc = sc.validate()
    out = Path(out)
    st = prepare_study(arm, sc, psi, label, config_extra)
    cells = study_cells(st, prof)
    by_key = {c.key: c for c in cells}
    g = lambda k: len(by_key[k].spec[2])
    inputs = arm_inputs(arm)
    done = run_cells(CellStore(out, inputs), [(c.key, c.config) for c in cells],
                     lambda k: train_cell(st, by_key[k].learner, by_key[k].teacher, by_key[k].spec, out, k),
                     lambda k: f"{sc.seeds} seeds x {len(sc.sizes)} sizes x {g(k)} settings = "
                               f"{sc.seeds * len(sc.sizes) * g(k)} trainings in one jitted call",
                     recompute=recompute)
    results = assemble(st, cells, done, prof)
    results["cell_commits"] = cell_commits(done)
    results["timing"]["wall_s"] = time.time() - t_start
    results.update(results_extra or {})
    results["provenance"] = provenance(argv, inputs)
    report(results, out, label, sc.seeds)
    return results


def run(cfg: StudyConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The study of a Config (validated here): its arm (:func:`pkd_jax.studies.sim_arms.setup`,
    the arm's noise levels unless ``cfg.noise`` says otherwise), then :func:`run_on`.
    ``run(StudyConfig.quick(), "results/sim_quick")``. Returns the results dict."""
    cfg = cfg.validate()
    su = setup(cfg.arm._replace(seed=cfg.seed))
    sc = cfg._replace(noise=su.noise if cfg.noise is True else cfg.noise)
    return run_on(su.arm, sc, out, psi=su.psi, label=su.label, config_extra=su.config_extra or None,
                     results_extra=su.results_extra or None, recompute=recompute, argv=argv)
