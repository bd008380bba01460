"""The simulated MTMs by name (``pkd_jax.arms.mtm.ARMS``): "ideal" and "twin"."""
from __future__ import annotations

from typing import NamedTuple

from pkd_jax.arms import sim, twin
from pkd_jax.arms.mtm import ARMS, MTM_JOINTS


class NamedArm(NamedTuple):
    """A simulated MTM: the arm, the measurement of its data (sensor noise plus, for the twin,
    the non-repeatable per-visit part of the holding torque), the drift test's static friction
    factor per joint (Coulomb bound = factor * d(q)), and where its numbers come from."""

    name: str
    arm: sim.SimArm
    noise: sim.NoiseLevels
    static_factor: tuple
    source: str


def load_named(name: str) -> NamedArm:
    """The simulated MTM called ``name`` (ValueError naming the known ones)."""
    if name == "ideal":
        return NamedArm("ideal", sim.load_arm(), sim.NoiseLevels(), (1.0,) * len(MTM_JOINTS),
                        "pkd_jax.arms.mtm (MTM_FRICTION, MTM_Q_STD, MTM_TAU_STD)")
    if name == "twin":
        return twin_from(twin.constants())
    raise ValueError(f"unknown simulated arm {name!r}; known: {list(ARMS)}")


def twin_from(c: dict) -> NamedArm:
    """The twin MTM of calibration constants ``c`` (the contents of a twin.json)."""
    return NamedArm("twin", sim.load_arm(friction=twin.friction(c), coupling=twin.coupling(c)), sim.NoiseLevels(*twin.noise(c)),
                    twin.static_factor(c), twin.source(c))


__all__ = ["NamedArm", "load_named", "twin_from"]
