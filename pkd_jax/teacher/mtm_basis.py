"""The MTM's potential basis psi(q) of the MLSE4POL teacher (paper eq. 20): the 10 functions
whose weighted sum is the arm's potential energy over g. Written once for any array module
(``xp``: ``jax.numpy`` in training, ``numpy`` in the deployed predictor, which takes the
complex-step derivative), so this module imports numpy only."""
from __future__ import annotations

N_GRAVITY = 10
"""Number of lumped gravity parameters theta_g (columns of psi)."""


def psi_mtm(q, xp):
    """The 10 potential basis functions psi_k(q) of the MTM (joints 1-6; q1 does not enter).

    ``q`` is indexed on its first axis (q[j] = joint j, any trailing shape). ``xp``: the array
    module (``numpy`` for the plain-numpy predictor of :mod:`pkd_jax.deploy.export`, which takes the
    complex-step derivative; ``jax.numpy`` in :func:`pkd_jax.teacher.mlse4pol.psi_mtm`)."""
    s2, c2 = xp.sin(q[1]), xp.cos(q[1])
    s23, c23 = xp.sin(q[1] + q[2]), xp.cos(q[1] + q[2])
    s4, c4 = xp.sin(q[3]), xp.cos(q[3])
    s5, c5 = xp.sin(q[4]), xp.cos(q[4])
    s6, c6 = xp.sin(q[5]), xp.cos(q[5])
    return xp.stack([
        -c2, s2, s23, c23, s23 * c4, -s23 * s4,
        c23 * c5 - s23 * c4 * s5,
        s23 * c4 * c5 + c23 * s5,
        s23 * s4 * s6 - s23 * c4 * c5 * c6 - c23 * s5 * c6,
        s23 * s4 * c6 + s23 * c4 * c5 * s6 + c23 * s5 * s6,
    ])



__all__ = ["N_GRAVITY", "psi_mtm"]
