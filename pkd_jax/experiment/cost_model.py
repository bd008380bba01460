"""Floating-point operation counts of the training's matrix products: the cost model against
which docs/performance.md reads the measured times (GFLOP/s of a product, GFLOP of one
member-epoch of the dual net, eq. 15 and 19).

A product of an (m, k) by a (k, n) matrix is m * k * n multiply-adds, 2 m k n FLOPs. One
training epoch on ``rows`` rows runs, per net, the forward pass, the weight gradients and the
input gradients of every layer but the first (the network's inputs need none): three products
per layer, less one of the first. Elementwise work (activations, the loss, Adam) is left out:
it is linear in the layer widths, the products are quadratic.
"""
from __future__ import annotations

from collections.abc import Sequence

PAPER_WIDTHS = (12, 30, 30, 30, 6)
"""The paper's net: 12 inputs (sin / cos of 6 joints), three hidden layers of 30, 6 torques."""


def matmul_flops(m: int, k: int, n: int) -> int:
    """FLOPs of an (m, k) @ (k, n) product: 2 m k n (a multiply and an add per term)."""
    return 2 * int(m) * int(k) * int(n)


def multiply_adds_per_row(widths: Sequence[int]) -> int:
    """Multiply-adds of one forward pass of a dense net per input row: the sum of
    ``widths[i] * widths[i + 1]`` over its layers."""
    w = [int(x) for x in widths]
    if len(w) < 2 or min(w) < 1:
        raise ValueError(f"a net needs at least two positive layer widths, got {tuple(widths)}")
    return sum(a * b for a, b in zip(w[:-1], w[1:]))


def train_epoch_flops(rows: int, widths: Sequence[int] = PAPER_WIDTHS, nets: int = 2) -> int:
    """FLOPs of the matrix products of one full-batch epoch of ``nets`` nets (the dual net: 2)
    on ``rows`` rows: per net, forward + weight gradients + input gradients (three products a
    layer), less the input gradients of the first layer."""
    w = [int(x) for x in widths]
    return 2 * int(rows) * int(nets) * (3 * multiply_adds_per_row(w) - w[0] * w[1])
