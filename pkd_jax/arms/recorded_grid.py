"""The real arms' recording protocol on a simulated arm: the 4-per-joint grid visited in the
order and from the directions a real ``uniform/N4`` file records (:func:`grid_pattern`), and
measured poses of a simulated arm (:func:`pkd_jax.arms.sim.measure_poses`: the ground truth of paper eq. 4-6,
then the measurement noise), from which :func:`sim_sets` builds the real-arm protocol's splits.

A real arm's data enter only through its ``uniform/N4`` split's q and u (an object with
``name`` and ``splits``, e.g. :class:`pkd_jax.recordings.dfnn4gcc.ArmData`); no torque is read.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.arms.mtm import MTML_TO_SIM
from pkd_jax.core.sampling import grid_configurations, sample_q, sample_u
from pkd_jax.core.types import Samples


def grid_pattern(arm, per_joint: int = 4, coupling: tuple[int, int] = (1, 2)) -> tuple[np.ndarray, np.ndarray]:
    """(row index into :func:`pkd_jax.core.sampling.grid_configurations`, u) of every row of the arm's
    ``uniform/N4``, in the simulated (right-hand) arm's convention: the grid level of a joint is
    its rank among the rows (joint 3 among the rows of the same joint-2 level); an MTML's joints
    1, 4, 6 are mirrored (level reversed, u -> 1 - u). Reads q and u of the grid, no torque."""
    s = arm.splits["uniform/N4"]
    q, u = np.asarray(s.q, np.float64), np.asarray(s.u, np.float64)
    n = q.shape[1]
    lev = np.zeros(q.shape, np.int64)
    for j in range(n):
        group = lev[:, coupling[0]] if j == coupling[1] else np.zeros(len(q), np.int64)
        for gv in np.unique(group):
            m = group == gv
            rank = np.argsort(np.argsort(q[m, j], kind="stable"), kind="stable")
            lev[m, j] = rank * per_joint // m.sum()
    if arm.name.upper().startswith("MTML"):
        flip = MTML_TO_SIM < 0
        lev[:, flip] = per_joint - 1 - lev[:, flip]
        u = np.where(flip, 1 - u, u)
    idx = (lev * per_joint ** np.arange(n - 1, -1, -1)).sum(1)
    if np.bincount(idx, minlength=per_joint ** n).max() > 2:
        raise ValueError(f"{arm.name}: uniform/N4 is not a {per_joint}-per-joint grid visited twice")
    return idx, u


# ------------------------------------------------------------------------------ simulated arms
class SimSets(NamedTuple):
    """The real-arm protocol's data of a simulated arm: the grid (both directions as a real
    file records them), a validation and a test set, all measured (noise and the non-repeatable
    part), and the test set noiseless."""

    train: Samples
    valid: Samples
    test: Samples
    test_clean: Samples


def _ones(m: int):
    return jnp.ones((m,), jnp.float32)


GRID_STREAM = "recorded grid"
"""The named random stream (:mod:`pkd_jax.core.streams`) of a simulated arm measured on a
recorded grid pattern (:func:`sim_sets`): the twin study's simulated arms and the pose study's
twin draw their data from it."""


def sim_sets(arm: sim.SimArm, noise: sim.NoiseLevels, key: jax.Array, idx, u, n_valid: int = 160,
             n_test: int = 400, per_joint: int = 4) -> SimSets:
    """Ground truth of the grid rows ``idx`` (directions ``u``, :func:`grid_pattern`), ``n_valid``
    and ``n_test`` random configurations (one MJX call), then the measurement ``noise``."""
    q_tr = jnp.asarray(grid_configurations(arm.limits, per_joint)[np.asarray(idx)], jnp.float32)
    kv, kt, kn = jax.random.split(key, 3)
    q_rest = sample_q(kv, n_valid + n_test, arm.limits)
    u_rest = sample_u(kt, n_valid + n_test, arm.n)
    q_all = jnp.concatenate([q_tr, q_rest])
    u_all = jnp.concatenate([jnp.asarray(u, jnp.float32), u_rest])
    clean = sim.measure_poses(arm, None, kn, q_all, u_all)
    q_all, tau = clean.q, clean.tau
    qn, tn = sim.add_noise(kn, q_all, tau, noise.q_std, noise.tau_std)
    m, v = len(q_tr), len(q_tr) + n_valid
    part = lambda a, b, q=qn, t=tn: Samples(q[a:b], u_all[a:b], t[a:b], _ones(b - a))
    return SimSets(part(0, m), part(m, v), part(v, len(q_all)), part(v, len(q_all), q_all, tau))



__all__ = ["GRID_STREAM", "SimSets", "grid_pattern", "sim_sets"]
