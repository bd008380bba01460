"""Facts about the simulated arms: kinematics, masses, joint limits, friction, measurement
noise, the dynamics' inertias, the MJCF files.

The dVRK Master Tool Manipulator (MTM), joints 1-6 (the gripper / joint 7 is not modelled).
Conventions (used by :mod:`pkd_jax.arms.sim` and by ``mtm.xml``):

- standard DH, one row per joint ``[alpha, a, d, theta_offset]`` in radians and metres;
  frame i = frame i-1 * Rz(q_i + offset_i) * Tz(d_i) * Tx(a_i) * Rx(alpha_i), joint i turns about
  z of frame i-1 and link i is attached to frame i;
- frame 0 is the world: z up, gravity along -z with ``pkd_jax.core.constants.GRAVITY`` = 9.81 m/s^2,
  so joint 1 (vertical axis) carries no gravity torque;
- ``MTM_COMS[i]`` is the centre of mass of link i+1 in DH frame i+1 (metres), ``MTM_MASSES`` in kg.

``mtm.xml`` was generated from these tables (body i frame = DH frame i-1 * Rz(q_i + offset_i));
``tests/arms/test_sim.py`` checks that its gravity torques equal the DH potential gradient.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pkd_jax.arms.friction import FrictionParams
from pkd_jax.core.sampling import make_limits

MTM_JOINTS = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")

MTM_DH = np.array(
    [
        [np.pi / 2, 0.0, 0.0, -np.pi / 2],
        [0.0, 0.2794, 0.0, -np.pi / 2],
        [-np.pi / 2, 0.3645, 0.0, np.pi / 2],
        [np.pi / 2, 0.0, 0.1506, 0.0],
        [-np.pi / 2, 0.0, 0.0, 0.0],
        [np.pi / 2, 0.0, 0.0, -np.pi / 2],
    ]
)
"""(6, 4) standard DH rows ``[alpha, a, d, theta_offset]`` (rad, m, m, rad)."""

MTM_MASSES = np.array([0.10, 0.65, 0.04, 0.14, 0.04, 0.05])
"""(6,) link masses in kg. Link 1 turns about the vertical axis: its mass never loads a joint."""

MTM_COMS = np.array(
    [
        [0.0, 0.0, 0.0],
        [-0.38, 0.0, 0.0],
        [-0.25, 0.0, 0.0],
        [0.0, -0.084, -0.12],
        [0.0, 0.036, -0.065],
        [0.0, -0.025, 0.05],
    ]
)
"""(6, 3) centre of mass of each link in its own DH frame, metres."""

MTM_LOWER_DEG = (-40.0, -14.0, -34.0, -80.0, -85.0, -40.0)
MTM_UPPER_DEG = (40.0, 45.0, 34.0, 190.0, 175.0, 40.0)
MTM_COUPLING = (1, 2)
"""Zero-based joints whose sum is bounded: joint 2 + joint 3 within ``MTM_COUPLING_DEG``."""
MTM_COUPLING_DEG = (-11.0, 41.0)

MTM_LIMITS = make_limits(
    MTM_LOWER_DEG,
    MTM_UPPER_DEG,
    coupling=MTM_COUPLING,
    coupling_lower=MTM_COUPLING_DEG[0],
    coupling_upper=MTM_COUPLING_DEG[1],
    degrees=True,
)
"""Joint limits of the simulated MTM (radians), joint 2 + joint 3 coupling included."""


MTM_FRICTION = FrictionParams(
    f0=np.array([0.010, 0.010, 0.005, 0.022, 0.003, 0.003]),
    a=np.array([0.3, 0.3, 0.3, 0.3, 0.3, 0.3]),
    phi=np.zeros(6),
    mu=np.array([0.10, 0.02, 0.01, 0.10, 0.05, 0.05]),
    s=5e-3,
)
"""Friction d(q) of the simulated MTM (:mod:`pkd_jax.arms.friction`), sized so that RMS d(q) is close
to the real arms' half difference between directions (docs/simulation.md)."""

MTM_Q_STD = (1.04e-5, 1.52e-5, 1.52e-5, 1.09e-5, 1.25e-3, 1.43e-3)
MTM_TAU_STD = (4.59e-5, 5.80e-5, 6.81e-5, 1.79e-5, 2.24e-5, 2.08e-5)
"""Measurement noise of the MTM per joint (q in rad, tau in N*m; the defaults of
``pkd_jax.arms.sim.NoiseLevels``). Source: the raw repeated readings of MTML_34863
(``real/uniform/N4/raw_data`` of the dfnn4gcc data, both directions, 10 readings at each of
2 x 4096 stops): per stop and joint the std over the 10 readings, then the median over the stops
whose readings are not all identical (most stops read exactly the same value 10 times: encoders
and torque readings are quantised, so the plain median is 0 for every q and for joint 5's
torque). Computed once when the simulation was set up; the script was not kept (the method is
also in docs/simulation.md)."""

MTM_LINK_INERTIA = np.array([
    [2e-4, 2e-4, 2e-4],
    [5e-5, 4.2e-3, 4.2e-3],
    [1e-5, 4.4e-4, 4.4e-4],
    [3e-4, 3e-4, 3e-4],
    [5e-5, 5e-5, 5e-5],
    [5e-5, 5e-5, 5e-5],
])
"""(6, 3) link inertias of the drift test's dynamics (kg m^2) about the body's principal axes at
its COM: order-of-magnitude values, not identified (links 2 and 3 thin rods along x; masses and
COMs unchanged, so gravity is unchanged). ``mtm.xml``'s inertias are placeholders for statics."""

MTM_ARMATURE = np.array([4e-3, 3e-3, 3e-3, 1e-4, 6e-5, 6e-5])
"""(6,) joint armature of the dynamics (kg m^2): the reflected rotor inertia of the
capstan-driven motors (large on joints 1-3, small on the wrist); order-of-magnitude values."""

MTML_TO_SIM = np.array([-1.0, 1.0, 1.0, -1.0, 1.0, -1.0])
"""Mirror map of a left MTM configuration into the simulated (right-hand) MTM: q -> q * MTML_TO_SIM
(joints 1, 4, 6 change sign). The MTML joint-4 range -190..80 deg becomes the MTMR -80..190."""


ARMS = ("ideal", "twin")
"""The simulated MTMs selectable by name (``pkd_jax.arms.registry.load_named``): ``ideal``, the MTM
of these tables with ``MTM_FRICTION`` and the sensor noise ``MTM_Q_STD`` / ``MTM_TAU_STD``
(the arm as modelled), and ``twin``, calibrated to the real arms (``pkd_jax.arms.twin``)."""


def mtm_xml_path() -> Path:
    """Path of the packaged MJCF of the simulated MTM (``pkd_jax/arms/models/mtm.xml``)."""
    path = Path(__file__).resolve().parent / "models" / "mtm.xml"
    if not path.is_file():
        raise FileNotFoundError(f"the packaged MTM model is missing: {path}")
    return path


__all__ = [
    "ARMS",
    "MTML_TO_SIM",
    "MTM_ARMATURE",
    "MTM_COMS",
    "MTM_COUPLING",
    "MTM_COUPLING_DEG",
    "MTM_DH",
    "MTM_FRICTION",
    "MTM_JOINTS",
    "MTM_LIMITS",
    "MTM_LINK_INERTIA",
    "MTM_LOWER_DEG",
    "MTM_MASSES",
    "MTM_Q_STD",
    "MTM_TAU_STD",
    "MTM_UPPER_DEG",
    "mtm_xml_path",
]
