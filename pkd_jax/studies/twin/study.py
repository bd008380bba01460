"""The twin MTM's calibration study: the real arms measured, the twin's constants derived from
them, the simulated arms measured the same way and the real-arm protocol replayed on them, the
replay compared with real arms' own test-split figures (script: ``sweeps/twin.py``; reference:
``docs/twin.md``).

``run(TwinConfig.quick(data="../shared/data/dfnn4gcc"), "results/twin_quick")`` writes

- ``OUT/twin.json``: the twin's constants (:func:`pkd_jax.studies.twin.calibration.derive_twin`
  on the arms' training grids and validation splits; the packaged
  ``pkd_jax/arms/models/twin.json`` is a copy of the default run's). With ``leave_out`` the
  derivation does not see that arm's recordings at all (its grid pattern included: the pattern
  arm is the first other MTML);
- ``OUT/calibration.json`` (``roles``: which numbers are fitted, which predicted),
  ``OUT/calibration.csv`` (the commit in its first line), ``OUT/calibration_d_ratio.png``,
  ``OUT/calibration_beyond_basis.png``, ``OUT/table.txt`` (:mod:`pkd_jax.studies.twin.results`).

The simulated arms are measured on the real protocol's data (the grid with the directions of the
pattern arm's file, 160 validation and 400 test samples) and the protocol replayed
(:func:`pkd_jax.studies.twin.replay.replay`); the twin is the packaged twin.json, with
``leave_out`` this run's OUT/twin.json. The replay is compared
(:func:`pkd_jax.studies.twin.replay.compare`) with the json PTM and the least-squares PTM
measured here from the recordings, and with LfS / PKD of ``real_results`` (a results.json of
``sweeps/real_arm.py`` per arm), absent without it. With ``leave_out`` the comparison is with
that arm alone and is a prediction; without, with every arm, in-sample.
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from pkd_jax.arms import recorded_grid, twin
from pkd_jax.arms.mtm import ARMS
from pkd_jax.arms.registry import load_named, twin_from
from pkd_jax.core.streams import stream_key
from pkd_jax.experiment.config import Opt, check_positive, require
from pkd_jax.experiment.learners import learner
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.results import parse_arm_files, read_real_results
from pkd_jax.experiment.store import atomic_write_json, provenance
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.studies.twin import calibration as cal
from pkd_jax.studies.twin import replay as rpl
from pkd_jax.studies.twin.results import QUANTITIES, report


def _names(v) -> tuple:
    """A name or names as a tuple (one string is one name)."""
    return (v,) if isinstance(v, str) else tuple(v)


class TwinConfig(NamedTuple):
    """One calibration run: the real arms, the derivation's sizes, the simulated arms and the
    replay's settings, each default written here once (the options of ``sweeps/twin.py``,
    :mod:`pkd_jax.experiment.config`). The defaults are the full run; :meth:`quick` the smoke run."""

    data: Path | None = None            # folder of DFNN4GCC arm folders (<ARM>_<SN>/real/); required
    seeds: int = 10                     # replay seeds (a seed drives initialisation and teacher samples)
    max_epochs: int = 2000
    T_p: int = 30000                    # the replay's PKD teacher samples
    arm: tuple = ()                     # real arms measured (default: every arm folder of data)
    leave_out: str | None = None        # a real arm the derivation must not see; the replay predicts it
    real_results: tuple = ()            # "ARM=FILE" items: a real-arm results.json per arm (LfS / PKD figures)
    sim: tuple | None = None            # simulated arms of ARMS (None: all; with leave_out the twin only)
    pattern_arm: str | None = None      # real arm whose uniform/N4 directions the sim grid replays
    seed: int = 0
    replay: bool = True                 # False: measure only (the twin's constants, no training)
    basis_target: str = "best"         # the real arms' outside-the-basis target (cal.BASIS_RULES)
    derive_valid: int = 2000            # validation samples of the derivation's simulated truth
    derive_points: int = 17             # points of the derivation's scan per joint
    learners: tuple = ("LfS", "PKD")    # the registry's learners the replay trains (PTM always)
    preset: str = "default"             # "quick" from quick(); recorded only

    OPTIONS = {
        "data": Opt("folder of DFNN4GCC arm folders (required)", type=Path),
        "seeds": Opt("replay seeds"),
        "max_epochs": Opt("epochs at most of the replay's LfS / PKD"),
        "T_p": Opt("T^p, the replay's PKD teacher samples", flags=("--teacher-samples",)),
        "arm": Opt("real arms to measure (default all of --data)", type=str),
        "leave_out": Opt("derive the twin without this real arm's recordings and compare the replay with its own "
                         "test-split figures (a prediction)", metavar="ARM"),
        "real_results": Opt("results.json of sweeps/real_arm.py for an arm (its LfS / PKD figures); without it those "
                            "reference figures are reported absent", type=str, metavar="ARM=FILE"),
        "sim": Opt(f"simulated arms, of {list(ARMS)} (default all; with --leave-out the twin only)", type=str,
                   many=True),
        "pattern_arm": Opt("real arm whose uniform/N4 directions the sim grid replays (default the first MTML the "
                           "derivation uses)"),
        "seed": Opt("master seed: the derivation's truth; the sim arms' data its named stream 'recorded grid'"),
        "replay": Opt("measure only (the twin's constants, no training)", flags=("--no-replay",), negate=True),
        "learners": Opt("the registry's learners the replay trains (pkd_jax.experiment.learners; grid entry 0 "
                        "each; LfS and PKD are compared with the real arms)", type=str, metavar="NAME"),
        "basis_target": Opt("the real arms' outside-the-basis target: 'best' = per joint the lower validation RRMSE of "
                             "the grid's least-squares PTM and the dVRK json PTM, 'grid' = the least-squares PTM "
                             "alone (--beyond-target: its former name, for one release)", choices=cal.BASIS_RULES,
                             flags=("--basis-target", "--beyond-target")),
    }

    @classmethod
    def quick(cls, **kw) -> "TwinConfig":
        """The smoke-run preset: 2 seeds, at most 15 epochs, 2000 teacher samples, a 9-point scan
        on 500 validation samples."""
        return cls(**{**dict(seeds=2, max_epochs=15, T_p=2000, derive_valid=500, derive_points=9, preset="quick"),
                      **kw})

    def validate(self) -> "TwinConfig":
        """The checked config (``data`` a Path, ``arm`` / ``sim`` / ``real_results`` tuples,
        ``sim`` resolved; a mapping ``{ARM: FILE}`` for ``real_results`` becomes its ``ARM=FILE``
        items); ValueError naming the option. The checks against the arm folders of ``data``
        run in :func:`run` (:func:`check_arms`), those against the arms named by ``arm`` here."""
        require(self.data is not None, "--data is required (the folder of DFNN4GCC arm folders)")
        check_positive(self, "seeds", "max_epochs", "T_p")
        for f in ("derive_valid", "derive_points"):
            require(getattr(self, f) >= 1, f"TwinConfig.{f} must be >= 1, got {getattr(self, f)}")
        leave_out = self.leave_out or None
        sim = (("twin",) if leave_out else ARMS) if self.sim is None else _names(self.sim)
        bad = [s for s in sim if s not in ARMS]
        if bad:
            raise ValueError(f"--sim {bad[0]!r} is not a simulated arm (known: {list(ARMS)})")
        require(self.basis_target in cal.BASIS_RULES,
                f"--basis-target must be one of {list(cal.BASIS_RULES)}, got {self.basis_target!r}")
        rr = self.real_results
        items = tuple(f"{k}={v}" for k, v in rr.items()) if isinstance(rr, Mapping) else _names(rr)
        names = _names(self.learners)
        for n in names:
            learner(n)   # ValueError naming an unknown learner and the known ones
        require({"LfS", "PKD"} <= set(names), f"--learners must include LfS and PKD (the compared rows), got {list(names)}")
        c = self._replace(data=Path(self.data), arm=_names(self.arm), leave_out=leave_out, sim=sim, real_results=items,
                          learners=names)
        parse_arm_files(c.real_results)
        require(not (c.leave_out and c.pattern_arm == c.leave_out),
                f"--pattern-arm {c.pattern_arm!r} is the left-out arm; the derivation must not read it")
        if c.arm:
            check_arms(c, list(c.arm))
        return c


def load_real_results(paths: dict) -> dict:
    """{ARM: (results dict, source)} of ``--real-results``; one-line errors for a missing or
    unreadable file (its content is checked by :func:`pkd_jax.studies.twin.replay.study_rows`)."""
    out = {}
    for arm, p in paths.items():
        res = read_real_results(p, what=f"--real-results {arm}=")
        prov = res.get("provenance", {}) if isinstance(res, dict) else {}
        out[arm] = (res, {"file": str(p), "command": prov.get("command"), "commit": prov.get("commit"),
                          "dirty": prov.get("dirty")})
    return out


def check_arms(cfg: TwinConfig, names: list) -> tuple[list, str]:
    """(arms the twin is derived from, pattern arm) for the arm folders ``names``; one-line
    errors for a ``--leave-out``, ``--pattern-arm`` or ``--real-results`` arm that does not fit."""
    if cfg.leave_out and cfg.leave_out not in names:
        raise ValueError(f"--leave-out {cfg.leave_out!r} is not among the measured arms {names}")
    derive_from = [n for n in names if n != cfg.leave_out]
    if not derive_from:
        raise ValueError(f"--leave-out {cfg.leave_out!r} leaves no real arm to derive the twin from")
    if cfg.leave_out and cfg.pattern_arm == cfg.leave_out:
        raise ValueError(f"--pattern-arm {cfg.pattern_arm!r} is the left-out arm; the derivation must not read it")
    pattern = cfg.pattern_arm or next((n for n in derive_from if n.upper().startswith("MTML")), derive_from[0])
    if pattern not in names:
        raise ValueError(f"--pattern-arm {pattern!r} is not among the measured arms {names}")
    bad = [n for n in parse_arm_files(cfg.real_results) if n not in names]
    if bad:
        raise ValueError(f"--real-results {bad[0]!r} is not among the measured arms {names}")
    return derive_from, pattern


def measure_real_arms(dirs) -> tuple[dict, dict]:
    """({name: ArmData}, {name: measurement}) of the arm folders ``dirs`` (cal.measure_real)."""
    arms, real = {}, {}
    for p in dirs:
        arms[p.name] = load_arm_dir(p)
        real[p.name] = cal.measure_real(arms[p.name])
        real[p.name].pop("theta")
        js = real[p.name]["json_ptm_valid"]
        progress(f"{p.name}: d/tau {np.round(real[p.name]['d_ratio'], 3)}, outside-the-basis (valid) "
                 f"{np.round(100 * np.asarray(real[p.name]['beyond_basis_valid']), 1)} %, json PTM (valid) "
                 + ("none" if js is None else f"{np.round(100 * np.asarray(js), 1)} %"))
    return arms, real


def sim_arm(name: str, derived: dict, leave_out: str | None):
    """The simulated arm ``name``; the twin of this run's ``derived`` constants with ``leave_out``
    (or where no twin.json is packaged), else the packaged one."""
    if name == "twin" and leave_out:
        return twin_from(derived)._replace(source=f"OUT/twin.json of this run (derived without {leave_out})")
    if name == "twin" and not twin.twin_json_path().is_file():
        progress("no packaged pkd_jax/arms/models/twin.json: the twin of this run's OUT/twin.json")
        return twin_from(derived)
    return load_named(name)


def run_sim(named, idx, u, cfg: TwinConfig) -> dict:
    """A simulated arm measured like a real arm on the recorded grid pattern (idx, u), and the
    real-arm protocol replayed on it unless ``cfg.replay`` is off."""
    t0 = time.time()
    sets = recorded_grid.sim_sets(named.arm, named.noise, stream_key(cfg.seed, recorded_grid.GRID_STREAM), idx, u)
    res = cal.measure_sim(sets)
    res.pop("theta")
    if cfg.replay:
        res["replay"] = rpl.replay(sets, named.arm.limits, cfg.seeds, cfg.max_epochs, cfg.T_p,
                                   learners=cfg.learners, arm=named.arm)
        res["rest_floor"] = rpl.rest_floor(named.arm, sets)
    res.update(source=named.source, tau_std=list(named.noise.tau_std), static_factor=list(named.static_factor),
               wall_s=time.time() - t0)
    return res


def roles(derive_from: list, tg: dict, left_out: str | None, compared: list) -> dict:
    """Which numbers of the run are fitted and which are predicted (calibration.json ``roles``)."""
    fitted = (f"the twin's friction_scale, coupling_amp and visit_std (OUT/twin.json) are solved so that the twin, "
              f"measured like a real arm, has the mean over {derive_from} of rms_d / rms_tau and of the per-visit "
              f"std / rms_tau on their training grids (uniform/N4), and the mean outside-the-basis RRMSE on the "
              f"validation splits of {tg['beyond_basis_arms']} ({tg['beyond_basis_rule']} rule); the simulated "
              f"twin's d_ratio, visit_ratio and beyond_basis_valid are fitted numbers")
    if left_out:
        predicted = (f"the replay's PTM / LfS / PKD on the twin's 400 random test configurations against "
                     f"{left_out}'s own test-split figures: no recording of {left_out} entered the derivation")
    else:
        predicted = ("none: the replay is compared with " + (", ".join(compared) or "no arm") + ", whose grids and "
                     "validation splits set the twin's constants; validation and test are random splits of the same "
                     "recordings, so the comparison is in-sample")
    return {"fitted": fitted, "predicted": predicted}


def _derived_by(cfg: TwinConfig, argv) -> str:
    if argv is None:
        return f"pkd_jax.studies.twin.study.run({cfg!r})"
    return "python sweeps/twin.py " + " ".join(argv)


def compute(cfg: TwinConfig, out: Path, argv=None) -> dict:
    """The measurements, the derivation (``out/twin.json``), the simulated arms and the
    comparison of a validated ``cfg``: the results dict that :func:`report` writes."""
    t0 = time.time()
    dirs = cal.real_arm_dirs(cfg.data, cfg.arm)
    derive_from, pattern = check_arms(cfg, [p.name for p in dirs])
    refs = load_real_results(parse_arm_files(cfg.real_results))
    arms, real = measure_real_arms(dirs)
    compared = [cfg.leave_out] if cfg.leave_out else list(arms)
    unused = sorted(set(refs) - set(compared))
    if unused:
        progress(f"--real-results of {unused}: not compared (only the left-out arm is)")
    figures = {}   # the compared arms' own figures per test split, read before the replay (errors early)
    for arm in compared:
        res, src = refs.get(arm, (None, None))
        figures[arm] = ({k: rpl.real_figures(real[arm], k, None if res is None else rpl.study_rows(res, arm, k, src["file"]),
                                             src) for k in real[arm]["test_splits"]}, src)
    idx, u = recorded_grid.grid_pattern(arms[pattern])
    ideal = load_named("ideal")
    derived = cal.derive_twin(ideal.arm, {n: real[n] for n in derive_from}, idx, u, jax.random.PRNGKey(cfg.seed),
                              cfg.derive_valid, cfg.derive_points, cfg.basis_target)
    prov = provenance(argv)
    derived.update(derived_by=_derived_by(cfg, argv), commit=prov.get("commit"),
                   pattern_arm=pattern, **({"left_out": cfg.leave_out} if cfg.leave_out else {}))
    atomic_write_json(Path(out) / "twin.json", derived)
    progress(f"twin{' without ' + cfg.leave_out if cfg.leave_out else ''}: friction scale "
             f"{np.round(derived['friction_scale'], 3)}, visit std {np.round(derived['visit_std'], 4)} N m")
    sims = {name: run_sim(sim_arm(name, derived, cfg.leave_out), idx, u, cfg) for name in cfg.sim}
    rp = sims["twin"].get("replay") if "twin" in sims else None
    comparison = {}
    for arm, (figs, src) in figures.items():
        comparison[arm] = {"role": "predicted" if cfg.leave_out else "in-sample",
                           "lfs_pkd_reference": src or "absent (no --real-results)",
                           "splits": {k: {"rows": int(arms[arm].splits[k].q.shape[0]), **rpl.compare(rp, f)}
                                      for k, f in figs.items()}}
    return {"real": {n: real[n] for n in derive_from},
            "left_out": None if not cfg.leave_out else {"arm": cfg.leave_out, "measurement": real[cfg.leave_out]},
            "sim": sims, "twin_derived": derived, "comparison": comparison,
            "roles": roles(derive_from, derived["targets"], cfg.leave_out, compared),
            "config": {"replay": cfg.replay and "twin" in cfg.sim, "seeds": cfg.seeds,
                       "learners": list(cfg.learners), "max_epochs": cfg.max_epochs,
                       "T_p": cfg.T_p, "quick": cfg.preset == "quick",
                       "pattern_arm": pattern, "seed": cfg.seed, "leave_out": cfg.leave_out, "derived_from": derive_from,
                       "derive_valid": cfg.derive_valid, "derive_points": cfg.derive_points,
                       "basis_target": cfg.basis_target, "device": str(jax.devices()[0])},
            "timing": {"wall_s": time.time() - t0}, "provenance": prov}




def run(cfg: TwinConfig, out: str | Path, *, argv=None) -> dict:
    """The calibration study of a Config (validated here): :func:`compute`, then :func:`report`
    into ``out``. Nothing is cached between runs (every run measures and derives anew: no
    ``recompute``). ``argv``: the command line, for provenance. Returns the results dict."""
    cfg = cfg.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = compute(cfg, out, argv)
    report(results, out)
    return results


__all__ = ["QUANTITIES", "TwinConfig", "check_arms", "compute", "load_real_results", "report",
           "roles", "run"]
