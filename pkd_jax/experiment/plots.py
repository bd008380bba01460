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
