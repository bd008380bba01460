"""Physical constants shared by the models, the simulation and the deployable predictor."""
from __future__ import annotations

GRAVITY = 9.81
"""Standard gravity, m/s^2. World frame 0 has z up and gravity along -z (``pkd_jax.arms.mtm``);
the teacher's gravity regressor g dpsi/dq (paper eq. 20) and the simulated arms use it."""

__all__ = ["GRAVITY"]
