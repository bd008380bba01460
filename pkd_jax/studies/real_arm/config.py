"""The real-arm study's Config: its sources (an arm folder, recordings of any arm, a dVRK tool
recording folder), its settings with their command-line options and checks (the study contract,
:mod:`pkd_jax.experiment.config`), and the normalisation ablation's variants (paper Fig. 5b).
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from pkd_jax.experiment.config import RUN_OPTIONS, Opt, check_positive, check_run_fields, require
from pkd_jax.experiment.intervals import DEFAULT_DRAWS
from pkd_jax.experiment.learners import learners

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

    def validate(self, data_in_hand: bool = False) -> "RealConfig":
        """The checked config (:meth:`checked_settings`, the source's paths as Paths); ValueError
        naming the option where the settings or the data source do not fit together.
        ``data_in_hand``: the caller passes the data itself (:func:`run_on` with an ArmData or a
        recording folder), so the Config need name no source."""
        require(self.arm_dir is None or self.recordings is None,
                "--arm-dir and --recordings exclude each other (an arm folder or recordings of any arm)")
        c = self.checked_settings()
        require(data_in_hand or c.arm_dir is not None or c.recordings is not None or c.dvrk_session is not None,
                "give --arm-dir, --recordings or --dvrk-session")
        require(c.dvrk_session is None or c.recordings is None,
                "--dvrk-session trains on the session; --recordings cannot go with it (--arm-dir may, for tests)")
        require(c.recordings is not None or (c.mjcf is None and c.limits_json is None),
                "--mjcf and --limits-json go with --recordings")
        require(c.tool_json is None or c.dvrk_session is not None, "--tool-json goes with --dvrk-session")
        return c._replace(**{f: Path(getattr(c, f)) for f in SOURCE_FIELDS if getattr(c, f) is not None})

    def checked_settings(self) -> "RealConfig":
        """The checked settings whatever the source (``chunk`` 0 -> None, ``group`` parsed;
        :func:`run_on` takes its data apart from the Config); ValueError naming the option."""
        check_positive(self, "seeds", "T_p", "max_epochs")
        require(self.draws >= 100, f"--draws must be >= 100, got {self.draws}")
        c = check_run_fields(self)
        require(not c.export_dvrk_json or c.export is not None, "--export-dvrk-json needs --export DIR")
        learners(c.beyond, c.learners)   # ValueError naming an unknown learner
        return c._replace(learners=tuple(c.learners))


SOURCE_FIELDS = ("arm_dir", "recordings", "dvrk_session", "mjcf", "limits_json", "tool_json")
"""The fields of :class:`RealConfig` that name its data (what :func:`run` loads)."""
