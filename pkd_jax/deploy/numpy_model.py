"""The plain-numpy predictor of an exported model (:mod:`pkd_jax.deploy.export` writes the files, their
format is checked by :mod:`pkd_jax.deploy.model_file`): :class:`NumpyModel`, which runs a model file in
float64 one sample at a time for a 500 Hz loop, with no JAX at run time (the nets' numpy
arithmetic: :mod:`pkd_jax.deploy.numpy_nets`), and :func:`load_model`. Beside the torque, an
ensemble file gives the per-pose spread of :func:`pkd_jax.experiment.uncertainty.ensemble_spread`
(its members' disagreement and their gap to a stored teacher) and, with a calibrated scale, the
band around the torque."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pkd_jax.core.constants import GRAVITY
from pkd_jax.core.types import DualNet, JointLimits, PotentialNet, Stats
from pkd_jax.deploy.model_file import FORMAT_VERSION, ModelFileError, _numpy_bases, validate_arrays
from pkd_jax.deploy.numpy_nets import (
    _encoding_vjp,
    _fold_potential,
    _relu_mlp,
    _relu_mlp_members,
    _softplus_mlp_grad,
    _softplus_mlp_grad_members,
)
from pkd_jax.experiment.uncertainty import GAP_WEIGHT

_CSTEP = 1e-20           # complex-step size: exact first derivatives, no cancellation


def _ptm_terms(ptm: dict) -> tuple:
    """(psi, g theta_g, powers 0..d, theta_c, theta_d) of a PTM group: eq. 20 as (tau_c, tau_d),
    theta_c / theta_d the mean and half-difference of the two directions' polynomials."""
    tp, tn = ptm["theta_pos"], ptm["theta_neg"]
    return ptm["psi"], GRAVITY * ptm["theta_g"], np.arange(tp.shape[1]), 0.5 * (tp + tn), 0.5 * (tp - tn)


def _same_ptm(a: dict | None, b: dict | None) -> bool:
    return (a is not None and b is not None and a["basis"] == b["basis"]
            and all(np.array_equal(a[k], b[k]) for k in ("theta_g", "theta_pos", "theta_neg")))


