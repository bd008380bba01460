"""The simulated data-efficiency study (paper Sec. IV-B, Fig. 4): PTM vs LfS vs PKD.

Data flow, one way: simulated arm (:mod:`pkd_jax.arms.sim`) -> ground-truth sets (one batched MJX
call, :mod:`.sets`) -> best least-squares teacher -> perturbed teachers of a stated bias -> padded,
stacked training / validation sets of all seeds x training set sizes -> one vmapped training call
per cell (:mod:`.cells`, :func:`pkd_jax.experiment.runner.train_many`) -> the results and their
files (:mod:`.results`). The Config is :mod:`.config`, the entry points ``run`` and ``run_on``
are :mod:`.study`; every name is importable from here.

    from pkd_jax.studies import data_efficiency
    results = data_efficiency.run(data_efficiency.StudyConfig.quick(), "results/sim_quick")
"""
from pkd_jax.studies.data_efficiency.cells import ROW_KEYS, Cell, Study, pooled_valid, prepare_study, study_cells, train_cell
from pkd_jax.studies.data_efficiency.config import DEFAULT_SIZES, FRESH_TEST_SEED, StudyConfig
from pkd_jax.studies.data_efficiency.results import assemble, report
from pkd_jax.studies.data_efficiency.sets import StudySets, make_study_sets, n_valid, stack_runs
from pkd_jax.studies.data_efficiency.study import run, run_on

__all__ = ["Cell", "DEFAULT_SIZES", "FRESH_TEST_SEED", "ROW_KEYS", "Study", "StudyConfig", "StudySets", "assemble",
           "make_study_sets", "n_valid", "pooled_valid", "prepare_study", "report", "run", "run_on", "stack_runs",
           "study_cells", "train_cell"]
