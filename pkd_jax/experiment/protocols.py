"""The two training protocols of the studies: the settings of the paper's simulated study
(:data:`SIM`, also the simulated drift test's) and of its reference implementation on real arms
(:data:`REAL`, also the twin's replay). Each is a :class:`pkd_jax.experiment.learners.Profile`:
a static config, the hyper-parameters and the grid per objective."""
from __future__ import annotations

from pkd_jax.core.train import TrainConfig
from pkd_jax.experiment.learners import LFS_GRID, Profile

PKD_PAPER = dict(lam0=1.0, lam1=0.5, lam_steps=100.0)
"""The paper's PKD schedule: the baseline row "PKD", entry 0 of every PKD grid."""
SIM_GRID = [dict(lam0=1.0, lam1=0.8, lam_steps=100.0), dict(lam0=1.0, lam1=0.2, lam_steps=100.0),
        dict(lam0=1.0, lam1=0.05, lam_steps=200.0), dict(lam0=0.9, lam1=0.0, lam_steps=300.0)]
"""Beyond the paper (--beyond): lambda schedules trained in the same vmapped call and chosen per
seed and T^s on the validation set ("PKD-val"; the additive form L_sys + l L_ptm is the convex
one with l' = l / (1 + l) and the loss scaled, which Adam nearly ignores)."""
SIM = Profile(cfg={"lfs": TrainConfig(objective="lfs"), "pkd": TrainConfig(objective="pkd", mix="convex")},
              hp={"lfs": dict(lr=0.06, weight_decay=1e-4),
                  "pkd": dict(lr=0.01, weight_decay=1e-4, **PKD_PAPER)},
              grid={"lfs": LFS_GRID, "pkd": [PKD_PAPER] + SIM_GRID})
"""The simulated study's settings (and the simulated drift test's): LfS lr 0.06; PKD convex loss
(eq. 24), lr 0.01, lambda from 1 to 0.5 over 100 epochs; Adam with coupled weight decay 1e-4."""

PKD_REF = dict(lam0=2.0, lam1=1.5, lam_steps=30.0)
"""The reference implementation's PKD schedule on real arms (additive loss), entry 0 of the grid."""
REAL_GRID = [dict(lam0=1.0, lam1=0.5, lam_steps=30.0), dict(lam0=0.5, lam1=0.1, lam_steps=50.0),
        dict(lam0=0.2, lam1=0.0, lam_steps=50.0), dict(lam0=4.0, lam1=3.0, lam_steps=30.0)]
"""--beyond: additive lambda schedules trained with the reference one in the same vmapped call;
"PKD-val" picks per seed the one with the lowest RRMSE on the validation split."""
REAL = Profile(cfg={"lfs": TrainConfig(objective="lfs"), "pkd": TrainConfig(objective="pkd", mix="additive")},
               hp={"lfs": dict(lr=0.06, weight_decay=1e-4), "pkd": dict(lr=0.01, weight_decay=1e-4, **PKD_REF)},
               grid={"lfs": LFS_GRID, "pkd": [PKD_REF] + REAL_GRID})
"""The reference implementation's settings on real arms: LfS lr 0.06; PKD lr 0.01, additive
loss with lambda 2 -> 1.5 over 30 epochs; patience 30, Adam with coupled weight decay 1e-4."""


__all__ = ["PKD_PAPER", "PKD_REF", "REAL", "REAL_GRID", "SIM", "SIM_GRID"]
