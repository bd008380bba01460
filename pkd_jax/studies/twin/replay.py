"""The real-arm protocol (``sweeps/real_arm.py``, ``pkd_jax.experiment.protocols.REAL``) replayed on
a simulated arm, and its comparison with a real arm's own figures.

Replay: train on the 4-per-joint grid x 2 directions (8192 measured samples), early-stop on 160
random measured samples, test on 400 random configurations measured the way the real test
splits are (noise and the non-repeatable part) and noiseless. The PTM is the MLSE4POL model
fitted by least squares on the grid (:func:`pkd_jax.studies.twin.calibration.fit_on_valid`); LfS
and PKD are the registry's learners (:mod:`pkd_jax.experiment.learners`) with the real-arm
settings, every seed of a learner in one vmapped call (a seed drives initialisation and teacher
samples, as on a real arm: the data are one measurement of the arm).

Comparison (:func:`compare`): per method the ratio replay / real of the avg-over-joints RRMSE
(the paper's metric, RRMSE_j = sqrt(mean(err_j^2) / mean(tau_j^2))) on one of the real arm's test
splits, and whether it lies within 1 +- :data:`TOLERANCE`. The real arm's figures
(:func:`real_figures`): its dVRK json PTM and the least-squares PTM of its grid, both measured
from its recordings (:func:`pkd_jax.studies.twin.calibration.measure_real`), and LfS / PKD from
a ``results.json`` of the real-arm study (:func:`study_rows`), absent where none is given.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import recorded_grid, sim
from pkd_jax.core.metrics import rrmse
from pkd_jax.experiment.learners import cell_spec, learner, train_grid, uses_teacher
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.results import predict_both_runs
from pkd_jax.experiment.runner import repeat
from pkd_jax.recordings.dfnn4gcc import REVOLUTE
from pkd_jax.studies.twin import calibration as cal
from pkd_jax.teacher.mlse4pol import ptm_both, ptm_predict, sample_ptm

TESTS = {"test": "test", "test_noiseless": "test_clean"}
"""The replay's test sets (name -> SimSets field): measured (what a real test split is) and the
ground truth."""
TOLERANCE = 0.25
"""A replay figure agrees with the real arm's if replay / real is within 1 +- this."""
METHODS = ("PTM", "PTM_lsq", "LfS", "PKD")
"""Rows of a comparison: the real arm's json PTM (PTM; where it has no json, its least-squares
PTM), the least-squares PTM of its grid (PTM_lsq; the replay's PTM is fitted that way on the
twin's grid), LfS and PKD. The replay's PTM row is its least-squares PTM for both PTM rows."""


def _row(err: np.ndarray) -> dict:
    """err (seeds, n) fractions -> avg mean / std over seeds and per-joint means, %."""
    e = 100 * np.asarray(err, np.float64)
    return {"avg_mean": float(e.mean(1).mean()), "avg_std": float(e.mean(1).std()),
            "per_joint_mean": e.mean(0).tolist(), "per_joint_std": e.std(0).tolist()}


def true_rest(arm: sim.SimArm, q) -> tuple[np.ndarray, np.ndarray]:
    """(tau_c, g) of a simulated arm at configurations q, noiseless: tau_c the mean of its holding
    torques after positive and after negative motion (eq. 21; gravity and the direction-free
    disturbances: springs, cables, the twin's coupling), g its gravity term alone
    (:func:`pkd_jax.arms.sim.gravity`)."""
    q = jnp.asarray(q, jnp.float32)
    key = jax.random.PRNGKey(0)   # noiseless: the key draws nothing
    pos, neg = (np.asarray(sim.measure_poses(arm, None, key, q, jnp.full(q.shape, d, jnp.float32)).tau)
                for d in (1.0, 0.0))
    return 0.5 * (pos + neg), np.asarray(sim.gravity(arm, q))


def rest_rows(pos, neg, pos_clean, neg_clean, sets: recorded_grid.SimSets, truth: tuple) -> dict:
    """At rest, tau_c_hat = (tau+ + tau-) / 2 of (M, N, n) predictions (no clamp: a simulated arm
    has no safe limits of a json): ``rest``, its RRMSE against the measured holding torque of the
    test set (predictions at the measured q); ``tau_c``, against the arm's noiseless tau_c and
    ``gravity``, against its gravity term alone (predictions ``*_clean`` at the true q); RRMSE_j
    normalised by the RMS of the target, the gravity term's by that of the noiseless tau_c (a
    joint that gravity does not load has a gravity term of 0)."""
    tc = 0.5 * (np.asarray(pos) + np.asarray(neg))
    tcc = 0.5 * (np.asarray(pos_clean) + np.asarray(neg_clean))
    err = lambda p, t, ref: _row(np.sqrt(((p - t[None]) ** 2).mean(1) / (ref ** 2).mean(0)))  # noqa: E731
    tau = np.asarray(sets.test.tau)
    return {"rest": err(tc, tau, tau), "tau_c": err(tcc, truth[0], truth[0]), "gravity": err(tcc, truth[1], truth[0])}


