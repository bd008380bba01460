"""Loading arbitrary MJCF arms (pkd_jax.arms.mjcf) and the model-derived potential basis
(pkd_jax.teacher.mjcf_basis).

The built-in MTM and 7-DOF arm are rewritten as "Menagerie-style" files (every geom a mesh whose
file is absent, a texture that is absent, explicit inertials, a floating mount, an actuator, a
sensor, a contact exclude, a keyframe, gravcomp; the 7-DOF arm in degrees) and must load with the
built-in arms' gravity. Every MJX call pads to one 256-row bucket (one compilation per arm)."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from pkd_jax.arms import sim
from pkd_jax.arms.arm7 import ARM7_DH, arm7_xml_path, load_arm7
from pkd_jax.arms.mjcf import clean_mjcf, load_mjcf_arm
from pkd_jax.arms.mtm import MTM_DH, mtm_xml_path
from pkd_jax.core.sampling import make_limits, sample_q
from pkd_jax.teacher.dh_basis import dh_potential_basis
from pkd_jax.teacher.mjcf_basis import mjcf_potential_basis, mjcf_true_parameters
from pkd_jax.teacher.mlse4pol import gravity_regressor, identify, psi_mtm, ptm_predict

N = 128  # fit and held-out configurations: 2 N rows, one 256-row MJX bucket
_ANGLE_ATTRS = ("euler", "range", "springref")


# --------------------------------------------------------------------------- file rewriting
def _menagerie_style(src: Path, out: Path, degrees: bool = False) -> Path:
    """``src`` rewritten with mesh geoms (absent files), a floating mount and extras to ignore."""
    root = ET.parse(src).getroot()
    visual = ET.SubElement(root.find("default"), "default", {"class": "visual"})
    ET.SubElement(visual, "geom", type="mesh", contype="0", conaffinity="0", group="2")
    parents = {c: p for p in root.iter() for c in p}
    asset = ET.Element("asset")
    root.insert(list(root).index(root.find("worldbody")), asset)
    ET.SubElement(asset, "texture", name="skin", type="2d", file="textures/absent.png")
    ET.SubElement(asset, "material", name="paint", texture="skin")
    for i, g in enumerate([g for g in root.iter("geom") if parents[g].tag != "default"]):
        par = parents[g]
        k = list(par).index(g)
        par.remove(g)
        ET.SubElement(asset, "mesh", name=f"part{i}", file=f"meshes/part{i}.stl")
        attrs = {"class": "visual", "mesh": f"part{i}", "material": "paint"} if i % 2 else \
            {"type": "mesh", "mesh": f"part{i}"}
        par.insert(k, ET.Element("geom", attrs))
    wb = root.find("worldbody")
    mount = ET.Element("body", name="mount")  # floating: its free joint is dropped, base welded
    ET.SubElement(mount, "freejoint", name="float")
    for child in list(wb):
        wb.remove(child)
        mount.append(child)
    wb.append(mount)
    bodies = [b for b in root.iter("body") if b.find("joint") is not None]
    bodies[1].set("gravcomp", "1")
    joints = [j.get("name") for j in wb.iter("joint")]
    ET.SubElement(ET.SubElement(root, "actuator"), "motor", name="m1", joint=joints[0])
    ET.SubElement(ET.SubElement(root, "sensor"), "jointpos", joint=joints[1])
    ET.SubElement(ET.SubElement(root, "contact"), "exclude", body1=bodies[0].get("name"),
                  body2=bodies[1].get("name"))
    ET.SubElement(ET.SubElement(root, "keyframe"), "key", name="home",
                  qpos=" ".join(["0 0 0 1 0 0 0"] + ["0"] * len(joints)))
    if degrees:
        root.find("compiler").set("angle", "degree")
        for el in root.iter():
            for a in _ANGLE_ATTRS:
                if a in el.attrib:
                    el.set(a, " ".join(f"{np.degrees(float(v)):.12g}" for v in el.get(a).split()))
    ET.ElementTree(root).write(out)
    return out


def _rel(a, b) -> float:
    """Relative RMS of a - b over all entries (b the reference)."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.sqrt(((a - b) ** 2).sum() / (b ** 2).sum()))


