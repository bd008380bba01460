"""Loader for real dVRK MTM measurements in the DFNN4GCC folder layout.

An arm folder ``<ARM>_<SN>/real/`` holds ``.mat`` files with ``input_mat`` (N, 18: sin q1..q6,
cos q1..q6, u1..u6) and ``output_mat`` (N, 6: holding torques, N*m); see the data README.
Angles are recovered with atan2 and unwrapped into each joint's range (eq. 9-10 inverted).
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import scipy.io as sio

from pkd_jax.core.encoding import decode
from pkd_jax.core.files import read_json
from pkd_jax.core.samples import concat
from pkd_jax.core.sampling import check_within, make_limits
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.recordings.dvrk_tool.tool_json import choose_tool_json

DOF = 6
REVOLUTE = (True,) * DOF

# split name -> candidate files below real/ (current layout first, then the older MTMR_28002 one)
_SPLIT_FILES = {
    "uniform/N4": [["uniform/N4/D6_SinCosInput/dual/data/D6_SinCosInput.mat"],
                   ["uniform/N4/D6_SinCosInput/dual/data/D6N4_pos_sincosinput.mat",
                    "uniform/N4/D6_SinCosInput/dual/data/D6N4_neg_sincosinput.mat"]],
}
_RANDOM = "random/N{n}/D6_SinCosInput/data/{f}"

# Joint-4 ranges of the two MTM sides (data README); used when an arm folder has no
# dataCollection_config_customized.json, together with limits read off the data.
_J4_RANGE_DEG = {"MTML": (-190.0, 80.0), "MTMR": (-80.0, 190.0)}
_J5_LOWER_DEG = -90.0   # joint 5 travels about -85..175 deg on both sides: unwrapping from -180
                        # put MTMR_28002's rows at 175 deg to -185 (found by pkd_jax.recordings.quality's direction check)
_UNWRAP_MARGIN = np.radians(5.0)


class ArmData(NamedTuple):
    name: str                  # e.g. "MTML_34863"
    splits: dict               # split name ("uniform/N4", "random/N40", ...) -> Samples
    limits: JointLimits        # radians
    limits_source: str         # "dataCollection_config_customized.json" or "inferred from data"
    gc_json: Path | None       # the dVRK gc-<ARM>-<SN>.json (the PTM), if present
    gc_controller: dict | None  # its GC_controller section (controller settings), if present
    # split name -> ((file path, rows), ...): the files that make each split, in row order
    split_files: dict | None = None


DEFAULT_DATA_DIR = "../shared/data/dfnn4gcc"
"""The folder of ``<ARM>_<SN>`` arm folders a study reads when none is given: the shared data
beside a checkout, relative to the working directory (the README's commands run from the
checkout's root); every study's default names this one."""


def read_mat(path: Path, lower: np.ndarray) -> Samples:
    """One DFNN4GCC ``.mat`` -> Samples (q unwrapped with ``lower`` limits, radians)."""
    try:
        d = sio.loadmat(str(path))
    except FileNotFoundError:
        raise FileNotFoundError(f"data file not found: {path}") from None
    except Exception as e:  # scipy raises several types for a broken file
        raise ValueError(f"{path}: cannot be read as a .mat file ({e})") from None
    for k in ("input_mat", "output_mat"):
        if k not in d:
            raise ValueError(f"{path}: missing matrix '{k}'")
    x, y = np.asarray(d["input_mat"], np.float64), np.asarray(d["output_mat"], np.float64)
    if x.ndim != 2 or x.shape[1] != 3 * DOF:
        raise ValueError(f"{path}: 'input_mat' must have {3 * DOF} columns (sin, cos, u of {DOF} joints), has shape {x.shape}")
    if y.ndim != 2 or y.shape[1] != DOF:
        raise ValueError(f"{path}: 'output_mat' must have {DOF} columns, has shape {y.shape}")
    if len(x) != len(y):
        raise ValueError(f"{path}: 'input_mat' has {len(x)} rows, 'output_mat' {len(y)}")
    bad = ~(np.all(np.isfinite(x), 1) & np.all(np.isfinite(y), 1))
    if bad.any():
        raise ValueError(f"{path}: {int(bad.sum())} rows contain NaN or inf (first: row {int(np.argmax(bad))})")
    u = x[:, 2 * DOF:]
    if np.any((u != 0) & (u != 1)):
        raise ValueError(f"{path}: direction columns 13-18 of 'input_mat' must be 0 or 1")
    norm = x[:, :DOF] ** 2 + x[:, DOF:2 * DOF] ** 2
    if np.any(np.abs(norm - 1) > 1e-3):
        r = int(np.argmax(np.abs(norm - 1).max(1)))
        raise ValueError(f"{path}: row {r} has sin^2 + cos^2 != 1; columns are not (sin, cos, u)")
    q = decode(x[:, :2 * DOF], REVOLUTE, lower, _UNWRAP_MARGIN)
    f = lambda a: jnp.asarray(a, jnp.float32)
    return Samples(f(q), f(u), f(y), jnp.ones((len(q),), jnp.float32))


def _split_files(real: Path) -> dict:
    found = {}
    for name, options in _SPLIT_FILES.items():
        for files in options:
            if all((real / f).exists() for f in files):
                found[name] = [real / f for f in files]
                break
    rnd = real / "random"
    if rnd.is_dir():
        for d in sorted(rnd.iterdir()):
            data = d / "D6_SinCosInput" / "data"
            mats = sorted(data.glob("*.mat")) if data.is_dir() else []
            if mats:
                found[f"random/{d.name}"] = mats[:1]
    return found


def _arm_side(name: str) -> str:
    side = name.split("_")[0].upper()
    return side if side in _J4_RANGE_DEG else "MTML"


CONFIG_NAME = "dataCollection_config_customized.json"
"""The dVRK data-collection config of an arm folder: joint limits (degrees) and the joint 2 + 3
coupling limit used when the recordings were made."""


def read_limits_config(path: str | Path) -> JointLimits:
    """Joint limits (radians) of a dVRK ``dataCollection_config_customized.json``; ValueError
    naming the file and the missing or malformed field."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"limits config not found: {path}")
    cfg = read_json(path)
    if not isinstance(cfg, dict):
        raise ValueError(f"{path}: expected a JSON object")
    for k in ("joint_pos_lower_limit", "joint_pos_upper_limit"):
        if k not in cfg:
            raise ValueError(f"{path}: missing field '{k}'")
    coupling = None
    if "coupling_index_list" in cfg:
        try:
            ci = [int(c) - 1 for c in cfg["coupling_index_list"]]   # 1-based joint numbers
        except (TypeError, ValueError):
            raise ValueError(f"{path}: 'coupling_index_list' must be two joint numbers") from None
        for k in ("coupling_lower_limit", "coupling_upper_limit"):
            if k not in cfg:
                raise ValueError(f"{path}: 'coupling_index_list' given but field '{k}' is missing")
        if len(ci) != 2:
            raise ValueError(f"{path}: 'coupling_index_list' must be two joint numbers, got {cfg['coupling_index_list']}")
        coupling = (ci[0], ci[1])
    try:
        return make_limits(cfg["joint_pos_lower_limit"], cfg["joint_pos_upper_limit"], coupling,
                           cfg.get("coupling_lower_limit", -np.inf), cfg.get("coupling_upper_limit", np.inf))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: malformed limits ({e})") from None


def load_arm_dir(arm_dir: str | Path, require: tuple[str, ...] = ("uniform/N4",)) -> ArmData:
    """Load every split of one ``<ARM>_<SN>`` folder (the one that holds ``real/``).

    Returns q (unwrapped, radians), u, tau per split, the joint limits (from
    ``dataCollection_config_customized.json``, or read off the data where that file is
    missing, with a warning), the dVRK json (the PTM and controller settings) if present, and
    which files (and how many rows of each, in order) make each split (``split_files``).
    ``require`` names splits that must exist (FileNotFoundError naming the path otherwise).
    """
    arm_dir = Path(arm_dir)
    real = arm_dir / "real"
    if not real.is_dir():
        raise FileNotFoundError(f"{arm_dir}: no 'real/' folder; pass the <ARM>_<SN> folder of the DFNN4GCC layout")
    name = arm_dir.name
    files = _split_files(real)
    for r in require:
        if r not in files:
            if r in _SPLIT_FILES:
                want = " or ".join(" + ".join(str(real / f) for f in o) for o in _SPLIT_FILES[r])
            else:
                want = str(real / r / "D6_SinCosInput" / "data" / "*.mat")
            raise FileNotFoundError(f"{name}: split '{r}' is missing (looked for {want})")

    cfg_path = real / CONFIG_NAME
    if cfg_path.exists():
        limits, source = read_limits_config(cfg_path), cfg_path.name
    else:
        limits, source = None, "inferred from data"

    lower_unwrap = limits.lower if limits is not None else np.radians(
        [-180.0, -180.0, -180.0, _J4_RANGE_DEG[_arm_side(name)][0], _J5_LOWER_DEG, -180.0])
    parts = {k: [read_mat(f, lower_unwrap) for f in fs] for k, fs in files.items()}
    splits = {k: concat(*ps) for k, ps in parts.items()}
    split_files = {k: tuple((str(f), int(p.q.shape[0])) for f, p in zip(files[k], parts[k])) for k in files}

    if limits is None:
        allq = np.concatenate([np.asarray(s.q) for s in splits.values()])
        s23 = allq[:, 1] + allq[:, 2]
        pad = 1.0
        limits = make_limits(np.degrees(allq.min(0)) - pad, np.degrees(allq.max(0)) + pad, (1, 2),
                             np.degrees(s23.min()) - pad, np.degrees(s23.max()) + pad)
        warnings.warn(f"{name}: no {cfg_path.name}; joint limits read off the data "
                      f"(min/max of all splits +- {pad} deg)", stacklevel=2)
    else:
        # Recordings sit on the limits up to the controller's tracking error: allow 3 deg.
        for k, s in splits.items():
            check_within(np.asarray(s.q), limits, f"{name} split '{k}'", tol=np.radians(3.0))

    arm_name, sep, sn = name.rpartition("_")
    if sep and arm_name and sn:   # the dVRK tool's json of this arm, chosen by name and verdict
        gc_json, note = choose_tool_json(real, arm_name, sn)
        if note is not None and (gc_json is not None or any(real.glob("gc-*.json"))):   # a choice, or another arm's
            warnings.warn(f"{name}: {note}", stacklevel=2)
    else:
        gc_json = next(iter(sorted(real.glob("gc-*.json"))), None)
    gc_controller = None
    if gc_json is not None:
        gc = read_json(gc_json)
        gc_controller = gc.get("GC_controller") if isinstance(gc, dict) else None
    return ArmData(name, splits, limits, source, gc_json, gc_controller, split_files)


def load_drift_points(arm_dir: str | Path, limits: JointLimits | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Drift-test configurations ``(ready_q, q)``, each (M, 6) radians, from ``testing_points.mat``."""
    p = Path(arm_dir) / "real" / "dirftTest" / "N4" / "D6_SinCosInput" / "dual" / "testing_points.mat"
    if not p.exists():
        raise FileNotFoundError(f"drift-test points not found: {p}")
    d = sio.loadmat(str(p))
    out = []
    for k in ("ready_q_mat", "q_mat"):
        if k not in d:
            raise ValueError(f"{p}: missing matrix '{k}'")
        a = np.asarray(d[k], np.float64)
        if a.ndim != 2 or a.shape[1] < DOF:
            raise ValueError(f"{p}: '{k}' must have at least {DOF} columns, has shape {a.shape}")
        out.append(a[:, :DOF])
    return out[0], out[1]
