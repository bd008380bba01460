"""The real-arm offline study (paper Sec. IV-C, Fig. 5) as compute -> results -> report.

One ``<ARM>_<SN>`` folder (:func:`pkd_jax.recordings.dfnn4gcc.load_arm_dir`): train on ``uniform/N4``,
early-stop on ``random/N160`` (an arm in the older layout: its smallest random split), test on
the other random splits. The PTM is the dVRK json one, or identified by least squares on the
training set (order and ridge chosen on validation) where no json exists. Every learner of the
registry (:mod:`pkd_jax.experiment.learners`) is one vmapped call over seeds x its grid, kept as a cell;
the normalisation ablation (Fig. 5b) adds PKD with each normalisation switched off.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.deploy.controller import settings_from_dvrk
from pkd_jax.recordings.dfnn4gcc import REVOLUTE, ArmData
from pkd_jax.deploy.export import export_ensemble, export_model
from pkd_jax.experiment.learners import Learner, Profile, cell_spec, learner, learners, train_grid, uses_teacher
from pkd_jax.experiment.protocols import REAL
from pkd_jax.core.metrics import rrmse
from pkd_jax.experiment.plots import bars_per_joint, curves
from pkd_jax.recordings.quality import QualityReport, check_arm, exclude
from pkd_jax.experiment.results import choose_on_valid, ensemble_rrmse, grid_rows, select_on_valid, summarise
from pkd_jax.experiment.runner import describe_timing
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, progress, write_table
from pkd_jax.recordings.splits import pick_splits
from pkd_jax.teacher.mlse4pol import from_dvrk_json, identify_on_valid, ptm_predict, sample_ptm
from pkd_jax.core.train import TrainConfig, config_record

ABLATION = {"none": (False, False), "input": (True, False), "output": (False, True)}
"""PKD with (normalise inputs, normalise outputs) switched off (Fig. 5b); "both" is PKD itself."""


class RealConfig(NamedTuple):
    seeds: int = 10
    T_p: int = 30000
    max_epochs: int = 2000
    ablation: bool = True
    beyond: bool = False
    chunk: int | None = None      # compaction every `chunk` epochs of one vmapped call (train_many)
    group: object = "auto"        # members in lock-step groups (train_many); None: one vmapped call
    teacher_batch: int = 0        # teacher minibatches of PKD (TrainConfig.teacher_batch); 0: full batch
    choose_tp: tuple = ()
    export: str | None = None
    keep_outliers: bool = False   # train and validate on rows pkd_jax.recordings.quality flags (default: excluded)
    learners: tuple = ()          # names of the registry's learners to run (default: all of the study)


class RealStudy(NamedTuple):
    arm: ArmData
    rc: RealConfig
    valid_name: str
    train: object
    valid: object
    tests: dict           # short name ("N40") -> Samples
    theta: object         # the PTM
    ptm_info: dict
    init_keys: jax.Array
    ptm_sets: object      # (seeds, T_p, 6) teacher samples
    base: dict
    quality: QualityReport  # implausible rows of every split (pkd_jax.recordings.quality)


def prepare(arm: ArmData, rc: RealConfig) -> RealStudy:
    valid_name, test_names = pick_splits(arm.splits)
    quality = check_arm(arm)
    progress(quality.summary_line())
    train, valid = arm.splits["uniform/N4"], arm.splits[valid_name]
    if not rc.keep_outliers:   # implausible rows leave training and validation (mask 0), reported
        train = exclude(train, quality.flags, "uniform/N4")
        valid = exclude(valid, quality.flags, valid_name)
    tests = {k.split("/")[-1]: arm.splits[k] for k in test_names}
    for k in test_names:   # test splits are never edited: with flagged rows, also scored without them
        if quality.flagged(k).any():
            tests[k.split("/")[-1] + "-unflagged"] = exclude(arm.splits[k], quality.flags, k)
    progress(f"{arm.name}: train uniform/N4 ({train.q.shape[0]}), valid {valid_name} ({valid.q.shape[0]}), "
             f"tests {', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}; limits {arm.limits_source}")
    if arm.gc_json is not None:
        theta, ptm_info = from_dvrk_json(arm.gc_json), {"source": arm.gc_json.name}
    else:
        theta, ptm_info = identify_on_valid(train, valid)
        ptm_info["source"] = "least squares on uniform/N4, order and ridge chosen on " + valid_name
    progress(f"PTM: {ptm_info}")
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(rc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, rc.T_p, arm.limits))(ptm_keys)
    base = {"arm": arm.name, "seeds": rc.seeds, "T_p": rc.T_p, "max_epochs": rc.max_epochs, "cell_format": 2,
            "excluded_rows": {k: int(quality.flagged(k).sum()) for k in ("uniform/N4", valid_name)
                              if not rc.keep_outliers}}
    return RealStudy(arm, rc, valid_name, train, valid, tests, theta, ptm_info, init_keys, ptm_sets, base, quality)


def study_cells(st: RealStudy, prof: Profile = REAL) -> list[tuple[str, Learner, tuple, dict]]:
    """(key, learner, (cfg, hp, grid), stored configuration) of every cell: the registry's
    learners, then the normalisation ablation of PKD."""
    rc = st.rc
    kw = dict(revolute=REVOLUTE, max_epochs=rc.max_epochs, beyond=rc.beyond, T_p=rc.T_p, choose_tp=rc.choose_tp,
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
        out.append((ln.name, ln, spec, conf))
    return out


def _per_seed(st: RealStudy, s):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (st.rc.seeds,) + x.shape), s)


def _export(st: RealStudy, ln: Learner, res, verr, grid, hp) -> None:
    """--export: PKD's seed best on validation (paper schedule); the residual-ensemble as ONE
    predictor (every seed's schedule chosen on validation, the mean of their nets on the PTM)."""
    arm, seeds = st.arm, st.rc.seeds
    settings, defaulted = settings_from_dvrk(arm.gc_controller)
    meta = {"arm": arm.name, "valid_split": st.valid_name, "controller_defaulted": defaulted}
    if ln.name == "PKD":
        best = int(np.argmin(verr[:, 0]))
        member = lambda tree: jax.tree.map(lambda x: x[best * len(grid)], tree)  # noqa: E731
        path = Path(st.rc.export) / f"{arm.name}_PKD.npz"
        export_model(path, member(res.params), member(res.stats), REVOLUTE, arm.limits, settings,
                     {**meta, "method": "PKD", "seed": best, "hyper": {**hp, **grid[0]}})
        progress(f"exported the PKD model of seed {best} to {path} (controller settings defaulted: {defaulted or 'none'})")
    elif ln.name == "residual":
        choice = choose_on_valid(verr)
        runs = np.arange(seeds) * len(grid) + choice
        sel = lambda tree: jax.tree.map(lambda x: x[runs], tree)  # noqa: E731
        path = Path(st.rc.export) / f"{arm.name}_residual-ensemble.npz"
        export_ensemble(path, sel(res.params), sel(res.stats), REVOLUTE, arm.limits, settings,
                        {**meta, "method": "residual-ensemble", "seeds": seeds,
                         "grid_choice": [grid[int(c)] for c in choice], "hyper": hp, "ptm": st.ptm_info},
                        base=st.theta)
        progress(f"exported the residual-ensemble ({seeds} members on the PTM) to {path}")


VALID = "valid"
"""Key of the validation split among a cell's row sets (beside the test splits' short names)."""
EXPORTED = {"PKD": "PKD", "residual": "residual-ensemble"}
"""Learners whose model --export writes (file ``<arm>_<name>.npz``)."""


def export_path(st: RealStudy, name: str) -> Path | None:
    if st.rc.export is None or name not in EXPORTED:
        return None
    return Path(st.rc.export) / f"{st.arm.name}_{EXPORTED[name]}.npz"


def train_cell(st: RealStudy, ln: Learner, spec: tuple, out: Path) -> dict:
    """All seeds x the grid of one learner in one vmapped call; rows per test split."""
    cfg, hp, grid = spec
    sets = {**st.tests, VALID: st.valid}   # the validation split too: the rows' validation scores
    err, verr, pred, res, t = train_grid(cfg, hp, grid, st.init_keys, _per_seed(st, st.train), _per_seed(st, st.valid),
                                         sets, REVOLUTE, st.ptm_sets if uses_teacher(ln) else None,
                                         st.theta if ln.residual else None, chunk=st.rc.chunk,
                                         group=st.rc.group)
    if export_path(st, ln.name) is not None:
        _export(st, ln, res, verr, grid, hp)
    pick = choose_on_valid(verr)
    cell = {"rows": {k: grid_rows(err[k], verr, pred[k], s) for k, s in sets.items()}, "timing": t,
            "stop_epoch": np.asarray(res.stop_epoch).tolist(), "best_epoch": np.asarray(res.best_epoch).tolist(),
            "valid_rrmse_runs": (100 * verr).round(4).tolist(),
            # the mean prediction of the validation-chosen members per test split (ensemble combinations)
            "ens_pred": {k: pred[k][np.arange(st.rc.seeds), pick].mean(0).astype(np.float32).tolist()
                         for k in sets}}
    n_g = len(grid)
    curves(np.asarray(res.train_curve)[::n_g], np.asarray(res.valid_curve)[::n_g], f"{st.arm.name} {ln.name}",
           out / f"curves_{ln.name}.png")
    progress(f"{ln.name}: {describe_timing(t)}, epochs {cell['stop_epoch']}")
    return cell


def _rows_of(st: RealStudy, cells: list, done: dict, split: str, samples) -> tuple[dict, dict]:
    """(table, ablation) of one split: the PTM row, every learner's rows (registry names), the
    PKD+residual-ensemble combination (with --beyond) and the normalisation ablation."""
    ptm = rrmse(ptm_predict(st.theta, samples.q, samples.u), samples.tau, samples.mask)
    table = {"PTM": summarise(np.asarray(ptm)[None])}
    ablation = {}
    for key, ln, _, _ in cells:
        r = done[key]["rows"][split]
        for rk, row in ln.row_names(st.rc.beyond).items():
            (ablation if key.startswith("PKD_norm_") else table)[row] = r[rk]
        if key == "PKD" and st.rc.ablation:
            ablation["both"] = r["base"]
    if st.rc.beyond and {"PKD", "residual"} <= set(done):
        # PKD-val ensemble and residual-ensemble together: the mean of all 2 x seeds members
        both = np.stack([np.asarray(done[n]["ens_pred"][split]) for n in ("PKD", "residual")])
        table["PKD+residual-ensemble"] = summarise(ensemble_rrmse(both, samples.tau, samples.mask)[None])
    return table, ablation


def assemble(st: RealStudy, cells: list, done: dict, prof: Profile = REAL) -> dict:
    """The results dict: per test split the PTM row and every learner's rows (registry names),
    and the ``selected`` row: the candidate (every row of the table, the PTM and the ensembles
    included) with the lowest avg RRMSE on the validation split, chosen from validation scores
    alone; the ablation table, choices, timing and configuration."""
    v_table, _ = _rows_of(st, cells, done, VALID, st.valid)
    chosen, score = select_on_valid({m: r["avg_mean"] for m, r in v_table.items()})
    table, ablation, choices = {}, {}, {}
    for k, s in st.tests.items():
        table[k], ablation[k] = _rows_of(st, cells, done, k, s)
        table[k]["selected"] = table[k][chosen]
        choices[k] = {dict(ln.row_names(True))["val"]: done[key]["rows"][k]["choice"]
                      for key, ln, (_, _, grid), _ in cells if len(grid) > 1 and "val" in dict(ln.row_names(True))}
    grid = next((c[2][2] for c in cells if c[0] == "PKD"), None)
    results = {"arm": st.arm.name, "rrmse": table, "timing": {k: done[k]["timing"] for k in done},
               "selection": {"rule": f"lowest avg RRMSE on the validation split {st.valid_name}",
                             "chosen": chosen, "valid_avg_rrmse": score,
                             "valid_scores": {m: r["avg_mean"] for m, r in v_table.items()}},
               "config": {**st.base, **{o: {"cfg": prof.cfg[o]._asdict(), "hyper": prof.hp[o]} for o in prof.cfg},
                          "grids": prof.grid, "valid_split": st.valid_name,
                          "test_splits": [f"random/{k}" for k in st.tests],
                          "limits_source": st.arm.limits_source, "PTM": st.ptm_info,
                          "device": str(jax.devices()[0]), "beyond_grid": grid if st.rc.beyond else None}}
    results["data_quality"] = {**st.quality.to_json(), "excluded_from_training": not st.rc.keep_outliers}
    if st.rc.beyond:
        results["choices"] = choices
    if st.rc.ablation:
        results["normalisation_ablation"] = ablation
    return results


def report(results: dict, out: Path) -> str:
    """results.json, results.csv (commit in its first line), per-split bar charts, table.txt."""
    atomic_write_json(out / "results.json", results)
    seeds, name = results["config"]["seeds"], results["arm"]
    ablation = results.get("normalisation_ablation", {})
    head = ["split", "method", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(6)] + [f"J{j + 1}_std" for j in range(6)]
    rows, lines = [head], [f"{name}: avg RRMSE % (mean +- std over {seeds} seeds); per joint J1..J6"]
    for k, tab in results["rrmse"].items():
        both = list(tab.items()) + [(f"PKD_norm_{n}", v) for n, v in ablation.get(k, {}).items()]
        for m, r in both:
            rows.append([k, m, r["avg_mean"], r["avg_std"], *r["per_joint_mean"], *r["per_joint_std"]])
            pj = " ".join(f"{v:5.1f}" for v in r["per_joint_mean"])
            lines.append(f"  {k:>5} {m.replace('PKD_norm_', 'norm:'):>11}: {r['avg_mean']:5.1f} +- {r['avg_std']:4.1f}   [{pj}]")
        bars_per_joint(tab, f"{name}, test {k} (mean +- std over {seeds} seeds)", out / f"rrmse_{k}.png")
        if ablation.get(k):
            bars_per_joint(ablation[k], f"{name}, PKD normalisation ablation, {k}", out / f"ablation_{k}.png")
    sel = results["selection"]
    lines.append(f"  selected on validation: {sel['chosen']} (valid avg RRMSE {sel['valid_avg_rrmse']:.1f} %)")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    for m, t in results["timing"].items():
        lines.append(f"  time {m:>16}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['runs']} runs)")
    return write_table(out, lines)
