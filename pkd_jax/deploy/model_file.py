"""The deployable model file (:mod:`pkd_jax.deploy.export` writes it, :mod:`pkd_jax.deploy.numpy_model` runs
it): reading and checking the arrays of a ``.npz`` model file of format 1 or 2 (dual nets) or 3
(potential nets), as documented in :mod:`pkd_jax.deploy.export`, with the optional arrays of a
file with a member axis: the PTM base, the teacher of the spread's gap and the calibrated band.
Plain numpy."""
from __future__ import annotations

import json

import numpy as np

from pkd_jax.core.types import encoded_dim
from pkd_jax.deploy.settings import GCSettings, check_settings
from pkd_jax.teacher.mtm_basis import N_GRAVITY, psi_mtm

FORMAT_VERSION = 3
"""The newest format this code writes and reads (it reads 1, 2 and 3)."""
POTENTIAL_ARCHS = ("potential", "potential+free")
"""The ``arch`` values of a format-3 file (:data:`pkd_jax.core.model.ARCHITECTURES` names)."""


def _numpy_bases() -> dict:
    """{name: (psi(q, xp), number of gravity parameters, joints)} of the bases NumpyModel runs."""
    return {"mtm": (psi_mtm, N_GRAVITY, 6)}
_FIXED = ("format_version", "n_layers", "mu_in", "sigma_in", "mu_out", "sigma_out", "revolute",
          "limits_lower", "limits_upper", "coupling", "coupling_limits", "gc_dq_db", "gc_dq_sat",
          "gc_alpha", "gc_tau_lower", "gc_tau_upper", "gc_period", "meta_json")
_FIXED_V3 = ("format_version", "arch", "n_layers_pot", "n_layers_dir", "n_layers_free") + _FIXED[2:]


class ModelFileError(ValueError):
    """A model file that cannot be used (other format version, missing or malformed arrays)."""


def _need(arrays, name: str, where: str) -> np.ndarray:
    if name not in arrays:
        raise ModelFileError(f"{where}: missing array '{name}'")
    return np.asarray(arrays[name])


PTM_GROUPS = {"ptm": "PTM base", "teacher": "gap teacher"}
"""The PTM array groups of a file with a member axis, ``{prefix}_basis``, ``{prefix}_theta_g``,
``{prefix}_theta_pos``, ``{prefix}_theta_neg``: the base added to the nets' output (a residual
student) and the teacher the spread's student-teacher gap is measured to; each optional."""
BAND_ARRAYS = ("band_scale", "band_level")
"""The calibrated band of a file with a member axis (optional, both or none)."""


def _validate_ptm(arrays, where: str, n: int, prefix: str = "ptm") -> dict | None:
    """One optional PTM array group (:data:`PTM_GROUPS`) of a file with a member axis (format 2
    or 3): all four arrays or none."""
    what = PTM_GROUPS[prefix]
    names = tuple(f"{prefix}_{x}" for x in ("basis", "theta_g", "theta_pos", "theta_neg"))
    have = [x for x in names if x in arrays]
    if not have:
        return None
    if len(have) != len(names):
        raise ModelFileError(f"{where}: {what} incomplete: has {have}, missing "
                             f"{[x for x in names if x not in arrays]}")
    nb, ng, npos, nneg = names
    basis = np.asarray(arrays[nb])
    if basis.shape != () or basis.dtype.kind != "U":
        raise ModelFileError(f"{where}: '{nb}' must be a string scalar")
    bases = _numpy_bases()
    if str(basis) not in bases:
        raise ModelFileError(f"{where}: '{nb}' {str(basis)!r} has no numpy implementation (known: {sorted(bases)})")
    psi, n_g, n_b = bases[str(basis)]
    if n != n_b:
        raise ModelFileError(f"{where}: '{nb}' {str(basis)!r} is for {n_b} joints, the model has {n}")
    tg = np.asarray(arrays[ng], np.float64)
    tp = np.asarray(arrays[npos], np.float64)
    tn = np.asarray(arrays[nneg], np.float64)
    if tg.shape != (n_g,):
        raise ModelFileError(f"{where}: '{ng}' must have shape ({n_g},), got {tg.shape}")
    if tp.ndim != 2 or tp.shape[0] != n or tp.shape[1] < 1 or tn.shape != tp.shape:
        raise ModelFileError(f"{where}: '{npos}' {tp.shape} / '{nneg}' {tn.shape} must both be "
                             f"({n}, degree + 1)")
    for name, a in ((ng, tg), (npos, tp), (nneg, tn)):
        if not np.all(np.isfinite(a)):
            raise ModelFileError(f"{where}: '{name}' contains NaN or inf")
    return {"basis": str(basis), "psi": psi, "theta_g": tg, "theta_pos": tp, "theta_neg": tn}


