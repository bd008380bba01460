"""Running the study on any MJCF arm: the generated disturbance (pkd_jax.arms.disturbance), the
--disturbance modes of pkd_jax.arms.mjcf.load_mjcf_arm and ``sweeps/data_efficiency.py --mjcf``.

The built-in MTM and 7-DOF arm are rewritten as Menagerie-style files (absent meshes and
textures, a floating mount, extras to ignore: the converter of tests/arms/test_mjcf.py) and then
stripped of their own springs and cables ("plain inertial MJCFs"). Every MJX call stays in one
256-row bucket, so each model compiles its ground-truth program once."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_mjcf import _menagerie_style

from conftest import load_sweep
from pkd_jax.arms import sim
from pkd_jax.arms.arm7 import ARM7_FRICTION, arm7_xml_path, load_arm7
from pkd_jax.arms.disturbance import (
    CABLE_PREFIX,
    DisturbanceRatios,
    add_disturbance,
    check_ratios,
    generated_tendons,
    magnitude_lines,
    magnitudes,
    plan_disturbance,
    relative_noise,
    samples_in_limits,
)
from pkd_jax.arms.mjcf import clean_mjcf, load_mjcf_arm, packaged_arm_facts, strip_passive
from pkd_jax.arms.mtm import mtm_xml_path
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import config_from_args, study_parser
from pkd_jax.studies import data_efficiency as study
from pkd_jax.studies.data_efficiency import prepare_study
from pkd_jax.studies.data_efficiency import study as entry_points
from pkd_jax.studies.sim_arms import ArmChoice
from pkd_jax.teacher.mjcf_basis import mjcf_potential_basis
from pkd_jax.teacher.mlse4pol import identify, ptm_predict

R = DisturbanceRatios()


def _plain(src, out, degrees=False):
    """The Menagerie-style rewrite of ``src`` without its own springs and tendons."""
    _menagerie_style(src, out, degrees=degrees)
    root = ET.parse(out).getroot()
    for el in root.iter():
        for a in ("stiffness", "springref"):
            el.attrib.pop(a, None)
    for t in root.findall("tendon"):
        root.remove(t)
    ET.ElementTree(root).write(out)
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("any_arm")
    return {"mtm": _plain(mtm_xml_path(), tmp / "mtm_plain.xml"),
            "arm7": _plain(arm7_xml_path(), tmp / "arm7_plain.xml", degrees=True),
            "mtm_own": _menagerie_style(mtm_xml_path(), tmp / "mtm_menagerie.xml")}


# ------------------------------------------------------------------------ the disturbance
@pytest.mark.parametrize("name", ["mtm", "arm7"])
def test_generated_disturbance_is_sized_and_couples_joints(files, name):
    arm = load_mjcf_arm(files[name], disturbance="generated")
    n = arm.n
    plan = plan_disturbance(arm.mj_model, arm.joint_names, arm.limits)
    scale = np.maximum(plan.g_rms, R.floor * plan.g_rms.mean())
    np.testing.assert_allclose(plan.scale, scale)
    np.testing.assert_allclose(arm.friction.f0, R.friction * scale)
    assert np.all(arm.friction.a == R.friction_depth) and np.all(arm.friction.mu == R.friction_load)
    # RMS over other configurations than those it was sized on: within sampling error
    mags = magnitudes(arm, n_samples=4096, seed=7)
    np.testing.assert_allclose(mags["springs"], R.spring * scale, rtol=0.05)
    np.testing.assert_allclose(mags["cables"], R.cable * scale, rtol=0.05)
    assert mags["file"] == [0.0] * n and np.all(np.asarray(mags["d"]) > 0)
    ten = generated_tendons(arm.mj_model)
    cables = [t for t in ten if t["name"].startswith(CABLE_PREFIX)]
    crossed = [j for c in cables for j in c["joints"]]
    assert len(cables) == 2 and sorted(crossed) == sorted(arm.joint_names)   # 6-7 joints: two cables
    assert len(ten) == n + 2 and len(magnitude_lines(mags)) == 7
    # a cable couples joints: moving the other end of a cable changes the first joint's load
    q = samples_in_limits(arm.limits, 5, 3)
    c = cables[0]["joints"]
    i, j = arm.joint_names.index(c[0]), arm.joint_names.index(c[-1])
    q2 = q.copy()
    q2[:, j] += 0.1
    delta = sim.passive_mujoco(arm, q2)[:, i] - sim.passive_mujoco(arm, q)[:, i]
    assert np.all(np.abs(delta) > 1e-3 * mags["cables"][i])


@pytest.mark.slow
def test_mjx_computes_the_generated_passive_forces_and_the_basis_gravity(files):
    """MJX in float32 (the study's precision) = plain MuJoCo for the generated tendons; the
    study's least squares (teacher.identify, the model's basis) on MJX's pure gravity of the
    plain 7-DOF arm reproduces held-out gravity to < 0.1 % on every joint but the vertical
    joint 1 (no torque, RRMSE 0 / 0)."""
    arm = load_mjcf_arm(files["arm7"], disturbance="generated")
    q = samples_in_limits(arm.limits, 250, 3)
    eps = np.asarray(sim.passive(arm, jnp.asarray(q, jnp.float32)), np.float64)
    ref = sim.passive_mujoco(arm, q)
    assert np.sqrt(((eps - ref) ** 2).mean() / (ref ** 2).mean()) < 1e-5
    g = np.asarray(sim.gravity(arm, jnp.asarray(q, jnp.float32)), np.float64)
    psi = mjcf_potential_basis(arm)
    u = np.zeros_like(q)
    fit, test = slice(0, 150), slice(150, 250)
    theta = identify(q[fit], u[fit], g[fit], psi=psi)
    pred = np.asarray(ptm_predict(theta, jnp.asarray(q[test], jnp.float32), jnp.asarray(u[test]), psi))
    err = np.sqrt(((pred - g[test])[:, 1:] ** 2).mean(0) / (g[test][:, 1:] ** 2).mean(0))
    assert np.all(err < 1e-3) and np.abs(g[:, 0]).max() < 1e-4 and np.abs(pred[:, 0]).max() < 1e-4, err


def test_generated_adds_to_the_files_own_and_none_removes_it(files):
    own, gen = load_mjcf_arm(files["mtm_own"]), load_mjcf_arm(files["mtm_own"], disturbance="generated")
    none = load_mjcf_arm(files["mtm_own"], disturbance="none")
    m_own, m_gen, m_none = (magnitudes(a, n_samples=512) for a in (own, gen, none))
    np.testing.assert_allclose(m_gen["file"], m_own["eps_c"], rtol=1e-6)
    assert m_own["springs"] == m_own["cables"] == [0.0] * 6 and max(m_own["eps_c"]) > 0.01
    assert m_none["eps_c"] == [0.0] * 6 and m_none["d"] == [0.0] * 6
    np.testing.assert_allclose(m_none["g"], m_own["g"], rtol=1e-12)
    q = samples_in_limits(none.limits, 20, 0)
    assert np.all(sim.passive_mujoco(none, q) == 0)
    assert 'stiffness="0"' in strip_passive(clean_mjcf(files["mtm_own"]))
    # ratios set on the command line reach the plan; zero ratios generate nothing
    ratios = R._replace(spring=0.3, cable=0.0, friction=0.0)
    xml, fr = add_disturbance(clean_mjcf(files["mtm"]), gen.joint_names, gen.limits, ratios)
    assert CABLE_PREFIX not in xml and np.all(fr.f0 == 0) and xml.count("pkd_spring_") == 6


def test_bad_ratios_and_noise():
    with pytest.raises(ValueError, match="ratio cable must be finite and >= 0"):
        check_ratios(R._replace(cable=-0.1))
    with pytest.raises(ValueError, match="friction_depth must be < 1"):
        check_ratios(R._replace(friction_depth=1.0))
    noise = relative_noise([10.0, 0.5])
    assert noise.tau_std == (0.01, 0.0005) and noise.q_std == (2e-5, 2e-5)


def test_packaged_arm7_through_the_loader_is_the_packaged_arm():
    """--mjcf arm7.xml --disturbance file --facts arm7 builds the arm of --arm arm7:
    the same joints, limits, friction, gravity and passive load (plain MuJoCo, float64)."""
    facts = packaged_arm_facts("arm7")
    a = load_mjcf_arm(facts.xml, limits=facts.limits, friction=facts.friction, joint_names=facts.joints)
    b = load_arm7()
    assert a.joint_names == b.joint_names and a.friction.f0.tolist() == ARM7_FRICTION.f0.tolist()
    np.testing.assert_array_equal(a.limits.lower, b.limits.lower)
    q = samples_in_limits(b.limits, 64, 2)
    np.testing.assert_array_equal(sim.gravity_mujoco(a, q), sim.gravity_mujoco(b, q))
    np.testing.assert_array_equal(sim.passive_mujoco(a, q), sim.passive_mujoco(b, q))
    with pytest.raises(ValueError, match="no packaged arm named 'ur5'"):
        packaged_arm_facts("ur5")


# ----------------------------------------------------------------------------- the study
TINY = ["--seeds", "1", "--sizes", "5", "--pool", "5", "--valid-min", "5", "--max-epochs", "2",
        "--teacher-samples", "50", "--test", "90", "--dense", "150"]   # 250 rows: one MJX bucket


def _handed_over(monkeypatch, args) -> dict:
    """What the script's main hands to run_on for ``args`` (run_on itself is run end to
    end by tests/studies/test_studies.py and the measured --quick runs of docs/any-arm.md)."""
    seen = {}
    # patched where run looks it up (the package re-exports it)
    monkeypatch.setattr(entry_points, "run_on", lambda arm, sc, out, **kw: seen.update(arm=arm, sc=sc, **kw))
    load_sweep("data_efficiency").main(args)
    return seen


@pytest.mark.slow
def test_mjcf_study_on_pure_gravity(files, tmp_path, monkeypatch):
    """--mjcf on the plain MTM, --disturbance none, joints 2-6 (joint 1 is vertical: no torque):
    the arm record, and the study's best least-squares teacher (prepare_study: MJX ground truth,
    the model's basis) reproduces the arm's gravity, < 0.1 % RRMSE on every joint."""
    joints = [f"joint{i}" for i in range(2, 7)]
    seen = _handed_over(monkeypatch, ["--mjcf", str(files["mtm"]), "--out", str(tmp_path), "--disturbance", "none",
                                      "--joints", *joints, *TINY])
    arm = seen["results_extra"]["arm"]
    assert arm["file"] == "mtm_plain.xml" and arm["joints"] == joints and arm["disturbance"] == "none"
    assert arm["ratios"] is None and arm["generated"] == [] and len(arm["limits"]["lower_deg"]) == 5
    assert arm["magnitudes"]["eps_c"] == arm["magnitudes"]["d"] == [0.0] * 5 and arm["friction"]["f0"] == [0.0] * 5
    assert seen["sc"].sizes == (5,) and seen["sc"].dense == 150 and len(seen["sc"].noise.tau_std) == 5
    st = prepare_study(seen["arm"], seen["sc"], psi=seen["psi"], label=seen["label"])
    assert st.best_joint.shape == (5,) and st.best_joint.max() < 1e-3, st.best_joint
    assert abs(st.teachers["low_bias"]["rrmse"] - 0.09) < 1e-3


def test_mjcf_generated_options_reach_the_study(files, tmp_path, monkeypatch):
    """The default --disturbance generated with ratios and limits from the command line: the
    arm, basis, noise and the results' ``arm`` record handed to run_on."""
    seen = _handed_over(monkeypatch, ["--mjcf", str(files["mtm"]), "--out", str(tmp_path), "--spring-ratio", "0.2",
                                      "--limits", *["-30"] * 6, *["30"] * 6, *TINY])
    arm, info = seen["arm"], seen["results_extra"]["arm"]
    ratios = R._replace(spring=0.2)
    assert info["disturbance"] == "generated" and info["ratios"] == ratios._asdict() and len(info["generated"]) == 8
    assert info["limits"]["upper_deg"] == [30.0] * 6 and np.allclose(np.degrees(arm.limits.upper), 30)
    mags = info["magnitudes"]
    assert len(info["psi"]) == 10 == len(seen["psi"].names) and seen["label"] == "simulated mtm_plain"
    np.testing.assert_allclose(mags["springs"], 0.2 * np.maximum(mags["g"], R.floor * np.mean(mags["g"])),
                               rtol=0.05)
    np.testing.assert_allclose(seen["sc"].noise.tau_std, 1e-3 * np.asarray(mags["tau"]), rtol=1e-2)
    assert seen["config_extra"]["arm"]["model_sha256"] == info["model_sha256"]
    assert info["friction"]["f0"] == np.round(arm.friction.f0, 6).tolist()


