"""A second simulated arm: a 7-DOF serial arm in the style of a KUKA LBR iiwa (``arm7.xml``).

Not a model of a real product: the DH table has the usual shape of such an arm (all link
lengths along the joint axes, a = 0, alternating +-90 deg twists; shoulder 0.34 m above the
base, upper arm and forearm 0.40 m, flange 0.126 m past the wrist), the masses (0.6-3.6 kg)
and centres of mass are plausible values chosen here, and the joint limits are a working range
inside the usual +-170 / +-120 deg hardware limits of such arms (elbow bent one way, shoulder
leaning forward). It exists so that the simulation study can run on an arm other than the MTM
(``sweeps/other_arm.py``, ``docs/other-arm.md``).

Conventions are those of :mod:`pkd_jax.arms.mtm` (standard DH, frame 0 = world with z up, joint 1
vertical so it carries no gravity; ``ARM7_COMS[i]`` is the centre of mass of link i+1 in DH frame
i+1). ``arm7.xml`` was written from these tables the way ``mtm.xml`` was (body i frame = DH frame
i-1 * Rz(q_i + offset_i)); ``tests/arms/test_arm7.py`` checks that its gravity torques equal the DH
potential gradient. Its disturbance: joint springs on joints 1, 3, 5 and 7 and two stiff spatial
tendons, "harness" (base over links 1-4, crosses joints 1-4) and "wrist" (link 4 over links 5-7,
crosses joints 5-7), taut everywhere inside the limits.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pkd_jax.arms import sim
from pkd_jax.arms.friction import FrictionParams
from pkd_jax.core.sampling import make_limits

ARM7_JOINTS = tuple(f"a7_joint{i}" for i in range(1, 8))

_H = np.pi / 2
ARM7_DH = np.array(
    [
        [-_H, 0.0, 0.340, 0.0],
        [_H, 0.0, 0.0, 0.0],
        [_H, 0.0, 0.400, 0.0],
        [-_H, 0.0, 0.0, 0.0],
        [-_H, 0.0, 0.400, 0.0],
        [_H, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.126, 0.0],
    ]
)
"""(7, 4) standard DH rows ``[alpha, a, d, theta_offset]`` (rad, m, m, rad). At q = 0 the arm
points straight up."""

ARM7_MASSES = np.array([3.4, 3.6, 3.2, 2.8, 2.0, 1.8, 1.0])
"""(7,) link masses in kg (link 7: flange plus a small tool). Link 1 turns about the vertical
axis: its mass never loads a joint."""

ARM7_COMS = np.array(
    [
        [0.0, 0.06, -0.03],   # shoulder housing, below joint 2
        [0.0, 0.03, 0.12],    # lower upper arm (along z_2)
        [0.01, -0.07, 0.03],  # upper upper arm, below the elbow
        [0.0, 0.03, 0.12],    # lower forearm (along z_4)
        [0.01, 0.09, 0.03],   # upper forearm, below the wrist, off the forearm axis
        [0.0, 0.01, 0.03],    # wrist housing
        [0.03, 0.0, 0.05],    # flange + tool, 30 mm off the flange axis
    ]
)
"""(7, 3) centre of mass of each link in its own DH frame, metres."""

ARM7_LOWER_DEG = (-90.0, -30.0, -90.0, -20.0, -90.0, -90.0, -120.0)
ARM7_UPPER_DEG = (90.0, 100.0, 90.0, 120.0, 90.0, 90.0, 120.0)

ARM7_LIMITS = make_limits(ARM7_LOWER_DEG, ARM7_UPPER_DEG, degrees=True)
"""Joint limits of the simulated 7-DOF arm (radians), box only (no coupling limit); also the
MJCF's joint ranges. A working range: over the full +-170 / +-120 deg ranges the distal torques
vary so much that neither LfS nor PKD learnt joints 5-7 from 1000 samples in a trial run (RRMSE
65-113 % on joints 5-7, 1 seed, up to 2000 epochs), which would test the network, not the
teacher."""

ARM7_FRICTION = FrictionParams(
    f0=np.array([0.30, 0.40, 0.20, 0.25, 0.06, 0.05, 0.02]),
    a=np.full(7, 0.3),
    phi=np.zeros(7),
    mu=np.array([0.03, 0.02, 0.03, 0.02, 0.03, 0.03, 0.03]),
    s=5e-3,
)
"""Friction of the simulated arm: a Coulomb level of a few per cent of each joint's RMS gravity
(joint 1: of its disturbance) plus 2-3 % of the static joint load."""

ARM7_NOISE = sim.NoiseLevels(
    q_std=(2e-5,) * 7,
    tau_std=(5e-3, 1e-2, 5e-3, 5e-3, 1e-3, 1e-3, 5e-4),
)
"""Measurement noise of the study's training / validation data (rad, N*m): torque noise about
1e-3 of each joint's RMS torque, the same relative level as the MTM's (``robots.MTM_TAU_STD``)."""


def arm7_xml_path() -> Path:
    """Path of the packaged MJCF of the 7-DOF arm (``pkd_jax/arms/models/arm7.xml``)."""
    path = Path(__file__).resolve().parent / "models" / "arm7.xml"
    if not path.is_file():
        raise FileNotFoundError(f"the packaged 7-DOF arm model is missing: {path}")
    return path


def load_arm7(friction: FrictionParams | None = None) -> sim.SimArm:
    """The simulated 7-DOF arm (:func:`pkd_jax.arms.sim.load_arm` of ``arm7.xml``), friction
    ``ARM7_FRICTION`` unless given."""
    arm = sim.load_arm(arm7_xml_path(), ARM7_JOINTS, ARM7_LIMITS,
                       ARM7_FRICTION if friction is None else friction)
    return arm


__all__ = [
    "ARM7_COMS",
    "ARM7_DH",
    "ARM7_FRICTION",
    "ARM7_JOINTS",
    "ARM7_LIMITS",
    "ARM7_LOWER_DEG",
    "ARM7_MASSES",
    "ARM7_NOISE",
    "ARM7_UPPER_DEG",
    "arm7_xml_path",
    "load_arm7",
]
