"""The pose-efficiency study on one source (:func:`run_on`: cells -> intervals -> report and
the planned rows) and over a Config's arms (:func:`run`)."""
from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from pkd_jax.experiment.config import require
from pkd_jax.experiment.pose_planning import plot_plan, write_pose_csv
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import atomic_write_json, cell_commits, provenance
from pkd_jax.studies.pose_efficiency.cells import cells
from pkd_jax.studies.pose_efficiency.config import PoseConfig, real_references
from pkd_jax.studies.pose_efficiency.policies import replicates_of
from pkd_jax.studies.pose_efficiency.report import assemble, reference_from_results, report, targets
from pkd_jax.studies.pose_efficiency.sources import Source, real_source, twin_source, usable
from pkd_jax.studies.pose_efficiency.training import prepare


def _cell_summary(c: dict) -> dict:
    keep = ("policy", "teacher", "replicate", "budget", "distinct_rows", "teacher_info", "same_as")
    return {f: c[f] for f in keep if f in c}


def run_on(src: Source, pc: PoseConfig, out: str | Path, argv=None, recompute: bool = False,
               reference: dict | None = None) -> dict:
    """The whole study on one source (``pc`` validated here; its source fields other than
    ``seconds_per_row`` are not used): cells (resumable, ``out/cells``) -> intervals -> report,
    plus the planned rows of the smallest budgets per teacher as a CSV (degrees) and a PNG.
    ``reference``: :func:`reference_from_results`. Returns the results dict (also
    ``out/results.json``)."""
    pc = pc.validate()
    seconds_per_row = pc.seconds_per_row
    t0 = time.time()
    prov = provenance(argv, src.inputs)   # taken at the start: the code this run loaded
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prep = prepare(src, pc)
    done, order, planned = cells(prep, out, recompute)
    splits = assemble(prep, done, out, reference)
    results = {"arm": src.name, "kind": src.kind, "splits": splits,
               "targets": {k: {t: targets(v, seconds_per_row=seconds_per_row) for t, v in per.items()}
                           for k, per in splits.items()},
               "cells": {k: _cell_summary(c) for k, c in done.items()},
               "timing": {k: done[k]["timing"] for k in order},
               "stop_epoch": {k: done[k]["stop_epoch"] for k in order},
               "config": {**prep.setting, **pc._asdict(), "ptm": src.ptm_info, "seconds_per_row": seconds_per_row,
                          "pool_rows": len(usable(src.grid)), "tests": list(src.tests),
                          "replicates_per_policy": {p: replicates_of(src, pc, p) for p in pc.policies},
                          "device": str(jax.devices()[0])},
               "cell_commits": cell_commits(done)}
    for t, per in planned.items():
        for b, rec in sorted(per.items())[:3]:
            q, u = np.asarray(rec["q"], np.float64), np.asarray(rec["u"], np.float64)
            write_pose_csv(out / f"planned_{t}_{b}.csv", q, u,
                           f"{src.name}: the planned policy's {b} rows under the {t} teacher, in planning order")
            plot_plan(out / f"planned_{t}_{b}.png", np.asarray(src.grid.q, np.float64), q, src.limits,
                      f"{src.name}: the planned {b} rows, teacher {t} (grey: the grid)")
    results["wall_s"] = round(time.time() - t0, 1)
    results["provenance"] = prov
    report(results, out)
    progress(f"{src.name}: done in {time.time() - t0:.0f} s")
    return results


def study_arms(cfg: PoseConfig) -> tuple[list, dict]:
    """(the arms of a study in order, {arm: its --real-results file}): ``cfg.arms`` (default: the
    twin and every arm folder under ``cfg.data_dir`` with a gc json); ValueError naming an arm
    without a folder or a reference file of an arm not studied."""
    data = Path(cfg.data_dir)
    arms = list(cfg.arms) if cfg.arms else ["twin", *_json_arms(data)]
    for arm in arms:
        require(arm == "twin" or (data / arm).is_dir(), f"--arms {arm}: no folder {data / arm}")
    refs = real_references(cfg.real_results)
    unknown = sorted(set(refs) - set(arms))
    require(not unknown, f"--real-results for {unknown}, which are not among --arms {arms}")
    return arms, refs


def _json_arms(data: Path) -> list:
    """The arm folders under ``data`` with a dVRK gc json, sorted."""
    return sorted(p.name for p in data.iterdir() if p.is_dir() and list((p / "real").glob("gc-*.json"))) \
        if data.is_dir() else []


def run(cfg: PoseConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The study of a Config (validated here) over its arms (:func:`study_arms`): the twin
    (:func:`twin_source`, its grid in the recording pattern of the first arm with a gc json under
    ``data_dir``) and the real arms (:func:`real_source`), each :func:`run_on` into
    ``out/<arm>``; ``out/summary.json`` gathers their targets. ``run(PoseConfig.quick(arms=("twin",)),
    "results/pose_quick")``. Returns the summary {arm: {"targets", "wall_s", "device"}}."""
    cfg = cfg.validate()
    arms, refs = study_arms(cfg)
    data, out = Path(cfg.data_dir), Path(out)
    summary = {}
    for arm in arms:
        if arm == "twin":
            real = _json_arms(data)
            src = twin_source(data / real[0] if real else None, seed=cfg.seed, n_candidates=cfg.candidates)
        else:
            src = real_source(data / arm)
        ref = reference_from_results(refs[arm], src.name) if arm in refs else None
        r = run_on(src, cfg, out / arm, argv=argv, recompute=recompute, reference=ref)
        summary[arm] = {"targets": r["targets"], "wall_s": r["wall_s"], "device": r["config"]["device"]}
    atomic_write_json(out / "summary.json", summary)
    progress(f"summary: {out / 'summary.json'}")
    return summary


__all__ = ["run", "run_on", "study_arms"]