@pytest.fixture(scope="module", params=["mtm", "arm7"])
def case(request, tmp_path_factory):
    """Built-in and converted arm, float64 q (2 N), the converted arm's MJX gravity and its
    model-derived basis."""
    tmp = tmp_path_factory.mktemp(request.param)
    if request.param == "mtm":
        builtin, path = sim.load_arm(), _menagerie_style(mtm_xml_path(), tmp / "mtm_menagerie.xml")
    else:
        builtin, path = load_arm7(), _menagerie_style(arm7_xml_path(), tmp / "arm7_menagerie.xml", degrees=True)
    arm = load_mjcf_arm(path)
    with jax.enable_x64(True):
        q = sample_q(jax.random.key(3), 2 * N, builtin.limits, dtype=jnp.float64)
        g = np.asarray(sim.gravity(arm, q))
    return dict(name=request.param, builtin=builtin, arm=arm, path=path, q=np.asarray(q), g=g)


@pytest.fixture(scope="module")
def psi(case):
    return mjcf_potential_basis(case["arm"])


# ------------------------------------------------------------------------------- the loader
@pytest.mark.slow
def test_converted_arm_equals_builtin(case):
    arm, builtin = case["arm"], case["builtin"]
    assert arm.joint_names == builtin.joint_names
    np.testing.assert_allclose(arm.limits.lower, builtin.limits.lower, atol=1e-9)  # degrees -> rad
    np.testing.assert_allclose(arm.limits.upper, builtin.limits.upper, atol=1e-9)
    m = arm.mj_model
    assert m.ngeom == 0 and m.nmesh == 0 and m.ntex == 0 and m.nu == 0 and m.nsensor == 0
    assert m.nkey == 0 and m.nexclude == 0 and m.nq == builtin.n and not np.any(m.body_gravcomp)
    np.testing.assert_allclose(m.body_mass[m.body_mass > 0], builtin.mj_model.body_mass[1:])
    with jax.enable_x64(True):
        q = jnp.asarray(case["q"])
        g_builtin = np.asarray(sim.gravity(builtin, q))
        eps, eps_builtin = np.asarray(sim.passive(arm, q)), np.asarray(sim.passive(builtin, q))
    assert case["g"].dtype == np.float64
    assert np.abs(case["g"] - g_builtin).max() < 1e-5 * np.sqrt((g_builtin ** 2).mean())
    assert _rel(case["g"], g_builtin) < 1e-5
    # springs and cables of the file are kept; gravcomp (which would cancel gravity) is not
    assert _rel(eps, eps_builtin) < 1e-5
    assert np.all(arm.friction.f0 == 0)


@pytest.mark.slow
def test_clean_text_has_no_file_references(case):
    text = clean_mjcf(case["path"])
    assert 'file="' not in text and "<mesh" not in text and "freejoint" not in text
    assert 'inertiafromgeom="false"' in text and "gravcomp" not in text


