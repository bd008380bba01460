"""Facts about the simulated arms: kinematics, masses, joint limits, the MJCF files.

The dVRK Master Tool Manipulator (MTM), joints 1-6 (the gripper / joint 7 is not modelled).
Conventions (used by :mod:`pkd_jax.sim` and by ``mtm.xml``):

- standard DH, one row per joint ``[alpha, a, d, theta_offset]`` in radians and metres;
  frame i = frame i-1 * Rz(q_i + offset_i) * Tz(d_i) * Tx(a_i) * Rx(alpha_i), joint i turns about
  z of frame i-1 and link i is attached to frame i;
- frame 0 is the world: z up, gravity along -z with ``GRAVITY`` = 9.81 m/s^2, so joint 1 (vertical
  axis) carries no gravity torque;
- ``MTM_COMS[i]`` is the centre of mass of link i+1 in DH frame i+1 (metres), ``MTM_MASSES`` in kg.

``mtm.xml`` was generated from these tables (body i frame = DH frame i-1 * Rz(q_i + offset_i));
``tests/test_sim.py`` checks that its gravity torques equal the DH potential gradient.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pkd_jax.sampling import make_limits

GRAVITY = 9.81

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


def mtm_xml_path() -> Path:
    """Path of the packaged MJCF of the simulated MTM (``pkd_jax/robots/mtm.xml``)."""
    path = Path(__file__).resolve().parent / "mtm.xml"
    if not path.is_file():
        raise FileNotFoundError(f"the packaged MTM model is missing: {path}")
    return path


__all__ = [
    "GRAVITY",
    "MTM_COMS",
    "MTM_COUPLING",
    "MTM_COUPLING_DEG",
    "MTM_DH",
    "MTM_JOINTS",
    "MTM_LIMITS",
    "MTM_LOWER_DEG",
    "MTM_MASSES",
    "MTM_UPPER_DEG",
    "mtm_xml_path",
]
