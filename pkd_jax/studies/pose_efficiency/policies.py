"""The recording policies: which B rows a cell records.

- ``grid``: the dVRK / paper grid in its recording order, the first B usable rows of
  ``uniform/N4`` (:func:`grid_order_rows`);
- ``random``: B rows at random, nested over budgets (a larger budget adds rows to a smaller
  one's; :func:`random_rows`);
- ``spacefill``: :func:`pkd_jax.experiment.pose_planning.space_filling`, nested: on a pool greedy
  k-centre over the candidates in the encoded (sin q, cos q) space (deterministic, one
  replicate), on a simulated arm a scrambled Sobol sequence inside the limits
  (:func:`spacefill_rows`);
- ``planned``: the space-filling design's first budget, then planned rounds
  (:mod:`.planning`; the rows so far: :func:`planned_rows`).

Every draw comes from a named stream of the master seed (:mod:`pkd_jax.core.streams`), one per
purpose and replicate: the rows (:data:`RANDOM_STREAM`, :data:`FILL_STREAM`) and the
simulated measurement's noise (:data:`RANDOM_NOISE`, :data:`FILL_NOISE`, :data:`PLANNED_NOISE`).
"""
from __future__ import annotations

from pkd_jax.core.samples import rows as rows_of
from pkd_jax.core.streams import stream_entropy, stream_key, stream_rng
from pkd_jax.studies.pose_efficiency.config import PoseConfig
from pkd_jax.studies.pose_efficiency.sources import Rows, Source, first, usable

RANDOM_STREAM, RANDOM_NOISE = "random rows", "random rows noise"
FILL_STREAM, FILL_NOISE = "spacefill scrambling", "spacefill noise"
PLANNED_NOISE = "planned rows noise"


def grid_order_rows(src: Source, b: int) -> Rows:
    """The first ``b`` usable rows of the grid in recording order."""
    idx = usable(src.grid)[:b]
    return Rows(rows_of(src.grid, idx), idx)


def random_rows(src: Source, b: int, replicate: int, seed: int = 0, b_max: int | None = None) -> Rows:
    """Replicate ``replicate``'s first ``b`` of ``b_max`` random rows (nested over budgets), drawn
    from the stream :data:`RANDOM_STREAM`: a pool's rows in a random order; a simulated arm's
    poses uniform inside the limits with random directions, measured once at ``b_max`` (noise:
    the stream :data:`RANDOM_NOISE`)."""
    b_max = b if b_max is None else b_max
    rng = stream_rng(seed, RANDOM_STREAM, replicate)
    key = stream_key(seed, RANDOM_NOISE, replicate)
    return first(src.random_design(rng, b_max, key), b)


def spacefill_rows(src: Source, b: int, replicate: int, seed: int = 0, b_max: int | None = None) -> Rows:
    """The first ``b`` of ``b_max`` space-filling rows (nested over budgets): a pool's greedy
    k-centre over its usable rows (deterministic: ``replicate`` is not used); a simulated arm's
    scrambled Sobol poses (scrambling: the stream :data:`FILL_STREAM`) measured once at ``b_max``
    (noise: :data:`FILL_NOISE`)."""
    b_max = b if b_max is None else b_max
    entropy = stream_entropy(seed, FILL_STREAM, replicate)
    key = stream_key(seed, FILL_NOISE, replicate)
    return first(src.fill_design(b_max, entropy, key), b)


def planned_rows(src: Source, plan: dict, seed: int = 0, replicate: int = 0, b_max: int | None = None) -> Rows:
    """The planned rows so far as a recording: the space-filling start (the ``spacefill``
    policy's replicate's first ``plan["start"]`` rows, :func:`spacefill_rows`), then the planned
    rounds, pool rows read, simulated rows measured (round r: the stream :data:`PLANNED_NOISE`
    at (replicate, r), so a resumed chain measures the same rows)."""
    start = spacefill_rows(src, int(plan["start"]), replicate, seed, b_max)
    round_key = lambda r: stream_key(seed, PLANNED_NOISE, replicate, r)
    return src.planned_rows(start, plan, round_key)


def replicates_of(src: Source, pc: PoseConfig, policy: str) -> int:
    """How many replicates a policy has: ``random`` pc.replicates; ``spacefill`` and ``planned``
    (which starts from it) pc.replicates where the source's space-filling design has replicates
    (a simulated arm's Sobol scramblings) and 1 where it is deterministic (a pool's k-centre);
    the deterministic ``grid`` 1."""
    if policy == "random" or (policy in ("spacefill", "planned") and src.fill_replicates):
        return int(pc.replicates)
    return 1


__all__ = ["FILL_NOISE", "FILL_STREAM", "PLANNED_NOISE", "RANDOM_NOISE", "RANDOM_STREAM", "grid_order_rows",
           "planned_rows", "random_rows", "replicates_of", "spacefill_rows"]