def _validate_band(arrays, where: str, n: int, k: int, teacher: dict | None) -> tuple[np.ndarray | None, float | None]:
    """(scale (n,), level) of the optional calibrated band, or (None, None): ``band_scale`` per
    joint finite and >= 0, ``band_level`` in (0, 1), both or none, and only where the file has a
    spread (K >= 2 members or a gap teacher)."""
    have = [x for x in BAND_ARRAYS if x in arrays]
    if not have:
        return None, None
    if len(have) != len(BAND_ARRAYS):
        raise ModelFileError(f"{where}: calibrated band incomplete: has {have}, missing "
                             f"{[x for x in BAND_ARRAYS if x not in arrays]}")
    scale = np.asarray(arrays["band_scale"])
    if scale.dtype.kind not in "fi" or scale.shape != (n,):
        raise ModelFileError(f"{where}: 'band_scale' must be {n} numbers (one per joint), got {scale.dtype} {scale.shape}")
    scale = scale.astype(np.float64)
    if not np.all(np.isfinite(scale)) or np.any(scale < 0):
        raise ModelFileError(f"{where}: 'band_scale' must be finite and >= 0, got {scale.tolist()}")
    level = np.asarray(arrays["band_level"])
    if level.shape != () or level.dtype.kind != "f" or not 0.0 < float(level) < 1.0:
        raise ModelFileError(f"{where}: 'band_level' must be a scalar in (0, 1), got {level!r}")
    if k < 2 and teacher is None:
        raise ModelFileError(f"{where}: 'band_scale' needs a spread, and one member without a gap teacher "
                             f"('teacher_*') has none")
    return scale, float(level)


def _validate_layers(arrays, where: str, tag: str, count: str, n_layers: int, e: int, out: int, out_what: str,
                     k: int, lead: tuple) -> list:
    """Layers ``{tag}_W{i}``, ``{tag}_b{i}`` (i < n_layers, named by the count array ``count``)
    of one MLP E -> ... -> ``out``, a leading member axis ``lead`` (() or (K,)); returned as
    float64 (K, m, k), (K, k)."""
    member_axis = f"{k} members x " if lead else ""
    layers, width = [], e
    for i in range(n_layers):
        w = _need(arrays, f"{tag}_W{i}", where).astype(np.float64)
        b = _need(arrays, f"{tag}_b{i}", where).astype(np.float64)
        if (w.ndim != 2 + len(lead) or w.shape[:len(lead)] != lead or w.shape[len(lead)] != width
                or b.shape != lead + (w.shape[-1],)):
            raise ModelFileError(f"{where}: '{tag}_W{i}' {w.shape} / '{tag}_b{i}' {b.shape} do not follow "
                                 f"a layer of {member_axis}width {width}")
        layers.append((w.reshape((k,) + w.shape[-2:]), b.reshape(k, -1)))
        width = w.shape[-1]
    if n_layers and width != out:
        raise ModelFileError(f"{where}: the {tag} net outputs {width} values, {out_what}")
    extra = f"{tag}_W{n_layers}"
    if extra in arrays:
        raise ModelFileError(f"{where}: '{extra}' present but '{count}' is {n_layers}")
    return layers


def _validate_nets(arrays, where: str, n_layers: int, e: int, n: int, k: int, lead: tuple) -> dict:
    """The two nets' layers (a leading member axis of K) of a format 1 or 2 file."""
    return {tag: _validate_layers(arrays, where, tag, "n_layers", n_layers, e, n, f"'revolute' has {n} joints", k, lead)
            for tag in ("pos", "neg")}


