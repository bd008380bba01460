"""A generated disturbance for any simulated arm: joint springs, cables and friction sized
relative to the arm's own gravity torques (the part of paper eq. 4-6 the teacher never sees).

The holding torque of :mod:`pkd_jax.arms.sim` is tau(q, u) = g(q) + eps_c(q) + (2u - 1) d(q)
(paper eq. 4-6). An MJCF file of a real arm usually has no springs or cables, so eps_c = 0 and
d = 0, and the teacher (gravity basis + per-joint polynomials, eq. 20) would be exact. This
module adds, from the kinematic tree and the joint limits alone:

- **joint springs** (eps_c, representable by the teacher's per-joint polynomials): one single-
  joint fixed tendon per joint, ``<fixed stiffness=k_j springlength=r_j><joint coef=1/>``, i.e.
  the holding torque k_j (q_j - r_j). The rest angle r_j lies a quarter of the joint's span
  outside its range (below the lower limit on joints 1, 3, ..., above the upper on 2, 4, ...;
  a preloaded spring that never changes sign inside the limits), and k_j makes the spring
  torque's RMS over the limits ``spring * s_j``. A tendon, not the joint's ``stiffness`` /
  ``springref``: its length is in radians whatever ``<compiler angle>`` says, and a spring of
  the file itself is kept as it is (passive forces add up);
- **cables** (eps_c the teacher cannot represent): one fixed tendon over all joints (2-3
  joints) or two (>= 4 joints: the proximal ceil(n/2) joints and the distal rest), routed along
  the chain (joints in MuJoCo's depth-first tree order) over pulleys of radius
  c_i = +-s_i / mean s (signs alternating: alternately wound). With length
  L(q) = sum_i c_i q_i, a cable holds eps_i = k c_i (L - L0) on every joint it crosses: joint
  i's torque depends on the other joints' angles, which no polynomial of q_i alone can
  represent. L0 lies ``preload`` of L's span below L's minimum over the limit box, so the cable
  is taut (and linear) everywhere inside the limits; k sizes its tension k (L - L0) to an RMS
  of ``cable * mean s`` over the joints it crosses, so each crossed joint holds an RMS cable
  torque ``cable * s_i``;
- **friction** d(q) (:mod:`pkd_jax.arms.friction`): f0_j = ``friction * s_j``, a = ``friction_depth``,
  phi = 0, mu = ``friction_load`` (the load term mu |g + eps_c| is on top of f0).

The scale of joint j is s_j = max(g_rms,j, ``floor`` * mean_k g_rms,k), with g_rms,j the RMS
gravity torque over configurations uniform inside the limits (plain MuJoCo, float64): a joint
whose axis is vertical (g = 0) still gets springs and friction of an ordinary size. RMS here is
sqrt(mean(x^2)), offsets included, as for g.

Defaults near the built-in MTM's (``robots/mtm.xml`` + ``MTM_FRICTION``, 4000 configurations,
per joint 1-6; joint 1 has no gravity): RMS passive / g_rms = (-, 0.045, 0.027, 0.81, 0.36,
1.5), median 0.36 over joints 2-6, of which springs 0.97 / 0.32 on joints 4 / 6 (none on 2, 3, 5)
and cables 0.36 (median); friction d / g_rms median 0.13 (f0 / g_rms median 0.09). The 7-DOF
arm (``robots/arm7.xml``): passive / g median 0.20, springs 0.04, cables 0.16, d / g 0.063. Hence
spring 0.15, cable 0.25 (together about 0.3 of gravity), friction 0.1 with mu 0.02 (d / g
about 0.12).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import NamedTuple

import jax
import mujoco
import numpy as np

from pkd_jax.arms import friction as fric
from pkd_jax.arms import sim
from pkd_jax.arms.friction import FrictionParams
from pkd_jax.core.sampling import sample_q
from pkd_jax.core.types import JointLimits

SPRING_PREFIX = "pkd_spring_"
CABLE_PREFIX = "pkd_cable"
"""Names of the generated tendons: ``pkd_spring_<joint>`` and ``pkd_cable1``, ``pkd_cable2``."""


class DisturbanceRatios(NamedTuple):
    """Sizes of the generated disturbance relative to each joint's scale s_j (module docstring).

    spring:         RMS joint-spring torque / s_j
    cable:          RMS cable torque on each crossed joint / mean s_i of the joints it crosses
    friction:       Coulomb level f0_j / s_j
    friction_load:  mu: friction per N m of static joint load
    friction_depth: a: modulation of f0 along the joint's travel, in [0, 1)
    floor:          s_j >= floor * mean_k g_rms,k
    preload:        cable slack length L0 this fraction of L's span below L's minimum
    """

    spring: float = 0.15
    cable: float = 0.25
    friction: float = 0.1
    friction_load: float = 0.02
    friction_depth: float = 0.3
    floor: float = 0.1
    preload: float = 0.1


def check_ratios(r: DisturbanceRatios) -> DisturbanceRatios:
    """``r`` as floats; ValueError naming a negative, non-finite or out-of-range field."""
    r = DisturbanceRatios(*(float(x) for x in r))
    for name, v in r._asdict().items():
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"disturbance ratio {name} must be finite and >= 0, got {v}")
    if r.friction_depth >= 1:
        raise ValueError(f"disturbance ratio friction_depth must be < 1 (so d > 0), got {r.friction_depth}")
    return r


class TendonPlan(NamedTuple):
    """The generated disturbance of one arm (its joints in column order).

    g_rms, scale: (n,) N m; springs: ((joint, stiffness, springlength), ...) ;
    cables: ((name, joints, coefs, stiffness, springlength), ...); friction: FrictionParams."""

    g_rms: np.ndarray
    scale: np.ndarray
    springs: tuple
    cables: tuple
    friction: FrictionParams


def _static(model: mujoco.MjModel, qpos_adr, dof_adr, q: np.ndarray, field: str) -> np.ndarray:
    """(N, n) float64 ``qfrc_bias`` or ``-qfrc_passive`` at rest from plain MuJoCo (the used
    joints at q, the others at qpos0)."""
    data = mujoco.MjData(model)
    out = np.empty(q.shape)
    sign = 1.0 if field == "qfrc_bias" else -1.0
    for i, qi in enumerate(q):
        data.qpos[:] = model.qpos0
        data.qpos[qpos_adr] = qi
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        out[i] = sign * getattr(data, field)[dof_adr]
    return out


def _addresses(model: mujoco.MjModel, joint_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ids = []
    for name in joint_names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0 or model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"add_disturbance: no hinge joint named {name!r} in the model")
        ids.append(jid)
    ids = np.asarray(ids, np.int64)
    return ids, np.asarray(model.jnt_qposadr[ids], np.int64), np.asarray(model.jnt_dofadr[ids], np.int64)


def samples_in_limits(limits: JointLimits, n_samples: int, seed: int) -> np.ndarray:
    """(n_samples, n) float64 configurations uniform inside the limits (coupling included)."""
    with jax.enable_x64(True):
        return np.asarray(sample_q(jax.random.PRNGKey(seed), int(n_samples), limits, dtype=np.float64))


def rms(x) -> np.ndarray:
    """Per column sqrt(mean(x^2))."""
    return np.sqrt(np.mean(np.asarray(x, np.float64) ** 2, axis=0))


def _cable_groups(n: int) -> list[list[int]]:
    """Joint indices (in tree order) crossed by each cable: one over all for 2-3 joints, the
    proximal ceil(n/2) and the distal rest for >= 4, none for a single joint."""
    if n < 2:
        return []
    if n < 4:
        return [list(range(n))]
    m = math.ceil(n / 2)
    return [list(range(m)), list(range(m, n))]


def plan_disturbance(model: mujoco.MjModel, joint_names: Sequence[str], limits: JointLimits,
                     ratios: DisturbanceRatios = DisturbanceRatios(), n_samples: int = 4096,
                     seed: int = 0) -> TendonPlan:
    """Springs, cables and friction of the module docstring for the joints ``joint_names`` of
    ``model`` (others at qpos0), sized on ``n_samples`` configurations inside ``limits``."""
    r = check_ratios(ratios)
    ids, qadr, dadr = _addresses(model, joint_names)
    q = samples_in_limits(limits, n_samples, seed)
    g_rms = rms(_static(model, qadr, dadr, q, "qfrc_bias"))
    scale = np.maximum(g_rms, r.floor * g_rms.mean())
    if not np.all(scale > 0):
        raise ValueError("add_disturbance: the arm carries no gravity torque inside its limits; "
                         "nothing to size the disturbance by")
    lo, hi = np.asarray(limits.lower, np.float64), np.asarray(limits.upper, np.float64)
    springs = []
    for j, name in enumerate(joint_names):
        span = hi[j] - lo[j]
        ref = lo[j] - 0.25 * span if j % 2 == 0 else hi[j] + 0.25 * span
        k = r.spring * scale[j] / float(rms(q[:, j] - ref))
        if k > 0:
            springs.append((str(name), float(k), float(ref)))
    cables = []
    order = np.argsort(ids, kind="stable")  # MuJoCo's joint ids follow the depth-first tree order
    for c, group in enumerate(_cable_groups(len(ids)) if r.cable > 0 else []):
        cols = order[group]
        coef = np.where(np.arange(len(cols)) % 2 == 0, 1.0, -1.0) * scale[cols] / scale[cols].mean()
        length = q[:, cols] @ coef
        l_min = float(np.sum(np.where(coef > 0, coef * lo[cols], coef * hi[cols])))   # min over the box
        l_max = float(np.sum(np.where(coef > 0, coef * hi[cols], coef * lo[cols])))
        l0 = l_min - r.preload * (l_max - l_min)
        k = r.cable * float(scale[cols].mean()) / float(rms(length - l0))
        cables.append((f"{CABLE_PREFIX}{c + 1}", tuple(str(joint_names[i]) for i in cols),
                       tuple(coef.tolist()), float(k), float(l0)))
    n = len(ids)
    fr = FrictionParams(r.friction * scale, np.full(n, r.friction_depth), np.zeros(n), np.full(n, r.friction_load))
    return TendonPlan(g_rms, scale, tuple(springs), tuple(cables), fric.check_friction(fr, n))


def write_plan(xml_text: str, plan: TendonPlan) -> str:
    """``xml_text`` with the plan's springs and cables as one more ``<tendon>`` section of fixed
    tendons (the file's own tendons and springs untouched)."""
    root = ET.fromstring(xml_text)
    taken = {el.get("name") for el in root.iter() if el.get("name")}
    sec = ET.SubElement(root, "tendon")
    items = [(f"{SPRING_PREFIX}{j}", (j,), (1.0,), k, ref) for j, k, ref in plan.springs] + list(plan.cables)
    for name, joints, coefs, k, l0 in items:
        if name in taken:
            raise ValueError(f"add_disturbance: the model already has an element named {name!r}")
        ten = ET.SubElement(sec, "fixed", name=name, stiffness=repr(k), springlength=repr(l0))
        for j, c in zip(joints, coefs):
            ET.SubElement(ten, "joint", joint=j, coef=repr(c))
    return ET.tostring(root, encoding="unicode")


def add_disturbance(xml_text: str, joint_names: Sequence[str], limits: JointLimits,
                    ratios: DisturbanceRatios = DisturbanceRatios(), n_samples: int = 4096,
                    seed: int = 0) -> tuple[str, FrictionParams]:
    """(the MJCF text with generated springs and cables, the generated FrictionParams) for the
    joints ``joint_names`` (column order) of the physics-only MJCF ``xml_text`` (e.g.
    :func:`pkd_jax.arms.mjcf.clean_mjcf`), sized relative to its gravity (:func:`plan_disturbance`)."""
    model = mujoco.MjModel.from_xml_string(xml_text)
    plan = plan_disturbance(model, joint_names, limits, ratios, n_samples, seed)
    return write_plan(xml_text, plan), plan.friction


def _generated(model: mujoco.MjModel, qpos_adr: np.ndarray, q: np.ndarray, prefix: str) -> np.ndarray:
    """(N, n) holding torque k c_i (L - L0) of the generated fixed tendons named ``prefix*``
    (taut: a single spring length), from the compiled model's tendon arrays."""
    col = {int(a): i for i, a in enumerate(qpos_adr)}
    out = np.zeros(q.shape)
    for t in range(model.ntendon):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TENDON, t) or ""
        if not name.startswith(prefix):
            continue
        adr, num = int(model.tendon_adr[t]), int(model.tendon_num[t])
        idx = [col[int(model.jnt_qposadr[model.wrap_objid[w]])] for w in range(adr, adr + num)]
        coef = np.asarray(model.wrap_prm[adr:adr + num], np.float64)
        length = q[:, idx] @ coef
        stretch = length - float(model.tendon_lengthspring[t, 0])
        out[:, idx] += float(model.tendon_stiffness[t]) * coef * stretch[:, None]
    return out