def test_quick_with_mjcf_has_the_mjcf_sizes():
    a = study.StudyConfig.quick(arm=ArmChoice(mjcf="arm.xml")).validate()
    assert (a.test, a.dense, a.seeds, a.sizes) == (1000, 3000, 2, (10, 100, 1000)) and a.arm.disturbance == "generated"
    b = study.StudyConfig.quick().validate()
    assert (b.test, b.dense, b.arm.disturbance) == (2000, 5000, None)
    # the command line builds the same configs
    ap = study_parser(study.StudyConfig, "")
    assert config_from_args(study.StudyConfig, ap.parse_args(["--out", "x", "--mjcf", "arm.xml", "--quick"])) == a._replace(
        arm=a.arm._replace(mjcf=Path("arm.xml")))
    assert config_from_args(study.StudyConfig, ap.parse_args(["--out", "x", "--quick"])) == b


def _error_line(capsys, args) -> str:
    """The last stderr line of the script's main on ``args`` (exit status 2 asserted)."""
    try:
        code = run_cli(load_sweep("data_efficiency").main, args)
    except SystemExit as e:   # argparse
        code = e.code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and "Traceback" not in "\n".join(err), err
    return err[-1]


@pytest.mark.parametrize("args, needle", [
    (["--mjcf", "nowhere.xml"], "nowhere.xml"),
    (["--mjcf", "{mtm}", "--limits", "1", "2", "3"], "--limits takes 2n numbers"),
    (["--mjcf", "{mtm}", "--limits", "-10", "10"], "the limits have 1 joints, mtm_plain.xml uses 6"),
    (["--mjcf", "{mtm}", "--joints", "joint9"], "no joint named 'joint9'"),
    (["--mjcf", "{mtm}", "--disturbance", "file", "--cable-ratio", "0.2"],
     "--cable-ratio needs --disturbance generated"),
    (["--mjcf", "{mtm}", "--spring-ratio", "-1"], "--spring-ratio must be >= 0"),
    (["--mjcf", "{mtm}", "--basis", "dh"], "--basis dh needs --facts"),
    (["--mjcf", "{mtm}", "--facts", "arm7"], "no joint named 'a7_joint1'"),
    (["--mjcf", "{mtm}", "--disturbance", "none"], "joint 'joint1' carries no torque"),
    (["--disturbance", "none"], "--disturbance needs --mjcf"),
])
def test_bad_input_is_one_line_and_exit_2(files, tmp_path, capsys, args, needle):
    line = _error_line(capsys, ["--out", str(tmp_path), *[a.format(mtm=files["mtm"]) for a in args]])
    assert "error: " in line and needle in line, line