def _int_scalar(arrays, name: str, where: str, least: int) -> int:
    """An integer scalar array ``name`` >= ``least``."""
    a = _need(arrays, name, where)
    if a.shape != () or not np.issubdtype(a.dtype, np.integer) or int(a) < least:
        raise ModelFileError(f"{where}: '{name}' must be an integer scalar >= {least}, got {a!r}")
    return int(a)


def _validate_potential_nets(arrays, where: str, e: int, n: int, k: int, lead: tuple) -> tuple[str, dict]:
    """(arch, {"pot", "dir", "free": layers}) of a format-3 file: V (E -> ... -> 1), d and f
    (E -> ... -> n); f has no layers for "potential". Every layer finite."""
    arch = _need(arrays, "arch", where)
    if arch.shape != () or arch.dtype.kind != "U" or str(arch) not in POTENTIAL_ARCHS:
        raise ModelFileError(f"{where}: 'arch' must be one of {list(POTENTIAL_ARCHS)}, got {arch!r}")
    arch = str(arch)
    for name in ("n_layers", "pos_W0", "neg_W0"):
        if name in arrays:
            raise ModelFileError(f"{where}: '{name}' is a dual-net array (formats 1, 2), the file says version 3")
    counts = {t: _int_scalar(arrays, f"n_layers_{t}", where, 1) for t in ("pot", "dir")}
    counts["free"] = _int_scalar(arrays, "n_layers_free", where, 0)
    if (counts["free"] > 0) != (arch == "potential+free"):
        raise ModelFileError(f"{where}: 'n_layers_free' is {counts['free']} for 'arch' {arch!r} "
                             f"(0 for 'potential', >= 1 for 'potential+free')")
    outs = {"pot": (1, "V is a scalar: 1"), "dir": (n, f"'revolute' has {n} joints"),
            "free": (n, f"'revolute' has {n} joints")}
    nets = {t: _validate_layers(arrays, where, t, f"n_layers_{t}", counts[t], e, *outs[t], k, lead) for t in outs}
    for tag, layers in nets.items():
        for i, (w, b) in enumerate(layers):
            for name, a in ((f"{tag}_W{i}", w), (f"{tag}_b{i}", b)):
                if not np.all(np.isfinite(a)):
                    raise ModelFileError(f"{where}: '{name}' contains NaN or inf")
    return arch, nets


def _members(arrays, where: str, version: int) -> tuple[int, tuple, bool]:
    """(K, leading member axis () or (K,), batched) of a file: format 1 holds one member
    without a member axis (and no format-2 arrays), format 2 K ``members``; format 3 either,
    by whether ``members`` is present (a PTM base needs it, as in format 2)."""
    if version == 1 or (version == 3 and "members" not in arrays):
        optional = [f"{p}_{x}" for p in PTM_GROUPS for x in ("basis", "theta_g", "theta_pos", "theta_neg")]
        for name in ("members", *optional, *BAND_ARRAYS):
            if name in arrays:
                raise ModelFileError(f"{where}: '{name}' is a format-2 array, the file says version 1" if version == 1
                                     else f"{where}: '{name}' needs 'members' (a member axis, as format 2 has)")
        return 1, (), False
    mem = _need(arrays, "members", where)
    if mem.shape != () or not np.issubdtype(mem.dtype, np.integer) or int(mem) < 1:
        raise ModelFileError(f"{where}: 'members' must be a positive integer scalar, got {mem!r}")
    return int(mem), (int(mem),), True


