"""Tests of the simulated drift test (pkd_jax.studies.drift.rollout, dynamics, drift_controllers,
the study's Config and sweeps/drift.py). Small sizes: one MJX compile of the per-configuration
terms and one rollout compile (the script smoke run)."""
from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import DATA
from pkd_jax.arms import dynamics, sim
from pkd_jax.arms.kinematics import forward_kinematics, tip_motion
from pkd_jax.arms.mtm import MTM_ARMATURE, MTM_DH, MTM_LIMITS, MTML_TO_SIM
from pkd_jax.core.encoding import encoded_dim
from pkd_jax.core.nets import dual_init
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.potential import potential_init
from pkd_jax.core.sampling import grid_configurations, sample_q, within
from pkd_jax.deploy import controller as gc
from pkd_jax.deploy.export import export_model
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import config_from_args, study_parser
from pkd_jax.studies.data_efficiency import StudyConfig
from pkd_jax.studies.drift import controllers as dc
from pkd_jax.studies.drift import rollout as drift
from pkd_jax.studies.drift import study
from pkd_jax.studies.drift.study import DriftStudyConfig
from pkd_jax.studies.sim_arms import ArmChoice
from pkd_jax.teacher.mlse4pol import PTMParams


@pytest.fixture(scope="module")
def arm():
    return sim.load_arm()


@pytest.fixture(scope="module")
def dyn(arm):
    return dynamics.make_dynamics(arm)


