"""A trained model as one ``.npz`` file and a plain-numpy predictor for a 500 Hz control loop.

File format, every entry a plain numeric or unicode array, read with
``np.load(allow_pickle=False)``. Version 1 (:func:`export_model`): ONE trained member:

| array | shape | what |
|---|---|---|
| ``format_version`` | () int | 1 |
| ``n_layers`` | () int | layers L of each of the two nets |
| ``pos_W{i}``, ``pos_b{i}``, ``neg_W{i}``, ``neg_b{i}`` | (m, k), (k,) | layer i = 0..L-1 of the positive / negative net (eq. 15, 19) |
| ``mu_in``, ``sigma_in`` | (E,) | input normalisation of the encoded q (eq. 11-12) |
| ``mu_out``, ``sigma_out`` | (n,) | output normalisation (eq. 13-14) |
| ``revolute`` | (n,) bool | encoding mask: sin/cos (True) or pass-through (eq. 9-10) |
| ``limits_lower``, ``limits_upper`` | (n,) | joint limits, rad |
| ``coupling`` | (2,) int | zero-based joints of the coupling limit, (-1, -1) for none |
| ``coupling_limits`` | (2,) | lower, upper bound of q[i] + q[j], rad (+-inf for none) |
| ``gc_dq_db``, ``gc_dq_sat``, ``gc_alpha``, ``gc_tau_lower``, ``gc_tau_upper`` | (n,) | :class:`~pkd_jax.deploy.controller.GCSettings` |
| ``gc_period`` | () | control period the dq thresholds are per, s |
| ``meta_json`` | () str | free-form JSON (arm, method, training settings, ...) |

Version 2 (:func:`export_ensemble`): a seed ensemble of K members, optionally on top of a PTM
(the residual student of docs/beyond.md, tau+- = PTM+-(q) + mean_k net_k+-(q)). The same
arrays, with a leading member axis on the nets (``pos_W{i}`` (K, m, k), ``pos_b{i}`` (K, k),
...) and on the normalisation (``mu_in`` (K, E), ..., ``sigma_out`` (K, n)), plus

| array | shape | what |
|---|---|---|
| ``members`` | () int | K |
| ``ptm_basis`` | () str | potential basis of the PTM base (``"mtm"``: :func:`pkd_jax.teacher.mlse4pol.psi_mtm`), optional |
| ``ptm_theta_g``, ``ptm_theta_pos``, ``ptm_theta_neg`` | (10,), (n, d+1), (n, d+1) | :class:`~pkd_jax.teacher.mlse4pol.PTMParams` of the base, with ``ptm_basis`` |
| ``teacher_basis``, ``teacher_theta_g``, ``teacher_theta_pos``, ``teacher_theta_neg`` | as ``ptm_*`` | optional: the gap teacher, the PTM the spread's student–teacher gap is measured to (not added to the prediction) |
| ``band_scale``, ``band_level`` | (n,), () | optional, both or none: the per-joint scale c_j of the calibrated band tau -+ c_j s and the coverage it was calibrated for (:func:`pkd_jax.experiment.uncertainty.calibrate` on the selection split); needs a spread (K >= 2 or a gap teacher) |

The spread of such a file (:meth:`NumpyModel.predict_with_spread`) is that of
:func:`pkd_jax.experiment.uncertainty.ensemble_spread`: s = sqrt(var_k + w (mean - teacher)^2),
the unbiased variance of the K members' predictions plus the weighted squared gap to the gap
teacher (omitted without one), w = :data:`~pkd_jax.experiment.uncertainty.GAP_WEIGHT`. The
optional arrays leave the format version as it is: a file without them is read as before,
and a reader that does not know them still predicts the same torque.

Version 3 (:func:`export_model` / :func:`export_ensemble` given a
:class:`~pkd_jax.core.potential.PotentialNet`): the potential nets of :mod:`pkd_jax.core.potential`,
tau+- = dV/dq (+ f) +- d. Every array of version 1 except ``n_layers`` and the dual nets, plus

| array | shape | what |
|---|---|---|
| ``format_version`` | () int | 3 |
| ``arch`` | () str | ``"potential"`` or ``"potential+free"`` (:data:`pkd_jax.core.model.ARCHITECTURES`) |
| ``n_layers_pot``, ``n_layers_dir``, ``n_layers_free`` | () int | layers of V, d and f; ``n_layers_free`` is 0 for ``"potential"``, >= 1 for ``"potential+free"`` |
| ``pot_W{i}``, ``pot_b{i}`` | (m, k), (k,) | layer i of MLP_V: E -> ... -> 1, softplus hidden layers; V = mean(sigma_out) MLP_V(x_n) |
| ``dir_W{i}``, ``dir_b{i}`` | (m, k), (k,) | layer i of the direction MLP d: E -> ... -> n, ReLU hidden layers (eq. 15); normalised output space |
| ``free_W{i}``, ``free_b{i}`` | (m, k), (k,) | layer i of the free MLP f (``"potential+free"`` only), as d |
| ``members`` | () int | optional: K members; with it every net and normalisation array has a leading member axis and the optional PTM base (``ptm_*``) may follow, exactly as in version 2; without it ONE member, as in version 1 |

x_n = (Phi(q) - mu_in) / sigma_in (eq. 9-12); in N*m tau+- = dV/dq + sigma_out (f_n +- d_n), the
inverse output normalisation (eq. 14) of :func:`pkd_jax.core.potential.potential_both`.

:class:`NumpyModel` folds the normalisation into the first and last layers and, for dual nets,
runs both nets as one block-diagonal net (K of them as one batched product), in float64, one
sample at a time (no JAX at run time); for potential nets it evaluates V, d and f (K members
as batched products) and dV/dq by exact backpropagation through the softplus MLP (d softplus
= sigmoid), the folded input normalisation and the sin / cos encoding. The PTM base's gravity
term g dpsi/dq theta_g is the exact complex-step derivative of psi in numpy. The reader
(:func:`load_model`, :class:`NumpyModel`) lives in :mod:`pkd_jax.deploy.numpy_model`; this module
writes the files and re-exports the reader.
"""
from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pkd_jax.core.gravity import as_dual
from pkd_jax.core.nets import DualNet
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.potential import PotentialNet
from pkd_jax.core.types import GravityNet, JointLimits
from pkd_jax.deploy.numpy_model import FORMAT_VERSION, ModelFileError, NumpyModel, _numpy_bases, load_model, validate_arrays
from pkd_jax.deploy.settings import GCSettings, check_settings
from pkd_jax.experiment.store import atomic_write_bytes

