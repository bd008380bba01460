"""Calibrate the simulated MTMs against the real arms (issue 15).

    python sweeps/calibrate_sim.py --data ../shared/data/dfnn4gcc --out OUT [--quick] [--seeds N]

1. every real arm of DATA (``<ARM>_<SN>/real/``, or the ones named by ``--arm``): per joint the
   RMS of tau, the RMS of the direction part d on the paired configurations of ``uniform/N4``
   and the beyond-basis RRMSE of the least-squares MLSE4POL fit, and of the arm's dVRK json PTM
   where it has one (:mod:`pkd_jax.studies.twin.calibration`);
2. the twin's constants derived from them (:func:`pkd_jax.studies.twin.calibration.derive_twin`; the
   beyond-basis target per ``--beyond-target``: ``best`` = per joint the lower of the two fits'
   validation RRMSE, ``grid`` = the least-squares fit alone, the first twin) -> ``OUT/twin.json``
   (the committed ``pkd_jax/arms/twin.json`` is a copy of it);
3. every simulated arm (``--sim``, default ideal and twin; the twin of the committed twin.json,
   or of OUT/twin.json where none is committed): the same measurements on the real protocol's
   data (the grid with the directions of ``--pattern-arm``'s file, 160 validation and 400 test
   samples), and the real-arm protocol replayed (:func:`pkd_jax.studies.twin.replay.replay`);
4. ``OUT/calibration.json``, ``OUT/calibration.csv`` (the commit in its first line),
   ``OUT/calibration_d_ratio.png``, ``OUT/calibration_beyond_basis.png``, ``OUT/table.txt``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from pkd_jax.studies.twin import calibration as cal
from pkd_jax.experiment.cli import run_cli
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.experiment.plots import bars_per_joint
from pkd_jax.studies.twin.replay import replay
from pkd_jax.arms.mtm import ARMS
from pkd_jax.arms import twin
from pkd_jax.arms.registry import load_named, twin_from
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, progress, provenance, write_table

QUICK = dict(seeds=2, max_epochs=15, teacher_samples=2000, derive_valid=500, derive_points=9)
REAL_REPLAY = {"source": "docs/real-arms.md, N400, mean of MTML_34863 and MTML_41878 (json PTM)",
               "PTM": 30.1, "LfS": 36.6, "PKD": 28.7}


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="folder of DFNN4GCC arm folders")
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="2 seeds, <= 15 epochs, 2000 teacher samples")
    ap.add_argument("--seeds", type=int, default=None, help="replay seeds (default 10)")
    ap.add_argument("--max-epochs", type=int, default=None, help="default 2000")
    ap.add_argument("--teacher-samples", type=int, default=None, help="T^p (default 30000)")
    ap.add_argument("--arm", nargs="+", default=None, help="real arms to measure (default all of --data)")
    ap.add_argument("--sim", nargs="+", default=list(ARMS), help=f"simulated arms, of {list(ARMS)}")
    ap.add_argument("--pattern-arm", default=None, help="real arm whose uniform/N4 directions the sim grid "
                                                        "replays (default the first MTML)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-replay", action="store_true", help="measure only (the twin's constants, no training)")
    ap.add_argument("--beyond-target", choices=cal.BEYOND_RULES, default="best",
                    help="the real arms' beyond-basis target: 'best' = per joint the lower validation RRMSE of the "
                         "grid's least-squares PTM and the dVRK json PTM (default), 'grid' = the least-squares PTM "
                         "alone (the first twin)")
    a = ap.parse_args(argv)
    full = dict(seeds=10, max_epochs=2000, teacher_samples=30000, derive_valid=2000, derive_points=17)
    for k, v in full.items():
        if getattr(a, k, None) is None:
            setattr(a, k, QUICK[k] if a.quick else v)
        if getattr(a, k) < 1:
            ap.error(f"--{k.replace('_', '-')} must be >= 1")
    bad = [s for s in a.sim if s not in ARMS]
    if bad:
        raise ValueError(f"--sim {bad[0]!r} is not a simulated arm (known: {list(ARMS)})")
    return a


def measure_real_arms(a) -> tuple[dict, dict]:
    arms, real = {}, {}
    for p in cal.real_arm_dirs(a.data, a.arm):
        arms[p.name] = load_arm_dir(p)
        real[p.name] = cal.measure_real(arms[p.name])
        real[p.name].pop("theta")
        js = real[p.name]["json_ptm_valid"]
        progress(f"{p.name}: d/tau {np.round(real[p.name]['d_ratio'], 3)}, beyond-basis (valid) "
                 f"{np.round(100 * np.asarray(real[p.name]['beyond_basis_valid']), 1)} %, json PTM (valid) "
                 + ("none" if js is None else f"{np.round(100 * np.asarray(js), 1)} %"))
    return arms, real


def sim_arm(name: str, derived: dict):
    if name == "twin" and not twin.twin_json_path().is_file():
        progress("no committed pkd_jax/arms/twin.json: the twin of this run's OUT/twin.json")
        return twin_from(derived)
    return load_named(name)


def run_sim(named, idx, u, a) -> dict:
    t0 = time.time()
    sets = cal.sim_sets(named.arm, named.noise, jax.random.PRNGKey(a.seed + 1), idx, u)
    res = cal.measure_sim(sets)
    res.pop("theta")
    if not a.no_replay:
        res["replay"] = replay(sets, named.arm.limits, a.seeds, a.max_epochs, a.teacher_samples)
    res.update(source=named.source, tau_std=list(named.noise.tau_std), static_factor=list(named.static_factor),
               wall_s=time.time() - t0)
    return res


def compute(a, argv=None) -> dict:
    t0 = time.time()
    arms, real = measure_real_arms(a)
    pattern = a.pattern_arm or next((n for n in arms if n.upper().startswith("MTML")), next(iter(arms)))
    if pattern not in arms:
        raise ValueError(f"--pattern-arm {pattern!r} is not among the measured arms {sorted(arms)}")
    idx, u = cal.grid_pattern(arms[pattern])
    ideal = load_named("ideal")
    derived = cal.derive_twin(ideal.arm, real, idx, u, jax.random.PRNGKey(a.seed), a.derive_valid, a.derive_points,
                              a.beyond_target)
    prov = provenance(argv)
    derived.update(derived_by="python sweeps/calibrate_sim.py " + " ".join(argv or []), commit=prov.get("commit"),
                   pattern_arm=pattern)
    atomic_write_json(Path(a.out) / "twin.json", derived)
    progress(f"twin: friction scale {np.round(derived['friction_scale'], 3)}, visit std "
             f"{np.round(derived['visit_std'], 4)} N m")
    sims = {}
    for name in a.sim:
        sims[name] = run_sim(sim_arm(name, derived), idx, u, a)
    return {"real": real, "sim": sims, "twin_derived": derived, "real_replay_reference": REAL_REPLAY,
            "config": {"seeds": a.seeds, "max_epochs": a.max_epochs, "T_p": a.teacher_samples, "quick": a.quick,
                       "pattern_arm": pattern, "seed": a.seed, "device": str(jax.devices()[0])},
            "timing": {"wall_s": time.time() - t0}, "provenance": prov}


QUANTITIES = ("rms_tau", "rms_d", "d_ratio", "beyond_basis_valid")


def _bar(values) -> dict:
    v = np.asarray(values, np.float64)
    return {"per_joint_mean": v.tolist(), "per_joint_std": [0.0] * len(v), "avg_mean": float(v.mean()), "avg_std": 0.0}


def _bars(results: dict, key: str, scale: float) -> dict:
    rows = {**{f"real {k}": v for k, v in results["real"].items()}, **{f"sim {k}": v for k, v in results["sim"].items()}}
    return {k: _bar(scale * np.asarray(v[key])) for k, v in rows.items()}


def _beyond_bars(results: dict) -> dict:
    """The grid fits' beyond-basis RRMSE (%), each real arm's json PTM beside it, and the twin's target."""
    out = {}
    for k, v in results["real"].items():
        out[f"real {k}"] = _bar(100.0 * np.asarray(v["beyond_basis_valid"]))
        if v.get("json_ptm_valid") is not None:
            out[f"real {k} json PTM"] = _bar(100.0 * np.asarray(v["json_ptm_valid"]))
    tg = results["twin_derived"]["targets"]
    out[f"twin target ({tg.get('beyond_basis_rule', 'grid')})"] = _bar(100.0 * np.asarray(tg["beyond_basis_valid"]))
    out.update({f"sim {k}": _bar(100.0 * np.asarray(v["beyond_basis_valid"])) for k, v in results["sim"].items()})
    return out