# --------------------------------------------------------------- the drift test on any arm
ARM3 = """<mujoco model="arm3">
  <worldbody>
    <body name="l1">
      <joint name="j1" type="hinge" axis="0 1 0" range="-60 60" damping="0.05"/>
      <inertial pos="0.15 0 0" mass="1.0" diaginertia="0.01 0.01 0.01"/>
      <body name="l2" pos="0.3 0 0">
        <joint name="j2" type="hinge" axis="0 1 0" range="-60 60" damping="0.05"/>
        <inertial pos="0.1 0 0" mass="0.6" diaginertia="0.005 0.005 0.005"/>
        <body name="l3" pos="0.2 0 0">
          <joint name="j3" type="hinge" axis="1 0 0" range="-60 60" damping="0.05"/>
          <inertial pos="0 0.05 0.02" mass="0.3" diaginertia="0.002 0.002 0.002"/>
          <geom type="mesh" mesh="absent_hand"/>
        </body>
      </body>
    </body>
  </worldbody>
  <asset><mesh name="absent_hand" file="absent_hand.stl"/></asset>
</mujoco>
"""


@pytest.fixture(scope="module")
def arm3(tmp_path_factory):
    """A 3-joint hinge arm with explicit inertials (the last body's mesh file is absent)."""
    path = tmp_path_factory.mktemp("arm3") / "arm3.xml"
    path.write_text(ARM3)
    return path


