"""Calibrate the simulated MTMs against the real arms, and replay the real-arm protocol on them.

    python sweeps/calibrate_sim.py --data ../shared/data/dfnn4gcc --out OUT [--quick] [--seeds N]
    python sweeps/calibrate_sim.py --data ../shared/data/dfnn4gcc --out OUT --leave-out MTML_34863 \\
        [--real-results MTML_34863=results/real/MTML_34863/results.json]

1. every real arm of DATA (``<ARM>_<SN>/real/``, or the ones named by ``--arm``): per joint the
   RMS of tau, the RMS of the direction part d on the paired configurations of ``uniform/N4``,
   the per-visit std, and the beyond-basis RRMSE of the least-squares MLSE4POL fit and of the
   arm's dVRK json PTM where it has one, on the validation split (what the derivation reads)
   and on the test splits (reported only; :mod:`pkd_jax.studies.twin.calibration`);
2. the twin's constants derived from the arms' training grids and validation splits
   (:func:`pkd_jax.studies.twin.calibration.derive_twin`; the beyond-basis target per
   ``--beyond-target``: ``best`` = per joint the lower of the two fits' validation RRMSE,
   ``grid`` = the least-squares fit alone) -> ``OUT/twin.json`` (the
   packaged ``pkd_jax/arms/models/twin.json`` is a copy of the default run's). With
   ``--leave-out ARM`` the derivation does not see ARM's recordings at all (its grid pattern
   included: the pattern arm is the first other MTML);
3. every simulated arm (``--sim``; default ideal and twin, with ``--leave-out`` the twin only):
   the same measurements on the real protocol's data (the grid with the directions of
   ``--pattern-arm``'s file, 160 validation and 400 test samples), and the real-arm protocol
   replayed (:func:`pkd_jax.studies.twin.replay.replay`). The twin is the packaged twin.json,
   with ``--leave-out`` this run's OUT/twin.json;
4. the twin's replay against real arms' own figures on their test splits
   (:func:`pkd_jax.studies.twin.replay.compare`): the json PTM and the least-squares PTM measured
   here from the recordings; LfS / PKD from ``--real-results ARM=FILE`` (a results.json of
   ``sweeps/real_mtm.py --arm-dir ARM``), reported absent without it. With ``--leave-out ARM``
   the comparison is with ARM alone and is a prediction; without, with every arm, in-sample
   (the twin's constants were fitted on those arms' validation splits, random splits of the
   same recordings as their test splits);
5. ``OUT/calibration.json`` (``roles``: which numbers are fitted, which predicted),
   ``OUT/calibration.csv`` (the commit in its first line), ``OUT/calibration_d_ratio.png``,
   ``OUT/calibration_beyond_basis.png``, ``OUT/table.txt``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from pkd_jax.arms import recorded_grid, twin
from pkd_jax.arms.mtm import ARMS
from pkd_jax.arms.registry import load_named, twin_from
from pkd_jax.core.files import read_json
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.plots import bars_per_joint
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, progress, provenance, write_table
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.studies.twin import calibration as cal
from pkd_jax.studies.twin import replay as rpl

QUICK = dict(seeds=2, max_epochs=15, teacher_samples=2000, derive_valid=500, derive_points=9)
FULL = dict(seeds=10, max_epochs=2000, teacher_samples=30000, derive_valid=2000, derive_points=17)


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="folder of DFNN4GCC arm folders")
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="2 seeds, <= 15 epochs, 2000 teacher samples, a 9-point scan")
    ap.add_argument("--seeds", type=int, default=None, help="replay seeds (default 10)")
    ap.add_argument("--max-epochs", type=int, default=None, help="default 2000")
    ap.add_argument("--teacher-samples", type=int, default=None, help="T^p (default 30000)")
    ap.add_argument("--arm", nargs="+", default=None, help="real arms to measure (default all of --data)")
    ap.add_argument("--leave-out", default=None, metavar="ARM",
                    help="derive the twin without this real arm's recordings and compare the replay with its own "
                         "test-split figures (a prediction)")
    ap.add_argument("--real-results", nargs="+", default=[], metavar="ARM=FILE",
                    help="results.json of sweeps/real_mtm.py for an arm (its LfS / PKD figures); without it those "
                         "reference figures are reported absent")
    ap.add_argument("--sim", nargs="+", default=None,
                    help=f"simulated arms, of {list(ARMS)} (default all; with --leave-out the twin only)")
    ap.add_argument("--pattern-arm", default=None, help="real arm whose uniform/N4 directions the sim grid "
                                                        "replays (default the first MTML the derivation uses)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-replay", action="store_true", help="measure only (the twin's constants, no training)")
    ap.add_argument("--beyond-target", choices=cal.BEYOND_RULES, default="best",
                    help="the real arms' beyond-basis target: 'best' = per joint the lower validation RRMSE of the "
                         "grid's least-squares PTM and the dVRK json PTM (default), 'grid' = the least-squares PTM "
                         "alone")
    a = ap.parse_args(argv)
    for k, v in FULL.items():
        if getattr(a, k, None) is None:
            setattr(a, k, QUICK[k] if a.quick else v)
        if getattr(a, k) < 1:
            ap.error(f"--{k.replace('_', '-')} must be >= 1")
    if a.sim is None:
        a.sim = ["twin"] if a.leave_out else list(ARMS)
    bad = [s for s in a.sim if s not in ARMS]
    if bad:
        raise ValueError(f"--sim {bad[0]!r} is not a simulated arm (known: {list(ARMS)})")
    a.real_results = parse_real_results(a.real_results)
    return a


def parse_real_results(items) -> dict:
    """``ARM=FILE`` items -> {ARM: Path} (ValueError naming a malformed or repeated item)."""
    out = {}
    for it in items:
        arm, sep, path = it.partition("=")
        if not sep or not arm or not path:
            raise ValueError(f"--real-results {it!r}: expected ARM=FILE (e.g. MTML_34863=results/real/MTML_34863/results.json)")
        if arm in out:
            raise ValueError(f"--real-results names {arm!r} twice")
        out[arm] = Path(path)
    return out


def load_real_results(paths: dict) -> dict:
    """{ARM: (results dict, source)} of ``--real-results``; one-line errors for a missing or
    unreadable file (its content is checked by :func:`pkd_jax.studies.twin.replay.study_rows`)."""
    out = {}
    for arm, p in paths.items():
        res = read_json(p, f"--real-results {arm}=")
        prov = res.get("provenance", {}) if isinstance(res, dict) else {}
        out[arm] = (res, {"file": str(p), "command": prov.get("command"), "commit": prov.get("commit"),
                          "dirty": prov.get("dirty")})
    return out


def check_arms(a, names: list) -> tuple[list, str]:
    """(arms the twin is derived from, pattern arm) for the arm folders ``names``; one-line
    errors for a ``--leave-out``, ``--pattern-arm`` or ``--real-results`` arm that does not fit."""
    if a.leave_out and a.leave_out not in names:
        raise ValueError(f"--leave-out {a.leave_out!r} is not among the measured arms {names}")
    derive_from = [n for n in names if n != a.leave_out]
    if not derive_from:
        raise ValueError(f"--leave-out {a.leave_out!r} leaves no real arm to derive the twin from")
    if a.leave_out and a.pattern_arm == a.leave_out:
        raise ValueError(f"--pattern-arm {a.pattern_arm!r} is the left-out arm; the derivation must not read it")
    pattern = a.pattern_arm or next((n for n in derive_from if n.upper().startswith("MTML")), derive_from[0])
    if pattern not in names:
        raise ValueError(f"--pattern-arm {pattern!r} is not among the measured arms {names}")
    bad = [n for n in a.real_results if n not in names]
    if bad:
        raise ValueError(f"--real-results {bad[0]!r} is not among the measured arms {names}")
    return derive_from, pattern


def measure_real_arms(dirs) -> tuple[dict, dict]:
    arms, real = {}, {}
    for p in dirs:
        arms[p.name] = load_arm_dir(p)
        real[p.name] = cal.measure_real(arms[p.name])
        real[p.name].pop("theta")
        js = real[p.name]["json_ptm_valid"]
        progress(f"{p.name}: d/tau {np.round(real[p.name]['d_ratio'], 3)}, beyond-basis (valid) "
                 f"{np.round(100 * np.asarray(real[p.name]['beyond_basis_valid']), 1)} %, json PTM (valid) "
                 + ("none" if js is None else f"{np.round(100 * np.asarray(js), 1)} %"))
    return arms, real


def sim_arm(name: str, derived: dict, leave_out: str | None):
    if name == "twin" and leave_out:
        return twin_from(derived)._replace(source=f"OUT/twin.json of this run (derived without {leave_out})")
    if name == "twin" and not twin.twin_json_path().is_file():
        progress("no packaged pkd_jax/arms/models/twin.json: the twin of this run's OUT/twin.json")
        return twin_from(derived)
    return load_named(name)


def run_sim(named, idx, u, a) -> dict:
    t0 = time.time()
    sets = recorded_grid.sim_sets(named.arm, named.noise, jax.random.PRNGKey(a.seed + 1), idx, u)
    res = cal.measure_sim(sets)
    res.pop("theta")
    if not a.no_replay:
        res["replay"] = rpl.replay(sets, named.arm.limits, a.seeds, a.max_epochs, a.teacher_samples)
    res.update(source=named.source, tau_std=list(named.noise.tau_std), static_factor=list(named.static_factor),
               wall_s=time.time() - t0)
    return res


def roles(derive_from: list, tg: dict, left_out: str | None, compared: list) -> dict:
    """Which numbers of the run are fitted and which are predicted (calibration.json ``roles``)."""
    fitted = (f"the twin's friction_scale, coupling_amp and visit_std (OUT/twin.json) are solved so that the twin, "
              f"measured like a real arm, has the mean over {derive_from} of rms_d / rms_tau and of the per-visit "
              f"std / rms_tau on their training grids (uniform/N4), and the mean beyond-basis RRMSE on the "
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


def compute(a, argv=None) -> dict:
    t0 = time.time()
    dirs = cal.real_arm_dirs(a.data, a.arm)
    derive_from, pattern = check_arms(a, [p.name for p in dirs])
    refs = load_real_results(a.real_results)
    arms, real = measure_real_arms(dirs)
    compared = [a.leave_out] if a.leave_out else list(arms)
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
    derived = cal.derive_twin(ideal.arm, {n: real[n] for n in derive_from}, idx, u, jax.random.PRNGKey(a.seed),
                              a.derive_valid, a.derive_points, a.beyond_target)
    prov = provenance(argv)
    derived.update(derived_by="python sweeps/calibrate_sim.py " + " ".join(argv or []), commit=prov.get("commit"),
                   pattern_arm=pattern, **({"left_out": a.leave_out} if a.leave_out else {}))
    atomic_write_json(Path(a.out) / "twin.json", derived)
    progress(f"twin{' without ' + a.leave_out if a.leave_out else ''}: friction scale "
             f"{np.round(derived['friction_scale'], 3)}, visit std {np.round(derived['visit_std'], 4)} N m")
    sims = {name: run_sim(sim_arm(name, derived, a.leave_out), idx, u, a) for name in a.sim}
    rp = sims["twin"].get("replay") if "twin" in sims else None
    comparison = {}
    for arm, (figs, src) in figures.items():
        comparison[arm] = {"role": "predicted" if a.leave_out else "in-sample",
                           "lfs_pkd_reference": src or "absent (no --real-results)",
                           "splits": {k: {"rows": int(arms[arm].splits[k].q.shape[0]), **rpl.compare(rp, f)}
                                      for k, f in figs.items()}}
    return {"real": {n: real[n] for n in derive_from},
            "left_out": None if not a.leave_out else {"arm": a.leave_out, "measurement": real[a.leave_out]},
            "sim": sims, "twin_derived": derived, "comparison": comparison,
            "roles": roles(derive_from, derived["targets"], a.leave_out, compared),
            "config": {"replay": not a.no_replay and "twin" in a.sim, "seeds": a.seeds, "max_epochs": a.max_epochs,
                       "T_p": a.teacher_samples, "quick": a.quick,
                       "pattern_arm": pattern, "seed": a.seed, "leave_out": a.leave_out, "derived_from": derive_from,
                       "derive_valid": a.derive_valid, "derive_points": a.derive_points,
                       "beyond_target": a.beyond_target, "device": str(jax.devices()[0])},
            "timing": {"wall_s": time.time() - t0}, "provenance": prov}


QUANTITIES = ("rms_tau", "rms_d", "d_ratio", "beyond_basis_valid")


def _bar(values) -> dict:
    v = np.asarray(values, np.float64)
    return {"per_joint_mean": v.tolist(), "per_joint_std": [0.0] * len(v), "avg_mean": float(v.mean()), "avg_std": 0.0}


def _measured_rows(results: dict) -> dict:
    rows = {f"real {k}": v for k, v in results["real"].items()}
    if results.get("left_out"):
        rows[f"real {results['left_out']['arm']} (left out)"] = results["left_out"]["measurement"]
    return {**rows, **{f"sim {k}": v for k, v in results["sim"].items()}}


def _beyond_bars(results: dict) -> dict:
    """The grid fits' beyond-basis RRMSE (%), each real arm's json PTM beside it, and the twin's target."""
    out = {}
    for k, v in _measured_rows(results).items():
        out[k] = _bar(100.0 * np.asarray(v["beyond_basis_valid"]))
        if v.get("json_ptm_valid") is not None:
            out[f"{k} json PTM"] = _bar(100.0 * np.asarray(v["json_ptm_valid"]))
    tg = results["twin_derived"]["targets"]
    out[f"twin target ({tg['beyond_basis_rule']})"] = _bar(100.0 * np.asarray(tg["beyond_basis_valid"]))
    return out