__all__ = ["FORMAT_VERSION", "ModelFileError", "NumpyModel", "export_ensemble", "export_model", "load_model"]

def _jsonable(o):
    """numpy / JAX scalars and arrays in ``meta`` as plain lists and numbers."""
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"export_model: meta value of type {type(o).__name__} is not JSON-serialisable")


def _host(x) -> np.ndarray:
    return np.asarray(x)


def _nets(params: DualNet | PotentialNet, who: str) -> tuple[dict, dict]:
    """({array prefix: MLP}, {layer-count array: count}) of a net: "pos" / "neg" with
    ``n_layers`` (formats 1, 2), or "pot" / "dir" / "free" with ``n_layers_pot``, ... (format 3)."""
    if isinstance(params, PotentialNet):
        nets = {"pot": params.potential, "dir": params.direction, "free": params.free}
        if len(params.potential) < 1 or len(params.direction) < 1:
            raise ValueError(f"{who}: the potential and direction nets have {len(params.potential)} and "
                             f"{len(params.direction)} layers")
        return nets, {f"n_layers_{t}": np.asarray(len(net), np.int64) for t, net in nets.items()}
    if len(params.pos) != len(params.neg) or len(params.pos) < 1:
        raise ValueError(f"{who}: the two nets have {len(params.pos)} and {len(params.neg)} layers")
    return {"pos": params.pos, "neg": params.neg}, {"n_layers": np.asarray(len(params.pos), np.int64)}


def _arch_arrays(params: DualNet | PotentialNet) -> dict:
    """``arch`` of a format-3 file (potential nets); nothing for a dual net."""
    return {"arch": np.asarray(params.architecture)} if isinstance(params, PotentialNet) else {}


def export_model(path: str | Path, params: DualNet | PotentialNet, stats: Stats, revolute: Sequence[bool],
                 limits: JointLimits, settings: GCSettings, meta: dict | None = None,
                 period: float = 0.002) -> Path:
    """Write ONE trained member (unbatched ``params`` / ``stats``) to ``path`` (.npz): format 1
    for a :class:`~pkd_jax.core.nets.DualNet`, format 3 (no ``members``) for a
    :class:`~pkd_jax.core.potential.PotentialNet`.

    ``settings`` are the controller settings (per-tick dq thresholds for ``period`` s);
    ``meta`` is any JSON-serialisable dict (stored as text). The file is written atomically
    (temporary file + rename). Returns the path written. Raises ValueError for batched or
    inconsistent inputs.
    """
    path = _npz_path(path)
    rev = np.asarray(revolute, bool).reshape(-1)
    params = as_dual(params, rev) if isinstance(params, GravityNet) else params   # the same function, exactly
    nets, counts = _nets(params, "export_model")
    arrays: dict[str, np.ndarray] = _arch_arrays(params)
    for tag, net in nets.items():
        for i, (w, b) in enumerate(net):
            w, b = _host(w), _host(b)
            if w.ndim != 2 or b.ndim != 1:
                raise ValueError(f"export_model: {tag} layer {i} has W {w.shape}, b {b.shape}; pass ONE "
                                 f"trained member (index a vmapped TrainResult first)")
            arrays[f"{tag}_W{i}"] = w
            arrays[f"{tag}_b{i}"] = b
    st = {k: _host(v) for k, v in stats._asdict().items()}
    for k, v in st.items():
        if v.ndim != 1:
            raise ValueError(f"export_model: stats.{k} has shape {v.shape}; pass ONE trained member")
    arrays.update(st)
    version = 3 if isinstance(params, PotentialNet) else 1
    arrays.update(_common_arrays(rev, limits, settings, meta, period, counts, version=version))
    return _write(path, arrays)


