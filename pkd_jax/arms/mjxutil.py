"""The one place that imports MuJoCo MJX, and the MJX steps shared by the static simulation
(:mod:`pkd_jax.arms.sim`) and the drift test's dynamics (:mod:`pkd_jax.arms.dynamics`)."""
from __future__ import annotations

import functools
import hashlib
import io
import re
import sys
from contextlib import redirect_stdout

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pkd_jax.core.jaxutil import cast_floats

# What importing mujoco.mjx prints (print(), not warnings: mujoco/mjx/warp/__init__.py) when
# the optional NVIDIA Warp backend is not installed. Harmless: MJX's JAX backend is used.
_MJX_IMPORT_NOISE = re.compile(r"^Failed to import (mujoco_)?warp: .*$")


# The CPU option that turns XLA's fusion emitters off for the MJX programs; XLA releases that have
# only the fusion emitters (jaxlib 0.12) do not know it.
FUSION_EMITTERS_OFF = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def compile_option_known(name: str, value) -> bool:
    """Whether XLA on the default backend accepts the compile option ``name`` (set to ``value``):
    compiles a one-operation program with it, once per process. False only on XLA's "No such compile
    option" error; any other error (a wrong value's type, say) is raised."""
    try:
        jax.jit(lambda x: x + 1, compiler_options={name: value}).lower(jnp.zeros(1, jnp.float32)).compile()
    except jax.errors.JaxRuntimeError as e:
        if "No such compile option" in str(e):
            return False
        raise
    return True


def mjx_compiler_options() -> dict | None:
    """XLA options for a jitted program that runs MJX steps: on the CPU backend the fusion
    emitters off (:data:`FUSION_EMITTERS_OFF`) where the running XLA still has that option
    (:func:`compile_option_known`; jaxlib 0.10 has it, 0.12 has not). With the emitters (jax 0.10)
    ``mjx.kinematics`` gets much slower per level of the body tree, the static ground truth
    (:mod:`pkd_jax.arms.sim`) and the drift rollout (:mod:`pkd_jax.studies.drift.rollout`, vmapped)
    with it (figures per JAX version in docs/performance.md), with the same numbers.
    Only for these programs: set process-wide (``XLA_FLAGS``) it slows the training programs'
    compilation. None on other backends and where the option is unknown."""
    if jax.default_backend() != "cpu":
        return None
    (name, value), = FUSION_EMITTERS_OFF.items()
    return dict(FUSION_EMITTERS_OFF) if compile_option_known(name, value) else None


@functools.cache
def mjx():
    """The ``mujoco.mjx`` module, imported on first use (not when a pkd_jax module is imported).

    MJX prints "Failed to import warp: ..." lines to stdout when the optional Warp backend is
    missing; those lines (and only those) are dropped, anything else it prints is passed on."""
    buf = io.StringIO()
    with redirect_stdout(buf):
        from mujoco import mjx as module
    rest = [ln for ln in buf.getvalue().splitlines() if not _MJX_IMPORT_NOISE.match(ln)]
    if rest:
        print("\n".join(rest), file=sys.stdout)
    return module


def model_digest(mj_model: mujoco.MjModel) -> str:
    """sha256 of the model's binary image (``mj_saveModel``): equal models, equal digest."""
    buf = np.zeros(mujoco.mj_sizeModel(mj_model), np.uint8)
    mujoco.mj_saveModel(mj_model, None, buf)
    return hashlib.sha256(buf.tobytes()).hexdigest()


def put(mj_model: mujoco.MjModel, dtype) -> tuple:
    """(mjx.Model, mjx.Data at qpos0) on the device in ``dtype``: put with x64 on (the MJCF's full
    precision), then cast on the host (:func:`pkd_jax.core.jaxutil.cast_floats`)."""
    with jax.enable_x64(True):
        mx = mjx().put_model(mj_model)
        d0 = mjx().make_data(mj_model)
    return cast_floats(mx, dtype), cast_floats(d0, dtype)


def posed(mx, data0, qpos0: jnp.ndarray, qpos_adr: jnp.ndarray, q: jnp.ndarray):
    """MJX data at the used joints' positions q (n,) (other joints at qpos0), zero velocity:
    kinematics, centres of mass and tendons computed."""
    m = mjx()
    d = data0.replace(qpos=qpos0.at[qpos_adr].set(q), qvel=jnp.zeros_like(data0.qvel))
    d = m.kinematics(mx, d)
    d = m.com_pos(mx, d)
    return m.tendon(mx, d)


def static_load(mx, d, dof_adr: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(g, eps_c) of posed data ``d`` (:func:`posed`): ``qfrc_bias`` at zero velocity (the gravity
    torque) and ``-qfrc_passive`` (springs and tendon stiffness), paper eq. 4."""
    m = mjx()
    d = m.com_vel(mx, d)  # zero velocity: cvel = cdof_dot = 0
    d = m.rne(mx, d)
    d = m.passive(mx, d)
    return d.qfrc_bias[dof_adr], -d.qfrc_passive[dof_adr]


__all__ = ["FUSION_EMITTERS_OFF", "compile_option_known", "mjx_compiler_options", "model_digest", "mjx", "posed", "put",
           "static_load"]