def validate_arrays(arrays, where: str) -> dict:
    """Check a dict-like of arrays against format 1, 2 or 3; return the parsed fields (nets and
    normalisation with a leading member axis, K = 1 for format 1 and a format-3 single member).

    ``arch`` is "dual" (formats 1, 2) or the format-3 ``arch``; ``nets`` holds {"pos", "neg"}
    or {"pot", "dir", "free"} layers; ``batched``: the file has a member axis; ``ptm`` and
    ``teacher`` the PTM base and the gap teacher (dicts or None), ``band_scale`` / ``band_level``
    the calibrated band (or None)."""
    ver = _need(arrays, "format_version", where)
    if ver.shape != () or not np.issubdtype(ver.dtype, np.integer):
        raise ModelFileError(f"{where}: 'format_version' must be an integer scalar, got {ver!r}")
    version = int(ver)
    if version not in (1, 2, 3):
        raise ModelFileError(f"{where}: format version {version}, this code reads versions 1 and 2 (dual nets) "
                             f"and {FORMAT_VERSION} (potential nets)")
    for name in _FIXED_V3 if version == 3 else _FIXED:
        _need(arrays, name, where)
    if version != 3:
        n_layers = int(_need(arrays, "n_layers", where))
        if n_layers < 1:
            raise ModelFileError(f"{where}: 'n_layers' must be >= 1, got {n_layers}")
    rev = _need(arrays, "revolute", where)
    if rev.dtype != bool or rev.ndim != 1 or rev.size < 1:
        raise ModelFileError(f"{where}: 'revolute' must be a non-empty 1-d bool array, got {rev.dtype} {rev.shape}")
    n, e = rev.size, encoded_dim(rev)
    k, lead, batched = _members(arrays, where, version)
    if version == 3:
        arch, nets = _validate_potential_nets(arrays, where, e, n, k, lead)
    else:
        arch, nets = "dual", _validate_nets(arrays, where, n_layers, e, n, k, lead)
    out = {"nets": nets, "arch": arch, "revolute": rev, "n": n, "members": k, "version": version,
           "batched": batched}
    per_member = {"mu_in", "sigma_in", "mu_out", "sigma_out"}
    for name, size in (("mu_in", e), ("sigma_in", e), ("mu_out", n), ("sigma_out", n),
                       ("limits_lower", n), ("limits_upper", n), ("gc_dq_db", n), ("gc_dq_sat", n),
                       ("gc_alpha", n), ("gc_tau_lower", n), ("gc_tau_upper", n), ("coupling_limits", 2)):
        a = _need(arrays, name, where).astype(np.float64)
        shape = (lead + (size,)) if name in per_member else (size,)
        if a.shape != shape:
            raise ModelFileError(f"{where}: '{name}' must have shape {shape}, got {a.shape}")
        if name != "coupling_limits" and not np.all(np.isfinite(a)):
            raise ModelFileError(f"{where}: '{name}' contains NaN or inf")
        out[name] = a.reshape(k, size) if name in per_member else a
    out["ptm"] = _validate_ptm(arrays, where, n) if batched else None
    out["teacher"] = _validate_ptm(arrays, where, n, "teacher") if batched else None
    out["band_scale"], out["band_level"] = _validate_band(arrays, where, n, k, out["teacher"]) if batched else (None, None)
    for tag in ("pos", "neg") if version != 3 else ():      # format 3: checked per array above
        for i, (w, b) in enumerate(nets[tag]):
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ModelFileError(f"{where}: layer {i} of the {tag} net contains NaN or inf")
    if np.any(out["sigma_in"] <= 0) or np.any(out["sigma_out"] <= 0):
        raise ModelFileError(f"{where}: 'sigma_in' / 'sigma_out' must be > 0")
    cpl = _need(arrays, "coupling", where)
    if cpl.shape != (2,) or not np.issubdtype(cpl.dtype, np.integer):
        raise ModelFileError(f"{where}: 'coupling' must be 2 integers, got {cpl!r}")
    out["coupling"] = None if cpl[0] < 0 else (int(cpl[0]), int(cpl[1]))
    period = _need(arrays, "gc_period", where)
    if period.shape != () or not (float(period) > 0):
        raise ModelFileError(f"{where}: 'gc_period' must be a positive scalar, got {period!r}")
    out["period"] = float(period)
    try:
        out["settings"] = check_settings(GCSettings(out["gc_dq_db"], out["gc_dq_sat"], out["gc_alpha"],
                                                    out["gc_tau_lower"], out["gc_tau_upper"]), n)
    except ValueError as err:
        raise ModelFileError(f"{where}: controller settings: {err}") from None
    mj = _need(arrays, "meta_json", where)
    if mj.shape != () or mj.dtype.kind != "U":
        raise ModelFileError(f"{where}: 'meta_json' must be a string scalar")
    try:
        out["meta"] = json.loads(str(mj))
    except json.JSONDecodeError as err:
        raise ModelFileError(f"{where}: 'meta_json' is not JSON ({err})") from None
    return out


__all__ = ["BAND_ARRAYS", "FORMAT_VERSION", "POTENTIAL_ARCHS", "PTM_GROUPS", "ModelFileError", "validate_arrays"]
