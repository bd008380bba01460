"""Figures saved as PNG beside the numbers.

Drawn on :class:`matplotlib.figure.Figure` objects (no pyplot, no global backend): importing
this module changes nothing for the caller, and the figures render headless anywhere."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure


def _figure(figsize):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots()


def bars_per_joint(table: dict, title: str, path: str | Path, ylabel: str = "RRMSE (%)") -> None:
    """Grouped bars: per joint (and the average), one bar per method, mean +- std.

    ``table[method] = {"per_joint_mean": [...], "per_joint_std": [...], "avg_mean", "avg_std"}``.
    """
    methods = list(table)
    n = len(table[methods[0]]["per_joint_mean"])
    x = np.arange(n + 1)
    w = 0.8 / len(methods)
    fig, ax = _figure((1.4 * (n + 1) + 2, 3.6))
    for i, m in enumerate(methods):
        mu = list(table[m]["per_joint_mean"]) + [table[m]["avg_mean"]]
        sd = list(table[m]["per_joint_std"]) + [table[m]["avg_std"]]
        ax.bar(x + (i - (len(methods) - 1) / 2) * w, mu, w, yerr=sd, capsize=2, label=m)
    ax.set_xticks(x, [f"J{j + 1}" for j in range(n)] + ["avg"])
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, ncol=min(len(methods), 4))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def direction_and_rest(direction: dict, rest: dict, title: str, path: str | Path) -> None:
    """Per row two bars, the avg RRMSE in the pose's direction and at rest (mean +- std);
    ``direction[row]`` and ``rest[row]`` are summaries as in :func:`bars_per_joint`."""
    rows = list(direction)
    x = np.arange(len(rows))
    fig, ax = _figure((0.55 * len(rows) + 3, 3.8))
    for i, (tab, label) in enumerate(((direction, "in the pose's direction"), (rest, "at rest"))):
        ax.bar(x + (i - 0.5) * 0.4, [tab[r]["avg_mean"] for r in rows], 0.4,
               yerr=[tab[r]["avg_std"] for r in rows], capsize=2, label=label)
    ax.set_xticks(x, rows, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("avg RRMSE (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def data_efficiency(t_s, rows: dict, title: str, path: str | Path, lines: dict | None = None) -> None:
    """Paper Fig. 4 style: avg RRMSE vs T^s (log x), mean line and +-1 std band per method;
    ``lines[name] = value`` are drawn as horizontal lines (the PTM)."""
    fig, ax = _figure((5.5, 3.8))
    t_s = np.asarray(t_s, float)
    for name, r in rows.items():
        mu, sd = np.asarray(r["avg_mean"]), np.asarray(r["avg_std"])
        ax.plot(t_s, mu, marker="o", label=name)
        ax.fill_between(t_s, mu - sd, mu + sd, alpha=0.2)
    for name, v in (lines or {}).items():
        ax.axhline(v, ls="--", c="k", lw=1, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("training set size $T^s$")
    ax.set_ylabel("avg RRMSE (%)")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def curves(train: np.ndarray, valid: np.ndarray, title: str, path: str | Path) -> None:
    """Learning curves (members x epochs, NaN after the stop), log y."""
    fig, ax = _figure((5.5, 3.6))
    for i in range(train.shape[0]):
        ax.plot(train[i], c="C0", alpha=0.5, lw=0.8, label="train" if i == 0 else None)
        ax.plot(valid[i], c="C1", alpha=0.5, lw=0.8, label="valid" if i == 0 else None)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (normalised)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def band_along(path: str | Path, tau, mean, lower, upper, title: str, order=None) -> np.ndarray:
    """Per joint one panel of the test rows: the measured torque (dots), the prediction (line) and
    its band [lower, upper] (shaded, :func:`pkd_jax.experiment.uncertainty.band`), each (N, n) in
    N*m. Rows in ``order`` (N,) (a permutation, e.g. a trajectory's time order), by default per
    joint sorted by that joint's measured torque, so a band too narrow where the torque is large
    shows. Each panel's title gives its coverage, the fraction of rows with lower <= tau <= upper.
    Returns that coverage per joint (n,). Raises ValueError for mismatched shapes, NaN, a band
    with lower > upper or an ``order`` that is not a permutation of the rows."""
    arrs = {}
    for name, a in (("tau", tau), ("mean", mean), ("lower", lower), ("upper", upper)):
        a = np.asarray(a, np.float64)
        if a.ndim != 2 or a.shape[0] < 1:
            raise ValueError(f"band_along: {name} must have shape (N, n) with N >= 1, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"band_along: {name} contains NaN or inf")
        arrs[name] = a
    shape = arrs["tau"].shape
    for name, a in arrs.items():
        if a.shape != shape:
            raise ValueError(f"band_along: {name} has shape {a.shape}, tau {shape}; they must match")
    tau, mean, lo, hi = arrs["tau"], arrs["mean"], arrs["lower"], arrs["upper"]
    if np.any(lo > hi):
        raise ValueError("band_along: lower > upper in some rows")
    n_rows, n = shape
    if order is not None:
        order = np.asarray(order)
        if (order.shape != (n_rows,) or not np.issubdtype(order.dtype, np.integer)
                or not np.array_equal(np.sort(order), np.arange(n_rows))):
            raise ValueError(f"band_along: order must be a permutation of the {n_rows} rows (integers), got "
                             f"{order.dtype} {order.shape}")
    covered = (lo <= tau) & (tau <= hi)
    cov = covered.mean(0)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig = Figure(figsize=(4.2 * cols, 2.9 * rows))
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).reshape(-1)
    x = np.arange(n_rows)
    for j in range(n):
        ax = axes[j]
        idx = np.argsort(tau[:, j], kind="stable") if order is None else order
        ax.fill_between(x, lo[idx, j], hi[idx, j], color="C0", alpha=0.25, lw=0, label="band")
        ax.plot(x, mean[idx, j], c="C0", lw=1, label="prediction")
        ax.plot(x, tau[idx, j], ".", c="k", ms=3, label="measured")
        out = ~covered[idx, j]
        ax.plot(x[out], tau[idx, j][out], ".", c="C3", ms=4, label="outside the band")
        ax.set_title(f"J{j + 1}: coverage {100 * cov[j]:.1f} %", fontsize=9)
        ax.set_xlabel("test rows, by measured torque" if order is None else "test rows, in the given order", fontsize=8)
        ax.set_ylabel("torque (N m)", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return cov
