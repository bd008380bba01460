"""Dirty recordings: the real-arm study (:mod:`pkd_jax.studies.real_arm`) on corrupted copies
of one arm, with the plausibility checks' default exclusion and with the flagged rows kept, next
to the clean arm.

Copies (raw recordings left out) go to ``out/data``: "spike" (joint 5 reads 59.5 N m in 32 rows
of ``uniform/N4``, where its torques are about 0.02 N m), "stuck" (joint 4 reads 0.53 N m in rows
2048-4095, 3.5 x its safe torque limit), "both". For each copy and the clean arm the study runs
LfS, PKD, the PTM and the ``selected`` row with default exclusion; the copies also with the
flagged rows kept. Writes ``out/results.json`` (avg RRMSE per test split, flagged rows,
provenance), ``out/results.csv`` and ``out/table.txt``.
"""
from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.io as sio

from pkd_jax.experiment.config import Opt, check_positive, require
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, provenance, write_table
from pkd_jax.studies.real_arm.config import RealConfig
from pkd_jax.studies.real_arm.study import run_on

TRAIN = "real/uniform/N4/D6_SinCosInput/dual/data/D6_SinCosInput.mat"
SPIKE_ROWS = tuple(int(r) for r in np.sort(np.random.default_rng(13).choice(8192, 32, replace=False)))
SPIKE = (4, 59.5)                   # joint 5 (0-based 4), N m
BLOCK = tuple(range(2048, 4096))
STUCK = (3, 0.53)                   # joint 4 (0-based 3), N m
CORRUPTIONS = {"spike": (True, False), "stuck": (False, True), "both": (True, True)}


def copy_arm(src: Path, dst: Path) -> Path:
    """A writable copy of an arm folder without its raw recordings."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("raw_data"), dirs_exist_ok=True)
    for p in [dst, *dst.rglob("*")]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst


def corrupt(arm_dir: Path, spike: bool = False, stuck: bool = False) -> None:
    """Write the corruptions into the copy's training file (uniform/N4, 8192 rows)."""
    p = Path(arm_dir) / TRAIN
    d = sio.loadmat(str(p))
    y = d["output_mat"].copy()
    if len(y) != 8192:
        raise ValueError(f"{p}: the corruption recipe expects the 8192-row grid, found {len(y)} rows")
    if spike:
        y[list(SPIKE_ROWS), SPIKE[0]] = SPIKE[1]
    if stuck:
        y[list(BLOCK), STUCK[0]] = STUCK[1]
    sio.savemat(str(p), {"input_mat": d["input_mat"], "output_mat": y})


class DirtyConfig(NamedTuple):
    """The dirty-data study's settings (the real-arm study's, smaller) and its arm; the options of
    ``sweeps/dirty_data.py`` (:mod:`pkd_jax.experiment.config`)."""

    seeds: int = 3
    T_p: int = 10000
    max_epochs: int = 2000
    arm_dir: str | None = None      # the <ARM>_<SN> folder copied and corrupted (needs the 8192-row grid)

    OPTIONS = {
        "arm_dir": Opt("an <ARM>_<SN> folder with the 8192-row uniform/N4 grid"),
        "seeds": Opt("seeds of every learner"),
        "T_p": Opt("T^p", flags=("--teacher-samples",)),
        "max_epochs": Opt("epochs at most"),
    }

    @classmethod
    def quick(cls, **kw) -> "DirtyConfig":
        """The smoke-run preset: 1 seed, 1000 teacher samples, at most 150 epochs."""
        return cls(**{**dict(seeds=1, T_p=1000, max_epochs=150), **kw})

    def validate(self) -> "DirtyConfig":
        """The checked config (``arm_dir`` as a string); ValueError naming the option."""
        require(self.arm_dir is not None and str(self.arm_dir) != "", "give --arm-dir")
        check_positive(self, "seeds", "T_p", "max_epochs")
        return self._replace(arm_dir=str(self.arm_dir))


def runs(arm_dir: Path, out: Path) -> dict:
    """name -> (arm folder, keep the flagged rows?)."""
    src = Path(arm_dir)
    todo = {"clean": (src, False)}
    for name, (spike, stuck) in CORRUPTIONS.items():
        dst = out / "data" / name / src.name
        if not (dst / TRAIN).is_file():
            copy_arm(src, dst)
            corrupt(dst, spike, stuck)
        todo[name] = (dst, False)
        todo[f"{name}, kept"] = (dst, True)
    return todo


def run(cfg: DirtyConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The study of a Config (validated here): every run of :func:`runs` (the real-arm study,
    :func:`pkd_jax.studies.real_arm.run_on`, into ``out/<run>``), then the summary
    (results.json, results.csv, table.txt). ``run(DirtyConfig.quick(arm_dir=...), "results/dirty_quick")``.
    Returns the results dict."""
    cfg = cfg.validate()
    arm_dir = cfg.arm_dir
    t0 = time.time()
    out = Path(out)
    if not (Path(arm_dir) / TRAIN).is_file():
        raise ValueError(f"{arm_dir}: no {TRAIN} (the dirty-data recipe needs the 8192-row grid)")
    table = {}
    for name, (arm, keep) in runs(Path(arm_dir), out).items():
        progress(f"== {name}: {arm}")
        rc = RealConfig(seeds=cfg.seeds, T_p=cfg.T_p, max_epochs=cfg.max_epochs, ablation=False,
                                 keep_outliers=keep)
        r = run_on(arm, rc, out / name.replace(", ", "_"), argv=argv, recompute=recompute)
        table[name] = {"rrmse": {k: {m: row["avg_mean"] for m, row in rows.items()} for k, rows in r["rrmse"].items()},
                       "selected": r["selection"]["chosen"],
                       "flagged_train_rows": r["data_quality"]["splits"]["uniform/N4"]["flagged_rows"],
                       "excluded": r["data_quality"]["excluded_from_training"]}
    results = {"runs": table, "config": {"arm_dir": arm_dir, **cfg._asdict()},
               "wall_s": round(time.time() - t0, 1), "provenance": provenance(argv)}
    atomic_write_json(out / "results.json", results)
    rows = [["run", "split", "method", "avg_rrmse"]]
    lines = [f"dirty-data study on {Path(arm_dir).name}: avg RRMSE % (mean over {cfg.seeds} seeds)"]
    for name, t in table.items():
        for k, ms in t["rrmse"].items():
            rows += [[name, k, m, v] for m, v in ms.items()]
            lines.append(f"  {name:>12} {k:>14}: " + ", ".join(f"{m} {v:.1f}" for m, v in ms.items())
                         + f"  (flagged training rows {t['flagged_train_rows']}, selected {t['selected']})")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results["provenance"]))
    write_table(out, lines)
    return results


__all__ = ["CORRUPTIONS", "DirtyConfig", "TRAIN", "copy_arm", "corrupt", "run", "runs"]
