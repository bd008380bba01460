"""The FLOP model of the training's matrix products (pkd_jax.experiment.cost_model): counts by
hand for tiny nets, and XLA's own count of a gradient of a linear chain."""
import jax
import jax.numpy as jnp
import pytest

from pkd_jax.experiment.cost_model import PAPER_WIDTHS, matmul_flops, multiply_adds_per_row, train_epoch_flops


def test_matmul_and_forward_counts_by_hand():
    assert matmul_flops(2, 3, 4) == 48                        # 8 outputs x 3 terms x (multiply + add)
    assert multiply_adds_per_row((2, 3, 1)) == 2 * 3 + 3 * 1
    assert multiply_adds_per_row(PAPER_WIDTHS) == 12 * 30 + 30 * 30 + 30 * 30 + 30 * 6 == 2340


def test_epoch_flops_by_hand():
    # one row through a 2-3-1 net: forward 9 multiply-adds, weight gradients 9, the input
    # gradient of the second layer 3 (the first layer's inputs need none): 21 -> 42 FLOPs
    assert train_epoch_flops(1, (2, 3, 1), nets=1) == 42
    assert train_epoch_flops(5, (2, 3, 1), nets=2) == 2 * 5 * 42
    # the paper's dual net on the full study's 5000 + 30000 rows: 0.9324 GFLOP an epoch
    assert train_epoch_flops(35000) == 2 * 35000 * 2 * (3 * 2340 - 12 * 30) == 932_400_000


def test_epoch_flops_match_xla_on_a_linear_chain():
    rows, widths = 64, (4, 8, 3)

    def loss(ws, x, y):
        h = x
        for w in ws:
            h = h @ w
        return 0.5 * jnp.sum((h - y) ** 2)

    ws = [jnp.ones((a, b)) for a, b in zip(widths[:-1], widths[1:])]
    cost = jax.jit(jax.grad(loss)).lower(ws, jnp.ones((rows, 4)), jnp.ones((rows, 3))).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    if not cost or "flops" not in cost:
        pytest.skip("this XLA backend gives no cost analysis")
    model = train_epoch_flops(rows, widths, nets=1)
    # XLA counts the products plus the loss's elementwise work on the rows x 3 outputs
    assert model <= cost["flops"] <= model + 2 * rows * widths[-1]


def test_a_net_needs_two_positive_widths():
    with pytest.raises(ValueError, match="two positive layer widths"):
        multiply_adds_per_row((12,))
    with pytest.raises(ValueError, match="two positive layer widths"):
        train_epoch_flops(10, (12, 0, 6))
