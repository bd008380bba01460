"""The plain-numpy predictor of an exported model (:mod:`pkd_jax.deploy` writes the files):
reading and checking a ``.npz`` model file (formats 1 and 2: dual nets; format 3: potential
nets; documented in :mod:`pkd_jax.deploy`) and :class:`NumpyModel`, which runs it in float64 one
sample at a time for a 500 Hz loop, with no JAX at run time."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pkd_jax.constants import GRAVITY
from pkd_jax.controller import GCSettings, check_settings
from pkd_jax.encoding import encoded_dim
from pkd_jax.nets import DualNet
from pkd_jax.normalisation import Stats
from pkd_jax.potential import PotentialNet
from pkd_jax.types import JointLimits

FORMAT_VERSION = 3
"""The newest format this code writes and reads (it reads 1, 2 and 3)."""
POTENTIAL_ARCHS = ("potential", "potential+free")
"""The ``arch`` values of a format-3 file (:data:`pkd_jax.model.ARCHITECTURES` names)."""
_CSTEP = 1e-20           # complex-step size: exact first derivatives, no cancellation


def _numpy_bases() -> dict:
    """{name: (psi(q, xp), number of gravity parameters, joints)} of the bases NumpyModel runs."""
    from pkd_jax.teacher import N_GRAVITY, psi_mtm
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


def _validate_ptm(arrays, where: str, n: int) -> dict | None:
    """The optional PTM base of a file with a member axis (format 2 or 3): all four arrays or none."""
    names = ("ptm_basis", "ptm_theta_g", "ptm_theta_pos", "ptm_theta_neg")
    have = [x for x in names if x in arrays]
    if not have:
        return None
    if len(have) != len(names):
        raise ModelFileError(f"{where}: PTM base incomplete: has {have}, missing "
                             f"{[x for x in names if x not in arrays]}")
    basis = np.asarray(arrays["ptm_basis"])
    if basis.shape != () or basis.dtype.kind != "U":
        raise ModelFileError(f"{where}: 'ptm_basis' must be a string scalar")
    bases = _numpy_bases()
    if str(basis) not in bases:
        raise ModelFileError(f"{where}: 'ptm_basis' {str(basis)!r} has no numpy implementation (known: {sorted(bases)})")
    psi, n_g, n_b = bases[str(basis)]
    if n != n_b:
        raise ModelFileError(f"{where}: 'ptm_basis' {str(basis)!r} is for {n_b} joints, the model has {n}")
    tg = np.asarray(arrays["ptm_theta_g"], np.float64)
    tp = np.asarray(arrays["ptm_theta_pos"], np.float64)
    tn = np.asarray(arrays["ptm_theta_neg"], np.float64)
    if tg.shape != (n_g,):
        raise ModelFileError(f"{where}: 'ptm_theta_g' must have shape ({n_g},), got {tg.shape}")
    if tp.ndim != 2 or tp.shape[0] != n or tp.shape[1] < 1 or tn.shape != tp.shape:
        raise ModelFileError(f"{where}: 'ptm_theta_pos' {tp.shape} / 'ptm_theta_neg' {tn.shape} must both be "
                             f"({n}, degree + 1)")
    for name, a in (("ptm_theta_g", tg), ("ptm_theta_pos", tp), ("ptm_theta_neg", tn)):
        if not np.all(np.isfinite(a)):
            raise ModelFileError(f"{where}: '{name}' contains NaN or inf")
    return {"basis": str(basis), "psi": psi, "theta_g": tg, "theta_pos": tp, "theta_neg": tn}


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
        for name in ("members", "ptm_basis", "ptm_theta_g", "ptm_theta_pos", "ptm_theta_neg"):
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
    or {"pot", "dir", "free"} layers; ``batched``: the file has a member axis."""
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