def rest_floor(arm: sim.SimArm, sets: recorded_grid.SimSets) -> dict:
    """The arm's own noiseless tau_c scored at rest against the measured test torques: the
    half-hysteresis and the per-visit scatter, which no estimate of tau_c removes but by chance."""
    tc = true_rest(arm, sets.test_clean.q)[0][None]
    return rest_rows(tc, tc, tc, tc, sets, (tc[0], tc[0]))["rest"]


def replay(sets: recorded_grid.SimSets, limits, seeds: int = 10, max_epochs: int = 2000, T_p: int = 30000,
           chunk: int | None = None, learners=("LfS", "PKD"), arm: sim.SimArm | None = None) -> dict:
    """{"PTM": {"avg", "per_joint", "noiseless": {...}, "lsq"}, learner: {"avg_mean", "avg_std",
    "per_joint_mean", ..., "noiseless": {...}, "timing", "stop_epoch"}} on the measured test set
    (RRMSE %, the noiseless one under "noiseless"). Given the simulated ``arm``, every row also
    has ``at_rest`` (:func:`rest_rows`; its floor: :func:`rest_floor`)."""
    fits = cal.lsq_ptm(sets.train, sets.valid)
    x, info = cal.fit_on_valid(fits, np.asarray(sets.train.tau), np.asarray(sets.valid.tau))
    theta = cal.to_params(x, sets.train.q.shape[1])
    out = {}
    tests = {k: getattr(sets, f) for k, f in TESTS.items()}
    ptm = {k: 100 * np.asarray(rrmse(ptm_predict(theta, s.q, s.u), s.tau), np.float64) for k, s in tests.items()}
    out["PTM"] = {"avg": float(ptm["test"].mean()), "per_joint": ptm["test"].tolist(),
                  "noiseless": {"avg": float(ptm["test_noiseless"].mean()), "per_joint": ptm["test_noiseless"].tolist()},
                  "lsq": {"degree": info["degree"], "ridge": info["ridge"]}}
    q_meas, q_clean = sets.test.q, sets.test_clean.q
    truth = None if arm is None else true_rest(arm, q_clean)
    if truth is not None:
        both = [np.asarray(x)[None] for x in (*ptm_both(theta, q_meas), *ptm_both(theta, q_clean))]
        out["PTM"]["at_rest"] = rest_rows(*both, sets, truth)
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, T_p, limits))(ptm_keys)
    for name in learners:
        ln = learner(name)
        cfg, hp, grid = cell_spec(ln, REAL, revolute=REVOLUTE, max_epochs=max_epochs, beyond=False, T_p=T_p)
        g = train_grid(cfg, hp, grid, init_keys, repeat(sets.train, seeds), repeat(sets.valid, seeds), tests,
                       REVOLUTE, ptm_sets if uses_teacher(ln) else None, chunk=chunk)
        t = g.timing
        out[name] = {**_row(g.err["test"][:, 0]), "noiseless": _row(g.err["test_noiseless"][:, 0]), "timing": t,
                     "stop_epoch": np.asarray(g.res.stop_epoch).tolist()}
        if truth is not None:   # grid entry 0 of every seed (run seed * G)
            runs = np.arange(seeds) * len(grid)
            members = jax.tree.map(lambda x: x[runs], (g.res.params, g.res.stats))
            both = [*predict_both_runs(*members, q_meas, REVOLUTE), *predict_both_runs(*members, q_clean, REVOLUTE)]
            out[name]["at_rest"] = rest_rows(*both, sets, truth)
        progress(f"replay {name}: {out[name]['avg_mean']:.1f} +- {out[name]['avg_std']:.1f} % "
                 f"(noiseless {out[name]['noiseless']['avg_mean']:.1f}); compile {t['compile_s']:.1f} s, "
                 f"run {t['run_s']:.1f} s")
    return out


