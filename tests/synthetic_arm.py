"""A small synthetic dVRK arm folder in the DFNN4GCC layout (no shared data needed): the
loader's error paths and the studies' choice rules are tested on it wherever ../shared is
missing. Torques come from a random MLSE4POL teacher plus a smooth disturbance and noise."""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import scipy.io as sio

LOWER = [-9.0, -14.0, -34.0, -190.0, -85.0, -40.0]
UPPER = [18.0, 9.0, 34.0, 80.0, 175.0, 40.0]
TRAIN = "real/uniform/N4/D6_SinCosInput/dual/data/D6_SinCosInput.mat"


def random_file(n: int) -> str:
    return f"real/random/N{n}/D6_SinCosInput/data/D6_SinCosInput.mat"


def _theta(rng):
    g = rng.normal(0, 0.05, 10)
    g[0] = -2.0
    pos = rng.normal(0, 0.02, (6, 5)) * (0.5 ** np.arange(5))
    neg = pos + rng.normal(0, 0.01, (6, 5)) * (0.5 ** np.arange(5))
    return g, pos, neg


def _torque(q, u, theta):
    import jax.numpy as jnp

    from pkd_jax.teacher.mlse4pol import PTMParams, ptm_predict
    th = PTMParams(*(jnp.asarray(a, jnp.float32) for a in theta))
    tau = np.asarray(ptm_predict(th, jnp.asarray(q, jnp.float32), jnp.asarray(u, jnp.float32)), np.float64)
    return tau + 0.05 * np.sin(2 * q) * np.abs(tau).mean(0)   # a disturbance the teacher does not model


def _save(path: Path, q, u, tau):
    path.parent.mkdir(parents=True, exist_ok=True)
    sio.savemat(str(path), {"input_mat": np.concatenate([np.sin(q), np.cos(q), u], 1), "output_mat": tau})


def write_arm(root: Path, name: str = "MTML_99999", per_joint: int = 2, sizes=(160, 40, 400), seed: int = 0,
              json_ptm: bool = True) -> Path:
    """Write ``root/name/real/...``: the grid training split (per_joint^6 configurations x 2
    directions), random splits of ``sizes``, the limits json and (``json_ptm``) a gc json."""
    rng = np.random.default_rng(seed)
    lo, hi = np.radians(LOWER), np.radians(UPPER)
    theta = _theta(rng)
    arm = Path(root) / name
    pts = [np.linspace(lo[j] + 0.1 * (hi[j] - lo[j]), hi[j] - 0.1 * (hi[j] - lo[j]), per_joint) for j in range(6)]
    grid = np.array(list(itertools.product(*pts)))
    q = np.concatenate([grid, grid])
    u = np.concatenate([np.ones_like(grid), np.zeros_like(grid)])
    noise = lambda n: rng.normal(0, 0.002, (n, 6))
    taus = [_torque(q, u, theta) + noise(len(q))]
    _save(arm / TRAIN, q, u, taus[0])
    for n in sizes:
        qr = lo + (hi - lo) * (0.1 + 0.8 * rng.random((n, 6)))
        ur = (rng.random((n, 6)) < 0.5).astype(float)
        taus.append(_torque(qr, ur, theta) + noise(n))
        _save(arm / random_file(n), qr, ur, taus[-1])
    safe = 1.1 * np.max(np.abs(np.concatenate(taus)), 0)   # clamps that hold the data, as on a real arm
    (arm / "real").mkdir(parents=True, exist_ok=True)
    side, sn = name.split("_")
    (arm / "real/dataCollection_config_customized.json").write_text(json.dumps(
        {"joint_pos_upper_limit": UPPER, "joint_pos_lower_limit": LOWER, "coupling_index_list": [2, 3],
         "coupling_upper_limit": 45, "coupling_lower_limit": -50, "ARM_NAME": side, "SN": sn}))
    if json_ptm:
        g, pos, neg = theta
        (arm / f"real/gc-{side}-{sn}.json").write_text(json.dumps({"GC_controller": {
            "gc_dynamic_params_pos": [*g, *pos.ravel()], "gc_dynamic_params_neg": [*g, *neg.ravel()],
            "safe_upper_torque_limit": [*safe, 0.0], "safe_lower_torque_limit": [*-safe, 0.0]}}))
    return arm
