"""Load any MJCF of a serial hinge arm (e.g. from MuJoCo Menagerie) as a :class:`sim.SimArm`.

The static holding torque needs only the kinematic tree and each moving body's mass and centre
of mass: gravity is ``g(q) = dV/dq`` with ``V(q) = -sum_b m_b gvec . x_com,b(q)`` (MuJoCo's
``qfrc_bias`` at rest, :func:`pkd_jax.arms.sim.gravity`). So the file is reduced to its physics
before MuJoCo compiles it (:func:`clean_mjcf`):

- every geom that references a mesh or height field (own attribute, type, or default class) is
  removed (with tendon wraps around it), and so are all mesh, texture, height-field and skin
  assets (``<deformable>``) and the textures of materials: nothing file-backed is left, so
  absent mesh files do not matter; primitive geoms stay but carry no mass;
- ``<actuator>``, ``<sensor>``, ``<contact>`` (pairs, excludes), ``<keyframe>`` (its qpos / ctrl
  sizes no longer match) and ``gravcomp`` (a compensation the motors would do) are removed;
  contacts are switched off (``<flag contact="disable"/>``, irrelevant to statics);
- a free joint (``<freejoint/>`` or ``type="free"``) is dropped: its body is welded to the world;
- ``<include>`` files are inlined; ``compiler inertiafromgeom="false"``, so each body's mass is
  its explicit ``<inertial>``. A moving body (at or below a joint) whose inertia would have come
  from its geoms (no ``<inertial>``, or ``inertiafromgeom="true"``) is an error naming the body:
  its mass is unknown once the geoms are gone.

Joint springs and tendons of the file are kept (:func:`sim.passive`); with none, the holding
torque is the gravity torque plus the friction-like ``d(q)`` if ``friction`` is given.
``disturbance="none"`` removes them (:func:`strip_passive`: pure gravity), ``"generated"`` adds
springs, cables and friction sized relative to the arm's gravity (:mod:`pkd_jax.arms.disturbance`).
Joint limits come from each used joint's ``range`` (the compiled model converts degrees /
radians per ``<compiler angle>``; MuJoCo's default is degrees) unless ``limits=`` is given.
"""
from __future__ import annotations

import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from pkd_jax.arms import arm7, sim
from pkd_jax.arms import mtm as robots
from pkd_jax.arms.disturbance import DisturbanceRatios, add_disturbance
from pkd_jax.core.sampling import make_limits
from pkd_jax.core.types import JointLimits

_DROP_SECTIONS = ("actuator", "sensor", "contact", "keyframe", "deformable")
_FILE_ASSETS = ("mesh", "texture", "hfield", "skin")
_FILE_GEOM_TYPES = ("mesh", "hfield", "sdf")
DISTURBANCES = ("file", "generated", "none")
"""``load_mjcf_arm(disturbance=)``: the file's own springs / tendons, those plus generated ones
(and generated friction), or none (pure gravity)."""
_HINGE, _SLIDE, _BALL = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE),
                         int(mujoco.mjtJoint.mjJNT_BALL))