@pytest.mark.slow
def test_model_basis_identifies_gravity(case, psi):
    """Least squares (teacher.identify) with the model-derived basis on noiseless gravity
    reproduces held-out gravity; the basis times the model's parameters is gravity itself."""
    arm, q, g = case["arm"], case["q"], case["g"]
    assert len(psi) == {"mtm": 10, "arm7": 12}[case["name"]]  # base parameters, as from the DH tables
    with jax.enable_x64(True):
        reg = np.asarray(gravity_regressor(jnp.asarray(q), psi))
    assert reg.shape == q.shape + (len(psi),)
    assert _rel(reg @ mjcf_true_parameters(psi), g) < 1e-9
    u = np.asarray(jax.random.bernoulli(jax.random.key(4), 0.5, q.shape), np.float64)
    fit, test = slice(0, N), slice(N, 2 * N)
    for kw in ({"ridge": 1e-14}, {"degrees": [0] * arm.n, "ridge": 1e-14}):
        th = identify(q[fit], u[fit], g[fit], psi=psi, **kw)
        with jax.enable_x64(True):
            th = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), th)
            pred = np.asarray(ptm_predict(th, jnp.asarray(q[test]), jnp.asarray(u[test]), psi))
        assert _rel(pred, g[test]) < 1e-6, (kw, _rel(pred, g[test]))
        loaded = np.sqrt((g[test] ** 2).mean(0)) > 1e-3  # joint 1 is vertical: no gravity
        per_joint = np.sqrt(((pred - g[test]) ** 2).mean(0) / (g[test] ** 2).mean(0).clip(1e-30))
        assert np.all(per_joint[loaded] < 1e-6) and loaded.sum() == arm.n - 1, per_joint
    # with constant offsets only, the identified gravity parameters are the model's own
    np.testing.assert_allclose(np.asarray(th.theta_g), mjcf_true_parameters(psi),
                               atol=1e-6 * np.abs(mjcf_true_parameters(psi)).max())


@pytest.mark.slow
def test_builtin_bases_lie_in_the_model_basis_span(case, psi):
    q = case["q"][:N]
    others = [psi_mtm, dh_potential_basis(MTM_DH, independent=True)] if case["name"] == "mtm" else \
        [dh_potential_basis(ARM7_DH, independent=True)]
    with jax.enable_x64(True):
        a = np.asarray(gravity_regressor(jnp.asarray(q), psi)).reshape(-1, len(psi))
        for other in others:
            b = np.asarray(gravity_regressor(jnp.asarray(q), other)).reshape(a.shape[0], -1)
            coef, *_ = np.linalg.lstsq(a, b, rcond=None)
            assert _rel(a @ coef, b) < 1e-9  # their torques lie in the span of the model's basis
            back, *_ = np.linalg.lstsq(b, a, rcond=None)
            assert b.shape[1] == a.shape[1] and _rel(b @ back, a) < 1e-9  # and span all of it


@pytest.mark.slow
def test_basis_kinematics_is_mujocos(case, psi):
    """psi's body poses are MuJoCo's xpos / xmat, its columns their z / third rows."""
    arm = case["arm"]
    m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in psi.bodies]
    assert len(ids) == arm.n and min(ids) > 0  # one moving body per joint, the mount is welded
    for qi in np.random.default_rng(0).uniform(-np.pi, np.pi, (5, arm.n)):  # beyond the limits
        d.qpos[arm.qpos_adr] = qi
        mujoco.mj_kinematics(m, d)
        with jax.enable_x64(True):
            x, r = (np.asarray(v) for v in psi.body_poses(jnp.asarray(qi)))
            col = np.asarray(psi(jnp.asarray(qi)))
        np.testing.assert_allclose(x, d.xpos[ids], atol=1e-12)
        np.testing.assert_allclose(r.reshape(-1, 9), d.xmat[ids], atol=1e-12)
        full = np.c_[d.xpos[ids, 2], d.xmat[ids, 6:9]].reshape(-1)
        np.testing.assert_allclose(col, full[psi.columns], atol=1e-12)
    every = mjcf_potential_basis(arm.mj_model, independent=False, drop_constant=False, n_probe=8)
    assert len(every) == 4 * arm.n and len(psi) < len(every)


