"""The controllers under test in the drift test (:mod:`pkd_jax.studies.drift.rollout`) and their torques.

Each controller gives the holding torques after positive and after negative motion, (tau+,
tau-), at the measured configuration; :func:`pkd_jax.deploy.controller.command` (paper eq. 21-23)
turns them into the motor command. Kinds: the ground truth ("exact model", tau+- = g + eps_c
+- d of the simulated arm), "gravity only" (tau+ = tau- = g), a PTM (the teacher, eq. 20), or
trained nets of any architecture of :data:`pkd_jax.core.model.ARCHITECTURES` (the dual net of eq. 19,
the potential nets of :mod:`pkd_jax.core.potential`; per member, as a seed ensemble, or as a residual
learner PTM + net). For one rollout all PTMs, and all plain nets of one architecture, are stacked
and evaluated as one vmapped group each (:func:`stack_payloads`, :func:`controller_torques`), so
the rollout traces each model once.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms.dynamics import Terms
from pkd_jax.core.model import architecture_of, predict_both
from pkd_jax.core.nets import DualNet
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.potential import PotentialNet
from pkd_jax.teacher.mlse4pol import PTMParams, psi_mtm, ptm_both

KIND_EXACT, KIND_GRAVITY, KIND_PTM, KIND_NET = "exact", "gravity", "ptm", "net"


class Controller(NamedTuple):
    """One controller under test: ``kind`` in exact / gravity / ptm / net.

    ``ptm``: a PTMParams (one member). ``net``: params of any architecture of
    :data:`pkd_jax.core.model.ARCHITECTURES` (a DualNet or a PotentialNet) and Stats, with a leading
    member axis (R seeds, all of one architecture). ``combine="members"``: each member is
    tested on every point (R x P environments); ``"mean"``: the seed ensemble, tau+- = the mean
    of the R members' tau+- (P environments). ``base`` (a PTMParams): a residual learner,
    tau+- = PTM+-(q) + net+-(q).
    """

    name: str
    kind: str
    params: object = None
    stats: object = None
    base: object = None
    combine: str = "members"

    @property
    def models(self) -> int:
        """Trained nets in the controller (R), 1 for the others."""
        if self.kind == KIND_NET:
            return _member_count(self.params)
        return 1

    @property
    def members(self) -> int:
        """Environments per point: R for the members of a net, 1 for an ensemble and the rest."""
        return self.models if self.kind == KIND_NET and self.combine == "members" else 1

    @property
    def plain(self) -> bool:
        """A net controller evaluated member by member without a PTM base (grouped with others)."""
        return self.kind == KIND_NET and self.combine == "members" and self.base is None


def exact_model(name: str = "exact model") -> Controller:
    """Reference: the ground-truth tau+- = g + eps_c +- d of the simulated arm."""
    return Controller(name, KIND_EXACT)


def gravity_only(name: str = "gravity only") -> Controller:
    """Reference: tau+ = tau- = g(q), no disturbance model."""
    return Controller(name, KIND_GRAVITY)


def ptm_controller(theta: PTMParams, name: str = "PTM") -> Controller:
    return Controller(name, KIND_PTM, theta)


def _member_count(params) -> int:
    """R: the leading axis of the first weight matrix (any architecture)."""
    return int(np.shape(jax.tree.leaves(params)[0])[0])


def net_controller(params: DualNet | PotentialNet, stats: Stats, name: str, base: PTMParams | None = None,
                   combine: str = "members") -> Controller:
    """Trained nets of one architecture of :data:`pkd_jax.core.model.ARCHITECTURES` (a DualNet or a
    PotentialNet, e.g. ``TrainResult.params`` of a vmapped run) and their Stats, with a leading
    member axis R on every leaf.

    ``combine="mean"``: the seed ensemble (one controller, the members' mean tau+-);
    ``base``: the teacher of a residual learner (tau+- = PTM+- + net+-)."""
    if not isinstance(params, (DualNet, PotentialNet)):
        raise ValueError(f"net_controller {name!r}: params must be a DualNet or a PotentialNet, "
                         f"got {type(params).__name__}")
    w0 = jax.tree.leaves(params)[0]
    if np.ndim(w0) != 3:
        raise ValueError(f"net_controller {name!r}: params need a leading member axis (R, m, k), "
                         f"got W0 of shape {np.shape(w0)}")
    r = int(np.shape(w0)[0])
    leads = {np.shape(x)[0] if np.ndim(x) else None for x in jax.tree.leaves((params, stats))}
    if leads != {r}:
        raise ValueError(f"net_controller {name!r}: every params and stats leaf needs the member axis of "
                         f"{r}, got leading sizes {sorted(leads, key=str)}")
    if combine not in ("members", "mean"):
        raise ValueError(f"net_controller {name!r}: combine must be 'members' or 'mean', got {combine!r}")
    if base is not None and not isinstance(base, PTMParams):
        raise ValueError(f"net_controller {name!r}: base must be a PTMParams, got {type(base).__name__}")
    return Controller(name, KIND_NET, params, stats, base, combine)


def model_groups(controllers: Sequence[Controller]) -> dict:
    """{(kind, signature): [controller indices]} of the model-based controllers (PTM, nets).

    A plain net's signature is (architecture, pytree structure, per-member leaf shapes) of
    (params, stats), so only nets of one architecture and one size share a group (and stack)."""
    groups: dict = {}
    for i, c in enumerate(controllers):
        if c.kind == KIND_PTM:
            sig = tuple(np.shape(x) for x in jax.tree.leaves(c.params))
        elif c.kind == KIND_NET and not c.plain:
            sig = ("single", i)                       # ensembles and residual learners: alone
        elif c.kind == KIND_NET:
            tree = (c.params, c.stats)
            sig = (architecture_of(c.params), jax.tree.structure(tree),
                   tuple(np.shape(x)[1:] for x in jax.tree.leaves(tree)))
        elif c.kind in (KIND_EXACT, KIND_GRAVITY):
            continue
        else:
            raise ValueError(f"controller {c.name!r}: unknown kind {c.kind!r}")
        groups.setdefault((c.kind, sig), []).append(i)
    return groups


def stack_payloads(controllers: Sequence[Controller], dtype) -> tuple:
    """Stacked parameters per group of :func:`model_groups` (PTMs along a new axis, nets of one
    architecture along their member axis); stacked on the host."""
    out = []
    dt = jnp.dtype(dtype)
    host = lambda tree: jax.tree.map(lambda x: np.asarray(x, dt), tree)
    dev = lambda tree: jax.tree.map(jnp.asarray, tree)
    for (kind, _), idx in model_groups(controllers).items():
        if kind == KIND_PTM:
            out.append(dev(jax.tree.map(lambda *x: np.stack(x), *[host(controllers[i].params) for i in idx])))
        elif not controllers[idx[0]].plain:
            c = controllers[idx[0]]
            out.append(dev((host(c.params), host(c.stats), None if c.base is None else host(c.base))))
        else:
            out.append(dev((jax.tree.map(lambda *x: np.concatenate(x), *[host(controllers[i].params) for i in idx]),
                            jax.tree.map(lambda *x: np.concatenate(x), *[host(controllers[i].stats) for i in idx]))))
    return tuple(out)


def controller_torques(controllers: Sequence[Controller], payloads: tuple, T: Terms, q: jnp.ndarray,
                       n_points: int, revolute=(True,) * 6, psi=psi_mtm) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(tau+, tau-) (E, n) of every environment: rows of controller i are
    ``[offs_i, offs_i + members_i * n_points)`` in controller order, member-major. The PTMs (and
    the nets) of all controllers are evaluated as one vmapped group each (``payloads`` from
    :func:`stack_payloads`), so a rollout traces each model once. ``T`` holds the batched terms;
    ``psi`` is the gravity basis of the PTMs and residual bases (eq. 20; default the MTM's)."""
    offs = np.concatenate([[0], np.cumsum([c.members * n_points for c in controllers])])
    tps, tns = [None] * len(controllers), [None] * len(controllers)
    for i, c in enumerate(controllers):
        a, b = offs[i], offs[i + 1]
        if c.kind == KIND_EXACT:
            base = T.g[a:b] + T.eps_c[a:b]
            tps[i], tns[i] = base + T.d[a:b], base - T.d[a:b]
        elif c.kind == KIND_GRAVITY:
            tps[i] = tns[i] = T.g[a:b]
    for gi, ((kind, _), idx) in enumerate(model_groups(controllers).items()):
        pl = payloads[gi]
        if kind == KIND_NET and not controllers[idx[0]].plain:
            i = idx[0]
            tps[i], tns[i] = _single_net_torques(controllers[i], pl, q[offs[i]:offs[i + 1]], n_points, revolute,
                                                   psi)
            continue
        m = sum(controllers[i].members for i in idx)
        qq = jnp.concatenate([q[offs[i]:offs[i + 1]] for i in idx]).reshape(m, n_points, -1)
        if kind == KIND_PTM:
            tp, tn = jax.vmap(lambda th, x: ptm_both(th, x, psi))(pl, qq)
        else:
            tp, tn = jax.vmap(lambda p_, s_, x: predict_both(p_, s_, x, revolute))(pl[0], pl[1], qq)
        tp, tn = tp.reshape(m * n_points, -1), tn.reshape(m * n_points, -1)
        start = 0
        for i in idx:
            size = offs[i + 1] - offs[i]
            tps[i], tns[i] = tp[start:start + size], tn[start:start + size]
            start += size
    return jnp.concatenate(tps).astype(q.dtype), jnp.concatenate(tns).astype(q.dtype)


def _single_net_torques(c: Controller, payload, q: jnp.ndarray, n_points: int, revolute, psi=psi_mtm):
    """(tau+, tau-) of an ensemble or residual net controller on its rows ``q``
    (members * n_points, n)."""
    params, stats, base = payload
    both = jax.vmap(lambda p_, s_, x: predict_both(p_, s_, x, revolute))
    if c.combine == "mean":                          # every model on the same P points, averaged
        r = c.models
        tp, tn = both(params, stats, jnp.broadcast_to(q, (r,) + q.shape))
        tp, tn = tp.mean(0), tn.mean(0)
    else:
        tp, tn = both(params, stats, q.reshape(c.models, n_points, -1))
        tp, tn = tp.reshape(q.shape[0], -1), tn.reshape(q.shape[0], -1)
    if base is not None:
        bp, bn = ptm_both(base, q, psi)
        tp, tn = tp + bp, tn + bn
    return tp, tn


__all__ = ["Controller", "KIND_EXACT", "KIND_GRAVITY", "KIND_NET", "KIND_PTM", "controller_torques", "exact_model",
           "gravity_only", "model_groups", "net_controller", "ptm_controller", "stack_payloads"]