def _fig(v: dict | None) -> str:
    if v is None:
        return "absent"
    return f"{v['mean']:5.1f}" + (f" +- {v['std']:.1f}" if v["std"] else "")


def comparison_lines(results: dict) -> list[str]:
    lines = []
    seeds = results["config"]["seeds"]
    for arm, c in results["comparison"].items():
        ref = c["lfs_pkd_reference"]
        if not isinstance(ref, str):
            ref = f"{ref['file']} (commit {ref['commit']}{', uncommitted changes' if ref.get('dirty') else ''})"
        how = f"replay mean +- std over {seeds} seeds" if results["config"]["replay"] else "no replay (--no-replay)"
        lines.append(f"the twin's replay vs {arm} ({c['role']}; avg RRMSE %, {how}; LfS / PKD of {arm}: {ref})")
        for split, s in c["splits"].items():
            lines.append(f"  {arm} {split} ({s['rows']} rows) against the replay's 400-sample measured test set:")
            lines.append(f"    {'method':8} {'replay':>13} {'real':>13} {'ratio':>6}  within +-{100 * s['tolerance']:.0f} %")
            for m in rpl.METHODS:
                r = s[m]
                ratio = "  -" if r["ratio"] is None else f"{r['ratio']:6.2f}"
                within = "-" if r["within"] is None else ("yes" if r["within"] else "NO")
                lines.append(f"    {m:8} {_fig(r['replay']):>13} {_fig(r['real']):>13} {ratio:>6}  {within}")
            b = s["PKD_below_LfS"]
            word = lambda x: "-" if x is None else ("yes" if x else "no")
            lines.append(f"    PKD < LfS: replay {word(b['replay'])}, real {word(b['real'])}")
    return lines