def test_tip_pose_of_an_mjcf_arm_is_its_last_body(arm3):
    """kinematics.tip_pose_fn: at q = 0 the last body's centre of mass sits at c = (0.5, 0.05, 0.02);
    turning joint 1 (axis y) by t rotates c about y; kinematics.tip_motion gives the chord
    2 r sin(t / 2), r = the distance of c from the axis, and the rotation t; turning joint 3
    alone moves it too (the body origin would not move)."""
    from pkd_jax.arms.kinematics import tip_motion, tip_pose_fn
    arm = load_mjcf_arm(arm3, disturbance="none")
    fk = tip_pose_fn(arm)
    t = np.radians(30.0)
    p, r = fk(np.array([[0.0, 0.0, 0.0], [t, 0.0, 0.0]]))
    c, s = np.cos(t), np.sin(t)
    np.testing.assert_allclose(p, [[0.5, 0.05, 0.02], [0.5 * c + 0.02 * s, 0.05, -0.5 * s + 0.02 * c]], atol=1e-12)
    np.testing.assert_allclose(r[0], np.eye(3), atol=1e-12)
    mm, deg = tip_motion(np.zeros((2, 3)), np.array([[t, 0.0, 0.0], [0.0, 0.0, t]]), fk)
    np.testing.assert_allclose(mm, 1000 * np.array([np.hypot(0.5, 0.02), np.hypot(0.05, 0.02)]) * 2 * np.sin(t / 2),
                               rtol=1e-9)
    np.testing.assert_allclose(deg, [30.0, 30.0], rtol=1e-9)


