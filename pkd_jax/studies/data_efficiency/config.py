"""The simulated data-efficiency study's Config (the options of ``sweeps/data_efficiency.py``) and
the key of its fresh test set."""
from __future__ import annotations

from typing import NamedTuple

from pkd_jax.experiment.config import RUN_OPTIONS, Opt, check_positive, check_run_fields, require
from pkd_jax.experiment.learners import learners
from pkd_jax.studies.sim_arms import ArmChoice

DEFAULT_SIZES = (10, 50, 100, 500, 1000, 5000)


class StudyConfig(NamedTuple):
    """One simulated data-efficiency study: the arm and every setting, each default written here
    once (the options of ``sweeps/data_efficiency.py``, :mod:`pkd_jax.experiment.config`)."""

    arm: ArmChoice = ArmChoice()        # the simulated arm (the twin MTM by default)
    seeds: int = 10
    sizes: tuple = DEFAULT_SIZES
    T_p: int = 30000
    max_epochs: int = 2000
    test: int = 20000
    dense: int = 20000
    pool: int | None = None             # samples drawn per seed (None: the largest T^s)
    valid_frac: float = 0.2
    valid_min: int = 10
    low_bias: float = 9.0               # avg RRMSE (%) of the strong teacher
    high_bias: float = 50.0             # ... of the weak teacher
    noise: object = True                # True: the arm's noise levels; None / False: noiseless; or sim.NoiseLevels
    seed: int = 0
    beyond: bool = False                # PKD-val, seed ensembles, the residual student
    chunk: int | None = None            # compaction every `chunk` epochs of one vmapped call (train_many)
    group: object = "auto"              # members in lock-step groups (train_many); None: one vmapped call
    teacher_batch: int = 0              # teacher minibatches of PKD (TrainConfig.teacher_batch); 0: full batch
    choose_tp: tuple = ()               # --beyond: T^p values (< T_p) crossed with the grids, chosen on validation
    learners: tuple = ()                # names of the registry's learners to run (default: all of the study)
    preset: str = "default"             # "quick" from quick(); recorded only

    OPTIONS = {
        "seeds": Opt("seeds (a seed drives data sampling, noise, teacher samples and initialisation)"),
        "sizes": Opt("T^s values", type=int),
        "pool": Opt("samples drawn per seed (default: the largest T^s)", type=int),
        "T_p": Opt("teacher samples T^p", flags=("--teacher-samples",)),
        "max_epochs": Opt("epochs at most"),
        "test": Opt("noiseless test configurations"),
        "dense": Opt("noiseless samples to identify the teacher"),
        "valid_frac": Opt("validation size = max(valid-min, frac * T^s)"),
        "valid_min": Opt("the smallest validation set"),
        "low_bias": Opt("avg RRMSE (%%) of the strong teacher"),
        "high_bias": Opt("avg RRMSE (%%) of the weak teacher"),
        "noise": Opt("noiseless training and validation data", flags=("--no-noise",), negate=True),
        "seed": Opt("master seed"),
        "beyond": Opt("also PKD-val (lambda chosen on validation), seed ensembles and the residual student"),
        "learners": Opt("run only these learners of the registry (pkd_jax.experiment.learners.LEARNERS; default: "
                        "all)", type=str, metavar="NAME"),
        **RUN_OPTIONS,
    }

    @classmethod
    def quick(cls, **kw) -> "StudyConfig":
        """The smoke-run preset: 2 seeds, T^s 10 100 1000, T^p 5000, at most 300 epochs, 2000 test
        and 5000 dense configurations (1000 and 3000 on an MJCF arm, which costs more per row)."""
        mjcf = kw.get("arm", ArmChoice()).is_mjcf()
        return cls(**{**dict(seeds=2, sizes=(10, 100, 1000), T_p=5000, max_epochs=300, test=1000 if mjcf else 2000,
                             dense=3000 if mjcf else 5000, preset="quick"), **kw})

    def validate(self) -> "StudyConfig":
        """The checked config (sizes sorted, ``pool`` resolved, the run options parsed);
        ValueError naming the option."""
        c = check_run_fields(self)._replace(arm=self.arm.validate())
        check_positive(c, "seeds", "T_p", "max_epochs", "test", "dense", "valid_min")
        sizes = tuple(c.sizes)
        require(len(sizes) > 0 and min(sizes) >= 1 and len(set(sizes)) == len(sizes),
                f"--sizes must be distinct positive integers, got {sizes}")
        c = c._replace(sizes=tuple(sorted(sizes)), pool=max(sizes) if c.pool is None else c.pool)
        check_positive(c, "pool")
        require(max(c.sizes) <= c.pool,
                f"T^s = {max(c.sizes)} is larger than the pool of {c.pool} samples per seed (--pool)")
        require(0 <= c.valid_frac <= 10, f"--valid-frac must be in [0, 10], got {c.valid_frac}")
        require(0 < c.low_bias < c.high_bias, f"need 0 < --low-bias < --high-bias, got {c.low_bias}, {c.high_bias}")
        learners(c.beyond, c.learners)   # ValueError naming an unknown learner
        return c


FRESH_TEST_SEED = 20261217
"""The key of the fresh test set (``jax.random.PRNGKey(FRESH_TEST_SEED)``), declared before any
run used it: the test set on which the test-informed rows (the residual student, whose zero
output layer was adopted on the ordinary test set) are reported anew."""