# ---------------------------------------------------------------------------- small files
_TWO_LINK = """<mujoco model="two_link">
  {compiler}
  <worldbody>
    <body name="upper" pos="0 0 1">
      <joint name="shoulder" type="{t1}" axis="0 1 0" {r1}/>
      {i1}
      <body name="lower" pos="0.4 0 0" euler="0 30 0">
        <joint name="elbow" type="{t2}" axis="0 1 0" {r2}/>
        {i2}
      </body>
    </body>
  </worldbody>
</mujoco>"""
_I1 = '<inertial pos="0.2 0 0" mass="2" diaginertia="0.01 0.01 0.01"/>'
_I2 = '<inertial pos="0.3 0 0.05" mass="1" diaginertia="0.01 0.01 0.01"/>'


def _write(tmp_path: Path, compiler="", t1="hinge", t2="hinge", r1='range="-90 90"', r2='range="-120 120"',
           i1=_I1, i2=_I2, name="two_link.xml") -> Path:
    path = tmp_path / name
    path.write_text(_TWO_LINK.format(compiler=compiler, t1=t1, t2=t2, r1=r1, r2=r2, i1=i1, i2=i2))
    return path


def test_two_link_gravity_limits_and_basis(tmp_path):
    """Degrees by default (MuJoCo's compiler angle), the analytic planar gravity, the basis of a
    bare MjModel, psi on trailing shapes, friction: holding torque = gravity +- d."""
    fr = sim.FrictionParams(np.array([0.1, 0.2]), np.zeros(2), np.zeros(2), np.zeros(2))
    arm = load_mjcf_arm(_write(tmp_path), friction=fr)
    np.testing.assert_allclose(np.degrees(arm.limits.lower), [-90, -120])
    q = np.random.default_rng(1).uniform(-1, 1, (16, 2))
    g = sim.gravity_mujoco(arm, q)
    # a hinge about +y turns (x, 0, z) to height -x sin(t) + z cos(t): link 1 at angle q1, link 2
    # (0.4 m along link 1) at q1 + q2 + 30 deg; V = g sum m height, g(q) = dV/dq
    t1, t2 = q[:, 0], q[:, 0] + q[:, 1] + np.radians(30)
    dv2 = -9.81 * 1 * (0.3 * np.cos(t2) + 0.05 * np.sin(t2))
    dv1 = -9.81 * (2 * 0.2 * np.cos(t1) + 1 * 0.4 * np.cos(t1)) + dv2
    np.testing.assert_allclose(g, np.c_[dv1, dv2], atol=1e-10)
    psi = mjcf_potential_basis(arm.mj_model)
    with jax.enable_x64(True):
        reg = np.asarray(gravity_regressor(jnp.asarray(q), psi))
        batched = np.asarray(psi(jnp.asarray(q.T.reshape(2, 4, 4))))
        single = np.stack([np.asarray(psi(jnp.asarray(qi))) for qi in q], -1).reshape(len(psi), 4, 4)
    np.testing.assert_allclose(reg @ mjcf_true_parameters(psi), g, atol=1e-10)
    np.testing.assert_allclose(batched, single, atol=1e-14)
    assert "MjcfPotentialBasis(2 joints" in repr(psi) and all("[" in n for n in psi.names)
    u = np.tile([1.0, 0.0], (16, 1))
    with jax.enable_x64(True):
        tau = np.asarray(sim.holding_torque(arm, jnp.asarray(q), jnp.asarray(u)))
    np.testing.assert_allclose(tau, g + np.array([0.1, -0.2]), atol=1e-9)  # no springs in the file


def test_limits_radians_override_and_subset(tmp_path):
    arm = load_mjcf_arm(_write(tmp_path, compiler='<compiler angle="radian"/>', r1='range="-1 1"', r2='range="-2 2"'))
    np.testing.assert_allclose(arm.limits.upper, [1, 2])
    arm = load_mjcf_arm(_write(tmp_path, r2=""), limits=([-10, -20], [10, 20]))  # no range: override
    np.testing.assert_allclose(np.degrees(arm.limits.upper), [10, 20])
    lim = make_limits([-5, -6], [5, 6])
    assert load_mjcf_arm(_write(tmp_path), limits=lim).limits is lim
    # a slide joint kept at qpos0 when only the hinges are used
    arm = load_mjcf_arm(_write(tmp_path, t2="slide", r2='range="-0.1 0.1"'), joint_names=["shoulder"])
    assert arm.joint_names == ("shoulder",) and arm.n == 1


