"""The simulated arms of the data-efficiency and drift studies, chosen by name or by an MJCF file:
the built-in MTM ("ideal"), its twin calibrated on the real arms ("twin", docs/twin.md), the
packaged 7-DOF arm ("arm7", docs/other-arm.md), or any MJCF hinge arm with explicit inertials
(docs/any-arm.md), with its teacher basis, measurement noise and the records that name it."""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from pkd_jax.arms import registry, sim
from pkd_jax.arms.arm7 import arm7_xml_path
from pkd_jax.arms.disturbance import DisturbanceRatios, generated_tendons, magnitude_lines, magnitudes, relative_noise
from pkd_jax.arms.mjcf import DISTURBANCES, PACKAGED, load_mjcf_arm, packaged_arm_facts
from pkd_jax.arms.mjxutil import model_digest
from pkd_jax.arms.mtm import ARMS
from pkd_jax.core.sampling import make_limits
from pkd_jax.experiment.config import Opt, flag, require
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import json_digest
from pkd_jax.teacher.dh_basis import dh_potential_basis
from pkd_jax.teacher.mjcf_basis import mjcf_potential_basis
from pkd_jax.teacher.mlse4pol import psi_mtm

NAMED = (*ARMS, "arm7")
"""Arms chosen by name: the two simulated MTMs and the packaged 7-DOF arm."""
DEFAULT_ARM = "twin"
"""The arm of the main job: the MTM calibrated on the real arms (the ideal MTM is far easier)."""
RATIO_OPTIONS = {"spring_ratio": "spring", "cable_ratio": "cable", "friction_ratio": "friction"}


class ArmChoice(NamedTuple):
    """Which simulated arm: a name of :data:`NAMED` or any MJCF file with its options (a study
    Config, :mod:`pkd_jax.experiment.config`; its options join every simulated study's)."""

    arm: str | None = None              # a name of NAMED (None: DEFAULT_ARM); excludes mjcf
    mjcf: Path | None = None            # any MJCF file instead
    joints: tuple | None = None         # with mjcf: the joints used, in column order
    limits: tuple | None = None         # with mjcf: 2n numbers, lower then upper limits, degrees
    disturbance: str | None = None      # with mjcf: "generated" (default), "file" or "none"
    facts: str | None = None            # with mjcf: a packaged arm's facts (joints, limits, friction, noise, DH)
    basis: str = "model"                # with mjcf: the teacher's gravity basis, "model" or "dh" (needs facts)
    spring_ratio: float | None = None
    cable_ratio: float | None = None
    friction_ratio: float | None = None
    seed: int = 0

    GROUP = "the simulated arm (docs/twin.md, docs/other-arm.md, docs/any-arm.md)"
    SHOWN_DEFAULTS = {"arm": DEFAULT_ARM}
    """What an unset field stands for, in the options' help."""
    OPTIONS = {
        "arm": Opt("the simulated arm (default {default}): 'twin' (the MTM calibrated on the real arms, "
                   "docs/twin.md), 'ideal' (the MTM as modelled, far easier) or 'arm7' (the packaged 7-DOF arm, "
                   "docs/other-arm.md)", choices=NAMED),
        "mjcf": Opt("run on this MJCF file instead of a named arm", type=Path),
        "joints": Opt("with --mjcf: the joints used, in column order (default every joint; others stay at qpos0)",
                      type=str, metavar="NAME", many=True),
        "limits": Opt("with --mjcf: 2n numbers in degrees, the n lower limits, then the n upper limits (default the "
                      "joint ranges)", type=float, metavar="DEG", many=True),
        "disturbance": Opt("with --mjcf: generated (default): the file's springs / tendons plus springs, cables and "
                           "friction sized relative to the arm's gravity; file: only what the MJCF itself has (no "
                           "friction); none: pure gravity", choices=DISTURBANCES),
        "facts": Opt("with --mjcf: a packaged arm's joints, limits, friction and noise (its friction replaces the "
                     "generated one; none with --disturbance none), e.g. --mjcf pkd_jax/arms/models/arm7.xml "
                     "--facts arm7", choices=PACKAGED),
        "basis": Opt("with --mjcf: the teacher's gravity basis, derived from the model or the packaged DH table "
                     "(--facts)", choices=("model", "dh")),
        **{opt: Opt(f"with --disturbance generated: {what} per joint / its scale max(g_rms, "
                    f"{DisturbanceRatios().floor} mean g_rms) (default {getattr(DisturbanceRatios(), field)})",
                    type=float)
           for opt, field, what in (("spring_ratio", "spring", "RMS joint-spring torque"),
                                    ("cable_ratio", "cable", "RMS cable torque"),
                                    ("friction_ratio", "friction", "Coulomb friction level f0"))},
    }

    @classmethod
    def quick(cls, **kw) -> "ArmChoice":
        return cls(**kw)

    def validate(self) -> "ArmChoice":
        """The checked choice (an MJCF's disturbance defaults to "generated"); ValueError naming
        an option that does not fit the others."""
        given = [o for o in ("joints", "limits", "disturbance", "facts", *RATIO_OPTIONS) if getattr(self, o) is not None]
        if self.mjcf is None:
            require(not given and self.basis == "model",
                    f"{flag(ArmChoice, (given or ['basis'])[0])} needs --mjcf")
            require(self.arm is None or self.arm in NAMED, f"unknown simulated arm {self.arm!r}; known: {list(NAMED)}")
            return self
        require(self.arm is None, f"--arm {self.arm} and --mjcf exclude each other (--arm names a packaged simulated arm)")
        c = self._replace(disturbance=self.disturbance or "generated")
        ratios = [o for o in RATIO_OPTIONS if getattr(c, o) is not None]
        require(not ratios or c.disturbance == "generated",
                f"{flag(ArmChoice, (ratios or ['x'])[0])} needs --disturbance generated")
        require(not (c.facts and c.friction_ratio is not None),
                "--friction-ratio and --facts: the packaged arm's friction replaces the generated one")
        for o in ratios:
            require(getattr(c, o) >= 0, f"{flag(ArmChoice, o)} must be >= 0, got {getattr(c, o)}")
        require(c.basis != "dh" or bool(c.facts), "--basis dh needs --facts (the DH table of a packaged arm)")
        require(c.limits is None or len(c.limits) % 2 == 0,
                f"--limits takes 2n numbers (n lower, then n upper limits in degrees), got {len(c.limits or ())}")
        return c

    @property
    def name(self) -> str:
        """The named arm (DEFAULT_ARM where none is named)."""
        return self.arm or DEFAULT_ARM

    def is_mjcf(self) -> bool:
        """Whether the arm is an MJCF one (an --mjcf file or the packaged arm7)."""
        return self.mjcf is not None or self.name == "arm7"

    def resolved(self) -> "ArmChoice":
        """A named MJCF arm ("arm7") as the mjcf options it stands for; the default name filled in."""
        if self.mjcf is None and self.name == "arm7":
            return self._replace(arm=None, mjcf=arm7_xml_path(), disturbance="file", facts="arm7", basis="dh")
        return self._replace(arm=self.name) if self.mjcf is None else self._replace(
            disturbance=self.disturbance or "generated")


