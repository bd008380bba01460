"""A planning round of the ``planned`` policy: members trained on bootstrap resamples of the
rows recorded so far (:func:`pkd_jax.studies.pose_efficiency.training.bootstrap_members`) choose
among the candidates not yet recorded by the integrated variance reduction over a uniform
reference sample inside the limits, a quarter of each batch space-filling
(:func:`pkd_jax.experiment.acquisition.next_rows`, the planner ``sweeps/plan_poses.py`` ships).
A round adds at most :data:`pkd_jax.experiment.acquisition.MAX_BATCH` rows; its settings were
fixed before it ran, not tuned."""
from __future__ import annotations

import time

import numpy as np

from pkd_jax.core.streams import stream_entropy, stream_seed
from pkd_jax.experiment.acquisition import DIRECTION_DISTANCE, FILL_SHARE, LOCALISATION, REFERENCE_POSES, next_rows
from pkd_jax.experiment.pose_planning import member_predictions
from pkd_jax.recordings.dfnn4gcc import REVOLUTE
from pkd_jax.studies.pose_efficiency import training
from pkd_jax.studies.pose_efficiency.config import TEACHERS
from pkd_jax.studies.pose_efficiency.sources import Rows
from pkd_jax.studies.pose_efficiency.training import Prepared

BOOTSTRAP_STREAM, REFERENCE_STREAM = "planner bootstrap", "planner reference"
ACQUISITION = {"reference": REFERENCE_POSES, "localisation": LOCALISATION, "direction_distance": DIRECTION_DISTANCE,
               "fill_share": FILL_SHARE}
"""The acquisition's settings, part of every round's stored configuration."""


def round_seeds(seed: int, replicate: int, size: int, teacher: str) -> tuple[list, int]:
    """(the bootstrap resamples' entropy, the reference sample's integer seed) of the round of
    ``replicate`` at ``size`` recorded rows under ``teacher``: the streams
    :data:`BOOTSTRAP_STREAM` and :data:`REFERENCE_STREAM` of the master ``seed``."""
    index = (int(replicate), int(size), TEACHERS.index(teacher))
    return stream_entropy(seed, BOOTSTRAP_STREAM, *index), stream_seed(seed, REFERENCE_STREAM, *index)


def plan_round(prep: Prepared, rows: Rows, theta, k: int, boot_seed, reference_seed: int, pad_to: int = 0) -> dict:
    """The next ``k`` planned rows after ``rows``: bootstrap members (resamples ``boot_seed``)
    score the candidates not yet recorded by integrated variance reduction over a uniform
    reference sample inside the limits (drawn with ``reference_seed``), a quarter of the batch
    space-filling; the noise s_j^2 is the members' residual on the early-stopping rows, the joint
    weight 1 / RMS of the teacher's torque over the reference. Returns the source's record of the
    chosen rows ({"index"} on a pool, {"q", "u"} on a simulated arm) with the batch's kinds,
    gains and timing."""
    src = prep.src
    res, t = training.bootstrap_members(prep, rows, theta, boot_seed, pad_to)
    predict = lambda q, u: member_predictions(res.params, res.stats, REVOLUTE, q, u)
    cand, cand_u, ids = src.candidates_left(rows)
    t0 = time.perf_counter()
    acq = next_rows(predict, cand, k, src.limits, teacher=theta, valid=src.valid, cand_u=cand_u,
                    recorded=np.asarray(rows.sys.q, np.float64), recorded_u=np.asarray(rows.sys.u, np.float64),
                    seed=reference_seed)
    info = {"kinds": {kind: int((acq.kind == kind).sum()) for kind in ("ivr", "fill")},
            "integrated_variance": [float(acq.integrated_variance[0]), float(acq.integrated_variance[-1])],
            "noise": acq.noise.tolist(), "weight": acq.weight.tolist(), "candidates": int(len(cand)),
            "select_s": round(time.perf_counter() - t0, 2), "timing": t,
            "stop_epoch": np.asarray(res.stop_epoch).tolist()}
    return {**src.chosen(ids, cand, acq), **info}


__all__ = ["ACQUISITION", "BOOTSTRAP_STREAM", "REFERENCE_STREAM", "plan_round", "round_seeds"]