# ---------------------------------------------------------------------------------- XML reading
def _parse(path: Path, what: str) -> ET.Element:
    if not path.is_file():
        raise FileNotFoundError(f"load_mjcf_arm: {what} not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"load_mjcf_arm: {path} is not valid XML ({e})") from None
    if root.tag != "mujoco":
        raise ValueError(f"load_mjcf_arm: {path} is not an MJCF file (root <{root.tag}>, not <mujoco>)")
    return root


def _inline_includes(root: ET.Element, base: Path, depth: int = 0) -> None:
    """Replace each ``<include file=...>`` (path relative to the main file's folder) by the
    children of the included file's ``<mujoco>``, recursively."""
    if depth > 20:
        raise ValueError("load_mjcf_arm: <include> nested more than 20 deep (a cycle?)")
    for parent in list(root.iter()):
        for i, child in reversed(list(enumerate(parent))):
            if child.tag != "include":
                continue
            sub = _parse(base / child.get("file", ""), "included file")
            _inline_includes(sub, base, depth + 1)
            parent.remove(child)
            for k, el in enumerate(list(sub)):
                parent.insert(i + k, el)


class _Defaults:
    """Attribute lookup through MJCF default classes: own attribute, else the element's class
    (``class``, else the nearest enclosing ``childclass``, else "main"), then its parents."""

    def __init__(self, root: ET.Element, parents: dict):
        self.parents = parents
        self.classes: dict[str, tuple[str | None, ET.Element]] = {}
        for top in root.findall("default"):
            self._walk(top, None)

    def _walk(self, el: ET.Element, parent: str | None) -> None:
        name = el.get("class", "main") if parent is None else el.get("class")
        self.classes[name] = (parent, el)
        for sub in el.findall("default"):
            self._walk(sub, name)

    def cls(self, el: ET.Element) -> str:
        if el.get("class"):
            return el.get("class")
        p = self.parents.get(el)
        while p is not None:
            if p.tag in ("body", "frame") and p.get("childclass"):
                return p.get("childclass")
            p = self.parents.get(p)
        return "main"

    def get(self, el: ET.Element, attr: str, default: str | None = None) -> str | None:
        if attr in el.attrib:
            return el.get(attr)
        name = self.cls(el)
        while name is not None and name in self.classes:
            parent, d = self.classes[name]
            for sub in d.findall(el.tag):
                if attr in sub.attrib:
                    return sub.get(attr)
            name = parent
        return default


# ------------------------------------------------------------------------------ XML reduction
def _is_free(el: ET.Element, dfl: _Defaults) -> bool:
    return el.tag == "freejoint" or (el.tag == "joint" and dfl.get(el, "type", "hinge") == "free")


def _moving_bodies(root: ET.Element, dfl: _Defaults) -> list[ET.Element]:
    """Bodies at or below a (non-free) joint: those whose mass loads some joint."""
    out = []

    def walk(el: ET.Element, moving: bool) -> None:
        for child in el:
            if child.tag == "body":
                own = any(j.tag == "joint" and not _is_free(j, dfl) for j in child)
                if moving or own:
                    out.append(child)
                walk(child, moving or own)
            elif child.tag == "frame":
                walk(child, moving)

    for wb in root.findall("worldbody"):
        walk(wb, False)
    return out


def _own(body: ET.Element, tag: str) -> list[ET.Element]:
    """The body's own ``tag`` children, those inside its ``<frame>`` s included."""
    out = []
    for child in body:
        if child.tag == tag:
            out.append(child)
        elif child.tag == "frame":
            out.extend(_own(child, tag))
    return out


def _geom_has_mass(g: ET.Element, dfl: _Defaults, groups: tuple[int, int]) -> bool:
    group = int(float(dfl.get(g, "group", "0")))
    mass, density = dfl.get(g, "mass"), dfl.get(g, "density", "1000")
    if not groups[0] <= group <= groups[1]:
        return False
    return float(mass) != 0 if mass is not None else float(density) != 0


def _check_inertials(root: ET.Element, dfl: _Defaults, src: str) -> None:
    """ValueError naming the first moving body whose inertia MuJoCo would take from geoms."""
    comp = root.findall("compiler")
    mode = comp[-1].get("inertiafromgeom", "auto") if comp else "auto"
    rng = comp[-1].get("inertiagrouprange", "0 5").split() if comp else ("0", "5")
    groups = (int(rng[0]), int(rng[1]))
    if mode == "false":
        return
    for body in _moving_bodies(root, dfl):
        has_inertial = body.find("inertial") is not None
        geoms = [g for g in _own(body, "geom") if _geom_has_mass(g, dfl, groups)]
        if geoms and (mode == "true" or not has_inertial):
            name = body.get("name", "(unnamed)")
            kinds = "/".join(sorted({"mesh" if dfl.get(g, "mesh") else dfl.get(g, "type", "sphere")
                                     for g in geoms}))
            why = (f"compiler inertiafromgeom=\"true\" takes the inertia of body {name!r} from its "
                   f"geoms, not from its <inertial>" if has_inertial else
                   f"body {name!r} has no <inertial> and its inertia would come from its geoms")
            raise ValueError(f"load_mjcf_arm: {src}: {why} ({len(geoms)} {kinds} geoms, which are "
                             f"removed or not trusted here): give it an explicit "
                             f"<inertial pos=... mass=... diaginertia=.../>")


def _remove_file_backed(root: ET.Element, dfl: _Defaults, parents: dict) -> None:
    """Geoms referencing meshes / height fields (and tendon wraps around them), file assets."""
    gone = set()
    for g in [g for g in root.iter("geom") if parents.get(g) is not None
              and parents[g].tag in ("body", "frame", "worldbody")]:
        if (dfl.get(g, "mesh") or dfl.get(g, "hfield")
                or dfl.get(g, "type", "sphere") in _FILE_GEOM_TYPES):
            parents[g].remove(g)
            gone.add(g.get("name"))
    for tendon in root.iter("spatial"):
        for wrap in [w for w in tendon.findall("geom") if w.get("geom") in gone]:
            tendon.remove(wrap)
    for d in root.iter("default"):
        for g in d.findall("geom"):
            for attr in ("mesh", "hfield"):
                g.attrib.pop(attr, None)
            if g.get("type") in _FILE_GEOM_TYPES:
                g.attrib.pop("type")
    for asset in root.findall("asset"):
        for el in [el for el in asset if el.tag in _FILE_ASSETS]:
            asset.remove(el)
        for mat in asset.findall("material"):
            mat.attrib.pop("texture", None)
            for layer in mat.findall("layer"):
                mat.remove(layer)


def clean_mjcf(path: str | Path) -> str:
    """The physics-only MJCF text of ``path`` (module docstring), ready for
    ``mujoco.MjModel.from_xml_string`` (no file references left).

    FileNotFoundError if the file (or an included file) is missing; ValueError if it does not
    parse, is not MJCF, or a moving body's inertia would come from its geoms.
    """
    path = Path(path)
    root = _parse(path, "MJCF file")
    _inline_includes(root, path.resolve().parent)
    parents = {c: p for p in root.iter() for c in p}
    dfl = _Defaults(root, parents)
    _check_inertials(root, dfl, path.name)
    for j in [j for j in root.iter() if j.tag in ("joint", "freejoint") and _is_free(j, dfl)]:
        if parents[j].tag == "body":
            parents[j].remove(j)
    _remove_file_backed(root, dfl, parents)
    for sec in [s for s in root if s.tag in _DROP_SECTIONS]:
        root.remove(sec)
    for body in root.iter("body"):
        body.attrib.pop("gravcomp", None)
    comps = root.findall("compiler") or [ET.SubElement(root, "compiler")]
    for c in comps:
        c.set("inertiafromgeom", "false")
        for attr in ("meshdir", "texturedir", "assetdir"):
            c.attrib.pop(attr, None)
    option = root.find("option")
    option = ET.SubElement(root, "option") if option is None else option
    flag = option.find("flag")
    (ET.SubElement(option, "flag") if flag is None else flag).set("contact", "disable")
    return ET.tostring(root, encoding="unicode")


def strip_passive(xml_text: str) -> str:
    """``xml_text`` without spring forces: every joint's and tendon's ``stiffness`` set to 0
    (overriding default classes) and ``springdamper`` removed, so ``qfrc_passive`` at rest is 0."""
    root = ET.fromstring(xml_text)
    parents = {c: p for p in root.iter() for c in p}
    for el in root.iter():
        where = parents.get(el)
        if (el.tag == "joint" and where is not None and where.tag in ("body", "frame", "default")) or \
                (el.tag in ("fixed", "spatial") and where is not None and where.tag == "tendon"):
            el.attrib.pop("springdamper", None)
            el.set("stiffness", "0")
    return ET.tostring(root, encoding="unicode")


# --------------------------------------------------------------------------------- the model
def _compile(xml: str, src: str) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        msg = str(e)
        m = re.search(r"Element name '([^']*)'", msg)
        if "mass and inertia of moving bodies" in msg and m:
            raise ValueError(f"load_mjcf_arm: {src}: body {m.group(1)!r} is moving (at or below a "
                             f"joint) but has no mass or zero inertia: give it an <inertial> with "
                             f"mass > 0 and a positive diaginertia (MuJoCo: {msg.splitlines()[0]})") from None
        raise ValueError(f"load_mjcf_arm: MuJoCo cannot compile {src} without its meshes: {msg}") from None


def _joint_name(model: mujoco.MjModel, j: int) -> str:
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"(unnamed joint {j})"


def _select_joints(model: mujoco.MjModel, joint_names, src: str) -> tuple[str, ...]:
    """The used joints: ``joint_names`` (each present and a hinge), else every joint."""
    types = np.asarray(model.jnt_type, int)
    if not np.any(types == _HINGE):
        raise ValueError(f"load_mjcf_arm: {src} has no hinge joints (a free root joint is dropped)")
    kind = {_SLIDE: "slide", _BALL: "ball"}
    if joint_names is None:
        other = [f"{_joint_name(model, j)!r} ({kind.get(types[j], 'not a hinge')})"
                 for j in range(model.njnt) if types[j] != _HINGE]
        if other:
            raise ValueError(f"load_mjcf_arm: {src}: only hinge joints are supported, and joints "
                             f"{', '.join(other)} are not hinges (pass joint_names= to use only the "
                             f"hinges and keep the others at qpos0)")
        unnamed = [j for j in range(model.njnt) if not mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
        if unnamed:
            raise ValueError(f"load_mjcf_arm: {src}: the joints number {unnamed} (from 0) have no name")
        joint_names = [_joint_name(model, j) for j in range(model.njnt)]
    names = tuple(str(j) for j in joint_names)
    present = [_joint_name(model, j) for j in range(model.njnt)]
    for name in names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise ValueError(f"load_mjcf_arm: {src} has no joint named {name!r} (its joints: {present})")
        if types[jid] != _HINGE:
            raise ValueError(f"load_mjcf_arm: {src}: joint {name!r} is {kind.get(types[jid], 'not a hinge')}; "
                             f"only hinge joints are supported")
    return names


def _limits(model: mujoco.MjModel, names: tuple[str, ...], limits, src: str) -> JointLimits:
    """``limits`` (JointLimits, or (lower, upper) in degrees), else the compiled joint ranges
    (radians whatever ``<compiler angle>`` the file used)."""
    if isinstance(limits, JointLimits):
        return limits
    if limits is not None:
        lower, upper = limits
        return make_limits(lower, upper, degrees=True)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
    rng = np.asarray(model.jnt_range, np.float64)[ids]
    bad = [n for n, (lo, hi) in zip(names, rng) if not lo < hi]
    if bad:
        raise ValueError(f"load_mjcf_arm: {src}: joints {bad} have no range; give them a range "
                         f"in the file or pass limits=(lower_deg, upper_deg)")
    return make_limits(rng[:, 0], rng[:, 1], degrees=False)


def load_mjcf_arm(path: str | Path, limits: JointLimits | tuple | None = None,
                  friction: sim.FrictionParams | None = None,
                  joint_names: Sequence[str] | None = None, disturbance: str = "file",
                  ratios: DisturbanceRatios | None = None) -> sim.SimArm:
    """A :class:`sim.SimArm` of the serial hinge arm in the MJCF file ``path``.

    ``joint_names``: the joints used, in column order (default every joint, which must then all
    be hinges; unused joints stay at qpos0). ``limits``: a JointLimits (radians) or a
    ``(lower, upper)`` pair of per-joint arrays in degrees; default the joints' ``range``.
    ``friction``: the friction-like d(q) of :class:`sim.FrictionParams` (default none, or the
    generated one). ``disturbance`` (:data:`DISTURBANCES`): "file" keeps the file's springs and
    tendons, "none" removes them (:func:`strip_passive`), "generated" keeps them and adds springs,
    cables and friction of ``ratios`` (:func:`pkd_jax.arms.disturbance.add_disturbance`).
    The arm is built by :func:`sim.load_arm` from the cleaned file (:func:`clean_mjcf`), so its
    checks (joints present and hinges, sizes of limits and friction, MJX support) apply.

    Raises FileNotFoundError (file or include missing) or ValueError naming the problem: XML that
    does not parse, no hinge joints, slide / ball joints, a joint without a range and no
    ``limits``, a moving body without mass or whose inertia would come from its geoms.
    """
    if disturbance not in DISTURBANCES:
        raise ValueError(f"load_mjcf_arm: disturbance must be one of {DISTURBANCES}, got {disturbance!r}")
    path = Path(path)
    xml = clean_mjcf(path)
    model = _compile(xml, path.name)
    names = _select_joints(model, joint_names, path.name)
    lim = _limits(model, names, limits, path.name)
    if np.asarray(lim.lower).size != len(names):
        raise ValueError(f"load_mjcf_arm: the limits have {np.asarray(lim.lower).size} joints, {path.name} "
                         f"uses {len(names)}: {list(names)}")
    if not np.any(model.opt.gravity) or model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY):
        raise ValueError(f"load_mjcf_arm: {path.name} has no gravity (option gravity or its flag)")
    if disturbance == "none":
        xml = strip_passive(xml)
    elif disturbance == "generated":
        xml, generated = add_disturbance(xml, names, lim, DisturbanceRatios() if ratios is None else ratios)
        friction = generated if friction is None else friction
    with tempfile.TemporaryDirectory() as tmp:
        clean = Path(tmp) / path.name  # same name: load_arm's messages name the user's file
        clean.write_text(xml)
        return sim.load_arm(clean, names, lim, friction)


class ArmFacts(NamedTuple):
    """A packaged arm's facts (``pkd_jax/arms/``): its MJCF, joints, limits, friction,
    measurement noise and DH table, to run it through :func:`load_mjcf_arm` as any other file."""

    xml: Path
    joints: tuple[str, ...]
    limits: JointLimits
    friction: sim.FrictionParams
    noise: sim.NoiseLevels
    dh: np.ndarray


PACKAGED = ("mtm", "arm7")


def packaged_arm_facts(name: str) -> ArmFacts:
    """:class:`ArmFacts` of the packaged arm ``name`` (:data:`PACKAGED`)."""
    if name == "mtm":
        return ArmFacts(robots.mtm_xml_path(), robots.MTM_JOINTS, robots.MTM_LIMITS, robots.MTM_FRICTION,
                        sim.NoiseLevels(), robots.MTM_DH)
    if name == "arm7":
        return ArmFacts(arm7.arm7_xml_path(), arm7.ARM7_JOINTS, arm7.ARM7_LIMITS, arm7.ARM7_FRICTION,
                        arm7.ARM7_NOISE, arm7.ARM7_DH)
    raise ValueError(f"no packaged arm named {name!r} (packaged: {', '.join(PACKAGED)})")


__all__ = ["ArmFacts", "DISTURBANCES", "PACKAGED", "clean_mjcf", "load_mjcf_arm", "packaged_arm_facts",
           "strip_passive"]