def report(results: dict, out: Path) -> None:
    out = Path(out)
    atomic_write_json(out / "calibration.json", results)
    head = ["kind", "arm", "quantity"] + [f"J{j + 1}" for j in range(6)] + ["avg"]
    rows, lines = [head], ["per joint J1..J6: d/tau = rms_d / rms_tau, beyond = LSQ MLSE4POL RRMSE on validation %"]
    for name, r in _measured_rows(results).items():
        kind, arm = name.split(" ", 1)
        for q in QUANTITIES:
            rows.append([kind, arm, q, *np.round(r[q], 5), round(float(np.mean(r[q])), 5)])
        lines.append(f"  {name:24} d/tau " + " ".join(f"{x:5.3f}" for x in r["d_ratio"])
                     + "   beyond " + " ".join(f"{100 * x:5.1f}" for x in r["beyond_basis_valid"]))
        if r.get("json_ptm_valid") is not None:
            rows.append([kind, arm, "json_ptm_valid", *np.round(r["json_ptm_valid"], 5),
                         round(float(np.mean(r["json_ptm_valid"])), 5)])
            lines.append(f"  {'':24} {'':35}   json PTM " + " ".join(f"{100 * x:5.1f}" for x in r["json_ptm_valid"]))
    tg = results["twin_derived"]["targets"]
    lines.append(f"  twin target ({tg['beyond_basis_rule']} rule, from {tg['arms']}): d/tau "
                 + " ".join(f"{x:5.3f}" for x in tg["d_ratio"]) + "   beyond "
                 + " ".join(f"{100 * x:5.1f}" for x in tg["beyond_basis_valid"]))
    lines.append("replay (RRMSE % on the measured 400-sample test set; noiseless in brackets):")
    for arm, r in results["sim"].items():
        for m, v in r.get("replay", {}).items():
            avg, nl = (v["avg"], v["noiseless"]["avg"]) if m == "PTM" else (v["avg_mean"], v["noiseless"]["avg_mean"])
            pj = v["per_joint"] if m == "PTM" else v["per_joint_mean"]
            rows.append(["replay", arm, m, *np.round(pj, 3), round(avg, 3)])
            std = "" if m == "PTM" else f" +- {v['avg_std']:.1f}"
            lines.append(f"  {arm:6} {m:4} {avg:5.1f}{std} ({nl:.1f})   " + " ".join(f"{x:5.1f}" for x in pj))
    lines += comparison_lines(results)
    lines.append(f"fitted: {results['roles']['fitted']}")
    lines.append(f"predicted: {results['roles']['predicted']}")
    prov = results.get("provenance", {})
    lines.append(f"  wall {results['timing']['wall_s']:.0f} s; commit {prov.get('commit')}"
                 + (" (uncommitted changes)" if prov.get("dirty") else ""))
    atomic_write_csv(out / "calibration.csv", rows, commit_comment(prov))
    bars_per_joint({k: _bar(v["d_ratio"]) for k, v in _measured_rows(results).items()},
                   "direction part rms_d / rms_tau", out / "calibration_d_ratio.png", ylabel="rms_d / rms_tau")
    bars_per_joint(_beyond_bars(results), "beyond the MLSE4POL basis (validation): grid fits, json PTMs, the twin's target",
                   out / "calibration_beyond_basis.png", ylabel="RRMSE (%)")
    write_table(out, lines)


def main(argv=None) -> dict:
    a = parse(argv)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    results = compute(a, argv)
    report(results, Path(a.out))
    return results


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