def generated_tendons(model: mujoco.MjModel) -> list[dict]:
    """The generated springs and cables of a compiled model: per tendon its name, joints, coefs
    (pulley radii), stiffness (N m per rad of length) and spring length (rad)."""
    out = []
    for t in range(model.ntendon):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TENDON, t) or ""
        if name.startswith((SPRING_PREFIX, CABLE_PREFIX)):
            adr, num = int(model.tendon_adr[t]), int(model.tendon_num[t])
            joints = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(model.wrap_objid[w]))
                      for w in range(adr, adr + num)]
            out.append({"name": name, "joints": joints,
                        "coefs": [float(f"{c:.6g}") for c in model.wrap_prm[adr:adr + num]],
                        "stiffness": float(f"{model.tendon_stiffness[t]:.6g}"),
                        "springlength": float(f"{model.tendon_lengthspring[t, 0]:.6g}")})
    return out


def magnitudes(arm: sim.SimArm, n_samples: int = 4096, seed: int = 1) -> dict:
    """Per joint RMS (N m, float64, plain MuJoCo) over ``n_samples`` configurations uniform in
    the arm's limits: gravity ``g``, generated ``springs`` and ``cables``, the file's own
    passive load ``file`` (eps_c minus the generated part), all of ``eps_c``, the friction
    magnitude ``d`` and the holding torque ``tau`` (random directions: RMS of sqrt((g + eps_c)^2
    + d^2)); ``joints`` names the columns."""
    q = samples_in_limits(arm.limits, n_samples, seed)
    m = arm.mj_model
    g = _static(m, arm.qpos_adr, arm.dof_adr, q, "qfrc_bias")
    eps = _static(m, arm.qpos_adr, arm.dof_adr, q, "qfrc_passive")
    springs, cables = _generated(m, arm.qpos_adr, q, SPRING_PREFIX), _generated(m, arm.qpos_adr, q, CABLE_PREFIX)
    d = fric.magnitude(arm.friction, q, g + eps, xp=np)
    tiny = 1e-9 * max(float(rms(g).max()), float(rms(eps).max()))   # float noise of eps - generated
    rnd = lambda x: [float(f"{v:.4g}") if v > tiny else 0.0 for v in rms(x)]
    return {"configs": int(n_samples), "joints": list(arm.joint_names), "g": rnd(g), "springs": rnd(springs),
            "cables": rnd(cables), "file": rnd(eps - springs - cables), "eps_c": rnd(eps), "d": rnd(d),
            "tau": rnd(np.sqrt((g + eps) ** 2 + d ** 2))}