def _npz_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
    return path


def _common_arrays(rev: np.ndarray, limits: JointLimits, settings: GCSettings, meta: dict | None, period: float,
                   counts: dict, version: int) -> dict:
    """The arrays every format has (``counts``: the layer counts of :func:`_nets`)."""
    s = check_settings(settings, rev.size)
    lo, hi = np.asarray(limits.lower, np.float64), np.asarray(limits.upper, np.float64)
    cpl = (-1, -1) if limits.coupling is None else tuple(int(c) for c in limits.coupling)
    return dict(
        format_version=np.asarray(version, np.int64),
        **counts,
        revolute=rev,
        limits_lower=lo, limits_upper=hi,
        coupling=np.asarray(cpl, np.int64),
        coupling_limits=np.asarray([limits.coupling_lower, limits.coupling_upper], np.float64),
        gc_dq_db=s.dq_db, gc_dq_sat=s.dq_sat, gc_alpha=s.alpha,
        gc_tau_lower=s.tau_lower, gc_tau_upper=s.tau_upper,
        gc_period=np.asarray(float(period), np.float64),
        meta_json=np.asarray(json.dumps(meta or {}, sort_keys=True, default=_jsonable)),
    )


def _write(path: Path, arrays: dict) -> Path:
    """Validate (never write a file that load_model would refuse), then write atomically."""
    validate_arrays(arrays, str(path))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def export_ensemble(path: str | Path, params: DualNet | PotentialNet, stats: Stats, revolute: Sequence[bool],
                    limits: JointLimits, settings: GCSettings, meta: dict | None = None, period: float = 0.002,
                    base=None, basis: str = "mtm", teacher=None, band_scale=None,
                    band_level: float | None = None) -> Path:
    """Write K trained members (``params`` / ``stats`` with a leading member axis, e.g. a
    vmapped ``TrainResult`` indexed by the chosen runs) as ONE predictor: the mean of the
    members' tau+-, plus the PTM ``base`` (a :class:`~pkd_jax.teacher.mlse4pol.PTMParams` of potential
    basis ``basis``) for a residual student. Format version 2 for dual nets, 3 (with
    ``members``) for potential nets; atomic.

    ``teacher`` (a PTMParams of basis ``basis``) is the gap teacher of the file's spread
    (:meth:`NumpyModel.predict_with_spread`: the teacher the spread was calibrated with, e.g. the
    study's PTM; a residual student's base if that is its teacher); ``band_scale`` (n,) and
    ``band_level`` the calibrated band (:func:`pkd_jax.experiment.uncertainty.calibrate` of the
    same spread, members and teacher), both or none. Raises ValueError for unbatched or
    inconsistent inputs."""
    path = _npz_path(path)
    rev = np.asarray(revolute, bool).reshape(-1)
    params = as_dual(params, rev) if isinstance(params, GravityNet) else params   # the same function, exactly
    nets, counts = _nets(params, "export_ensemble")
    w0 = next(iter(nets.values()))[0][0]
    k = int(np.shape(w0)[0]) if np.ndim(w0) == 3 else None
    if k is None:
        raise ValueError(f"export_ensemble: params need a leading member axis (K, m, k), got W0 of shape "
                         f"{np.shape(w0)}")
    arrays: dict[str, np.ndarray] = {"members": np.asarray(k, np.int64), **_arch_arrays(params)}
    for tag, net in nets.items():
        for i, (w, b) in enumerate(net):
            arrays[f"{tag}_W{i}"], arrays[f"{tag}_b{i}"] = _host(w), _host(b)
    arrays.update({kk: _host(v) for kk, v in stats._asdict().items()})
    for prefix, ptm in (("ptm", base), ("teacher", teacher)):
        if ptm is None:
            continue
        if basis not in _numpy_bases():
            raise ValueError(f"export_ensemble: basis {basis!r} has no numpy implementation "
                             f"(known: {sorted(_numpy_bases())})")
        arrays.update({f"{prefix}_basis": np.asarray(basis), f"{prefix}_theta_g": _host(ptm.theta_g),
                       f"{prefix}_theta_pos": _host(ptm.theta_pos), f"{prefix}_theta_neg": _host(ptm.theta_neg)})
    if (band_scale is None) != (band_level is None):
        raise ValueError("export_ensemble: band_scale and band_level go together (the scale and the coverage it "
                         "was calibrated for)")
    if band_scale is not None:
        arrays.update(band_scale=np.asarray(band_scale, np.float64), band_level=np.asarray(float(band_level)))
    version = 3 if isinstance(params, PotentialNet) else 2
    arrays.update(_common_arrays(rev, limits, settings, meta, period, counts, version=version))
    return _write(path, arrays)
