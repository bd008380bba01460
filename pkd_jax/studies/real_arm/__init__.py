"""The real-arm offline study (paper Sec. IV-C, Fig. 5) as compute -> results -> report.

One ``<ARM>_<SN>`` folder (:func:`pkd_jax.recordings.dfnn4gcc.load_arm_dir`): train on
``uniform/N4``, early-stop (and choose grid entries) on the even rows of ``random/N160``, choose
the ``selected`` row on its odd rows, test on the other random splits
(:mod:`pkd_jax.recordings.splits`). The PTM is the dVRK json one, or identified by least squares
on the training set (order and ridge chosen on the early-stopping rows) where no json exists.
Every learner of the registry (:mod:`pkd_jax.experiment.learners`) is one vmapped call over
seeds x its grid, kept as a cell (its members beside it, for the export and the test
intervals); the normalisation ablation (Fig. 5b) adds PKD with each normalisation switched off.
Rows whose design saw test numbers are reported, marked, and are no ``selected`` candidates.

    from pkd_jax.studies import real_arm
    results = real_arm.run(real_arm.RealConfig(arm_dir="../shared/data/dfnn4gcc/MTML_34863"), "results/real/MTML_34863")
    results = real_arm.run_on(arm_data, real_arm.RealConfig.quick(), "results/real_quick")   # an ArmData in hand

One idea a module: ``config`` (the Config), ``sources`` (the data prepared), ``cells`` (the
vmapped calls and their rows), ``rest`` (the rows at rest), ``bands`` (the uncertainty band),
``export`` (the model file and the console json), ``assembly`` (results and report), ``study``
(end to end).
"""
from pkd_jax.studies.real_arm.assembly import assemble, report
from pkd_jax.studies.real_arm.bands import BAND_ROW, UNCERTAINTY_ROW, uncertainty
from pkd_jax.studies.real_arm.cells import (
    COMBINED,
    COMBINED_CONFIRMED,
    COMBINED_REASON,
    SELECT,
    VALID,
    Cell,
    fit_stats_template,
    load_members,
    member_predictions,
    row_intervals,
    row_predictions,
    row_source,
    rows_of,
    runs_of,
    save_members,
    study_cells,
    test_informed_rows,
    train_cell,
)
from pkd_jax.studies.real_arm.config import ABLATION, SOURCE_FIELDS, RealConfig
from pkd_jax.studies.real_arm.export import (
    CONSOLE_TRAVEL_POSES,
    console_limits,
    console_scores,
    export_dvrk,
    export_selected,
    outside_box,
)
from pkd_jax.studies.real_arm.rest import (
    at_rest,
    both_directions,
    controller_settings,
    rest_intervals,
    rest_predictions,
    rest_table,
)
from pkd_jax.studies.real_arm.sources import (
    SESSION_RULE,
    RealStudy,
    prepare,
    prepare_session,
    recordings_arm,
    session_inputs,
    tool_reproduction,
)
from pkd_jax.studies.real_arm.study import run, run_on

__all__ = [
    "ABLATION", "assemble", "at_rest", "BAND_ROW", "both_directions", "Cell", "COMBINED", "COMBINED_CONFIRMED",
    "COMBINED_REASON", "console_limits", "console_scores", "CONSOLE_TRAVEL_POSES", "controller_settings",
    "export_dvrk", "export_selected", "fit_stats_template", "load_members", "member_predictions", "outside_box",
    "prepare", "prepare_session", "RealConfig", "RealStudy", "recordings_arm", "report", "rest_intervals",
    "rest_predictions", "rest_table", "row_intervals", "row_predictions", "row_source", "rows_of", "run", "run_on",
    "runs_of", "save_members", "SELECT", "session_inputs", "SESSION_RULE", "SOURCE_FIELDS", "study_cells",
    "test_informed_rows", "tool_reproduction", "train_cell", "uncertainty", "UNCERTAINTY_ROW", "VALID",
]