@pytest.mark.slow
def test_drift_study_on_an_mjcf_arm(arm3, tmp_path, sweep):
    """sweeps/drift.py --mjcf on the 3-joint arm (generated disturbance, a 3-per-joint grid,
    short training): the arm record, no real poses, every joint's column; the exact model holds
    every pose (< 0.05 deg) while "gravity only" drifts more, and a rerun reuses every cell."""
    drift_study = sweep("drift")
    args = ["--mjcf", str(arm3), "--out", str(tmp_path), "--quick", "--points", "3", "--grid-per-joint", "3",
            "--teacher-samples", "300", "--max-epochs", "20", "--dense", "200", "--test", "200", "--valid", "30",
            "--duration", "0.4"]
    res = drift_study.main(args)
    assert res["arm"]["joints"] == ["j1", "j2", "j3"] and res["arm"]["disturbance"] == "generated"
    assert res["config"]["arm"] == "mjcf" and res["real_points"] == {} and list(res["sets"]) == ["random"]
    assert res["config"]["quick"] is True and res["config"]["T_p"] == 300
    c = res["controllers"]
    exact, grav = c["exact model"], c["gravity only"]
    assert len(exact["joint_drift_deg_mean"]) == 3 and exact["points"] == 3
    assert exact["avg_deg_mean"] < 0.05 and exact["tip_mm_mean"] < 1.0, exact
    assert grav["avg_deg_mean"] > exact["avg_deg_mean"] + 0.05, (grav, exact)
    header = (tmp_path / "results.csv").read_text().splitlines()[1]
    assert "J3_deg_mean" in header and "J4_deg_mean" not in header
    again = drift_study.main(args)
    assert again["controllers"] == c and again["timing"]["rollout"] == res["timing"]["rollout"]


