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
    results = real_arm.run_arm(arm_data, real_arm.RealConfig.quick(), "results/real_quick")   # an ArmData in hand
"""
from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms.mjcf import load_mjcf_arm
from pkd_jax.arms.mtm import MTM_LIMITS, MTML_TO_SIM
from pkd_jax.core.files import read_json
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.sampling import sample_q
from pkd_jax.core.train import config_record, init_params
from pkd_jax.core.types import JointLimits, Samples, Stats, encoded_dim, joint_mask, row_mask
from pkd_jax.deploy import console
from pkd_jax.deploy.controller import command
from pkd_jax.deploy.dvrk_json import dvrk_json_name, fit_error, template_degrees, write_dvrk_json
from pkd_jax.deploy.export import export_ensemble
from pkd_jax.deploy.export_choice import choose_export, fall_back_outside, max_difference, safe_limits
from pkd_jax.deploy.numpy_model import load_model
from pkd_jax.deploy.settings import GCSettings, default_settings, settings_from_dvrk
from pkd_jax.experiment.config import RUN_OPTIONS, Opt, check_positive, check_run_fields, require
from pkd_jax.experiment.intervals import DEFAULT_DRAWS, bootstrap_difference, bootstrap_row, row_errors
from pkd_jax.experiment.learners import CONFIRMED_BLIND, Learner, Profile, cell_spec, learner, learners, train_grid, uses_teacher
from pkd_jax.experiment.plots import band_along, bars_per_joint, curves, direction_and_rest
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.results import (
    DEPLOYED_RULE,
    choose_on_valid,
    deployed_score,
    ensemble_rrmse,
    grid_rows,
    predict_both_runs,
    rrmse_runs,
    select_on_valid,
    summarise,
)
from pkd_jax.experiment.runner import describe_timing, repeat
from pkd_jax.experiment.store import (
    CellStore,
    array_digest,
    atomic_write_csv,
    atomic_write_json,
    cell_commits,
    commit_comment,
    file_digest,
    members_path,
    provenance,
    read_members,
    run_cells,
    splits_digest,
    write_members,
    write_table,
)
from pkd_jax.experiment.uncertainty import band, calibration_report, compare_bands, ensemble_spread, min_rows
from pkd_jax.recordings.dfnn4gcc import REVOLUTE, ArmData, load_arm_dir, read_limits_config
from pkd_jax.recordings.dvrk_session import (
    SPLIT_RULE,
    TEST_SPLIT,
    DvrkSession,
    check_session,
    exclude_flagged,
    read_session,
    read_sweeps,
    session_splits,
)
from pkd_jax.recordings.quality import QualityReport, check_arm, exclude
from pkd_jax.recordings.splits import SELECTION_RULE, pick_splits, training_split, validation_roles
from pkd_jax.recordings.table import read_recordings
from pkd_jax.teacher.dvrk_tool_fit import json_vector, reproduction_report
from pkd_jax.teacher.mjcf_basis import mjcf_potential_basis
from pkd_jax.teacher.mlse4pol import from_dvrk_json, identify_on_valid, psi_mtm, ptm_both, ptm_predict, sample_ptm
from pkd_jax.teacher.mtm_basis import N_GRAVITY

ABLATION = {"none": (False, False), "input": (True, False), "output": (False, True)}
"""PKD with (normalise inputs, normalise outputs) switched off (Fig. 5b); "both" is PKD itself."""


class RealConfig(NamedTuple):
    """One real-arm study: its data source and every setting, each default written here once (the
    options of ``sweeps/real_arm.py``, :mod:`pkd_jax.experiment.config`). The source fields name
    what :func:`run` loads; a cell's stored configuration holds the data's digests, not these."""

    arm_dir: str | Path | None = None       # an <ARM>_<SN> folder (pkd_jax.recordings.dfnn4gcc.load_arm_dir)
    recordings: str | Path | None = None    # recordings of any arm in the table format (excludes arm_dir)
    dvrk_session: str | Path | None = None  # a dVRK tool session trained on (arm_dir then only tests)
    mjcf: str | Path | None = None          # with recordings: the arm's MJCF (the teacher's basis)
    limits_json: str | Path | None = None   # with recordings: a dVRK collection config with the joint limits
    tool_json: str | Path | None = None     # with dvrk_session: the tool's json (default: chosen in the folder)
    seeds: int = 10
    T_p: int = 30000
    max_epochs: int = 2000
    ablation: bool = True
    beyond: bool = False
    chunk: int | None = None      # compaction every `chunk` epochs of one vmapped call (train_many)
    group: object = "auto"        # members in lock-step groups (train_many); None: one vmapped call
    teacher_batch: int = 0        # teacher minibatches of PKD (TrainConfig.teacher_batch); 0: full batch
    choose_tp: tuple = ()
    export: str | None = None     # folder: write the selected row's model as <arm>_selected.npz
    export_dvrk_json: bool = False  # with export: also the selected model as the arm's gc json (MLSE4POL fit)
    keep_outliers: bool = False   # train and validate on rows pkd_jax.recordings.quality flags (default: excluded)
    learners: tuple = ()          # names of the registry's learners to run (default: all of the study)
    draws: int = DEFAULT_DRAWS    # bootstrap replicates of the test intervals (pkd_jax.experiment.intervals)

    OPTIONS = {
        "arm_dir": Opt("an <ARM>_<SN> folder of the DFNN4GCC layout (holds real/); with --dvrk-session its random "
                       "splits are the tests"),
        "recordings": Opt("recordings of any arm as CSV or .npz (docs/interchange.md): q1..qn (rad), u1..un, "
                          "tau1..taun (N m), split = train / valid / test...", type=Path, metavar="FILE"),
        "dvrk_session": Opt("a session folder of the dVRK gravity-compensation tool (dataCollection_info.json, "
                            "gc-<ARM>-<SN>.json, Train_Joint<k>/data_pos|data_neg/*.mat): train on its sweeps "
                            "(pkd_jax.recordings.dvrk_session)", type=Path, metavar="DIR",
                            flags=("--dvrk-session", "--dvrk-recording")),
        "mjcf": Opt("with --recordings: the arm's MJCF (hinge joints in the recordings' order); the teacher's "
                    "gravity basis is derived from it (default: the MTM's basis, for 6 joints)", type=Path),
        "limits_json": Opt("with --recordings: a dVRK dataCollection_config_customized.json with the joint limits "
                           "(default: the MJCF's joint ranges, else read off the data)", type=Path),
        "tool_json": Opt("with --dvrk-session: the json the tool identified, a path or a name in the folder (default: "
                         "gc-<ARM>-<SN>.json, else a -Trust / -notTrust variant, said on the console; "
                         "pkd_jax.recordings.dvrk_tool.tool_json)", type=Path),
        "seeds": Opt("seeds, each drawing its own initialisation and teacher samples"),
        "T_p": Opt("T^p", flags=("--teacher-samples",)),
        "max_epochs": Opt("epochs at most"),
        "ablation": Opt("skip the normalisation ablation", flags=("--no-ablation",), negate=True),
        "export": Opt("write the selected row's model as DIR/<arm>_selected.npz (pkd_jax.deploy.export; its metadata "
                      "names the row, the rule and the selection scores)", metavar="DIR"),
        "export_dvrk_json": Opt("with --export: also the selected model as DIR/gc-<ARM>-<SN>.json, its MLSE4POL fit "
                                "written into a copy of the arm's own gc json, which the dVRK console loads "
                                "(pkd_jax.deploy.dvrk_json)"),
        "beyond": Opt("also PKD-val (lambda chosen on validation), seed ensembles and the residual student"),
        "keep_outliers": Opt("train and validate on the rows the plausibility checks flag (pkd_jax.recordings.quality; "
                             "default: they are excluded and listed in results.json under data_quality)"),
        "learners": Opt("run only these learners of the registry (pkd_jax.experiment.learners.LEARNERS; default: all)",
                        type=str, metavar="NAME"),
        "draws": Opt("bootstrap replicates of the test intervals"),
        **RUN_OPTIONS,
    }

    @classmethod
    def quick(cls, **kw) -> "RealConfig":
        """The smoke-run preset: 2 seeds, 2000 teacher samples, at most 150 epochs, no ablation."""
        return cls(**{**dict(seeds=2, T_p=2000, max_epochs=150, ablation=False), **kw})

    def validate(self) -> "RealConfig":
        """The checked config (:meth:`checked_settings`, the source's paths as Paths); ValueError
        naming the option where the settings or the data source do not fit together."""
        require(self.arm_dir is None or self.recordings is None,
                "--arm-dir and --recordings exclude each other (an arm folder or recordings of any arm)")
        c = self.checked_settings()
        require(c.arm_dir is not None or c.recordings is not None or c.dvrk_session is not None,
                "give --arm-dir, --recordings or --dvrk-session")
        require(c.dvrk_session is None or c.recordings is None,
                "--dvrk-session trains on the session; --recordings cannot go with it (--arm-dir may, for tests)")
        require(c.recordings is not None or (c.mjcf is None and c.limits_json is None),
                "--mjcf and --limits-json go with --recordings")
        require(c.tool_json is None or c.dvrk_session is not None, "--tool-json goes with --dvrk-session")
        return c._replace(**{f: Path(getattr(c, f)) for f in SOURCE_FIELDS if getattr(c, f) is not None})

    def checked_settings(self) -> "RealConfig":
        """The checked settings whatever the source (``chunk`` 0 -> None, ``group`` parsed;
        :func:`run_arm` takes its data apart from the Config); ValueError naming the option."""
        check_positive(self, "seeds", "T_p", "max_epochs")
        require(self.draws >= 100, f"--draws must be >= 100, got {self.draws}")
        c = check_run_fields(self)
        require(not c.export_dvrk_json or c.export is not None, "--export-dvrk-json needs --export DIR")
        learners(c.beyond, c.learners)   # ValueError naming an unknown learner
        return c._replace(learners=tuple(c.learners))


SOURCE_FIELDS = ("arm_dir", "recordings", "dvrk_session", "mjcf", "limits_json", "tool_json")
"""The fields of :class:`RealConfig` that name its data (what :func:`run` loads)."""


class RealStudy(NamedTuple):
    arm: ArmData
    rc: RealConfig
    valid_name: str
    train: object
    valid: object         # the early-stopping part of the validation recording
    select: object        # its selection part (pkd_jax.recordings.splits.validation_roles)
    tests: dict           # short name ("N40") -> Samples
    theta: object         # the PTM
    ptm_info: dict
    init_keys: jax.Array
    ptm_sets: object      # (seeds, T_p, n) teacher samples
    base: dict
    quality: QualityReport  # implausible rows of every split (pkd_jax.recordings.quality)
    psi: object = psi_mtm   # the teacher's potential basis (the MTM's, or an MJCF arm's)
    revolute: tuple = REVOLUTE
    basis: str | None = "mtm"   # its name in the numpy predictor (None: the file cannot carry this teacher)
    rule: str | None = None     # the roles of the splits, where not those of pkd_jax.recordings.splits
    session: object = None      # the dVRK tool's session trained on (pkd_jax.recordings.dvrk_session), if any


class Cell(NamedTuple):
    """One cell of the study: its store key, learner, (cfg, hyper, grid) and stored configuration."""

    key: str
    learner: Learner
    spec: tuple
    config: dict


def prepare(arm: ArmData, rc: RealConfig, psi=None) -> RealStudy:
    """Splits, quality flags, the teacher and its samples of one arm. ``psi``: the teacher's
    potential basis (default the MTM's, for a 6-joint arm; another arm needs its own, e.g.
    :func:`pkd_jax.teacher.mjcf_basis.mjcf_potential_basis` of its MJCF)."""
    train_name = training_split(arm.splits)
    valid_name, test_names = pick_splits(arm.splits)
    n = int(arm.splits[train_name].q.shape[-1])
    if psi is None and n != 6:
        raise ValueError(f"{arm.name} has {n} joints: the MTM's teacher basis needs 6; give the arm's MJCF (--mjcf)")
    basis = "mtm" if psi is None else None
    psi = psi_mtm if psi is None else psi
    if arm.gc_json is not None and n != 6:
        raise ValueError(f"{arm.name}: a dVRK gc json describes a 6-joint MTM, the recordings have {n} joints")
    quality = check_arm(arm)
    progress(quality.summary_line())
    train, valid_all = arm.splits[train_name], arm.splits[valid_name]
    if not rc.keep_outliers:   # implausible rows leave training and validation (mask 0), reported
        train = exclude(train, quality.flags, train_name)
        valid_all = exclude(valid_all, quality.flags, valid_name)
    valid, select = validation_roles(valid_all)
    tests = {k.split("/")[-1]: arm.splits[k] for k in test_names}
    for k in test_names:   # test splits are never edited: with flagged rows, also scored without them
        if quality.flagged(k).any():
            tests[k.split("/")[-1] + "-unflagged"] = exclude(arm.splits[k], quality.flags, k)
    n_of = lambda x: int(np.asarray(x.mask).sum())  # noqa: E731
    progress(f"{arm.name}: train {train_name} ({n_of(train)}), {valid_name}: early stopping {n_of(valid)} + "
             f"selection {n_of(select)}, tests {', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}; "
             f"limits {arm.limits_source}")
    if arm.gc_json is not None:
        theta, ptm_info = from_dvrk_json(arm.gc_json), {"source": arm.gc_json.name}
    else:
        theta, ptm_info = identify_on_valid(train, valid, psi)
        ptm_info["source"] = f"least squares on {train_name}, order and ridge chosen on the even rows of {valid_name}"
    progress(f"PTM: {ptm_info}")
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(rc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, rc.T_p, arm.limits, psi))(ptm_keys)
    base = {"arm": arm.name, "seeds": rc.seeds, "T_p": rc.T_p, "max_epochs": rc.max_epochs, "cell_format": 3,
            "roles": SELECTION_RULE.format(valid=valid_name),
            "excluded_rows": {k: int(quality.flagged(k).sum()) for k in (train_name, valid_name)
                              if not rc.keep_outliers}}
    if basis is None:
        base["basis"] = list(getattr(psi, "names", [])) or repr(psi)
    return RealStudy(arm, rc, valid_name, train, valid, select, tests, theta, ptm_info, init_keys, ptm_sets, base,
                     quality, psi, (True,) * n, basis)


SESSION_RULE = ("a dVRK tool session: training on its sweeps, early stopping and grid choices on the held-out "
                "sweeps session/valid ({split_rule}); the selected row on {select}; a joint's torque counts "
                "only in the sweeps that move it (its direction known); tests: {tests}")


def prepare_session(session: DvrkSession, arm: ArmData | None, rc: RealConfig) -> RealStudy:
    """A study trained on the dVRK tool's own recordings (:mod:`pkd_jax.recordings.dvrk_session`):
    training, early-stopping and selection sweeps from the session by its rule (whole sweeps,
    :func:`~pkd_jax.recordings.dvrk_session.session_splits`), each row's torque counted only at
    its swept joint (the per-joint mask); the teacher is the json the tool identified from the
    same session; teacher samples inside the session plan's limits.

    With an arm folder ``arm``: the selected row is chosen on its validation recording
    (:func:`pkd_jax.recordings.splits.pick_splits`: ``random/N160``, MTMR_28002 ``random/N10``),
    random poses like the console's, all of its rows (early stopping is on the session's
    sweeps); the session's select sweeps train too; tests are the arm folder's other random
    splits. Without: the selected row on the held-out sweeps ``session/select``, tests on
    ``session/test``. Held-out sweeps are lines through the same few poses as the training
    sweeps, so a choice on them favours what fits those lines (docs/dvrk-tool.md measures
    this). Rows flagged by :func:`~pkd_jax.recordings.dvrk_session.check_session` leave
    training and selection."""
    if session.gc_json is None:
        raise ValueError(f"{session.path}: the session has no gc-*.json (the tool's identified json is its teacher)")
    report = check_session(session)
    progress(report.summary_line())
    samples = session.samples if rc.keep_outliers else exclude_flagged(session, report)
    parts = session_splits(session, samples=samples, test=arm is None)
    train, valid, select = parts["session/train"], parts["session/valid"], parts["session/select"]
    if arm is not None:
        if arm.name != session.name:
            raise ValueError(f"the session {session.path} is of {session.name}, the arm folder of {arm.name}")
        quality = check_arm(arm)
        valid_name, test_names = pick_splits({k: v for k, v in arm.splits.items() if k.startswith("random/")})
        select = arm.splits[valid_name] if rc.keep_outliers else exclude(arm.splits[valid_name], quality.flags, valid_name)
        train = Samples(*(np.concatenate([np.asarray(a), np.asarray(b)])
                          for a, b in zip(train, parts["session/select"])))
        tests = {k.split("/")[-1]: arm.splits[k] for k in test_names}
        for k in test_names:
            if quality.flagged(k).any():
                tests[k.split("/")[-1] + "-unflagged"] = exclude(arm.splits[k], quality.flags, k)
        split_files = {k: v for k, v in (arm.split_files or {}).items() if k in test_names + [valid_name]}
    else:
        quality = QualityReport(session.name, {}, {}, (), ("no arm folder: tested on the session's held-out sweeps",))
        valid_name, test_names = "session/select", []
        tests = {"session-test": parts[TEST_SPLIT]}
        split_files = {}
    split_files["session"] = tuple((str(session.path / f[0]), int(f[4])) for f in session.files)
    gc = read_json(session.gc_json, "the session's gc json").get("GC_controller")
    sarm = ArmData(session.name, {**parts, **({} if arm is None else {k: arm.splits[k] for k in [valid_name] + test_names})},
                   session.limits, "the session's sweep plan (dataCollection_info.json)", session.gc_json,
                   gc if isinstance(gc, dict) else None, split_files)
    n_of = lambda x: int(np.asarray(x.mask).sum())  # noqa: E731
    progress(f"{session.name}: session {session.path.name}: train {n_of(train)}, early stopping {n_of(valid)}, "
             f"selection {n_of(select)} joint torques (rows x known joints); tests "
             f"{', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}")
    theta = from_dvrk_json(session.gc_json)
    ptm_info = {"source": f"{session.gc_json.name} (the dVRK tool's json of the session)"}
    rule = SESSION_RULE.format(split_rule=SPLIT_RULE,
                               select=f"{valid_name} of the arm folder (all rows)" if arm is not None else
                               "the held-out sweeps session/select",
                               tests="the other random splits of the arm folder" if arm is not None
                               else "the held-out sweeps session/test")
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(rc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, rc.T_p, session.limits, psi_mtm))(ptm_keys)
    base = {"arm": session.name, "seeds": rc.seeds, "T_p": rc.T_p, "max_epochs": rc.max_epochs, "cell_format": 3,
            "roles": rule, "session": session.path.name,
            "excluded_entries": 0 if rc.keep_outliers else int(np.asarray(report.flagged()).sum())}
    return RealStudy(sarm, rc, valid_name, train, valid, select, tests, theta, ptm_info,
                     init_keys, ptm_sets, base, quality, psi_mtm, REVOLUTE, "mtm", rule, session)


def session_inputs(st: RealStudy) -> dict[str, str]:
    """Digests of what a session study's cells depend on beyond its files: the per-joint masks
    of the rows that train, early-stop and select (the tool's dropped poses, the flags) and the
    tool's json (the teacher)."""
    masks = {k: np.asarray(s.mask) for k, s in (("train", st.train), ("valid", st.valid), ("select", st.select))}
    return {"session_masks": array_digest(np.concatenate([m.reshape(-1) for m in masks.values()])),
            "tool_json": file_digest(st.arm.gc_json)}


def tool_reproduction(session: DvrkSession, tests: dict) -> dict:
    """The dVRK tool's identification replayed on the session's own sweeps
    (:func:`pkd_jax.teacher.dvrk_tool_fit.reproduction_report`: ``mlse.m`` for the MATLAB layout,
    the ROS 2 port's ``identify_params`` for the npz layout) against the json of the session,
    both scored on the study's test splits: the check that the reader reads what the tool read."""
    gc = read_json(session.gc_json, "the session's gc json")
    if not isinstance(gc.get("lse"), dict):
        why = f"{session.gc_json.name} has no 'lse' section (the tool's fit settings): the identification cannot be replayed"
        progress(f"WARNING {why}")
        return {"skipped": why}
    info, sweeps, layout = read_sweeps(session.path)
    rep = reproduction_report(sweeps, gc, json_vector(gc), tests, variant="python" if layout == "ros2" else "matlab")
    test = "; ".join(f"{k} {v['reproduced_avg_rrmse']:.2f} vs the json's {v['tool_json_avg_rrmse']:.2f} %"
                     for k, v in rep["test"].items())
    progress(f"the tool's identification replayed on {session.path.name} ({layout} layout): {rep['n_agree']}/"
             f"{rep['n_params']} parameters within 1 % of {session.gc_json.name} (largest relative difference "
             f"{rep['max_rel_diff']:.2g}); {test}")
    return {"layout": layout, **rep}


def study_cells(st: RealStudy, prof: Profile = REAL) -> list[Cell]:
    """Every cell: the registry's learners, then the normalisation ablation of PKD."""
    rc = st.rc
    kw = dict(revolute=st.revolute, max_epochs=rc.max_epochs, beyond=rc.beyond, T_p=rc.T_p, choose_tp=rc.choose_tp,
              teacher_batch=rc.teacher_batch)
    lns = learners(rc.beyond, rc.learners)
    if rc.ablation:
        pkd = learner("PKD")
        lns += [pkd._replace(name=f"PKD_norm_{k}", grid="paper", rows=(("base", k),), beyond_rows=(),
                             flags=(("normalise_inputs", ni), ("normalise_outputs", no)))
                for k, (ni, no) in ABLATION.items()]
    out = []
    for ln in lns:
        cfg, hp, grid = spec = cell_spec(ln, prof, **kw)
        conf = {**st.base, "cfg": config_record(cfg), "hyper": hp, "grid": grid, "residual": ln.residual}
        out.append(Cell(ln.name, ln, spec, conf))
    return out


VALID = "valid"
"""Key of the early-stopping part among a cell's row sets (beside the test splits' short names)."""
SELECT = "select"
"""Key of the selection part among a cell's row sets."""
COMBINED = "PKD+residual-ensemble"
COMBINED_REASON = "the combination of two ensembles was added after a test miss on one real arm"
COMBINED_CONFIRMED = CONFIRMED_BLIND
"""The one combination row; it is test-informed (not a ``selected`` candidate)."""


def save_members(path: Path, res, pred: dict) -> None:
    """Write a cell's members (:func:`pkd_jax.experiment.store.members_path`): every member's
    parameters and statistics and every member's predictions on every split (for the model
    export and the test intervals)."""
    leaves = jax.tree.leaves((res.params, res.stats))
    write_members(path, {**{f"leaf{i}": x for i, x in enumerate(leaves)},
                         **{f"pred_{k}": np.asarray(v, np.float32) for k, v in pred.items()}})


def load_members(path: Path, cfg) -> tuple:
    """(params, stats) of a cell written by :func:`save_members`; ``cfg`` (its TrainConfig) gives
    the pytree structure."""
    treedef = jax.tree.structure((init_params(jax.random.PRNGKey(0), cfg), fit_stats_template(cfg)))
    z = read_members(path, "leaf")
    if z is None:
        raise FileNotFoundError(f"{path}: the cell's members file is missing or unreadable (rerun with --recompute)")
    return jax.tree.unflatten(treedef, [z[str(i)] for i in range(treedef.num_leaves)])


@functools.lru_cache(maxsize=16)
def _member_predictions(path: str, mtime_ns: int) -> dict:
    z = read_members(path, "pred_")
    if z is None:
        raise FileNotFoundError(f"{path}: the cell's members file is missing or unreadable (rerun with --recompute)")
    return z


def member_predictions(path: Path) -> dict:
    """{split: (seeds, G, N, n) predictions} of a cell written by :func:`save_members`, read once
    per version of the file (the intervals and the uncertainty ask for them many times)."""
    return _member_predictions(str(path), Path(path).stat().st_mtime_ns)


def fit_stats_template(cfg):
    """The unit :class:`~pkd_jax.core.types.Stats` of ``cfg`` (mu 0, sigma 1): the structure of
    its statistics, and the statistics of a net that passes its output through."""
    e, n = encoded_dim(cfg.revolute), len(cfg.revolute)
    return Stats(np.zeros(e), np.ones(e), np.zeros(n), np.ones(n))


def train_cell(st: RealStudy, ln: Learner, spec: tuple, out: Path) -> dict:
    """All seeds x the grid of one learner in one vmapped call; rows per split (the test splits
    and the two validation parts); the members kept beside the cell (:func:`members_path`)."""
    cfg, hp, grid = spec
    sets = {**st.tests, VALID: st.valid, SELECT: st.select}
    err, verr, pred, res, t = train_grid(cfg, hp, grid, st.init_keys, repeat(st.train, st.rc.seeds),
                                         repeat(st.valid, st.rc.seeds), sets, st.revolute,
                                         st.ptm_sets if uses_teacher(ln) else None,
                                         st.theta if ln.residual else None, st.psi, chunk=st.rc.chunk, group=st.rc.group)
    save_members(members_path(out, ln.name), res, pred)
    pick = choose_on_valid(verr)
    cell = {"rows": {k: grid_rows(err[k], verr, pred[k], s) for k, s in sets.items()}, "timing": t,
            "stop_epoch": np.asarray(res.stop_epoch).tolist(), "best_epoch": np.asarray(res.best_epoch).tolist(),
            "valid_rrmse_runs": (100 * verr).round(4).tolist(),
            # the mean prediction of the validation-chosen members per split (ensemble combinations)
            "ens_pred": {k: pred[k][np.arange(st.rc.seeds), pick].mean(0).astype(np.float32).tolist()
                         for k in sets}}
    n_g = len(grid)
    curves(np.asarray(res.train_curve)[::n_g], np.asarray(res.valid_curve)[::n_g], f"{st.arm.name} {ln.name}",
           out / f"curves_{ln.name}.png")
    progress(f"{ln.name}: {describe_timing(t)}, epochs {cell['stop_epoch']}")
    return cell


def _rows_of(st: RealStudy, cells: list[Cell], done: dict, split: str, samples) -> tuple[dict, dict]:
    """(table, ablation) of one split: the PTM row, every learner's rows (registry names), the
    PKD+residual-ensemble combination (with --beyond) and the normalisation ablation."""
    ptm = rrmse(ptm_predict(st.theta, samples.q, samples.u, st.psi), samples.tau, samples.mask)
    table = {"PTM": summarise(np.asarray(ptm)[None])}
    ablation = {}
    for c in cells:
        r = done[c.key]["rows"][split]
        for rk, row in c.learner.row_names(st.rc.beyond).items():
            (ablation if c.key.startswith("PKD_norm_") else table)[row] = r[rk]
        if c.key == "PKD" and st.rc.ablation:
            ablation["both"] = r["base"]
    if st.rc.beyond and {"PKD", "residual"} <= set(done):
        # PKD-val ensemble and residual-ensemble together: the mean of all 2 x seeds members
        both = np.stack([np.asarray(done[n]["ens_pred"][split]) for n in ("PKD", "residual")])
        table[COMBINED] = summarise(ensemble_rrmse(both, samples.tau, samples.mask)[None])
    return table, ablation


def test_informed_rows(st: RealStudy, cells: list[Cell], confirmed: bool = False) -> dict:
    """{row: reason} of the rows whose rule or setting was chosen after a look at test numbers
    and that no later test confirmed (the fenced rows, no candidates of ``selected``); with
    ``confirmed`` those that a later test did confirm, {row: (reason, confirmation)}."""
    pick = (lambda ln: bool(ln.confirmed)) if confirmed else (lambda ln: not ln.confirmed)  # noqa: E731
    info = (lambda ln: (ln.test_informed, ln.confirmed)) if confirmed else (lambda ln: ln.test_informed)  # noqa: E731
    out = {row: info(c.learner) for c in cells if c.learner.test_informed and pick(c.learner)
           for row in c.learner.row_names(st.rc.beyond).values()}
    if st.rc.beyond and {"PKD", "residual"} <= {c.key for c in cells} and confirmed == bool(COMBINED_CONFIRMED):
        out[COMBINED] = (COMBINED_REASON, COMBINED_CONFIRMED) if confirmed else COMBINED_REASON
    return out


# ------------------------------------------------------------------ rows as members (export, intervals)
def _row_source(st: RealStudy, cells: list[Cell], row: str):
    """(cell, grid_rows key) that reports ``row``, or None for the PTM and the combination."""
    for c in cells:
        for rk, name in c.learner.row_names(st.rc.beyond).items():
            if name == row and not c.key.startswith("PKD_norm_"):
                return c, rk
    return None


def _runs_of(rk: str, verr: np.ndarray) -> tuple[np.ndarray, bool]:
    """(run indices seed * G + g, ensemble?) of the members behind a grid_rows key: "base" /
    "val" are one member per seed (the row is their mean RRMSE), the "_ens" keys one predictor
    (the mean of those members' predictions)."""
    verr = np.asarray(verr)
    seeds, n_g = verr.shape
    pick = choose_on_valid(verr)
    if rk in ("base", "base_ens"):
        runs = np.arange(seeds) * n_g
    elif rk in ("val", "val_ens"):
        runs = np.arange(seeds) * n_g + pick
    elif rk == "val2_ens":
        two = np.argsort(verr, axis=-1, kind="stable")[:, :2]
        runs = np.concatenate([np.arange(seeds) * n_g + two[:, 0], np.arange(seeds) * n_g + two[:, 1]])
    else:
        raise ValueError(f"no members for the row kind {rk!r}")
    return runs, rk.endswith("_ens")


def row_predictions(st: RealStudy, cells: list[Cell], done: dict, out: Path, row: str, split: str) -> np.ndarray:
    """(M, N, n) predictions behind one row on one split: M seeds for a per-seed row, 1 for the
    PTM and for an ensemble (its mean prediction)."""
    s = st.tests[split] if split in st.tests else {VALID: st.valid, SELECT: st.select}[split]
    if row == "PTM":
        return np.asarray(ptm_predict(st.theta, s.q, s.u, st.psi))[None]
    if row == COMBINED:
        return np.stack([np.asarray(done[n]["ens_pred"][split]) for n in ("PKD", "residual")]).mean(0)[None]
    c, rk = _row_source(st, cells, row)
    pred = member_predictions(members_path(out, c.key))[split]
    flat = pred.reshape(-1, *pred.shape[2:])
    runs, ens = _runs_of(rk, done[c.key]["valid_rrmse_runs"])
    p = flat[runs]
    return p.mean(0, keepdims=True) if ens else p


def _intervals(st: RealStudy, cells: list[Cell], done: dict, out: Path, chosen: str) -> dict:
    """Per test split: the bootstrap interval of the headline rows and of their differences."""
    heads = [r for r in ("PTM", "LfS", "PKD", chosen) if r == "PTM" or _row_source(st, cells, r) or r == COMBINED]
    heads = list(dict.fromkeys(heads))
    res = {}
    for k, s in st.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:   # e.g. a test split whose every row is flagged, unflagged
            res[k] = {"rows": {}, "differences": {}, "note": "no row to score"}
            continue
        errs = {r: row_errors(row_predictions(st, cells, done, out, r, k), np.asarray(s.tau), np.asarray(s.mask))
                for r in heads}
        rows = {r: bootstrap_row(e, st.rc.draws, seed=1) for r, e in errs.items()}
        diffs = {}
        for a, b in (("PKD", "LfS"), ("PKD", "PTM"), ("LfS", "PTM"), (chosen, "PTM")):
            if a in errs and b in errs and a != b:
                diffs[f"{a} - {b}"] = bootstrap_difference(errs[a], errs[b], st.rc.draws, seed=2)
        res[k] = {"rows": rows, "differences": diffs}
    return res


# ------------------------------------------------------------------ at rest: the controller with xi = 0
def controller_settings(st: RealStudy) -> tuple[GCSettings, list[str]]:
    """(settings, defaulted fields) of the controller that runs this arm's models: the arm's own
    dVRK json (:func:`pkd_jax.deploy.settings.settings_from_dvrk`), or the defaults for an arm of
    other than 6 joints; the settings an exported model carries."""
    n = len(st.revolute)
    return settings_from_dvrk(st.arm.gc_controller) if n == 6 else default_settings(n)


def at_rest(pos, neg, s: GCSettings) -> np.ndarray:
    """The command of a released arm: eq. 23 with dq = 0 (so xi = 0), i.e. tau_c = (tau+ + tau-) / 2
    (eq. 21) clamped to the safe torque limits of ``s``; batched over leading axes."""
    pos = np.asarray(pos, np.float32)
    return np.asarray(command(pos, np.asarray(neg, np.float32), np.zeros_like(pos), s))


def _row_sets(st: RealStudy) -> dict:
    """Every row set of a cell: the test splits and the two validation parts."""
    return {**st.tests, VALID: st.valid, SELECT: st.select}


def both_directions(st: RealStudy, cells: list[Cell], out: Path) -> dict:
    """{cell: {split: (tau+, tau-)}}, each (seeds, G, N, n): both directions of every member of every
    learner cell (not the ablation's) on every row set, from the members' stored parameters
    (:func:`load_members`), a residual member with its teacher's two directions added."""
    res = {}
    for c in cells:
        if c.key.startswith("PKD_norm_"):
            continue
        params, stats = load_members(members_path(out, c.key), c.spec[0])
        shape = (st.rc.seeds, len(c.spec[2]))
        res[c.key] = {}
        for k, s in _row_sets(st).items():
            off = ptm_both(st.theta, jnp.asarray(s.q), st.psi) if c.learner.residual else None
            pos, neg = predict_both_runs(params, stats, s.q, st.revolute, off)
            res[c.key][k] = (pos.reshape(*shape, *pos.shape[1:]), neg.reshape(*shape, *neg.shape[1:]))
    return res


def rest_predictions(st: RealStudy, cells: list[Cell], done: dict, both: dict, row: str, split: str) -> np.ndarray:
    """(M, N, n) commands at rest (:func:`at_rest`) behind one row on one split: M seeds for a
    per-seed row, 1 for the PTM and for an ensemble, whose command is that of its members' mean
    tau+ and tau- (the mean is what the exported file predicts; the clamp acts on it)."""
    s = _row_sets(st)[split]
    settings, _ = controller_settings(st)
    if row == "PTM":
        return at_rest(*ptm_both(st.theta, jnp.asarray(s.q), st.psi), settings)[None]
    if row == COMBINED:   # the mean of the two ensembles (equal member counts: the mean of all members)
        parts = [_members_both(st, cells, done, both, r, split) for r in ("ensemble", "residual-ensemble")]
        return at_rest(*(np.mean([p[i].mean(0) for p in parts], 0) for i in (0, 1)), settings)[None]
    pos, neg = _members_both(st, cells, done, both, row, split)
    c, rk = _row_source(st, cells, row)
    if rk.endswith("_ens"):
        return at_rest(pos.mean(0), neg.mean(0), settings)[None]
    return at_rest(pos, neg, settings)


def _members_both(st, cells, done, both, row, split):
    """(tau+, tau-), each (M, N, n), of the members behind a learner row (:func:`_runs_of`)."""
    c, rk = _row_source(st, cells, row)
    pos, neg = both[c.key][split]
    runs, _ = _runs_of(rk, done[c.key]["valid_rrmse_runs"])
    flat = lambda a: a.reshape(-1, *a.shape[2:])[runs]  # noqa: E731
    return flat(pos), flat(neg)


def rest_table(st: RealStudy, cells: list[Cell], done: dict, both: dict, split: str) -> dict:
    """{row: summary} at rest on one split (:func:`rest_predictions` against the measured
    holding torque): every row of the direction table but the ablation's, per-seed rows as mean
    +- std over seeds, ensembles as one predictor."""
    s = _row_sets(st)[split]
    rows = ["PTM"] + [name for c in cells if c.key in both for name in c.learner.row_names(st.rc.beyond).values()]
    if st.rc.beyond and {"PKD", "residual"} <= set(both):
        rows.append(COMBINED)
    return {r: summarise(np.asarray(rrmse_runs(jnp.asarray(rest_predictions(st, cells, done, both, r, split)),
                                               s.tau, s.mask))) for r in rows}


def _rest_intervals(st: RealStudy, cells: list[Cell], done: dict, both: dict, chosen: str) -> dict:
    """Per test split at rest: bootstrap intervals of the PTM, PKD and ``selected`` rows and of
    PKD - PTM and selected - PTM."""
    heads = list(dict.fromkeys(r for r in ("PTM", "PKD", chosen) if r == "PTM" or r == COMBINED
                               or _row_source(st, cells, r)))
    res = {}
    for k, s in st.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:
            res[k] = {"rows": {}, "differences": {}, "note": "no row to score"}
            continue
        errs = {r: row_errors(rest_predictions(st, cells, done, both, r, k), np.asarray(s.tau), np.asarray(s.mask))
                for r in heads}
        diffs = {f"{a} - PTM": bootstrap_difference(errs[a], errs["PTM"], st.rc.draws, seed=2)
                 for a in ("PKD", chosen) if a in errs and a != "PTM"}
        res[k] = {"rows": {r: bootstrap_row(e, st.rc.draws, seed=1) for r, e in errs.items()}, "differences": diffs}
    return res


UNCERTAINTY_ROW = "PKD-val"
"""The members whose spread is the per-pose uncertainty: every seed's validation-chosen PKD
(the ``ensemble`` row is their mean)."""
BAND_ROW = "ensemble"
"""The row whose exported file carries the calibrated band: the mean of the :data:`UNCERTAINTY_ROW`
members, the same runs."""


def uncertainty(st: RealStudy, cells: list[Cell], done: dict, out: Path, level: float = 0.9) -> dict | None:
    """Per-pose uncertainty of the ``ensemble`` row (:mod:`pkd_jax.experiment.uncertainty`): the
    members' spread and their gap to the teacher, scaled on the selection rows so that the
    nominal band covers ``level`` there (``scale``, per joint); coverage and sharpness on every
    test split, and per test split the band along its rows (``out/band_<split>.png``,
    :func:`pkd_jax.experiment.plots.band_along`)."""
    if _row_source(st, cells, UNCERTAINTY_ROW) is None:
        return None
    if st.select.per_joint:
        return {"members": UNCERTAINTY_ROW, "level": level, "splits": {},
                "note": "the selection rows know one joint's direction each: a band per joint is not scaled on them"}
    n_sel = int(np.asarray(st.select.mask).sum())
    if n_sel < min_rows(level):
        return {"members": UNCERTAINTY_ROW, "level": level, "splits": {},
                "note": f"{n_sel} selection rows: too few to scale a {100 * level:.0f} % band"}
    pr = lambda k: row_predictions(st, cells, done, out, UNCERTAINTY_ROW, k)  # noqa: E731
    ptm = lambda s: np.asarray(ptm_predict(st.theta, s.q, s.u, st.psi))  # noqa: E731
    sel_pred, sel_ptm = pr(SELECT), ptm(st.select)
    res = {}
    for k, s in st.tests.items():
        keep = np.asarray(s.mask) > 0
        if not keep.any():
            continue
        pred, teacher, tau = pr(k), ptm(s), np.asarray(s.tau)
        res[k] = calibration_report(sel_pred, np.asarray(st.select.tau), pred, tau, sel_ptm, teacher, level=level,
                                    mask_sel=np.asarray(st.select.mask), mask_test=np.asarray(s.mask))
        res[k]["against_constant_bands"] = compare_bands(sel_pred, np.asarray(st.select.tau), pred, tau, sel_ptm,
                                                         teacher, level=level, mask_sel=np.asarray(st.select.mask),
                                                         mask_test=np.asarray(s.mask), draws=st.rc.draws)
        mean, spread = ensemble_spread(pred[:, keep], teacher[keep])
        band_along(out / f"band_{k}.png", tau[keep], mean, *band(mean, spread, res[k]["scale"]),
                   f"{st.arm.name}, test {k}: the {UNCERTAINTY_ROW} members' {100 * level:.0f} % band "
                   f"(scaled on the selection rows)")
    u = {"members": UNCERTAINTY_ROW, "level": level, "splits": res}
    if res:   # the scale sees the selection rows only: the same for every test split
        u["scale"] = next(iter(res.values()))["scale"]
    return u


def export_selected(st: RealStudy, cells: list[Cell], done: dict, out: Path, chosen: str, selection: dict,
                    uncertainty: dict | None = None) -> Path:
    """Write the ``selected`` row's model as ``<export>/<arm>_selected.npz``: a per-seed row as
    its seed best on the early-stopping rows, an ensemble row as all its members, a residual
    row with the PTM as its base, the PTM itself as a file whose nets are zero on the PTM, and the
    combination :data:`COMBINED` (the mean of the ``ensemble`` and ``residual-ensemble``
    predictions) as the members of both with half the PTM as the base: the mean over the 2 x
    seeds members plus PTM(theta / 2) is exactly that mean, eq. 20 being linear in theta.

    The :data:`BAND_ROW` row also carries the study's PTM as the gap teacher of its spread and,
    given the study's ``uncertainty`` (:func:`uncertainty`), the calibrated band's scale and
    level, so that :meth:`pkd_jax.deploy.numpy_model.NumpyModel.band` gives the band the study
    reports (where the teacher cannot go into the file, neither does the scale)."""
    arm = st.arm
    settings, defaulted = controller_settings(st)
    meta = {"arm": arm.name, "row": chosen, "reason": selection["rule"], "selection_scores": selection["scores"],
            "valid_split": st.valid_name, "controller_defaulted": defaulted, "ptm": st.ptm_info}
    path = Path(st.rc.export) / f"{arm.name}_selected.npz"
    src = None if chosen in ("PTM", COMBINED) else _row_source(st, cells, chosen)
    needs_base = chosen in ("PTM", COMBINED) or (src is not None and src[0].learner.residual)
    if needs_base and st.basis is None:
        raise ValueError(f"{arm.name}: the selected row {chosen} needs its teacher in the model file, and the numpy "
                         f"predictor runs only the MTM's basis; this arm's teacher cannot be exported")
    if chosen == "PTM":   # one member whose nets are zero (its output 0 N m) on the PTM base
        cfg = next(c.spec[0] for c in cells if c.spec[0].net == "dual")
        zero = jax.tree.map(lambda x: np.zeros((1, *np.shape(x))), init_params(jax.random.PRNGKey(0), cfg))
        unit = jax.tree.map(lambda x: x[None], fit_stats_template(cfg))   # mu 0, sigma 1
        export_ensemble(path, zero, unit, st.revolute, arm.limits, settings,
                        {**meta, "method": "PTM", "note": "zero nets on the PTM base: the file is the teacher"},
                        base=st.theta)
    elif chosen == COMBINED:
        parts = []
        for row in ("ensemble", "residual-ensemble"):
            c, rk = _row_source(st, cells, row)
            params, stats = load_members(members_path(out, c.key), c.spec[0])
            runs, _ = _runs_of(rk, done[c.key]["valid_rrmse_runs"])
            parts.append((jax.tree.map(lambda x: np.asarray(x)[runs], (params, stats)), c.key, runs.tolist()))
        (p0, s0), (p1, s1) = parts[0][0], parts[1][0]
        both = jax.tree.map(lambda a, b: np.concatenate([a, b]), (p0, s0), (p1, s1))
        half = type(st.theta)(*(0.5 * np.asarray(t, np.float64) for t in st.theta))
        export_ensemble(path, both[0], both[1], st.revolute, arm.limits, settings,
                        {**meta, "method": chosen, "learners": [k for _, k, _ in parts],
                         "runs": [r for _, _, r in parts], "members": int(sum(len(r) for _, _, r in parts)),
                         "note": "the members of ensemble and residual-ensemble on half the PTM as the base"},
                        base=half)
    else:
        c, rk = src
        params, stats = load_members(members_path(out, c.key), c.spec[0])
        runs, ens = _runs_of(rk, done[c.key]["valid_rrmse_runs"])
        if not ens:   # a per-seed row: its seed best on the early-stopping rows
            v = np.asarray(done[c.key]["valid_rrmse_runs"]).reshape(-1)
            runs = runs[[int(np.argmin(v[runs]))]]
        sel = lambda t: jax.tree.map(lambda x: np.asarray(x)[runs], t)  # noqa: E731
        spread = {}
        if chosen == BAND_ROW and st.basis is not None:
            spread["teacher"] = st.theta
            meta["spread"] = {"members": UNCERTAINTY_ROW, "gap_teacher": "the study's PTM"}
            if uncertainty is not None and "scale" in uncertainty:
                spread.update(band_scale=uncertainty["scale"], band_level=uncertainty["level"])
                meta["spread"]["band"] = "scaled on the selection rows (calibration_report)"
        export_ensemble(path, sel(params), sel(stats), st.revolute, arm.limits, settings,
                        {**meta, "method": chosen, "learner": c.key, "members": len(runs),
                         "runs": runs.tolist(), "hyper": c.spec[1], "grid": c.spec[2]},
                        base=st.theta if c.learner.residual else None, **spread)
    progress(f"exported the selected row {chosen} to {path} (controller settings defaulted: {defaulted or 'none'})")
    return path


def console_limits(arm: ArmData) -> JointLimits:
    """The travel over which the dVRK console evaluates the json: the MTM's joint ranges and its
    joint 2 + joint 3 coupling (:data:`pkd_jax.arms.mtm.MTM_LIMITS`, a right arm; an MTML's
    mirrored, joints 1, 4, 6; the coupling's joints are not mirrored), each widened to the arm's
    own collection box (and its coupling limit) where that reaches further."""
    lo, hi = np.asarray(MTM_LIMITS.lower, np.float64), np.asarray(MTM_LIMITS.upper, np.float64)
    if arm.name.upper().startswith("MTML"):
        lo, hi = np.where(MTML_TO_SIM < 0, -hi, lo), np.where(MTML_TO_SIM < 0, -lo, hi)
    box = arm.limits
    c_lo, c_hi = MTM_LIMITS.coupling_lower, MTM_LIMITS.coupling_upper
    if box.coupling is not None and tuple(box.coupling) == tuple(MTM_LIMITS.coupling):
        c_lo, c_hi = min(c_lo, box.coupling_lower), max(c_hi, box.coupling_upper)
    return JointLimits(np.minimum(lo, box.lower), np.maximum(hi, box.upper), MTM_LIMITS.coupling, float(c_lo),
                       float(c_hi))


def outside_box(limits: JointLimits, q) -> np.ndarray:
    """Rows of ``q`` (N, n) outside ``limits`` (e.g. the collection box): a joint outside its
    range, or the coupled joints' sum (joint 2 + joint 3 of an MTM) outside the coupling limit."""
    q = np.asarray(q, np.float64)
    out = np.any((q < np.asarray(limits.lower) - 1e-9) | (q > np.asarray(limits.upper) + 1e-9), axis=1)
    if limits.coupling is not None:
        i, j = limits.coupling
        t = q[:, i] + q[:, j]
        out |= (t < limits.coupling_lower - 1e-9) | (t > limits.coupling_upper + 1e-9)
    return out


CONSOLE_TRAVEL_POSES = 20000
"""Poses drawn over the console's travel (:func:`console_limits`) to find where an export departs
from the tool's json outside the recorded box."""


def _per_joint_fraction(flags: np.ndarray, mask: np.ndarray) -> list:
    """Per joint the fraction of weighted entries (mask (N,) or (N, n)) where ``flags`` (N, n) holds."""
    w = np.broadcast_to(joint_mask(np.asarray(mask, np.float64), 2), flags.shape) > 0
    return [round(float(v), 4) for v in (flags & w).sum(0) / np.maximum(w.sum(0), 1)]


def console_scores(s, tool, exported, model_both, draws: int) -> dict:
    """One test split ``s`` in the console's terms (:data:`pkd_jax.deploy.console.MODES`): per mode
    the avg RRMSE (%) of the tool's json (its :class:`~pkd_jax.deploy.console.Console` ``tool``),
    the exported json (``exported``) and the selected model (``model_both`` = its (tau+, tau-) at
    the split's poses, through the exported json's blend and limits: at rest its eq. 23 with
    xi = 0; also clamped by the tool's limits, ``selected_model_tool_limits``), the paired 95 %
    intervals of exported - tool and selected - tool (both ways of clamping), and per joint the
    fraction of entries each json's clamp changes; also the fraction of the measured torques
    outside each json's safe limits."""
    q, u, tau, mask = (np.asarray(x, np.float64) for x in (s.q, s.u, s.tau, s.mask))
    dirs = {"tool": console.directions(tool, q), "exported": console.directions(exported, q), "model": model_both,
            "model_tool_limits": model_both}
    cons = {"tool": tool, "exported": exported, "model": exported, "model_tool_limits": tool}
    out = {}
    for mode in console.MODES:
        pred = {k: console.mode_output(cons[k], mode, *dirs[k], u) for k in dirs}
        raw = {k: console.mode_output(cons[k], mode, *dirs[k], u, clamp=False) for k in ("tool", "exported")}
        errs = {k: row_errors(p, tau, mask) for k, p in pred.items()}
        score = lambda k: round(float(100 * np.mean(np.asarray(rrmse(jnp.asarray(pred[k]), s.tau, s.mask)))), 3)  # noqa: E731
        out[mode] = {"exported_json": score("exported"), "dvrk_tool_json": score("tool"),
                     "selected_model": score("model"),
                     "exported - tool": bootstrap_difference(errs["exported"], errs["tool"], draws, seed=3),
                     "selected - tool": bootstrap_difference(errs["model"], errs["tool"], draws, seed=3),
                     "selected_model_tool_limits": score("model_tool_limits"),
                     "selected (tool limits) - tool": bootstrap_difference(errs["model_tool_limits"], errs["tool"], draws,
                                                                           seed=3),
                     "clamped_fraction": {"exported_json": _per_joint_fraction(console.clamped(exported, raw["exported"]), mask),
                                          "dvrk_tool_json": _per_joint_fraction(console.clamped(tool, raw["tool"]), mask)}}
    out["measured_outside_limits"] = {"exported_json": _per_joint_fraction(console.clamped(exported, tau), mask),
                                      "dvrk_tool_json": _per_joint_fraction(console.clamped(tool, tau), mask)}
    return out


def export_dvrk(st: RealStudy, model_path: Path, n_poses: int = 20000, draws: int | None = None) -> dict:
    """The selected model as the dVRK console's gc json, chosen for what the console applies
    (:func:`pkd_jax.deploy.export_choice.choose_export` with the tool json's
    :class:`~pkd_jax.deploy.console.Console`): fits towards the tool's parameters in the per-joint
    weights of avg RRMSE, to the model's eq. 20 torques or to the console's two parts of the model
    (its mean at rest, its blend at the saturation velocity), on ``n_poses`` poses inside the
    limits, mixed with the measured training rows; chosen on the selection rows by the console's
    ``eq20``, ``rest`` and ``moving`` scores, none worse than the tool's json, "the tool's json
    unchanged" among the candidates (fewer than 40 selection rows: the tool's json). Safe torque
    limits by the tool's rule over the training rows (:func:`pkd_jax.deploy.export_choice.safe_limits`;
    the tool's own where its json unchanged is chosen, as it was scored);
    a joint departing from the tool's json by more than half the safe band on the console's
    travel outside the recorded box (:func:`console_limits`, :func:`outside_box`) falls back to
    the tool's polynomials. Written (float64) into a copy of the arm's own json
    (``<export>/gc-<ARM>-<SN>.json``), read back with the project's reader, and scored on every
    test split beside the model and the tool's json: eq. 20 as before (``test_avg_rrmse``,
    ``intervals``) and in the console's terms (``console.<mode>.<split>``, :func:`console_scores`);
    also on the test rows outside the collection box, and the largest difference to the tool's
    json over the console's travel."""
    if st.arm.gc_json is None:
        raise ValueError(f"{st.arm.name}: --export-dvrk-json needs the arm's gc-*.json as the template (none found)")
    m = load_model(model_path)
    both = lambda q: tuple(np.stack(x) for x in zip(*(m.predict_both(qi) for qi in np.asarray(q, np.float64))))  # noqa: E731
    degrees = template_degrees(st.arm.gc_json)
    tool_doc = read_json(st.arm.gc_json, "the arm's gc json")
    v = json_vector(tool_doc)   # the json's own float64 numbers: "unchanged" writes them back as they were
    p = (v.size - N_GRAVITY) // 2
    theta_tool = type(st.theta)(v[:N_GRAVITY], v[N_GRAVITY:N_GRAVITY + p].reshape(6, -1),
                                v[N_GRAVITY + p:].reshape(6, -1))
    tool = console.make_console(theta_tool, tool_doc, str(st.arm.gc_json))
    limits = safe_limits(st.train, tool.lower, tool.upper)
    theta, choice = choose_export(theta_tool, both, st.train, st.select, st.arm.limits, template_degrees=degrees,
                                  n_poses=n_poses, seed=0, console=tool, export_limits=limits)
    if "note" in choice:
        progress(f"{st.arm.name}: exported json: {choice['note']}")
    if choice["chosen"]["index"] == 0:   # the tool's json unchanged, as it was scored: its own limits
        limits = (tool.lower.copy(), tool.upper.copy())
    travel = console_limits(st.arm)
    q_travel = np.asarray(sample_q(jax.random.PRNGKey(3), CONSOLE_TRAVEL_POSES, travel), np.float64)
    q_out = q_travel[outside_box(st.arm.limits, q_travel)]
    theta, off_travel = fall_back_outside(theta, theta_tool, q_out, tool.upper - tool.lower)
    fit = fit_error(theta, both, st.arm.limits)
    diff = max_difference(theta, theta_tool, travel)
    diff["fraction_of_band"] = [round(float(d / b), 6) if b > 0 else None
                                for d, b in zip(diff["max_abs_Nm"], tool.upper - tool.lower)]
    path = Path(st.rc.export) / dvrk_json_name(st.arm.name)
    chosen = {k: choice[k] for k in ("chosen", "fallback_joints", "tool", "final", "rms_Nm", "n_poses", "seed",
                                     "n_select_rows", "rule", "note") if k in choice}
    safe = {"lower": [float(v) for v in limits[0]], "upper": [float(v) for v in limits[1]],
            "rule": ("per joint min / max of the measured training torques, never narrower than the tool json's"
                     if choice["chosen"]["index"] != 0 else "the tool json's (its json unchanged was chosen)")}
    write_dvrk_json(theta, st.arm.gc_json, path, {"model": Path(model_path).name, "row": m.meta.get("row"),
                                                   "rule": "choose_export on the selection rows", "choice": chosen,
                                                   "safe_limits": safe, "outside_box_fallback": off_travel,
                                                   "fit_rrmse_vs_model": fit}, limits=limits)
    back = from_dvrk_json(path)
    exported = console.make_console(back, read_json(path, "the exported gc json"), str(path))
    scores, intervals, outside, on_console = {}, {}, {}, {mode: {} for mode in console.MODES}
    draws = st.rc.draws if draws is None else draws
    for k, s in st.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:
            continue
        q, u, tau = (np.asarray(x, np.float64) for x in (s.q, s.u, s.tau))
        mb = both(q)
        pm = np.where(u > 0.5, *mb)
        pj, pt = np.asarray(ptm_predict(back, s.q, s.u)), np.asarray(ptm_predict(st.theta, s.q, s.u))
        row = lambda pred: round(float(100 * np.mean(np.asarray(rrmse(pred, s.tau, s.mask)))), 3)  # noqa: E731
        scores[k] = {"exported_json": row(jnp.asarray(pj)), "dvrk_tool_json": row(jnp.asarray(pt)),
                     "selected_model": row(jnp.asarray(pm, jnp.float32))}
        ej, et = row_errors(pj, tau, np.asarray(s.mask)), row_errors(pt, tau, np.asarray(s.mask))
        intervals[k] = {"exported_json": bootstrap_row(ej, draws), "dvrk_tool_json": bootstrap_row(et, draws),
                        "exported - tool": bootstrap_difference(ej, et, draws)}
        cs = console_scores(s, tool, exported, mb, draws)
        for mode in console.MODES:
            on_console[mode][k] = cs[mode]
        on_console.setdefault("measured_outside_limits", {})[k] = cs["measured_outside_limits"]
        off = outside_box(st.arm.limits, q) & (row_mask(np.asarray(s.mask), 2) > 0)
        if off.any():
            avg = lambda p: round(float(100 * np.mean(np.sqrt(((p - tau)[off] ** 2).sum(0) / (tau[off] ** 2).sum(0)))), 3)  # noqa: E731
            outside[k] = {"rows": int(off.sum()), "exported_json": avg(pj), "dvrk_tool_json": avg(pt)}
    progress(f"exported the selected model as {path} (choice on the selection rows: {choice['chosen']}, "
             f"fallback joints {choice['fallback_joints']}, outside the box {off_travel['fallback_joints']}; "
             f"selection {choice['final']['select_avg_rrmse'] * 100:.1f} % "
             f"vs the tool's {choice['tool']['select_avg_rrmse'] * 100:.1f} %): " + "; ".join(
                 f"{k} exported json {v['exported_json']:.1f} %, dVRK json {v['dvrk_tool_json']:.1f} %, "
                 f"model {v['selected_model']:.1f} %" for k, v in scores.items()))
    for k in scores:
        progress(f"  {k} on the console: " + "; ".join(
            f"{mode} exported {on_console[mode][k]['exported_json']:.1f} % / tool {on_console[mode][k]['dvrk_tool_json']:.1f} %"
            f" / model {on_console[mode][k]['selected_model']:.1f} %" for mode in console.MODES))
    return {"path": str(path), "fit_rrmse_vs_model": fit, "test_avg_rrmse": scores, "intervals": intervals,
            "console": on_console, "safe_limits": safe,
            "choice": {**chosen, "candidates": choice["candidates"]}, "outside_collection_box": outside,
            "console_travel_deg": {"lower": np.degrees(travel.lower).round(2).tolist(),
                                   "upper": np.degrees(travel.upper).round(2).tolist(),
                                   "coupling_q2_plus_q3": [round(float(np.degrees(travel.coupling_lower)), 2),
                                                           round(float(np.degrees(travel.coupling_upper)), 2)]},
            "outside_box_departure": off_travel,
            "max_difference_to_tool_over_console_travel": diff}


def assemble(st: RealStudy, cells: list[Cell], done: dict, prof: Profile = REAL, out: Path | None = None) -> dict:
    """The results dict: per test split the PTM row and every learner's rows (registry names),
    and the ``selected`` row: among the candidates (every row of the table, the PTM and the
    ensembles included, less the test-informed rows) the one with the lowest avg RRMSE on the
    selection rows, which no run has seen; the ablation table, choices, timing, configuration
    and, where the cells' members are at ``out``, bootstrap intervals of the headline rows."""
    v_table, _ = _rows_of(st, cells, done, VALID, st.valid)
    s_table, _ = _rows_of(st, cells, done, SELECT, st.select)
    fenced = test_informed_rows(st, cells)
    members = out is not None and all(members_path(out, c.key).exists() for c in cells)
    both = both_directions(st, cells, out) if members else None
    s_rest = rest_table(st, cells, done, both, SELECT) if members else None
    scores_dir = {m: r["avg_mean"] for m, r in s_table.items() if m not in fenced}
    if members:   # the score of the controller that runs the row (DEPLOYED_RULE)
        scores_rest = {m: s_rest[m]["avg_mean"] for m in scores_dir}
        scores = {m: deployed_score(scores_dir[m], scores_rest[m]) for m in scores_dir}
    else:
        scores_rest, scores = None, scores_dir
    chosen, score = select_on_valid(scores)
    table, rest, ablation, choices = {}, {}, {}, {}
    for k, s in st.tests.items():
        table[k], ablation[k] = _rows_of(st, cells, done, k, s)
        table[k]["selected"] = table[k][chosen]
        if members:
            rest[k] = rest_table(st, cells, done, both, k)
            rest[k]["selected"] = rest[k][chosen]
        choices[k] = {dict(c.learner.row_names(True))["val"]: done[c.key]["rows"][k]["choice"]
                      for c in cells if len(c.spec[2]) > 1 and "val" in dict(c.learner.row_names(True))}
    grid = next((c.spec[2] for c in cells if c.key == "PKD"), None)
    score_rule = (f"lowest score on the selection rows: {DEPLOYED_RULE}" if members else
                  "lowest avg RRMSE in the pose's direction on the selection rows (the members, needed at rest, "
                  "are not at hand)")
    rule = st.rule or (f"{score_rule}; the selection rows: the odd rows of {st.valid_name}; early stopping and "
                       f"grid choices on its even rows")
    if st.rule:
        rule = f"{rule}; score: {score_rule}"
    settings, defaulted = controller_settings(st)
    results = {"arm": st.arm.name, "rrmse": table, "timing": {k: done[k]["timing"] for k in done},
               "selection": {"rule": rule, "chosen": chosen, "select_avg_rrmse": score, "scores": scores,
                             "scores_direction": scores_dir, "scores_rest": scores_rest,
                             "fenced": fenced,
                             "early_stopping_scores": {m: r["avg_mean"] for m, r in v_table.items()},
                             "fenced_scores": {m: s_table[m]["avg_mean"] for m in fenced if m in s_table},
                             "fenced_scores_rest": {m: s_rest[m]["avg_mean"] for m in fenced if m in s_rest}
                             if members else None},
               "test_informed": {**{m: {"test_informed": True, "reason": why} for m, why in fenced.items()},
                                 **{m: {"test_informed": True, "reason": why, "confirmed": conf, "candidate": True}
                                    for m, (why, conf) in test_informed_rows(st, cells, confirmed=True).items()}},
               "config": {**st.base, **{o: {"cfg": prof.cfg[o]._asdict(), "hyper": prof.hp[o]} for o in prof.cfg},
                          "grids": prof.grid, "valid_split": st.valid_name,
                          "test_splits": list(st.tests),
                          "limits_source": st.arm.limits_source, "PTM": st.ptm_info,
                          "device": str(jax.devices()[0]), "beyond_grid": grid if st.rc.beyond else None}}
    if members:
        results["rrmse_rest"] = rest
        results["rest"] = {"what": "the controller at rest: eq. 23 with xi = 0, tau_c = (tau+ + tau-) / 2 (eq. 21), "
                                   "clamped to the safe torque limits, against the measured holding torque; an "
                                   "ensemble's tau_c is its members' mean, clamped once",
                           "safe_torque_limits": {"lower": np.asarray(settings.tau_lower).tolist(),
                                                  "upper": np.asarray(settings.tau_upper).tolist()},
                           "limits_source": ("defaults: " + ", ".join(defaulted)) if defaulted else "the arm's gc json"}
    results["data_quality"] = {**st.quality.to_json(), "excluded_from_training": not st.rc.keep_outliers}
    if st.rc.beyond:
        results["choices"] = choices
    if st.rc.ablation:
        results["normalisation_ablation"] = ablation
    if members:
        results["intervals"] = _intervals(st, cells, done, out, chosen)
        results["intervals_rest"] = _rest_intervals(st, cells, done, both, chosen)
        u = uncertainty(st, cells, done, out)
        if u is not None:
            results["uncertainty"] = u
    return results


def recordings_arm(path: str | Path, mjcf: str | Path | None = None, limits_json: str | Path | None = None):
    """(ArmData, teacher basis or None, record) of recordings in the table format
    (:func:`pkd_jax.recordings.table.read_recordings`): limits from ``limits_json`` (a dVRK
    collection config), else the MJCF's joint ranges, else read off the data; the teacher's
    basis derived from the MJCF (:func:`pkd_jax.teacher.mjcf_basis.mjcf_potential_basis`), or
    None (the MTM's, for 6 joints)."""
    limits, sim_arm = None, None
    if mjcf is not None:
        sim_arm = load_mjcf_arm(mjcf, disturbance="file")
        limits = sim_arm.limits
    if limits_json is not None:
        limits = read_limits_config(limits_json)
    arm = read_recordings(path, limits=limits, arm_name=Path(path).stem)
    if sim_arm is not None and sim_arm.n != int(next(iter(arm.splits.values())).q.shape[-1]):
        raise ValueError(f"{mjcf}: {sim_arm.n} hinge joints, the recordings {path} have "
                         f"{int(next(iter(arm.splits.values())).q.shape[-1])}")
    psi = None if sim_arm is None else mjcf_potential_basis(sim_arm)
    record = {"recordings": str(path), "mjcf": None if mjcf is None else str(mjcf),
              "limits": arm.limits_source if limits_json is None else str(limits_json),
              "basis": "mtm" if psi is None else list(psi.names)}
    return arm, psi, record


def run(cfg: RealConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The study of a Config (validated here) on the data it names: its arm folder
    (``arm_dir``), recordings of any arm (``recordings``, :func:`recordings_arm` with ``mjcf``
    and ``limits_json``) or a dVRK tool session (``dvrk_session``, with ``arm_dir`` as the
    tests), then :func:`run_arm`. ``argv``: the command line, for the provenance only.
    ``run(RealConfig.quick(arm_dir="../shared/data/dfnn4gcc/MTML_34863"), "results/real_quick")``.
    Returns the results dict (also ``out/results.json``)."""
    cfg = cfg.validate()
    if cfg.recordings is not None:
        arm, psi, record = recordings_arm(cfg.recordings, cfg.mjcf, cfg.limits_json)
        return run_arm(arm, cfg, out, argv, recompute=recompute, psi=psi, arm_record=record)
    return run_arm(cfg.arm_dir, cfg, out, argv, recompute=recompute, session=cfg.dvrk_session)


def run_arm(arm: ArmData | str | Path | None, rc: RealConfig, out: str | Path, argv=None, recompute: bool = False,
            psi=None, arm_record: dict | None = None, session: DvrkSession | str | Path | None = None) -> dict:
    """The whole study on one arm (an :class:`ArmData` or its ``<ARM>_<SN>`` folder; the
    source fields of ``rc`` are not read): prepare -> cells (resumable, ``out/cells``; a cell of
    other data files is recomputed, ``recompute`` recomputes all) -> assemble -> report; with
    ``rc.export`` also the selected row's model. ``session``: train on a dVRK tool session
    instead (:func:`prepare_session`; ``arm``, if given, only tests). ``rc``'s settings are
    checked first (:meth:`RealConfig.checked_settings`). Returns the results dict (also
    ``out/results.json``)."""
    t0 = time.time()
    rc = rc.checked_settings()
    out = Path(out)
    if arm is not None and not isinstance(arm, ArmData):
        arm = load_arm_dir(arm, require=() if session is not None else ("uniform/N4",))
    if session is not None:
        session = session if isinstance(session, DvrkSession) else read_session(session, tool_json=rc.tool_json)
        for note in session.notes:
            progress(note)
        st = prepare_session(session, arm, rc)
        arm = st.arm
    if arm is None:
        raise ValueError("real_arm.run_arm: give an arm (folder or ArmData) or a dVRK session")
    if rc.export_dvrk_json and arm.gc_json is None:
        raise ValueError(f"{arm.name}: --export-dvrk-json needs the arm's gc-*.json as the template (none found)")
    inputs = {"data": splits_digest(arm.split_files)} if arm.split_files else {}
    if session is not None:   # which rows count (the dropped poses, the flags) and which json teaches
        inputs.update(session_inputs(st))
    store = CellStore(out, inputs)
    if session is None:
        st = prepare(arm, rc, psi)
    cells = study_cells(st)
    by_key = {c.key: c for c in cells}
    for c in cells:   # a cell whose members file is missing is recomputed (export and intervals need it)
        if not members_path(out, c.key).exists():
            store.path(c.key).unlink(missing_ok=True)
    done = run_cells(store, [(c.key, c.config) for c in cells],
                     lambda k: train_cell(st, by_key[k].learner, by_key[k].spec, out),
                     lambda k: f"{rc.seeds} seeds x {len(by_key[k].spec[2])} settings in one jitted call",
                     recompute=recompute)
    results = assemble(st, cells, done, out=out)
    results["cell_commits"] = cell_commits(done)
    if session is not None:
        results["tool_reproduction"] = tool_reproduction(session, st.tests)
    if arm_record:
        results["arm_record"] = arm_record
    if rc.export is not None:
        results["exported"] = str(export_selected(st, cells, done, out, results["selection"]["chosen"],
                                                  results["selection"], results.get("uncertainty")))
        if rc.export_dvrk_json:
            results["exported_dvrk_json"] = export_dvrk(st, Path(results["exported"]))
    results["wall_s"] = round(time.time() - t0, 1)
    results["provenance"] = provenance(argv, inputs)
    report(results, out)
    progress(f"done in {time.time() - t0:.0f} s")
    return results


def report(results: dict, out: Path) -> str:
    """results.json, results.csv (commit in its first line), per-split bar charts, table.txt."""
    atomic_write_json(out / "results.json", results)
    seeds, name = results["config"]["seeds"], results["arm"]
    ablation = results.get("normalisation_ablation", {})
    n_j = len(next(iter(next(iter(results["rrmse"].values())).values()))["per_joint_mean"])
    rest_all = results.get("rrmse_rest", {})
    head = (["split", "method", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(n_j)]
            + [f"J{j + 1}_std" for j in range(n_j)] + ["rest_avg_mean", "rest_avg_std"]
            + [f"rest_J{j + 1}_mean" for j in range(n_j)] + [f"rest_J{j + 1}_std" for j in range(n_j)])
    rows, lines = [head], [f"{name}: avg RRMSE % (mean +- std over {seeds} seeds); per joint J1..J6; "
                           f"in the pose's direction | at rest (eq. 23 with xi = 0, clamped)"]
    for k, tab in results["rrmse"].items():
        rest = rest_all.get(k, {})
        both = list(tab.items()) + [(f"PKD_norm_{n}", v) for n, v in ablation.get(k, {}).items()]
        for m, r in both:
            rr = rest.get(m)
            rows.append([k, m, r["avg_mean"], r["avg_std"], *r["per_joint_mean"], *r["per_joint_std"],
                         *([rr["avg_mean"], rr["avg_std"], *rr["per_joint_mean"], *rr["per_joint_std"]] if rr
                           else [""] * (2 + 2 * n_j))])
            pj = " ".join(f"{v:5.1f}" for v in r["per_joint_mean"])
            at = ("   | rest " + f"{rr['avg_mean']:5.1f} +- {rr['avg_std']:4.1f}   ["
                  + " ".join(f"{v:5.1f}" for v in rr["per_joint_mean"]) + "]") if rr else ""
            lines.append(f"  {k:>5} {m.replace('PKD_norm_', 'norm:'):>11}: {r['avg_mean']:5.1f} +- {r['avg_std']:4.1f}   "
                         f"[{pj}]{at}")
        bars_per_joint(tab, f"{name}, test {k} (mean +- std over {seeds} seeds)", out / f"rrmse_{k}.png")
        if rest:
            bars_per_joint(rest, f"{name}, test {k} at rest (tau_c, clamped; mean +- std over {seeds} seeds)",
                           out / f"rrmse_rest_{k}.png")
            direction_and_rest({m: tab[m] for m in rest}, rest, f"{name}, test {k}: avg RRMSE in the pose's "
                               f"direction and at rest", out / f"direction_rest_{k}.png")
        if ablation.get(k):
            bars_per_joint(ablation[k], f"{name}, PKD normalisation ablation, {k}", out / f"ablation_{k}.png")
    sel = results["selection"]
    lines.append(f"  selected: {sel['chosen']} (avg RRMSE {sel['select_avg_rrmse']:.1f} % on the selection rows; "
                 f"{sel['rule']})")
    if sel.get("scores_rest"):
        lines.append("  selection-split scores in the pose's direction / at rest: " + ", ".join(
            f"{m} {sel['scores_direction'][m]:.1f} / {sel['scores_rest'][m]:.1f}" for m in sel["scores"]))
    lines.append("  selection-split scores: " + ", ".join(f"{m} {v:.1f}" for m, v in sorted(sel["scores"].items(),
                                                                                          key=lambda kv: kv[1])))
    if "exported_dvrk_json" in results:
        ex = results["exported_dvrk_json"]
        for k, v in ex["test_avg_rrmse"].items():
            lines.append(f"  {k}: exported gc json {v['exported_json']:.1f} %, the dVRK tool's json {v['dvrk_tool_json']:.1f} %, "
                         f"the selected model {v['selected_model']:.1f} % ({ex['path']})")
            d = ex.get("intervals", {}).get(k, {}).get("exported - tool")
            if d:
                lines.append(f"    exported - tool json: {d['value']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"
                             f"{'' if d['excludes_0'] else '  (includes 0)'}")
        for mode in console.MODES:
            for k, v in ex.get("console", {}).get(mode, {}).items():
                d = v["exported - tool"]
                lines.append(f"  {k} on the console, {mode}: exported gc json {v['exported_json']:.1f} %, the tool's json "
                             f"{v['dvrk_tool_json']:.1f} %, the selected model {v['selected_model']:.1f} %; exported - tool "
                             f"{d['value']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]; clamped per joint: exported "
                             f"{v['clamped_fraction']['exported_json']}, tool {v['clamped_fraction']['dvrk_tool_json']}")
        if "choice" in ex:
            c = ex["choice"]
            lines.append(f"  exported json chosen on the selection rows: {c['chosen']}, fallback joints "
                         f"{c['fallback_joints']}; selection avg RRMSE {100 * c['final']['select_avg_rrmse']:.1f} % vs the "
                         f"tool's {100 * c['tool']['select_avg_rrmse']:.1f} %; largest difference to the tool over the "
                         f"console's travel (N m) {ex['max_difference_to_tool_over_console_travel'].get('max_abs_Nm')}")
    for m, why in sel["fenced"].items():
        lines.append(f"  test-informed, not a candidate: {m} ({why})")
    u = results.get("uncertainty")
    for k, r in (u or {}).get("splits", {}).items():
        lines.append(f"  {k}: the {u['members']} members' {100 * u['level']:.0f} % band (scaled on the selection rows): "
                     f"coverage {100 * r['test']['coverage_avg']:.1f} % (selection rows "
                     f"{100 * r['selection']['coverage_avg']:.1f} %), width / RMS torque {r['test']['sharpness_avg']:.2f}")
        c = r.get("against_constant_bands")
        if c:
            b = c["bands"]
            lines.append("    bands scaled on the selection rows, coverage [95 %] and width / RMS torque: " + "; ".join(
                f"{n} {100 * b[n]['coverage_avg']:.1f} % [{100 * b[n]['coverage_avg_ci95'][0]:.1f}, "
                f"{100 * b[n]['coverage_avg_ci95'][1]:.1f}] {b[n]['width_avg']:.2f}" for n in ("learned", "constant", "teacher")))
            e = c["equal_coverage"]
            lines.append(f"    at equal coverage on the test rows (oracle): width learned / constant "
                         f"{e['ratio_learned_over_constant_avg']:.2f}; rank correlation of spread and |error| "
                         f"{c['ranking']['spearman_avg']} {c['ranking']['spearman_avg_ci95']}")
    for key, what in (("intervals", ""), ("intervals_rest", " at rest")):
        for k, iv in results.get(key, {}).items():
            lines.append(f"  {k}{what}: 95 % bootstrap intervals over test poses and seeds:")
            for m, r in iv["rows"].items():
                lines.append(f"    {m:>24}: {r['value']:5.1f} [{r['ci95'][0]:.1f}, {r['ci95'][1]:.1f}]")
            for m, d in iv["differences"].items():
                lines.append(f"    {m:>24}: {d['value']:+5.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"
                             f"{'' if d['excludes_0'] else '  (includes 0)'}")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    for m, t in results["timing"].items():
        lines.append(f"  time {m:>16}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['runs']} runs)")
    return write_table(out, lines)