class SimSetup(NamedTuple):
    """A study's arm: the SimArm, the teacher's potential basis, the measurement noise, a label,
    what joins every cell's configuration and what joins results.json."""

    arm: sim.SimArm
    psi: object
    noise: object
    label: str
    config_extra: dict
    results_extra: dict
    source: str = ""                    # where a named arm's constants come from
    static_factor: tuple | None = None  # a named arm's per-joint static friction factor


def mjcf_arm(a: ArmChoice) -> tuple[sim.SimArm, DisturbanceRatios | None, object]:
    """(arm, the generated disturbance's ratios or None, packaged facts or None) of the parsed
    --mjcf options."""
    facts = packaged_arm_facts(a.facts) if a.facts else None
    ratios = None
    if a.disturbance == "generated":
        ratios = DisturbanceRatios()._replace(**{f: getattr(a, o) for o, f in RATIO_OPTIONS.items()
                                                 if getattr(a, o) is not None})
    limits = facts.limits if facts else None
    if a.limits is not None:
        n = len(a.limits) // 2
        limits = make_limits(a.limits[:n], a.limits[n:], degrees=True)
    friction = facts.friction if facts and a.disturbance != "none" else None
    joints = a.joints or (facts.joints if facts else None)
    arm = load_mjcf_arm(a.mjcf, limits=limits, friction=friction, joint_names=joints, disturbance=a.disturbance,
                        ratios=ratios)
    return arm, ratios, facts


def _limits_record(lim) -> dict:
    deg = lambda x: np.degrees(np.asarray(x, np.float64)).round(6).tolist()
    rec = {"lower_deg": deg(lim.lower), "upper_deg": deg(lim.upper)}
    if lim.coupling is not None:
        rec["coupling"] = {"joints": list(lim.coupling), "lower_deg": float(np.degrees(lim.coupling_lower)),
                           "upper_deg": float(np.degrees(lim.coupling_upper))}
    return rec