def test_drift_study_mjcf_bad_input(arm3, tmp_path, capsys, sweep):
    drift_study = sweep("drift")
    for args, needle in [(["--mjcf", str(arm3), "--arm", "twin"], "--arm twin and --mjcf exclude each other"),
                         (["--mjcf", str(arm3), "--grid-per-joint", "0"], "--grid-per-joint must be >= 1"),
                         (["--joints", "j1"], "--joints needs --mjcf"),
                         (["--env-batch", "auto"], "--env-batch must be 'vmap' or a positive integer")]:
        try:
            code = run_cli(drift_study.main, ["--out", str(tmp_path), *args])
        except SystemExit as e:
            code = e.code
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert code == 2 and needle in err[-1], err


@pytest.mark.slow
def test_recordings_of_a_3_joint_arm_run_the_real_arm_study_end_to_end(arm3, tmp_path, capsys, sweep):
    """Simulated holding torques of the 3-joint arm written as a CSV table (train / valid / test)
    go through sweeps/real_arm.py --recordings --mjcf: the teacher identified on the training
    split with the basis of the MJCF, every row per joint, selection from the selection rows;
    a malformed table gives one line naming file, row and column, and exit 2."""
    real_arm = sweep("real_arm")
    from pkd_jax.arms import sim
    from pkd_jax.recordings.dfnn4gcc import ArmData
    from pkd_jax.recordings.table import write_recordings
    arm = load_mjcf_arm(arm3, disturbance="generated")
    splits = {name: sim.make_samples(arm, jax.random.PRNGKey(i), n)
              for i, (name, n) in enumerate((("train", 300), ("valid", 60), ("test", 80)))}
    csv = write_recordings(ArmData("arm3", splits, arm.limits, "test", None, None), tmp_path / "arm3.csv")
    res = real_arm.main(["--recordings", str(csv), "--mjcf", str(arm3), "--out", str(tmp_path / "out"), "--seeds", "2",
                         "--max-epochs", "30", "--teacher-samples", "500", "--no-ablation", "--draws", "200"])
    t = res["rrmse"]["test"]
    assert {"PTM", "LfS", "PKD", "selected"} <= set(t) and len(t["PKD"]["per_joint_mean"]) == 3
    assert res["config"]["PTM"]["source"].startswith("least squares on train")
    assert res["selection"]["chosen"] in res["selection"]["scores"]
    assert res["arm_record"]["basis"] and res["arm_record"]["mjcf"] == str(arm3)
    bad = tmp_path / "bad.csv"
    lines = csv.read_text().splitlines()
    head = lines[0].split(",")
    row = lines[1].split(",")
    row[head.index("q2")] = "nan"
    bad.write_text("\n".join([lines[0], ",".join(row), *lines[2:]]) + "\n")
    capsys.readouterr()
    code = run_cli(real_arm.main, ["--recordings", str(bad), "--mjcf", str(arm3), "--out", str(tmp_path / "o2")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1 and "bad.csv" in err[0] and "q2" in err[0], err