def test_coulomb_solve_meets_friction_conditions():
    solve = jax.jit(dynamics.coulomb_solve, static_argnums=4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        b = rng.normal(size=(6, 6))
        A = b @ b.T + 0.5 * np.eye(6)
        r = rng.normal(size=6)
        f = rng.uniform(0.0, 1.5, size=6)
        x = np.asarray(solve(jnp.asarray(A), jnp.asarray(r), jnp.asarray(f), jnp.zeros(6), 400))
        res = r - A @ x
        stick = x == 0
        assert np.all(np.abs(res[stick]) <= f[stick] + 1e-4)
        np.testing.assert_allclose(res[~stick], f[~stick] * np.sign(x[~stick]), atol=1e-4)
    # inside the friction cone nothing moves, exactly
    A = jnp.eye(6) * 3.0 + 0.1
    x = dynamics.coulomb_solve(A, jnp.full(6, 0.2), jnp.full(6, 0.25), jnp.full(6, 1e-3), 3)
    assert np.all(np.asarray(x) == 0.0)


def test_grid_and_points():
    g = grid_configurations(MTM_LIMITS, 4)
    assert g.shape == (4096, 6)
    assert within(g, MTM_LIMITS, 1e-9).all()
    for j in (0, 1, 3, 4, 5):
        np.testing.assert_allclose(np.unique(g[:, j]), np.linspace(MTM_LIMITS.lower[j], MTM_LIMITS.upper[j], 4))
    s = g[:, 1] + g[:, 2]
    assert np.isclose(s.min(), MTM_LIMITS.coupling_lower) and np.isclose(s.max(), MTM_LIMITS.coupling_upper)
    ready, q = drift.random_drift_points(jax.random.PRNGKey(0), 300, MTM_LIMITS, 5.0)
    assert within(q, MTM_LIMITS).all() and within(ready, MTM_LIMITS).all()
    np.testing.assert_allclose(np.abs(ready - q), np.radians(5.0), rtol=1e-6)
    # the mirror map brings a left arm's pose (joint 4 in -190..80 deg) into the simulated right arm
    left = np.radians([[10.0, 5.0, 10.0, -185.0, 40.0, 20.0]])
    assert not within(left, MTM_LIMITS).any() and within(left * MTML_TO_SIM, MTM_LIMITS).all()


@pytest.mark.slow
def test_terms_match_mujoco_and_the_study(arm, dyn):
    q = np.asarray(sample_q(jax.random.PRNGKey(1), 3, arm.limits), np.float64)
    one = jax.jit(lambda x: dynamics.terms(dyn, x, jnp.zeros(6)))  # unbatched: the cheapest compile
    T = jax.tree.map(lambda *x: jnp.stack(x), *[one(jnp.asarray(x, jnp.float32)) for x in q])
    g_cpu, e_cpu = sim.gravity_mujoco(arm, q), sim.passive_mujoco(arm, q)
    np.testing.assert_allclose(np.asarray(T.g), g_cpu, atol=2e-5)      # inertia changes leave gravity alone
    np.testing.assert_allclose(np.asarray(T.eps_c), e_cpu, atol=2e-5)
    fr = arm.friction
    load = g_cpu + e_cpu
    d = fr.f0 * (1 + fr.a * np.cos(q - fr.phi)) + fr.mu * (np.sqrt(load ** 2 + fr.s ** 2) - fr.s)
    np.testing.assert_allclose(np.asarray(T.d), d, atol=2e-5)
    np.testing.assert_allclose(np.asarray(T.bias), g_cpu, atol=2e-5)   # v = 0: no Coriolis
    # mass matrix = plain MuJoCo's on the modified model (armature and inertias changed)
    m = dyn.mj_model
    np.testing.assert_allclose(m.dof_armature, MTM_ARMATURE)
    data = mujoco.MjData(m)
    for i in range(len(q)):
        data.qpos[:] = q[i]
        mujoco.mj_forward(m, data)
        M = np.zeros((6, 6))
        mujoco.mj_fullM(m, data, M)
        np.testing.assert_allclose(np.asarray(T.M[i]), M, rtol=1e-4, atol=1e-7)
        assert np.all(np.linalg.eigvalsh(M) > 0)
    # the static placeholder model is unchanged
    assert np.allclose(arm.mj_model.dof_armature, 0.001)


def test_config_and_input_checks(arm):
    with pytest.raises(ValueError, match="duration"):
        drift.check_config(drift.DriftConfig(duration=0.0))
    with pytest.raises(ValueError, match="substeps"):
        drift.check_config(drift.DriftConfig(substeps=0))
    s, _ = gc.settings_from_dvrk(None)
    with pytest.raises(ValueError, match="q_ready"):
        drift.run_drift(arm, np.zeros((2, 6)), np.zeros((3, 6)), [dc.exact_model()], s)
    with pytest.raises(ValueError, match="NaN"):
        drift.run_drift(arm, np.full((1, 6), np.nan), np.zeros((1, 6)), [dc.exact_model()], s)
    with pytest.raises(ValueError, match="member axis"):
        p = dual_init(jax.random.PRNGKey(0), (12, 4, 6))
        dc.net_controller(p, Stats(jnp.zeros(12), jnp.ones(12), jnp.zeros(6), jnp.ones(6)), "x")
    pp = jax.tree.map(lambda x: x[None], p)
    st = Stats(jnp.zeros((1, 12)), jnp.ones((1, 12)), jnp.zeros((1, 6)), jnp.ones((1, 6)))
    with pytest.raises(ValueError, match="combine"):
        dc.net_controller(pp, st, "x", combine="median")
    with pytest.raises(ValueError, match="base"):
        dc.net_controller(pp, st, "x", base=np.zeros(3))


def test_tip_motion():
    q0 = np.zeros((1, 6))
    q1 = q0.copy()
    q1[0, 0] = np.radians(10.0)  # joint 1 turns the whole arm about the vertical axis
    mm, deg = tip_motion(q0, q1, MTM_DH)
    with jax.enable_x64(True):
        p0, _ = forward_kinematics(jnp.asarray(q0, jnp.float64), MTM_DH)
    r = np.linalg.norm(np.asarray(p0)[0, :2])
    np.testing.assert_allclose(mm[0], 1000 * 2 * r * np.sin(np.radians(5.0)), rtol=1e-4)
    np.testing.assert_allclose(deg[0], 10.0, rtol=1e-5)
    q2 = q0.copy()
    q2[0, 5] = np.radians(3.0)  # the last joint only turns the tip frame
    mm, deg = tip_motion(q0, q2, MTM_DH)
    assert mm[0] < 1e-6 and np.isclose(deg[0], 3.0, rtol=1e-5)


def _cli(*args) -> DriftStudyConfig:
    """The Config that sweeps/drift.py builds of ``args``."""
    return config_from_args(DriftStudyConfig, study_parser(DriftStudyConfig, "").parse_args(["--out", "x", *args]))


def test_config_rejects_impossible_settings(tmp_path, capsys, sweep):
    """DriftStudyConfig.validate makes every check of the command line (a Python caller gets them
    too); the script reports the same message as one line, exit 2, before any work."""
    mjcf = Path("arm.xml")
    bad = {"--points must be >= 1, got 0": dict(points=0),
           "--seeds must be >= 1, got 0": dict(seeds=0),
           "--max-epochs must be >= 1, got 0": dict(max_epochs=0),
           "--teacher-samples must be >= 1, got 0": dict(T_p=0),
           "--dense must be >= 1, got 0": dict(dense=0),
           "--bias-set must be >= 1, got -1": dict(bias_set=-1),
           "--valid must be >= 1, got 0": dict(valid=0),
           "--grid-per-joint must be >= 1, got 0": dict(grid_per_joint=0),
           "--real-points must be >= 0, got -1": dict(real_points=-1),
           "--physics-dt must divide the 2 ms control period, got 0.003": dict(physics_dt=0.003),
           "--physics-dt must divide the 2 ms control period, got 0.004": dict(physics_dt=0.004),
           "--physics-dt must divide the 2 ms control period, got 0.0": dict(physics_dt=0.0),
           "--env-batch must be 'vmap' or a positive integer, got 'auto'": dict(env_batch="auto"),
           "--env-batch must be 'vmap' or a positive integer, got 0": dict(env_batch=0),
           "--joints needs --mjcf": dict(arm=ArmChoice("ideal", joints=("j1",))),
           "--arm twin and --mjcf exclude each other": dict(arm=ArmChoice("twin", mjcf=mjcf)),
           "--basis dh needs --facts": dict(arm=ArmChoice(mjcf=mjcf, basis="dh")),
           "--cable-ratio must be >= 0, got -0.1": dict(arm=ArmChoice(mjcf=mjcf, cable_ratio=-0.1))}
    for msg, kw in bad.items():
        with pytest.raises(ValueError) as e:
            DriftStudyConfig(**kw).validate()
        assert msg in str(e.value), (msg, str(e.value))
        with pytest.raises(ValueError) as e:   # run() validates first
            study.run(DriftStudyConfig.quick(**kw), tmp_path / "never")
        assert msg in str(e.value)
    assert not (tmp_path / "never").exists()
    for script, args, msg in (("drift", ["--physics-dt", "0.003"], "--physics-dt must divide the 2 ms control period"),
                              ("drift", ["--mjcf", "arm.xml", "--arm", "twin"], "--arm twin and --mjcf exclude each other"),
                              ("drift_study", ["--test", "0"], "--bias-set must be >= 1, got 0")):
        assert run_cli(sweep(script).main, ["--out", str(tmp_path / "out"), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error: " + msg in err[0], err
    assert not (tmp_path / "out").exists()
    # what validate normalises
    assert [DriftStudyConfig(env_batch=e).validate().env_batch for e in ("vmap", None, "16", 16)] == [None, None, 16, 16]
    c = DriftStudyConfig(arm=ArmChoice("ideal", mjcf=mjcf)).validate()   # an MJCF file replaces the default arm
    assert c.arm == ArmChoice(mjcf=mjcf, disturbance="generated")


def test_the_command_line_builds_the_configs_of_python():
    """sweeps/drift.py's options build the Config a Python caller writes; the defaults and the
    --quick sizes are those of the command line (the ideal MTM, 400 random poses, 5 seeds, ...)."""
    d, q = DriftStudyConfig(), DriftStudyConfig.quick()
    assert (d.arm, d.points, d.real_points, d.seeds, d.max_epochs, d.T_p, d.dense, d.bias_set, d.valid, d.low_bias,
            d.duration, d.physics_dt, d.approach, d.settle, d.vel_limit, d.offset_deg, d.env_batch, d.seed, d.beyond,
            d.grid_per_joint, d.preset) == (ArmChoice("ideal"), 400, None, 5, 2000, 30000, 15000, 15000, 160, 9.0, 2.0,
                                            0.001, 0.3, 0.3, 1.0, 5.0, None, 0, False, 4, "default")
    assert (q.points, q.real_points, q.seeds, q.max_epochs, q.T_p, q.dense, q.bias_set, q.physics_dt, q.settle,
            q.substeps, q.preset) == (4, 1, 1, 120, 3000, 1200, 600, 0.002, 0.2, 1, "quick")
    assert _cli() == d.validate() and _cli("--quick") == q.validate()
    assert _cli("--quick", "--arm", "twin") == DriftStudyConfig.quick(arm=ArmChoice("twin")).validate()
    assert _cli("--mjcf", "arm.xml", "--quick", "--grid-per-joint", "3", "--friction-ratio", "0.2") == \
        DriftStudyConfig.quick(arm=ArmChoice(mjcf=Path("arm.xml"), friction_ratio=0.2), grid_per_joint=3).validate()
    assert _cli("--teacher-samples", "700", "--bias-set", "90", "--env-batch", "16", "--beyond", "--real-points", "0",
                "--data-dir", "d", "--seed", "3") == DriftStudyConfig(T_p=700, bias_set=90, env_batch=16, beyond=True,
                                                                      real_points=0, data_dir="d", seed=3).validate()
    assert _cli("--test", "90") == _cli("--bias-set", "90")   # --test: the bias set's second option string
    help_arm = next(a.help for a in study_parser(DriftStudyConfig, "")._actions if a.dest == "arm")
    assert help_arm.startswith("the simulated arm (default ideal)")          # the drift study's own default
    help_de = next(a.help for a in study_parser(StudyConfig, "")._actions if a.dest == "arm")
    assert help_de.startswith("the simulated arm (default twin)")            # unset: sim_arms.DEFAULT_ARM
    # the cells store the bias set as "test" and T^p as "T_p" (stored cells of these settings match)
    t_conf, _, confs = study.cell_configs(study.train_setup(_cli("--quick", "--test", "90")))
    assert t_conf["test"] == 90 and "bias_set" not in t_conf and confs["PKD"]["T_p"] == 3000


def _write_cells(out: Path, cfg: DriftStudyConfig):
    """Pre-populate the study's cells (teacher, trained members) so the smoke run only does the
    rollout: random nets stand in for trained ones."""
    from pkd_jax.arms import registry
    from pkd_jax.experiment.store import CellStore
    from pkd_jax.studies.drift.study import theta_json
    from pkd_jax.studies.sim_arms import arm_inputs
    store = CellStore(out, arm_inputs(registry.load_named("ideal").arm))   # the cells of the run's arm
    t_conf, cfgs, confs = study.cell_configs(study.train_setup(cfg))
    th = PTMParams(jnp.zeros(10), jnp.zeros((6, 5)), jnp.zeros((6, 5)))
    js = theta_json(th)
    store.put("teacher", {"theta": js, "theta_lsq": js, "scale": 0.0, "avg_rrmse": 100.0, "best_lsq_avg_rrmse": 100.0,
                          "safe_lower": [-1.5] * 6, "safe_upper": [1.5] * 6}, t_conf)
    s, _ = gc.settings_from_dvrk(None)
    for i, name in enumerate(cfgs):
        params = dual_init(jax.random.PRNGKey(i), (encoded_dim((True,) * 6), 8, 6))
        if name.startswith("potential"):   # the potential nets as such (model file format 3)
            params = potential_init(jax.random.PRNGKey(i), (True,) * 6, (8,), free=name.startswith("potential+free"))
        stats = Stats(jnp.zeros(12), jnp.ones(12), jnp.zeros(6), jnp.full((6,), 1e-3))
        f = export_model(out / "models" / f"{name}_seed0.npz", params, stats, (True,) * 6, MTM_LIMITS, s, {"test": 1})
        store.put(f"train_{name}", {"files": [str(f)], "timing": {"compile_s": 0, "run_s": 0, "runs": 1},
                                   "stop_epoch": [1], "best_epoch": [0]}, confs[name])


@pytest.mark.slow
@pytest.mark.needs_data
def test_drift_script_smoke(tmp_path, sweep):
    """Tiny run of sweeps/drift.py (2 random poses + 1 per real arm if the data are here); rerun
    under the script's old name and from Python, both reusing the cells."""
    mod = sweep("drift")
    data_dir = DATA if DATA.is_dir() else tmp_path / "no_data"

    out = tmp_path / "drift"
    argv = ["--out", str(out), "--points", "2", "--real-points", "1", "--data-dir", str(data_dir), "--seeds", "1",
            "--duration", "0.3", "--approach", "0.1", "--settle", "0.3", "--physics-dt", "0.002", "--beyond"]
    cfg = DriftStudyConfig(points=2, real_points=1, data_dir=str(data_dir), seeds=1, duration=0.3, approach=0.1,
                           physics_dt=0.002, beyond=True)
    _write_cells(out, cfg)
    res = mod.main(argv)
    r = json.loads((out / "results.json").read_text())
    assert r == json.loads(json.dumps(res))
    names = {"PTM", "PTM_lsq", "LfS", "PKD", "exact model", "gravity only", "LfS-ensemble", "ensemble", "residual",
             "residual-ensemble", "potential", "potential-PKD", "potential+free", "potential+free-PKD"}
    assert names == set(r["controllers"])
    assert (r["config"]["quick"], r["config"]["T_p"], r["config"]["seeds"]) == (False, 30000, 1)
    # one seed: an ensemble of one member is that member (same torques, same rollout)
    c = r["controllers"]
    for ens, one in (("ensemble", "PKD"), ("LfS-ensemble", "LfS"), ("residual-ensemble", "residual")):
        np.testing.assert_allclose(c[ens]["joint_drift_deg_mean"], c[one]["joint_drift_deg_mean"], atol=1e-4)
    for n, c in r["controllers"].items():
        assert len(c["joint_drift_deg_mean"]) == 6 and len(c["joint_drift_deg_std"]) == 6
        for k in ("avg_deg_mean", "tip_mm_mean", "tip_deg_mean"):
            assert isinstance(c[k], float) and np.isfinite(c[k])
        assert isinstance(c["unsafe_points"], int)
    exact, grav, zero = r["controllers"]["exact model"], r["controllers"]["gravity only"], r["controllers"]["PTM"]
    assert exact["avg_deg_mean"] < 1e-3 and exact["unsafe_points"] == 0 and exact["tip_mm_mean"] < 0.01
    assert grav["avg_deg_mean"] > 0.05 > exact["avg_deg_mean"]
    # a PTM of zeros commands no torque: the arm falls and trips the safety stop
    assert zero["unsafe_points"] >= 1 and zero["avg_deg_mean"] > grav["avg_deg_mean"] * 0.2
    arms = {p.name for p in data_dir.iterdir() if (p / "real" / "dirftTest").is_dir()} if data_dir.is_dir() else set()
    assert set(r["real_points"]) == arms
    for v in r["real_points"].values():
        assert v["points"] == 1 and v["controllers"]["exact model"]["avg_deg_mean"] < 1e-3
    lines = (out / "results.csv").read_text().splitlines()
    assert lines[0].startswith("# commit ") and r["provenance"]["commit"] in lines[0]
    rows = lines[1:]
    assert rows[0].startswith("set,controller") and len(rows) == 1 + len(names) * (1 + len(r["real_points"]))
    assert (out / "drift_random.png").stat().st_size > 1000
    # resumable: a second run (the old script name) reuses the rollout cell and writes the same
    # numbers; so does run() of the same settings from Python
    res2 = sweep("drift_study").main(argv)
    assert res2["controllers"] == res["controllers"] and res2["timing"]["rollout"] == res["timing"]["rollout"]
    res3 = study.run(cfg, out)
    assert res3["controllers"] == res["controllers"] and res3["timing"]["rollout"] == res["timing"]["rollout"]


def test_controller_torques_map_each_member_to_its_rows():
    """All PTMs / all nets are evaluated as one group each; every row must get its own model."""
    P = 3
    k = jax.random.split(jax.random.PRNGKey(7), 8)
    th = [PTMParams(0.01 * jax.random.normal(k[i], (10,)), 0.01 * jax.random.normal(k[i + 1], (6, 5)),
                    0.01 * jax.random.normal(k[i + 2], (6, 5))) for i in (0, 3)]

    def nets(key, r):
        ps = [dual_init(kk, (12, 5, 6)) for kk in jax.random.split(key, r)]
        st = [Stats(jnp.zeros(12), jnp.ones(12), 0.1 * jnp.arange(6.0) + j, jnp.ones(6)) for j in range(r)]
        stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)
        return stack(ps), stack(st)

    n1, n2 = nets(k[6], 2), nets(k[7], 3)
    ctrls = [dc.ptm_controller(th[0], "A"), dc.net_controller(*n1, "B"), dc.exact_model(),
             dc.ptm_controller(th[1], "C"), dc.gravity_only(), dc.net_controller(*n2, "D"),
             dc.net_controller(*n2, "E", combine="mean"), dc.net_controller(*n1, "F", base=th[0]),
             dc.net_controller(*n2, "G", base=th[1], combine="mean")]
    assert [c.members for c in ctrls] == [1, 2, 1, 1, 1, 3, 1, 2, 1]
    e = sum(c.members for c in ctrls) * P
    q = jax.random.uniform(k[5], (e, 6), minval=-0.5, maxval=0.5)
    T = const_terms(e, 6)
    f = jax.jit(lambda pl, T_, q_: dc.controller_torques(ctrls, pl, T_, q_, P))
    tp, tn = f(dc.stack_payloads(ctrls, jnp.float32), T, q)
    check_rows(ctrls, tp, tn, q, P)


def check_rows(ctrls, tp, tn, q, P, revolute=(True,) * 6):
    """Every controller's rows of (tp, tn) (controller-major, member, point) equal its own model
    (``predict_both`` per member, the members' mean, + a PTM base) evaluated alone."""
    from pkd_jax.core.model import predict_both
    from pkd_jax.teacher.mlse4pol import ptm_both
    ptm = jax.jit(ptm_both)
    net = jax.jit(lambda p_, s_, x: predict_both(p_, s_, x, revolute))
    n = q.shape[1]
    row = 0
    for c in ctrls:
        for r in range(c.members):
            sl = slice(row, row + P)
            if c.kind == "ptm":
                want = ptm(c.params, q[sl])
            elif c.kind == "net":
                one = lambda m: net(*jax.tree.map(lambda x: x[m], (c.params, c.stats)), q[sl])
                if c.combine == "mean":   # the ensemble: mean over all models at the same points
                    outs = [one(m) for m in range(c.models)]
                    want = tuple(sum(o[j] for o in outs) / c.models for j in (0, 1))
                else:
                    want = one(r)
                if c.base is not None:    # residual learner: PTM + net
                    b = ptm(c.base, q[sl])
                    want = (want[0] + b[0], want[1] + b[1])
            elif c.kind == "exact":
                want = (jnp.full((P, n), 0.42), jnp.full((P, n), 0.38))
            else:
                want = (jnp.full((P, n), 0.3),) * 2
            np.testing.assert_allclose(np.asarray(tp[sl]), np.asarray(want[0]), atol=1e-6, err_msg=f"{c.name} {r}")
            np.testing.assert_allclose(np.asarray(tn[sl]), np.asarray(want[1]), atol=1e-6, err_msg=f"{c.name} {r}")
            row += P
    assert row == q.shape[0]


def const_terms(e, n):
    """Constant batched terms: g = 0.3, eps_c = 0.1, d = 0.02 (exact model 0.42 / 0.38)."""
    return dynamics.Terms(jnp.zeros((e, n, n)), jnp.zeros((e, n)), jnp.full((e, n), 0.3), jnp.full((e, n), 0.1),
                          jnp.full((e, n), 0.02))


def potential_nets(key, r, revolute=(True,) * 6, free=False, hidden=(5,)):
    """R random potential nets and Stats (random output normalisation), stacked on a member axis."""
    from pkd_jax.core.potential import potential_init
    e, n = encoded_dim(revolute), len(revolute)
    ks = jax.random.split(key, 2 * r)
    ps = [potential_init(ks[2 * i], revolute, hidden, free=free) for i in range(r)]
    st = [Stats(0.1 * jax.random.normal(ks[2 * i + 1], (e,)), jnp.ones(e), 0.1 * jnp.arange(n) - 0.2 * i,
                0.5 + 0.1 * jnp.arange(n)) for i in range(r)]
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)
    return stack(ps), stack(st)


def test_potential_net_controllers_torques_equal_predict_both():
    """Potential nets (2 members each) as drift-test controllers: per member, as an ensemble and
    as a residual learner, next to a dual net; every row gets its own model's predict_both."""
    P = 3
    k = jax.random.split(jax.random.PRNGKey(11), 6)
    th = PTMParams(0.01 * jax.random.normal(k[0], (10,)), 0.01 * jax.random.normal(k[1], (6, 5)),
                   0.01 * jax.random.normal(k[2], (6, 5)))
    pot, pfree = potential_nets(k[3], 2), potential_nets(k[4], 2, free=True)
    dual = jax.tree.map(lambda *a: jnp.stack(a), *[dual_init(kk, (12, 5, 6)) for kk in jax.random.split(k[5], 2)])
    dual_st = Stats(jnp.zeros((2, 12)), jnp.ones((2, 12)), jnp.zeros((2, 6)), jnp.ones((2, 6)))
    ctrls = [dc.net_controller(*pot, "P"), dc.exact_model(), dc.net_controller(dual, dual_st, "D"),
             dc.net_controller(*pfree, "Q"), dc.net_controller(*pot, "P2"),
             dc.net_controller(*pfree, "QE", combine="mean"), dc.net_controller(*pot, "PR", base=th)]
    assert [c.models for c in ctrls] == [2, 1, 2, 2, 2, 2, 2] and [c.members for c in ctrls] == [2, 1, 2, 2, 2, 1, 2]
    groups = list(dc.model_groups(ctrls).values())
    assert groups[:3] == [[0, 4], [2], [3]]                 # potential, dual, potential+free; then alone
    e = sum(c.members for c in ctrls) * P
    q = jax.random.uniform(k[0], (e, 6), minval=-0.8, maxval=0.8)
    payloads = dc.stack_payloads(ctrls, jnp.float32)
    assert [type(pl[0]).__name__ for pl in payloads[:3]] == ["PotentialNet", "DualNet", "PotentialNet"]
    tp, tn = jax.jit(lambda pl, q_: dc.controller_torques(ctrls, pl, const_terms(e, 6), q_, P))(payloads, q)
    check_rows(ctrls, tp, tn, q, P)
    assert float(jnp.max(jnp.abs(tp[:P] - tn[:P]))) > 1e-3  # a direction part, not a copy of tau+
    with pytest.raises(ValueError, match="member axis"):
        dc.net_controller(jax.tree.map(lambda x: x[0], pot[0]), pot[1], "x")
    with pytest.raises(ValueError, match="member axis of 2"):
        dc.net_controller(pot[0], jax.tree.map(lambda x: x[0], pot[1]), "x")
    with pytest.raises(ValueError, match="DualNet or a PotentialNet"):
        dc.net_controller(list(pot[0]), pot[1], "x")


def test_dual_and_potential_nets_with_equal_leaf_shapes_form_two_groups():
    """One joint: a dual net (E -> 4 -> 1, twice) and a potential net (V: E -> 4 -> 1, d: E -> 4
    -> 1, no f) have the same leaf shapes; the pytree type keeps them in separate groups, and
    each group's torques are its own."""
    rev, P = (True,), 2
    pot = potential_nets(jax.random.PRNGKey(1), 2, rev, hidden=(4,))
    dual = jax.tree.map(lambda *a: jnp.stack(a), *[dual_init(kk, (2, 4, 1)) for kk in jax.random.split(
        jax.random.PRNGKey(2), 2)])
    ctrls = [dc.net_controller(dual, pot[1], "D"), dc.net_controller(*pot, "P"), dc.net_controller(dual, pot[1], "D2")]
    shapes = lambda c: [np.shape(x) for x in jax.tree.leaves(c.params)]
    assert shapes(ctrls[0]) == shapes(ctrls[1])
    assert list(dc.model_groups(ctrls).values()) == [[0, 2], [1]]
    e = 6 * P
    q = jax.random.uniform(jax.random.PRNGKey(3), (e, 1), minval=-2.0, maxval=2.0)
    f = jax.jit(lambda pl, q_: dc.controller_torques(ctrls, pl, const_terms(e, 1), q_, P, revolute=rev))
    tp, tn = f(dc.stack_payloads(ctrls, jnp.float32), q)
    check_rows(ctrls, tp, tn, q, P, rev)


@pytest.mark.slow
def test_per_joint_static_factor(arm, dyn):
    """A per-joint static friction factor (the twin MTM's) widens each joint's band separately."""
    drift.check_config(drift.DriftConfig(static_factor=(1.0, 2.0, 3.0, 1.0, 1.0, 1.0)))
    with pytest.raises(ValueError, match="static_factor"):
        drift.check_config(drift.DriftConfig(static_factor=(1.0, -1.0, 1.0, 1.0, 1.0, 1.0)))
    q = jnp.asarray(np.radians([5.0, 10.0, 5.0, 20.0, 10.0, 5.0]), jnp.float32)
    T = dynamics.terms(dyn, q, jnp.zeros(6))
    hold = T.g + T.eps_c
    tau = hold + jnp.asarray([0, 1.5, 0, 0, 0, 0], jnp.float32) * T.d      # 1.5 d on joint 2 only
    step = lambda f: dynamics.physics_step(dyn, T, q, jnp.zeros(6), tau, 0.001, f)[1]
    assert float(jnp.abs(step(1.0))[1]) > 0                                # slides at the sliding level
    assert np.all(np.asarray(step((1.0, 2.0, 1.0, 1.0, 1.0, 1.0))) == 0)   # sticks with twice the band
    np.testing.assert_array_equal(np.asarray(step(1.0)), np.asarray(step((1.0,) * 6)))
