"""The pose-efficiency study's settings: its policies, teachers and budgets, and
:class:`PoseConfig`, the options of ``sweeps/pose_efficiency.py``
(:mod:`pkd_jax.experiment.config`)."""
from __future__ import annotations

from typing import NamedTuple

from pkd_jax.experiment.config import Opt, check_group, check_positive, require
from pkd_jax.experiment.intervals import DEFAULT_DRAWS
from pkd_jax.experiment.results import parse_arm_files
from pkd_jax.recordings.dfnn4gcc import DEFAULT_DATA_DIR
from pkd_jax.recordings.dvrk_session import SECONDS_PER_POSE

POLICIES = ("grid", "random", "spacefill", "planned")
TEACHERS = ("json", "rows")
"""``json``: the arm's dVRK json (the twin: the full grid's least squares); ``rows``: the least
squares of the cell's own rows (:func:`pkd_jax.studies.pose_efficiency.training.cell_teacher`)."""
BUDGETS = (32, 64, 128, 256, 512, 2048)
"""Distinct recorded rows per cell (the full grid, 8192 rows on the MTMs, is one more cell per
teacher, ``full_<teacher>``)."""
SECONDS_PER_ROW = SECONDS_PER_POSE
"""Recording time per row (s) for the hours axis: the dVRK tool's own sessions, 0.96 s a pose
(:data:`pkd_jax.recordings.dvrk_session.SECONDS_PER_POSE`; the paper's protocol took about 1.6 s
a row, four hours for the 8192 grid rows and some 600 random poses)."""
PAIRS = (("planned", "random"), ("planned", "grid"), ("random", "grid"), ("spacefill", "random"),
         ("spacefill", "grid"), ("planned", "spacefill"))
"""The paired differences between policies reported at every budget."""
CELL_FORMAT = 2
DATA_DIR = DEFAULT_DATA_DIR
"""The folder of ``<ARM>_<SN>`` arm folders the study looks in, relative to the working directory."""


def real_references(items) -> dict:
    """{arm: file} of ``--real-results`` ARM=FILE strings (a real-arm study's results.json per arm;
    :func:`pkd_jax.experiment.results.parse_arm_files`); ValueError naming a malformed one or a
    missing file."""
    return {a: str(p) for a, p in parse_arm_files(items, must_exist=True).items()}


class PoseConfig(NamedTuple):
    """One pose-efficiency study: the training and interval settings (a cell's configuration,
    :func:`pkd_jax.studies.pose_efficiency.training.prepare`) and the sources it runs on
    (``data_dir``, ``arms``, ``real_results``, ``candidates``, ``seconds_per_row``: never in a
    cell's key)."""

    seeds: int = 10
    budgets: tuple = BUDGETS
    policies: tuple = POLICIES
    teachers: tuple = TEACHERS
    replicates: int = 5             # independent draws of the random (and the simulated space-filling) rows
    T_p: int = 30000
    max_epochs: int = 2000
    group: object = "auto"          # members in lock-step groups (train_many); None: one vmapped call
    draws: int = DEFAULT_DRAWS      # bootstrap draws
    seed: int = 0                   # random rows, the twin's data and candidates
    data_dir: str = DATA_DIR        # the folder of <ARM>_<SN> arm folders
    arms: tuple | None = None       # "twin" and / or arm folders under data_dir (None: twin + every arm with a gc json)
    real_results: tuple = ()        # ARM=FILE: a real-arm study's results.json, its full-grid selected row a line
    candidates: int = 8192          # the twin's planner candidates inside the limits
    seconds_per_row: float = SECONDS_PER_ROW   # recording time per row, the figures' hours axis

    OPTIONS = {
        "data_dir": Opt("folder of <ARM>_<SN> arm folders"),
        "arms": Opt("twin and / or arm folder names under --data-dir (default: twin and every arm with a gc json)",
                    type=str, many=True),
        "real_results": Opt("a real-arm study's results.json per arm: its full-grid selected row becomes a line",
                            metavar="ARM=FILE"),
        "seeds": Opt("seeds per cell, all trained on the same rows"),
        "budgets": Opt("distinct recorded rows per cell", type=int),
        "policies": Opt("the recording policies", choices=POLICIES),
        "teachers": Opt("json: the arm's dVRK json (the twin: its full grid's least squares); rows: least squares of "
                        "each cell's recorded rows only", choices=TEACHERS),
        "replicates": Opt("independent draws of the random rows (and of the twin's space-filling rows)"),
        "T_p": Opt("T^p", flags=("--teacher-samples",)),
        "max_epochs": Opt("epochs at most"),
        "draws": Opt("bootstrap draws"),
        "candidates": Opt("the twin's planner candidates inside the limits"),
        "seconds_per_row": Opt("recording time per row for the hours axis"),
        "seed": Opt("master seed: the random rows, the twin's data and candidates"),
        "group": Opt("members in lock-step groups: 'auto', 'all' (one vmapped call) or a number", quick=False),
    }

    @classmethod
    def quick(cls, **kw) -> "PoseConfig":
        """The smoke-run preset: 2 seeds, 2 replicates, budgets 32 and 64, 2000 teacher samples,
        150 epochs, 200 bootstrap draws."""
        return cls(**{**dict(seeds=2, budgets=(32, 64), replicates=2, T_p=2000, max_epochs=150, draws=200), **kw})

    def validate(self) -> "PoseConfig":
        """The checked config (sequences as tuples, ``group`` parsed, the ``real_results`` strings
        well formed and their files there); ValueError naming the option."""
        c = self._replace(budgets=tuple(self.budgets), policies=tuple(self.policies), teachers=tuple(self.teachers),
                          arms=None if self.arms is None else tuple(self.arms), real_results=tuple(self.real_results),
                          data_dir=str(self.data_dir))
        check_positive(c, "seeds", "replicates", "T_p", "max_epochs", "candidates")
        require(len(c.budgets) > 0, "--budgets: give one budget at least")
        require(min(c.budgets) >= 1, f"--budgets must be >= 1, got {min(c.budgets)}")
        for field, known in (("policies", POLICIES), ("teachers", TEACHERS)):
            got = getattr(c, field)
            require(len(got) > 0, f"--{field}: give one at least of {list(known)}")
            bad = [x for x in got if x not in known]
            require(not bad, f"--{field}: unknown {bad}; known: {list(known)}")
        c = c._replace(group=check_group(c.group))
        check_positive(c, "draws", least=100)
        require(c.seconds_per_row > 0, f"--seconds-per-row must be > 0, got {c.seconds_per_row}")
        require(c.arms is None or len(c.arms) > 0, "--arms: give one arm at least (or leave it out: all)")
        real_references(c.real_results)
        return c


__all__ = ["BUDGETS", "CELL_FORMAT", "DATA_DIR", "PAIRS", "POLICIES", "PoseConfig", "SECONDS_PER_ROW", "TEACHERS",
           "real_references"]