def report(results: dict, out: Path) -> None:
    out = Path(out)
    atomic_write_json(out / "calibration.json", results)
    head = ["kind", "arm", "quantity"] + [f"J{j + 1}" for j in range(6)] + ["avg"]
    rows, lines = [head], ["per joint J1..J6 (avg): d/tau = rms_d / rms_tau, beyond = LSQ MLSE4POL RRMSE on validation %"]
    for kind in ("real", "sim"):
        for arm, r in results[kind].items():
            for q in QUANTITIES:
                rows.append([kind, arm, q, *np.round(r[q], 5), round(float(np.mean(r[q])), 5)])
            lines.append(f"  {kind:4} {arm:11} d/tau " + " ".join(f"{x:5.3f}" for x in r["d_ratio"])
                         + "   beyond " + " ".join(f"{100 * x:5.1f}" for x in r["beyond_basis_valid"]))
            if r.get("json_ptm_valid") is not None:
                rows.append([kind, arm, "json_ptm_valid", *np.round(r["json_ptm_valid"], 5),
                             round(float(np.mean(r["json_ptm_valid"])), 5)])
                lines.append(f"  {'':4} {'':11} {'':35}   json PTM " + " ".join(f"{100 * x:5.1f}" for x in r["json_ptm_valid"]))
    tg = results["twin_derived"]["targets"]
    lines.append(f"  twin target ({tg.get('beyond_basis_rule', 'grid')} rule): beyond "
                 + " ".join(f"{100 * x:5.1f}" for x in tg["beyond_basis_valid"]))
    lines.append("replay (RRMSE % on the measured 400-sample test set; noiseless in brackets):")
    for arm, r in results["sim"].items():
        rp = r.get("replay", {})
        for m, v in rp.items():
            avg, nl = (v["avg"], v["noiseless"]["avg"]) if m == "PTM" else (v["avg_mean"], v["noiseless"]["avg_mean"])
            pj = v["per_joint"] if m == "PTM" else v["per_joint_mean"]
            rows.append(["replay", arm, m, *np.round(pj, 3), round(avg, 3)])
            std = "" if m == "PTM" else f" +- {v['avg_std']:.1f}"
            lines.append(f"  {arm:6} {m:4} {avg:5.1f}{std} ({nl:.1f})   " + " ".join(f"{x:5.1f}" for x in pj))
    ref = results["real_replay_reference"]
    lines.append(f"  real MTMLs (N400, {ref['source']}): PTM {ref['PTM']}, LfS {ref['LfS']}, PKD {ref['PKD']}")
    lines.append(f"  wall {results['timing']['wall_s']:.0f} s")
    atomic_write_csv(out / "calibration.csv", rows, commit_comment(results.get("provenance", {})))
    bars_per_joint(_bars(results, "d_ratio", 1.0), "direction part rms_d / rms_tau", out / "calibration_d_ratio.png",
                   ylabel="rms_d / rms_tau")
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