def _layer(a: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ W + b per member: a (E,) or (K, m), W (K, m, k), b (K, k) -> (K, k)."""
    return np.matmul(a[..., None, :], w)[..., 0, :] + b


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """d softplus / dz = 1 / (1 + exp(-z)), as 0.5 (1 + tanh(z / 2)): no overflow for any z."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _relu_mlp(layers: list, x: np.ndarray) -> np.ndarray:
    """Eq. 15 for member-stacked layers ((K, m, k), (K, k)) at one input x (E,): the members'
    outputs summed (K, out) -> (out,) (a folded 1/K makes it their mean)."""
    for w, b in layers[:-1]:
        x = np.maximum(_layer(x, w, b), 0.0)
    return _layer(x, *layers[-1]).sum(0)


def _softplus_mlp_grad(layers: list, x: np.ndarray) -> tuple[float, np.ndarray]:
    """(V, dV/dx) of member-stacked scalar MLPs with softplus hidden layers (the V of
    :mod:`pkd_jax.potential`), summed over the members, at one input x (E,).

    Forward z_l = a_{l-1} W_l + b_l, a_l = softplus(z_l); backward (reverse mode, exact):
    g_L = W_L[:, 0], g_{l-1} = W_l (sigmoid(z_l) * g_l), with d softplus / dz = sigmoid."""
    zs, a = [], x
    for w, b in layers[:-1]:
        z = _layer(a, w, b)
        zs.append(z)
        a = np.logaddexp(z, 0.0)
    w, b = layers[-1]
    v = _layer(a, w, b)[:, 0]                              # (K,)
    g = w[:, :, 0]                                         # dV / da_{L-1}, (K, m)
    for z, (w, _) in zip(reversed(zs), reversed(layers[:-1])):
        g = np.matmul(w, (_sigmoid(z) * g)[:, :, None])[:, :, 0]
    return float(v.sum()), g.sum(0)


def _encoding_vjp(g: np.ndarray, s: np.ndarray, c: np.ndarray, rev: np.ndarray, pri: np.ndarray) -> np.ndarray:
    """g^T dPhi/dq (n,) for Phi(q) = [sin q_r, cos q_r, q_p] (eq. 9-10, the column order of
    :func:`pkd_jax.encoding.encode`): cos q_j g_sin - sin q_j g_cos for a revolute joint j,
    g_p for a prismatic one; ``s``, ``c``: sin, cos of the revolute q."""
    nr = rev.size
    out = np.empty(nr + pri.size)
    out[rev] = c * g[:nr] - s * g[nr:2 * nr]
    out[pri] = g[2 * nr:]
    return out


def _fold_potential(f: dict) -> dict:
    """Format-3 nets, members stacked (K, m, k), with the input normalisation folded into each
    first layer (x_n W + b = x (W / sigma_in) + (b - (mu_in / sigma_in) W), eq. 11-12) and the
    output scale and the ensemble mean into each last layer: V by s_k / K (s = mean sigma_out),
    d and f by sigma_out_k / K. Then, summed over members, V is the members' mean potential in
    N*m*rad and d, f are in N*m, so tau+- = dV/dq + f +- d is :func:`pkd_jax.potential.potential_both`
    followed by eq. 14 (the mu_out of the normalised dV/dq and of eq. 14 cancel)."""
    k = f["members"]
    mu, sd, so = f["mu_in"], f["sigma_in"], f["sigma_out"]          # (K, E), (K, E), (K, n)
    scale = {"pot": so.mean(1, keepdims=True) / k, "dir": so / k, "free": so / k}
    out = {}
    for tag, layers in f["nets"].items():
        if not layers:
            out[tag] = []
            continue
        ls = [[w.copy(), b.copy()] for w, b in layers]
        w0, b0 = ls[0]
        ls[0] = [w0 / sd[:, :, None], b0 - np.matmul((mu / sd)[:, None, :], w0)[:, 0, :]]
        wl, bl = ls[-1]
        ls[-1] = [wl * scale[tag][:, None, :], bl * scale[tag]]
        out[tag] = [(np.ascontiguousarray(w), np.ascontiguousarray(b)) for w, b in ls]
    return out


class NumpyModel:
    """A loaded model: plain-numpy prediction and control, one sample (n,) per call.

    Attributes: ``n``, ``members`` (K), ``arch`` ("dual", "potential" or "potential+free"),
    ``revolute``, ``limits`` (JointLimits), ``settings`` (GCSettings), ``period`` (s), ``meta``
    (dict), ``ptm`` (the PTM base or None), ``params`` / ``stats`` (as stored, for JAX: a
    :class:`~pkd_jax.nets.DualNet` or :class:`~pkd_jax.potential.PotentialNet` and a
    :class:`~pkd_jax.normalisation.Stats` of numpy arrays, with the file's member axis if it
    has one; :func:`pkd_jax.model.predict_both` runs them).
    """

    def __init__(self, fields: dict):
        self.n = fields["n"]
        self.members = fields["members"]
        self.revolute = fields["revolute"]
        self.settings = fields["settings"]
        self.period = fields["period"]
        self.meta = fields["meta"]
        cl = fields["coupling_limits"]
        self.limits = JointLimits(fields["limits_lower"], fields["limits_upper"], fields["coupling"],
                                  float(cl[0]), float(cl[1]))
        self.arch = fields["arch"]
        one = (lambda x: x) if fields["batched"] else (lambda x: x[0])  # noqa: E731  (no member axis in the file)
        nets = {t: [(one(w), one(b)) for w, b in layers] for t, layers in fields["nets"].items()}
        self.params = (DualNet(nets["pos"], nets["neg"]) if self.arch == "dual"
                       else PotentialNet(nets["pot"], nets["dir"], nets["free"]))
        self.stats = Stats(*(one(fields[k]) for k in ("mu_in", "sigma_in", "mu_out", "sigma_out")))
        self.ptm = fields["ptm"]
        self._fold(fields)
        self._q_prev = None

    def _fold_dual(self, f: dict) -> None:
        """Dual nets: every member folded (:meth:`_fold_member`); K > 1 stacked (K, a, b) with
        1/K in the last layer (the mean)."""
        k = self.members
        per = [self._fold_member(f, m) for m in range(k)]
        if k == 1:
            layers = per[0]
        else:
            layers = [[np.stack([p[i][0] for p in per]), np.stack([p[i][1] for p in per])] for i in range(len(per[0]))]
            layers[-1] = [layers[-1][0] / k, layers[-1][1] / k]
        self._layers = [(np.ascontiguousarray(w), np.ascontiguousarray(b)) for w, b in layers]

    def _fold_member(self, f: dict, m: int) -> list:
        """Member m as one block-diagonal net (pos | neg) with the normalisation folded in; its
        last layer outputs (tau_c, tau_d) in N*m directly (eq. 21 and the inverse of eq. 13)."""
        pos, neg = f["nets"]["pos"], f["nets"]["neg"]
        layers = []
        for i, ((wp, bp), (wn, bn)) in enumerate(zip(pos, neg)):
            wp, bp, wn, bn = wp[m], bp[m], wn[m], bn[m]
            if i == 0:
                w = np.concatenate([wp, wn], axis=1)
            else:
                w = np.zeros((wp.shape[0] + wn.shape[0], wp.shape[1] + wn.shape[1]))
                w[:wp.shape[0], :wp.shape[1]] = wp
                w[wp.shape[0]:, wp.shape[1]:] = wn
            layers.append([w, np.concatenate([bp, bn])])
        # input: x_n = (x - mu) / sigma  ->  x_n @ W + b = x @ (W / sigma) + (b - (mu / sigma) @ W)
        mu_in, sigma_in, mu_out, so = f["mu_in"][m], f["sigma_in"][m], f["mu_out"][m], f["sigma_out"][m]
        w0, b0 = layers[0]
        layers[0] = [w0 / sigma_in[:, None], b0 - (mu_in / sigma_in) @ w0]
        # output: [a+, a-] -> tau = a sigma_out + mu_out -> (tau_c, tau_d)
        n = self.n
        mix = np.zeros((2 * n, 2 * n))
        mix[:n, :n] = np.diag(0.5 * so)
        mix[n:, :n] = np.diag(0.5 * so)
        mix[:n, n:] = np.diag(0.5 * so)
        mix[n:, n:] = np.diag(-0.5 * so)
        wl, bl = layers[-1]
        layers[-1] = [wl @ mix, bl @ mix + np.concatenate([mu_out, np.zeros(n)])]
        return layers

    def _fold(self, f: dict) -> None:
        """All members folded (:meth:`_fold_dual`, :func:`_fold_potential`), and the controller
        constants."""
        if self.arch == "dual":
            self._fold_dual(f)
        else:
            self._pot = _fold_potential(f)
        self._rev = np.nonzero(self.revolute)[0]
        self._pri = np.nonzero(~self.revolute)[0]
        self._all_rev = self._pri.size == 0
        self._lo = self.settings.tau_lower
        self._hi = self.settings.tau_upper
        self._db = self.settings.dq_db
        self._alpha_slope = self.settings.alpha / (self.settings.dq_sat - self.settings.dq_db)
        self._alpha = self.settings.alpha
        if self.ptm is not None:
            self._steps = 1j * _CSTEP * np.eye(self.n)
            self._powers = np.arange(self.ptm["theta_pos"].shape[1])
            self._ptm_c = 0.5 * (self.ptm["theta_pos"] + self.ptm["theta_neg"])
            self._ptm_d = 0.5 * (self.ptm["theta_pos"] - self.ptm["theta_neg"])
            self._ptm_g = GRAVITY * self.ptm["theta_g"]

    def ptm_split(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tau_c, tau_d) of the PTM base at q (n,): g dpsi/dq theta_g by the complex step
        (column j of dpsi/dq = Im psi(q + i h e_j) / h, exact), plus the polynomials."""
        q = self._check("q", q)
        if self.ptm is None:
            raise ValueError("NumpyModel.ptm_split: this model has no PTM base")
        jac = self.ptm["psi"](q[:, None] + self._steps, np).imag / _CSTEP      # (K_g, n)
        v = q[:, None] ** self._powers                                          # (n, d + 1)
        return self._ptm_g @ jac + (v * self._ptm_c).sum(1), (v * self._ptm_d).sum(1)

    # ------------------------------------------------------------------------------ checks
    def _check(self, name: str, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n,):
            raise ValueError(f"NumpyModel: {name} must have shape ({self.n},), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"NumpyModel: {name} contains NaN or inf: {x.tolist()}")
        return x

    # ---------------------------------------------------------------------------- predict
    def split(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tau_c, tau_d) in N*m at q (n,): eq. 21 on the nets' outputs (dual net: the mean and
        half-difference of tau+-; potential net: tau_c = dV/dq (+ f), tau_d = d), plus the PTM
        base's (tau_c, tau_d) if the model has one."""
        q = self._check("q", q)
        tc, td = self._dual_split(q) if self.arch == "dual" else self._potential_split(q)
        if self.ptm is not None:
            pc, pd = self.ptm_split(q)
            return tc + pc, td + pd
        return tc, td

    def _encode(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Phi(q) = [sin q_r, cos q_r, q_p] (eq. 9-10), sin q_r, cos q_r)."""
        if self._all_rev:
            s, c = np.sin(q), np.cos(q)
            return np.concatenate((s, c)), s, c
        qr = q[self._rev]
        s, c = np.sin(qr), np.cos(qr)
        return np.concatenate((s, c, q[self._pri])), s, c

    def _dual_split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau_c, tau_d) of the folded block-diagonal dual net(s)."""
        x = self._encode(q)[0]
        layers = self._layers
        if self.members == 1:
            for w, b in layers[:-1]:
                x = x @ w
                x += b
                np.maximum(x, 0.0, out=x)
            w, b = layers[-1]
            y = x @ w + b
        else:                                   # K members: batched products, summed (1/K folded)
            w, b = layers[0]
            x = np.matmul(x, w)                 # (E,) @ (K, E, h) -> (K, h)
            x += b
            np.maximum(x, 0.0, out=x)
            for w, b in layers[1:-1]:
                x = np.matmul(x[:, None, :], w)[:, 0, :]
                x += b
                np.maximum(x, 0.0, out=x)
            w, b = layers[-1]
            y = (np.matmul(x[:, None, :], w)[:, 0, :] + b).sum(0)
        n = self.n
        return y[:n], y[n:]

    def _energy_grad(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(V, dV/dq, Phi(q)) of the folded potential nets (mean over members)."""
        x, s, c = self._encode(q)
        v, gx = _softplus_mlp_grad(self._pot["pot"], x)
        return v, _encoding_vjp(gx, s, c, self._rev, self._pri), x

    def _potential_split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """tau_c = dV/dq + f, tau_d = d (:mod:`pkd_jax.potential`; f = 0 for "potential")."""
        _, tc, x = self._energy_grad(q)
        if self._pot["free"]:
            tc = tc + _relu_mlp(self._pot["free"], x)
        return tc, _relu_mlp(self._pot["dir"], x)

    def potential(self, q) -> tuple[float, np.ndarray]:
        """(V(q) in N*m*rad, dV/dq (n,) in N*m) at q (n,) of a potential net (the members' mean;
        without the free part f and the PTM base): :func:`pkd_jax.potential.potential_energy`
        and :func:`~pkd_jax.potential.conservative_part`, dV/dq by exact backpropagation
        through the softplus MLP, the input normalisation and the encoding."""
        q = self._check("q", q)
        if self.arch == "dual":
            raise ValueError("NumpyModel.potential: this model is a dual net, it has no potential")
        v, g, _ = self._energy_grad(q)
        return v, g

    def predict_both(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tau+, tau-) in N*m at q (n,), as :func:`pkd_jax.model.predict_both`."""
        tc, td = self.split(q)
        return tc + td, tc - td

    def command(self, q, dq) -> np.ndarray:
        """Eq. 21-23: the clamped torque command (n,) at q with last motion dq (rad per tick).

        Raises ValueError for a wrong shape or NaN / inf in q or dq (never outputs NaN).
        """
        dq = self._check("dq", dq)
        tc, td = self.split(q)
        # xi = sgn(dq) * min(max((|dq| - db) * alpha / (sat - db), 0), alpha)   (eq. 22)
        ramp = np.minimum(np.maximum((np.abs(dq) - self._db) * self._alpha_slope, 0.0), self._alpha)
        u = tc + np.copysign(ramp, dq) * td
        return np.minimum(np.maximum(u, self._lo), self._hi)

    # ---------------------------------------------------------------- stateful 500 Hz loop
    def reset(self, q=None) -> None:
        """Forget (or set) the previous measured position used for dq."""
        self._q_prev = None if q is None else self._check("q", q).copy()

    def tick(self, q) -> np.ndarray:
        """One control tick: dq = q - q_previous (0 at the first tick), then :meth:`command`."""
        q = self._check("q", q)
        dq = np.zeros(self.n) if self._q_prev is None else q - self._q_prev
        self._q_prev = q.copy()
        return self.command(q, dq)


def load_model(path: str | Path) -> NumpyModel:
    """Load and validate a model file written by :func:`pkd_jax.deploy.export_model` or
    :func:`~pkd_jax.deploy.export_ensemble` (format 1, 2 or 3).

    Raises FileNotFoundError, or :class:`ModelFileError` (a ValueError) naming the problem:
    another format version, a missing array, wrong shapes, NaN, bad controller settings.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as err:  # object arrays need pickle
        raise ModelFileError(f"{path}: cannot be read without pickle ({err})") from None
    except Exception as err:  # zipfile / format errors
        raise ModelFileError(f"{path}: not a readable .npz file ({err})") from None
    return NumpyModel(validate_arrays(arrays, str(path)))


__all__ = ["FORMAT_VERSION", "ModelFileError", "NumpyModel", "load_model", "validate_arrays"]