@pytest.mark.parametrize("kwargs, exc, words", [
    (dict(t2="slide", r2='range="-0.1 0.1"'), ValueError, ["'elbow'", "slide", "hinge"]),
    (dict(t2="ball", r2=""), ValueError, ["'elbow'", "ball"]),
    (dict(r2=""), ValueError, ["'elbow'", "no range", "limits="]),
    (dict(i2=""), ValueError, ["body 'lower'", "no mass"]),
    (dict(i2='<inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>'), ValueError, ["body 'lower'", "no mass"]),
    (dict(i2='<geom type="capsule" size="0.02" fromto="0 0 0 0.6 0 0"/>'), ValueError,
     ["body 'lower' has no <inertial> and its inertia would come from its geoms", "capsule"]),
    (dict(i2='<geom type="mesh" mesh="forearm"/>'), ValueError,
     ["body 'lower' has no <inertial> and its inertia would come from its geoms", "mesh"]),
    (dict(compiler='<compiler inertiafromgeom="true"/>', i1=_I1 + '<geom type="box" size="0.1 0.1 0.1"/>'),
     ValueError, ["body 'upper'", 'inertiafromgeom="true"']),
])
def test_bad_files(tmp_path, kwargs, exc, words):
    with pytest.raises(exc) as err:
        load_mjcf_arm(_write(tmp_path, **kwargs))
    for w in words:
        assert w in str(err.value), (w, str(err.value))
    assert "two_link.xml" in str(err.value)


def test_bad_paths_and_xml(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.xml"):
        load_mjcf_arm(tmp_path / "nowhere.xml")
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body name='a'></worldbody></mujoco>")
    with pytest.raises(ValueError, match=r"broken\.xml is not valid XML"):
        load_mjcf_arm(bad)
    urdf = tmp_path / "arm.urdf"
    urdf.write_text("<robot name='r'/>")
    with pytest.raises(ValueError, match="not an MJCF file"):
        load_mjcf_arm(urdf)
    inc = tmp_path / "with_include.xml"
    inc.write_text("<mujoco><include file='parts/arm_body.xml'/></mujoco>")
    with pytest.raises(FileNotFoundError, match="arm_body.xml"):
        load_mjcf_arm(inc)
    for body in ("", "<freejoint/>"):  # a fixed or a floating body: no hinge either way
        static = tmp_path / "static.xml"
        static.write_text(f"<mujoco><worldbody><body name='b'>{body}{_I1}</body></worldbody></mujoco>")
        with pytest.raises(ValueError, match="static.xml has no hinge joints"):
            load_mjcf_arm(static)
    with pytest.raises(ValueError, match="no joint named 'wrist'"):
        load_mjcf_arm(_write(tmp_path), joint_names=["shoulder", "wrist"])
    with pytest.raises(ValueError, match="limits have 3 joints"):
        load_mjcf_arm(_write(tmp_path), limits=([-1, -1, -1], [1, 1, 1]))


def test_include_is_inlined(tmp_path):
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "body.xml").write_text(
        f"<mujoco><worldbody><body name='b' pos='0 0 1'><joint name='j' axis='0 1 0' range='-45 45'/>"
        f"{_I1}</body></worldbody></mujoco>")
    main = tmp_path / "main.xml"
    main.write_text("<mujoco model='m'><include file='parts/body.xml'/></mujoco>")
    arm = load_mjcf_arm(main)
    assert arm.joint_names == ("j",)
    np.testing.assert_allclose(sim.gravity_mujoco(arm, np.zeros((1, 1))), [[-9.81 * 2 * 0.2]], atol=1e-12)