# ------------------------------------------------------------------------------ comparison
def study_rows(results: dict, arm: str, split: str, where: str = "results.json") -> dict:
    """{"LfS", "PKD", "PTM"} -> {"mean", "std", "per_joint", "seeds"} (RRMSE %) of the real-arm
    study's ``results`` (``sweeps/real_arm.py``'s results.json: ``rrmse[<short split>][method]``)
    on test split ``split`` (e.g. "random/N400"), which must be the results of ``arm``.
    ValueError naming ``where`` and the problem otherwise."""
    if not isinstance(results, dict) or not isinstance(results.get("rrmse"), dict):
        raise ValueError(f"{where}: not a results.json of sweeps/real_arm.py (no 'rrmse' table)")
    if results.get("arm") != arm:
        raise ValueError(f"{where}: holds the results of arm {results.get('arm')!r}, not {arm!r}")
    short = split.split("/")[-1]
    tab = results["rrmse"].get(short)
    if tab is None:
        raise ValueError(f"{where}: no test split {short!r} in its 'rrmse' table (it has {sorted(results['rrmse'])})")
    seeds = results.get("config", {}).get("seeds")
    out = {}
    for m in ("PTM", "LfS", "PKD"):
        r = tab.get(m)
        if r is None:
            if m != "PTM":
                raise ValueError(f"{where}: no {m} row for test split {short!r}")
            continue
        out[m] = {"mean": float(r["avg_mean"]), "std": float(r["avg_std"]), "per_joint": list(r["per_joint_mean"]),
                  "seeds": 1 if m == "PTM" else seeds}
    return out


def real_figures(measurement: dict, split: str, study: dict | None = None, source: dict | None = None) -> dict:
    """The real arm's own figures on its test split ``split`` (RRMSE %, avg over joints):
    PTM = its dVRK json PTM (``measurement``: :func:`pkd_jax.studies.twin.calibration.measure_real`
    of its recordings; where it has no json, the study's PTM row, else its least-squares PTM),
    PTM_lsq = the least-squares PTM of its grid (order and ridge chosen on its validation
    split), LfS / PKD = :func:`study_rows` ``study`` (None: absent). ``source`` names where
    ``study`` came from (file, command, commit)."""
    lsq = 100 * np.asarray(measurement["beyond_basis"][split], np.float64)
    fig = {"PTM_lsq": {"mean": float(lsq.mean()), "std": 0.0, "per_joint": lsq.tolist(),
                       "source": "least-squares MLSE4POL of its uniform/N4, measured in this run"}}
    js = measurement.get("json_ptm")
    if js is not None:
        v = 100 * np.asarray(js[split], np.float64)
        fig["PTM"] = {"mean": float(v.mean()), "std": 0.0, "per_joint": v.tolist(),
                      "source": "its dVRK gc-*.json (from_dvrk_json), measured in this run"}
    elif study is not None and "PTM" in study:
        fig["PTM"] = {**study["PTM"], "source": "the real-arm study's PTM row (least squares; no gc-*.json)"}
    else:
        fig["PTM"] = {**fig["PTM_lsq"], "source": fig["PTM_lsq"]["source"] + " (no gc-*.json)"}
    for m in ("LfS", "PKD"):
        fig[m] = None if study is None else {**study[m], "source": source}
    if study is not None and js is not None and "PTM" in study:
        fig["PTM_study_check"] = {"study": study["PTM"]["mean"], "this_run": fig["PTM"]["mean"]}
    return fig


def _replay_row(rp: dict, m: str) -> dict:
    r = rp["PTM"] if m.startswith("PTM") else rp[m]
    if m.startswith("PTM"):
        return {"mean": float(r["avg"]), "std": 0.0, "per_joint": list(r["per_joint"])}
    return {"mean": float(r["avg_mean"]), "std": float(r["avg_std"]), "per_joint": list(r["per_joint_mean"])}


def compare(rp: dict | None, fig: dict, tolerance: float = TOLERANCE) -> dict:
    """Per method of :data:`METHODS`: the replay's and the real arm's figures, ratio replay / real
    and ``within`` (|ratio - 1| <= ``tolerance``; None where either figure is absent); and
    whether PKD < LfS on the replay and on the real arm (None where absent)."""
    out = {}
    for m in METHODS:
        r = None if rp is None or (not m.startswith("PTM") and m not in rp) else _replay_row(rp, m)
        f = fig.get(m)
        ratio = None if r is None or f is None else r["mean"] / f["mean"]
        out[m] = {"replay": r, "real": f, "ratio": ratio,
                  "within": None if ratio is None else bool(abs(ratio - 1) <= tolerance)}
    below = lambda a, b: None if a is None or b is None else bool(a["mean"] < b["mean"])
    out["PKD_below_LfS"] = {"replay": below(out["PKD"]["replay"], out["LfS"]["replay"]),
                            "real": below(out["PKD"]["real"], out["LfS"]["real"])}
    out["tolerance"] = tolerance
    return out


__all__ = ["METHODS", "TESTS", "TOLERANCE", "compare", "real_figures", "replay", "rest_floor", "rest_rows", "study_rows",
           "true_rest"]
