"""pkd_jax: physical knowledge distillation (Lin et al., RA-L 2021) for the gravitational
dynamics of robot arms, in pure JAX.

The research API is handed on from the role subpackages (``core``, ``arms``, ``teacher``,
``recordings``, ``experiment``, ``deploy``, ``studies``; docs/architecture.md). The names are
resolved on first use, so ``import pkd_jax.deploy.numpy_model`` (the 500 Hz predictor, plain
numpy) does not import JAX.
"""
from __future__ import annotations

import importlib

_API = {
    "Samples": "pkd_jax.core.types",
    "JointLimits": "pkd_jax.core.types",
    "TrainConfig": "pkd_jax.core.train",
    "hyper": "pkd_jax.core.train",
    "make_train": "pkd_jax.core.train",
    "predict": "pkd_jax.core.model",
    "rrmse": "pkd_jax.core.metrics",
    "PTMParams": "pkd_jax.teacher.mlse4pol",
    "from_dvrk_json": "pkd_jax.teacher.mlse4pol",
    "identify": "pkd_jax.teacher.mlse4pol",
    "load_arm_dir": "pkd_jax.recordings.dfnn4gcc",
    "load_model": "pkd_jax.deploy.numpy_model",
    "LEARNERS": "pkd_jax.experiment.learners",
}

__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pkd_jax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