def magnitude_lines(mags: dict) -> list[str]:
    """The magnitudes table as text lines (one row per quantity, one column per joint)."""
    head = "RMS N m".ljust(9) + "".join(f"{j[:10]:>11}" for j in mags["joints"])
    rows = [k.ljust(9) + "".join(f"{v:11.4g}" for v in mags[k]) for k in ("g", "springs", "cables", "file", "d", "tau")]
    return [head] + rows


def relative_noise(tau_rms: Sequence[float], rel: float = 1e-3, q_std: float = 2e-5) -> sim.NoiseLevels:
    """Measurement noise of an arm without measured noise levels: q std ``q_std`` rad and tau std
    ``rel`` times each joint's RMS holding torque (the MTM's relative level, as ARM7_NOISE)."""
    tau_rms = np.asarray(tau_rms, np.float64)
    return sim.NoiseLevels(q_std=(float(q_std),) * tau_rms.size,
                           tau_std=tuple(float(f"{rel * t:.3g}") for t in tau_rms))


__all__ = ["CABLE_PREFIX", "DisturbanceRatios", "TendonPlan", "SPRING_PREFIX", "add_disturbance", "check_ratios",
           "generated_tendons", "magnitude_lines", "magnitudes", "plan_disturbance", "relative_noise", "rms",
           "samples_in_limits", "write_plan"]