class NumpyModel:
    """A loaded model: plain-numpy prediction and control, one sample (n,) per call.

    Attributes: ``n``, ``members`` (K), ``arch`` ("dual", "potential" or "potential+free"),
    ``revolute``, ``limits`` (JointLimits), ``settings`` (GCSettings), ``period`` (s), ``meta``
    (dict), ``ptm`` (the PTM base or None), ``teacher`` (the PTM the spread's student-teacher gap
    is measured to, or None), ``band_scale`` ((n,) calibrated scale of the band, or None) and
    ``band_level`` (the coverage it was calibrated for, or None), ``params`` / ``stats`` (as stored, for JAX: a
    :class:`~pkd_jax.core.nets.DualNet` or :class:`~pkd_jax.core.potential.PotentialNet` and a
    :class:`~pkd_jax.core.normalisation.Stats` of numpy arrays, with the file's member axis if it
    has one; :func:`pkd_jax.core.model.predict_both` runs them).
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
        one = (lambda x: x) if fields["batched"] else (lambda x: x[0])  # no member axis in the file
        nets = {t: [(one(w), one(b)) for w, b in layers] for t, layers in fields["nets"].items()}
        self.params = (DualNet(nets["pos"], nets["neg"]) if self.arch == "dual"
                       else PotentialNet(nets["pot"], nets["dir"], nets["free"]))
        self.stats = Stats(*(one(fields[k]) for k in ("mu_in", "sigma_in", "mu_out", "sigma_out")))
        self.ptm = fields["ptm"]
        self.teacher = fields["teacher"]
        self.band_scale = fields["band_scale"]
        self.band_level = fields["band_level"]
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
        self._steps = 1j * _CSTEP * np.eye(self.n)
        self._base = None if self.ptm is None else _ptm_terms(self.ptm)
        # a teacher equal to the base (a residual student's own PTM) is evaluated once
        self._teacher_is_base = _same_ptm(self.teacher, self.ptm)
        self._teacher = None if self.teacher is None else _ptm_terms(self.teacher)

    def _ptm_eval(self, terms: tuple, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau_c, tau_d) of a PTM group (:func:`_ptm_terms`) at q (n,): g dpsi/dq theta_g by the
        complex step (column j of dpsi/dq = Im psi(q + i h e_j) / h, exact), plus the polynomials."""
        psi, g, powers, tc, td = terms
        jac = psi(q[:, None] + self._steps, np).imag / _CSTEP      # (K_g, n)
        v = q[:, None] ** powers                                    # (n, d + 1)
        return g @ jac + (v * tc).sum(1), (v * td).sum(1)

    def ptm_split(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tau_c, tau_d) of the PTM base at q (n,) (eq. 20; the gravity term by the exact complex step)."""
        q = self._check("q", q)
        if self.ptm is None:
            raise ValueError("NumpyModel.ptm_split: this model has no PTM base")
        return self._ptm_eval(self._base, q)

    # ------------------------------------------------------------------------------ checks
    def _check(self, name: str, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n,):
            raise ValueError(f"NumpyModel: {name} must have shape ({self.n},), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"NumpyModel: {name} contains NaN or inf: {x.tolist()}")
        return x

    def _check_u(self, u) -> np.ndarray:
        """The direction u (n,) of 0 / 1 as the sign 2 u - 1 (n,) of +-1.0 (+1: the joint moving
        positive, tau+ = tau_c + tau_d; eq. 19, 21): tau_c + sign tau_d is exactly tau+ or tau-."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.n,):
            raise ValueError(f"NumpyModel: u must have shape ({self.n},), got {u.shape}")
        sign = 2.0 * u - 1.0
        if not (np.abs(sign) == 1.0).all():
            raise ValueError(f"NumpyModel: u must be 0 or 1 per joint (1: moving positive), got {u.tolist()}")
        return sign

    # ---------------------------------------------------------------------------- predict
    def split(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tau_c, tau_d) in N*m at q (n,): eq. 21 on the nets' outputs (dual net: the mean and
        half-difference of tau+-; potential net: tau_c = dV/dq (+ f), tau_d = d), plus the PTM
        base's (tau_c, tau_d) if the model has one."""
        q = self._check("q", q)
        tc, td = self._dual_split(q) if self.arch == "dual" else self._potential_split(q)
        if self.ptm is not None:
            pc, pd = self._ptm_eval(self._base, q)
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

    def _dual_hidden(self, q: np.ndarray) -> np.ndarray:
        """The last hidden layer of the folded block-diagonal dual net(s) at q: (h,) for one
        member, (K, h) for K (batched products)."""
        x = self._encode(q)[0]
        layers = self._layers
        if self.members == 1:
            for w, b in layers[:-1]:
                x = x @ w
                x += b
                np.maximum(x, 0.0, out=x)
            return x
        w, b = layers[0]
        x = np.matmul(x, w)                     # (E,) @ (K, E, h) -> (K, h)
        x += b
        np.maximum(x, 0.0, out=x)
        for w, b in layers[1:-1]:
            x = np.matmul(x[:, None, :], w)[:, 0, :]
            x += b
            np.maximum(x, 0.0, out=x)
        return x

    def _dual_split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau_c, tau_d) of the folded block-diagonal dual net(s)."""
        x = self._dual_hidden(q)
        w, b = self._layers[-1]
        if self.members == 1:
            y = x @ w + b
        else:                                   # K members' shares summed (1/K folded): their mean
            y = (np.matmul(x[:, None, :], w)[:, 0, :] + b).sum(0)
        n = self.n
        return y[:n], y[n:]

    def _dual_members(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(tau_c, tau_d) (n,) of the dual nets' mean, exactly as :meth:`_dual_split`, and every
        member's own (tau_c, tau_d) (K, n), from the same stacked pass: member k's share of the
        folded last layer (1/K in it) times K is its output (the layer is linear in W, b; equal to
        rounding)."""
        x = self._dual_hidden(q)
        w, b = self._layers[-1]
        n, k = self.n, self.members
        if k == 1:
            y = x @ w + b
            mem = y[None]
        else:
            share = np.matmul(x[:, None, :], w)[:, 0, :] + b          # (K, 2n)
            y = share.sum(0)
            mem = share * k
        return y[:n], y[n:], mem[:, :n], mem[:, n:]

    def _energy_grad(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(V, dV/dq, Phi(q)) of the folded potential nets (mean over members)."""
        x, s, c = self._encode(q)
        v, gx = _softplus_mlp_grad(self._pot["pot"], x)
        return v, _encoding_vjp(gx, s, c, self._rev, self._pri), x

    def _potential_split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """tau_c = dV/dq + f, tau_d = d (:mod:`pkd_jax.core.potential`; f = 0 for "potential")."""
        _, tc, x = self._energy_grad(q)
        if self._pot["free"]:
            tc = tc + _relu_mlp(self._pot["free"], x)
        return tc, _relu_mlp(self._pot["dir"], x)

    def _potential_members(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(tau_c, tau_d) (n,) of the potential nets' mean, exactly as :meth:`_potential_split`,
        and every member's own (K, n): each member's share of the folded nets (s_k / K and
        sigma_out_k / K in the last layers, :func:`~pkd_jax.deploy.numpy_nets._fold_potential`)
        times K, from one stacked pass."""
        x, s, c = self._encode(q)
        k = self.members
        _, g = _softplus_mlp_grad_members(self._pot["pot"], x)           # (K, E) shares of dV/dx
        tc = _encoding_vjp(g.sum(0), s, c, self._rev, self._pri)
        mc = _encoding_vjp(g, s, c, self._rev, self._pri)
        if self._pot["free"]:
            f = _relu_mlp_members(self._pot["free"], x)
            tc = tc + f.sum(0)
            mc = mc + f
        d = _relu_mlp_members(self._pot["dir"], x)
        return tc, d.sum(0), k * mc, k * d

    def potential(self, q) -> tuple[float, np.ndarray]:
        """(V(q) in N*m*rad, dV/dq (n,) in N*m) at q (n,) of a potential net (the members' mean;
        without the free part f and the PTM base): :func:`pkd_jax.core.potential.potential_energy`
        and :func:`~pkd_jax.core.potential.conservative_part`, dV/dq by exact backpropagation
        through the softplus MLP, the input normalisation and the encoding."""
        q = self._check("q", q)
        if self.arch == "dual":
            raise ValueError("NumpyModel.potential: this model is a dual net, it has no potential")
        v, g, _ = self._energy_grad(q)
        return v, g

    def predict_both(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tau+, tau-) in N*m at q (n,), as :func:`pkd_jax.core.model.predict_both`."""
        tc, td = self.split(q)
        return tc + td, tc - td

    # ---------------------------------------------------------------------------- spread
    @property
    def has_spread(self) -> bool:
        """Whether the file gives a spread: K >= 2 members, or a gap teacher."""
        return self.members >= 2 or self.teacher is not None

    def predict_with_spread(self, q, u) -> tuple[np.ndarray, np.ndarray]:
        """(torque, spread), each (n,) in N*m, at one pose q (n,) moving in directions u (n,) of
        0 / 1 (1: positive, tau+; eq. 19).

        ``torque`` is the prediction of :meth:`predict_both` (the members' mean, plus the PTM
        base), u picking tau+ or tau- per joint; ``spread`` is that of
        :func:`pkd_jax.experiment.uncertainty.ensemble_spread`,

            s = sqrt(var_k(tau_k) + w (torque - tau_teacher)^2),   w = GAP_WEIGHT,

        var_k the unbiased variance (ddof 1) of the K members' predictions (0 for one member; the
        base is common to all), tau_teacher the file's gap teacher (:attr:`teacher`) at (q, u),
        the gap term omitted when the file has none. The members come from one stacked pass
        beside the mean (:meth:`_dual_members`). Raises ValueError for bad q / u, or when the
        file has no spread (one member and no teacher).
        """
        q = self._check("q", q)
        sign = self._check_u(u)
        if not self.has_spread:
            raise ValueError("NumpyModel.predict_with_spread: one member and no gap teacher in the file give no "
                             "spread (export K >= 2 members, or a teacher with export_ensemble(teacher=...))")
        tc, td, mc, md = self._dual_members(q) if self.arch == "dual" else self._potential_members(q)
        if self.ptm is not None:
            pc, pd = self._ptm_eval(self._base, q)
            tc, td = tc + pc, td + pd
        torque = tc + sign * td
        k = self.members
        if k >= 2:
            dev = mc + sign * md
            dev -= dev.mean(0)
            var = (dev * dev).sum(0) / (k - 1)
        else:
            var = np.zeros(self.n)
        if self.teacher is not None:
            gc, gd = (pc, pd) if self._teacher_is_base else self._ptm_eval(self._teacher, q)
            gap = torque - (gc + sign * gd)
            var = var + GAP_WEIGHT * gap * gap
        return torque, np.sqrt(var)

    def band(self, q, u) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper), each (n,) in N*m: torque -+ band_scale * spread (:meth:`predict_with_spread`,
        :func:`pkd_jax.experiment.uncertainty.band`), the file's per-joint scale calibrated so that
        the band covers :attr:`band_level` of the selection poses. Raises ValueError when the file
        has no scale."""
        if self.band_scale is None:
            raise ValueError("NumpyModel.band: the file has no calibrated band_scale (export_ensemble(band_scale=..., "
                             "band_level=...), from pkd_jax.experiment.uncertainty.calibrate)")
        torque, spread = self.predict_with_spread(q, u)
        half = self.band_scale * spread
        return torque - half, torque + half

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
    """Load and validate a model file written by :func:`pkd_jax.deploy.export.export_model` or
    :func:`~pkd_jax.deploy.export.export_ensemble` (format 1, 2 or 3).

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


__all__ = ["FORMAT_VERSION", "ModelFileError", "NumpyModel", "_numpy_bases", "load_model", "validate_arrays"]