def mjcf_setup(a: ArmChoice) -> tuple:
    """(arm, teacher basis psi, noise, identity record, results record) of the parsed --mjcf
    options: :func:`mjcf_arm`, its magnitudes (printed), the basis (the model's, or the packaged
    DH table's with ``--basis dh``) and the noise (the packaged arm's, or 1e-3 of each joint's RMS
    torque). Raises ValueError for a joint that carries no torque inside the limits."""
    arm, ratios, facts = mjcf_arm(a)
    mags = magnitudes(arm, seed=a.seed + 1)
    for line in magnitude_lines(mags):
        progress(f"{Path(a.mjcf).name}: {line}")
    tau = np.asarray(mags["tau"])
    dead = [j for j, t in zip(arm.joint_names, tau) if not t > 1e-9 * tau.max()]
    if dead:
        raise ValueError(f"{Path(a.mjcf).name}: joint {dead[0]!r} carries no torque inside the limits with --disturbance "
                         f"{a.disturbance} (a vertical axis?), so its RRMSE is undefined: leave it out with --joints "
                         f"or use --disturbance generated")
    psi = dh_potential_basis(facts.dh, independent=True) if a.basis == "dh" else mjcf_potential_basis(arm)
    noise = facts.noise if facts else relative_noise(mags["tau"])
    fr = {k: np.round(np.asarray(v, np.float64), 6).tolist() for k, v in arm.friction._asdict().items()}
    ident = {"file": Path(a.mjcf).name, "model_sha256": model_digest(arm.mj_model), "joints": list(arm.joint_names),
             "limits": _limits_record(arm.limits), "friction": fr, "psi": list(psi.names)}
    info = {**ident, "path": str(a.mjcf), "disturbance": a.disturbance, "facts": a.facts, "basis": a.basis,
            "ratios": None if ratios is None else ratios._asdict(), "generated": generated_tendons(arm.mj_model),
            "n_gravity_params": len(psi.names), "magnitudes": mags}
    return arm, psi, noise, ident, info


def arm_inputs(arm: sim.SimArm) -> dict:
    """Digests of everything a simulated arm's data depend on: its MuJoCo model and the joints,
    limits, friction and coupling it is used through (:class:`pkd_jax.experiment.store.CellStore` inputs)."""
    facts = {"qpos_adr": arm.qpos_adr.tolist(), "dof_adr": arm.dof_adr.tolist(), "joints": list(arm.joint_names),
             "limits": [np.asarray(arm.limits.lower).tolist(), np.asarray(arm.limits.upper).tolist(),
                        arm.limits.coupling, repr(float(arm.limits.coupling_lower)),
                        repr(float(arm.limits.coupling_upper))],   # repr: +-inf where there is no coupling
             "friction": {k: np.asarray(v).tolist() for k, v in arm.friction._asdict().items()},
             "coupling": None if arm.coupling is None else {k: np.asarray(v).tolist()
                                                            for k, v in arm.coupling._asdict().items()}}
    return {"arm_model": model_digest(arm.mj_model), "arm_facts": json_digest(facts)}


def setup(choice: ArmChoice) -> SimSetup:
    """The :class:`SimSetup` of an arm choice (ValueError naming an unknown arm)."""
    a = choice.resolved()
    if a.mjcf is not None:
        arm, psi, noise, ident, info = mjcf_setup(a)
        return SimSetup(arm, psi, noise, f"simulated {Path(a.mjcf).stem}", {"arm": ident}, {"arm": info})
    if a.arm not in NAMED:
        raise ValueError(f"unknown simulated arm {a.arm!r}; known: {list(NAMED)}")
    na = registry.load_named(a.arm)
    if a.arm == "ideal":   # the built-in MTM as it always was (results reproducible)
        return SimSetup(na.arm, psi_mtm, na.noise, "simulated MTM", {}, {}, na.source, tuple(na.static_factor))
    return SimSetup(na.arm, psi_mtm, na.noise, f"simulated MTM ({a.arm})", {"arm_name": a.arm},
                    {"arm": {"name": a.arm, "source": na.source}}, na.source, tuple(na.static_factor))


__all__ = ["ArmChoice", "arm_inputs", "DEFAULT_ARM", "NAMED", "RATIO_OPTIONS", "SimSetup", "mjcf_arm", "mjcf_setup",
           "setup"]
