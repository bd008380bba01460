"""The FLOP model of the training's matrix products (pkd_jax.experiment.cost_model): counts by
hand for tiny nets, and XLA's own count of the gradients of linear chains."""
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


def _xla_flops(rows, widths):
    """XLA's FLOP count of the weight gradients of a linear chain's squared loss, or None."""
    def loss(ws, x, y):
        h = x
        for w in ws:
            h = h @ w
        return 0.5 * jnp.sum((h - y) ** 2)

    ws = [jnp.ones((a, b)) for a, b in zip(widths[:-1], widths[1:])]
    x, y = jnp.ones((rows, widths[0])), jnp.ones((rows, widths[-1]))
    cost = jax.jit(jax.grad(loss)).lower(ws, x, y).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return cost["flops"] if cost and "flops" in cost else None


def test_epoch_flops_match_xla_on_linear_chains():
    # XLA counts the products plus the loss's elementwise work on the rows x outputs. How many
    # FLOPs an output element's share of that work is booked at is XLA's choice and changes
    # between releases (1 on jaxlib 0.10, 3 on 0.12), so the test checks what does not: chains
    # that differ only inside (the same rows and output width) differ in XLA's count by exactly
    # the model's difference, and the rest is a small whole number of FLOPs per output element.
    chains = [(64, (4, 8, 3)), (64, (4, 16, 3)), (64, (4, 8, 8, 3)), (128, (4, 8, 3))]
    counts = [_xla_flops(r, w) for r, w in chains]
    if None in counts:
        pytest.skip("this XLA backend gives no cost analysis")
    rest = [c - train_epoch_flops(r, w, nets=1) for c, (r, w) in zip(counts, chains)]
    assert rest[0] == rest[1] == rest[2]                     # the products: exactly the model
    per_output = rest[0] / (64 * 3)
    assert per_output == int(per_output) and 0 <= per_output <= 4
    assert rest[3] == 2 * rest[0]                            # the rest scales with the rows


def test_a_net_needs_two_positive_widths():
    with pytest.raises(ValueError, match="two positive layer widths"):
        multiply_adds_per_row((12,))
    with pytest.raises(ValueError, match="two positive layer widths"):
        train_epoch_flops(10, (12, 0, 6))
