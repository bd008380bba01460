"""The integrated-variance acquisition (pkd_jax.experiment.acquisition): the greedy loop's
rank-one bookkeeping equals conditioning the full localised covariance directly, picks and
gains alike; a row among the reference poses beats one of larger variance far from them; the
space-filling share is the maximin pick on its schedule; fixed directions are kept; bootstrap
counts as a mask weight the loss and the statistics as the resampled rows do; the residual
noise is the mean squared residual of the ensemble mean."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.losses import masked_loss
from pkd_jax.core.normalisation import masked_mean_std
from pkd_jax.core.sampling import make_limits
from pkd_jax.experiment import acquisition as aq


def _direct(pc, pr, zc, zr, w, s2, picks, us, length=aq.LOCALISATION, g=aq.DIRECTION_DISTANCE):
    """Greedy choices and integrated variances from the full covariance of every joint,
    conditioned pick by pick (the Gaussian update)."""
    m, nc, n, _ = pc.shape
    nr = pr.shape[1]
    cov = []
    for j in range(n):
        p = np.concatenate([pc[:, :, j, :].reshape(m, -1), pr[:, :, j, :].reshape(m, -1)], 1)
        d = (p - p.mean(0)) / np.sqrt(m - 1)
        x = np.concatenate([np.concatenate([np.repeat(zc, 2, 0), g * np.tile([[0.0], [1.0]], (nc, 1))], 1),
                            np.concatenate([np.repeat(zr, 2, 0), g * np.tile([[0.0], [1.0]], (nr, 1))], 1)])
        cov.append((d.T @ d) * np.exp(-((x[:, None] - x[None]) ** 2).sum(-1) / (2 * length ** 2)))
    iv, best = [], []
    for i in range(len(picks) + 1):
        iv.append(sum(w[j] ** 2 * np.diag(cov[j])[2 * nc:].mean() for j in range(n)))
        if i == len(picks):
            break
        score = np.full(nc, -np.inf)
        for c in set(range(nc)) - set(picks[:i]):
            score[c] = sum(max(w[j] ** 2 * (cov[j][c * 2 + d, 2 * nc:] ** 2).mean() / (cov[j][c * 2 + d, c * 2 + d] + s2[j])
                               for d in range(2)) for j in range(n))
        best.append(int(np.argmax(score)))
        for j in range(n):
            p = picks[i] * 2 + int(us[i][j])
            cov[j] = cov[j] - np.outer(cov[j][:, p], cov[j][p]) / (cov[j][p, p] + s2[j])
    return best, np.asarray(iv)


def test_the_rank_one_bookkeeping_equals_conditioning_the_full_covariance():
    rng = np.random.default_rng(0)
    m, nc, nr, n = 6, 40, 30, 2
    pc, pr = rng.normal(size=(m, nc, n, 2)), rng.normal(size=(m, nr, n, 2))
    zc, zr = rng.uniform(size=(nc, n)), rng.uniform(size=(nr, n))
    u_opt = np.stack([np.zeros((nc, n)), np.ones((nc, n))], -1)
    w, s2 = np.array([1.0, 0.5]), np.array([0.3, 0.2])
    a = aq.select(pc, pr, zc, zr, u_opt, 6, weight=w, noise=s2, fill_share=0.0)
    best, iv = _direct(pc, pr, zc, zr, w, s2, a.index.tolist(), a.u)
    assert a.index.tolist() == best and len(set(best)) == 6
    np.testing.assert_allclose(a.integrated_variance, iv, rtol=1e-6)
    np.testing.assert_allclose(a.gain, -np.diff(iv), rtol=1e-5)
    assert np.all(a.gain > 0) and list(a.kind) == ["ivr"] * 6


def test_a_row_among_the_reference_poses_beats_a_larger_variance_far_from_them():
    """One member direction shared by every point (a rank-one covariance): the candidate of
    three times the spread in the far corner loses to the one in the middle of the reference."""
    rng = np.random.default_rng(1)
    zr = rng.uniform(0.0, 0.5, (60, 1))
    zc = np.array([[0.97], [0.25], [0.6], [0.7]])
    amp = np.array([3.0, 1.0, 0.1, 0.1])
    e = rng.normal(size=8)
    pc = (e[:, None, None, None] * amp[None, :, None, None]) * np.ones((1, 4, 1, 2))
    pr = e[:, None, None, None] * np.ones((1, 60, 1, 2))
    u_opt = np.stack([np.zeros((4, 1)), np.ones((4, 1))], -1)
    a = aq.select(pc, pr, zc, zr, u_opt, 1, weight=np.ones(1), noise=np.ones(1), fill_share=0.0)
    assert a.index[0] == 1
    assert np.argmax(pc.var(0)[:, 0, 0]) == 0                    # the largest variance is the corner's


def test_the_space_filling_share_is_the_maximin_pick_on_its_schedule():
    rng = np.random.default_rng(2)
    m, nc, nr, n = 5, 80, 20, 3
    pc, pr = rng.normal(size=(m, nc, n, 2)), rng.normal(size=(m, nr, n, 2))
    zc, zr = rng.uniform(size=(nc, n)), rng.uniform(size=(nr, n))
    rec = rng.uniform(size=(10, n))
    u_opt = np.stack([np.zeros((nc, n)), np.ones((nc, n))], -1)
    a = aq.select(pc, pr, zc, zr, u_opt, 8, weight=np.ones(n), noise=np.ones(n), fill_recorded=rec,
                  recorded_u=np.ones((10, n)), fill_share=0.25)
    assert list(a.kind) == ["ivr", "ivr", "ivr", "fill"] * 2
    for i in np.flatnonzero(a.kind == "fill"):
        have = np.concatenate([rec, zc[a.index[:i]]])
        d = np.linalg.norm(zc[:, None] - have[None], axis=-1).min(1)
        d[a.index[:i]] = -np.inf
        assert a.index[i] == int(np.argmax(d))
    # the fill picks' free directions balance each joint: ten recorded with u = 1 -> u = 0 first
    np.testing.assert_array_equal(a.u[3], np.zeros(n))
    # without an ensemble every pick fills; the directions alternate to stay near half
    lim = make_limits(np.zeros(n), np.ones(n))
    fill = aq.plan_batch(zc, 4, lim, None)
    assert list(fill.kind) == ["fill"] * 4 and fill.u[:, 0].tolist() == [1.0, 0.0, 1.0, 0.0]
    with pytest.raises(ValueError, match="1 member gives no covariance"):
        aq.select(pc[:1], pr[:1], zc, zr, u_opt, 2, weight=np.ones(n), noise=np.ones(n))


def test_fixed_directions_are_kept_and_bad_input_is_named():
    rng = np.random.default_rng(3)
    lim = make_limits(-np.ones(2), np.ones(2))
    cand = rng.uniform(-1, 1, (50, 2))
    cu = (rng.random((50, 2)) < 0.5).astype(float)
    amp = rng.uniform(0.5, 1.5, (6, 1, 2))

    def predict(q, u):
        return amp * np.sin(3 * q[None] + u[None]) + 0.1 * np.arange(6)[:, None, None]

    a = aq.plan_batch(cand, 5, lim, predict, cand_u=cu, reference=rng.uniform(-1, 1, (40, 2)))
    np.testing.assert_array_equal(a.u, cu[a.index])
    assert len(set(a.index.tolist())) == 5
    with pytest.raises(ValueError, match="k must be an integer in"):
        aq.plan_batch(cand, 51, lim, predict, cand_u=cu)
    with pytest.raises(ValueError, match=r"cand_u must have shape \(50, 2\)"):
        aq.plan_batch(cand, 2, lim, predict, cand_u=cu[:3])


def test_bootstrap_counts_weight_the_loss_and_statistics_as_the_resampled_rows_do():
    rng = np.random.default_rng(4)
    mask = np.ones(12)
    mask[[3, 11]] = 0.0                                            # padding rows stay out
    w = aq.bootstrap_masks(mask, 3, [1, 2])
    assert w.shape == (3, 12) and np.all(w[:, [3, 11]] == 0) and np.all(w.sum(1) == 10)
    assert not np.array_equal(w[0], w[1])
    np.testing.assert_array_equal(w, aq.bootstrap_masks(mask, 3, [1, 2]))
    x, y = rng.normal(size=(12, 4)), rng.normal(size=(12, 4))
    for wm in w:
        dup = np.repeat(np.arange(12), wm.astype(int))
        np.testing.assert_allclose(masked_loss("mse", jnp.asarray(x), jnp.asarray(y), jnp.asarray(wm)),
                                   np.mean((x[dup] - y[dup]) ** 2), rtol=1e-5)
        mu, sd = masked_mean_std(jnp.asarray(x), jnp.asarray(wm))
        np.testing.assert_allclose(mu, x[dup].mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(sd, x[dup].std(0), rtol=1e-4)
    per_joint = aq.bootstrap_masks(np.ones((12, 4)) * mask[:, None], 3, [1, 2])
    np.testing.assert_array_equal(per_joint, w[..., None] * np.ones(4))


def test_the_residual_noise_is_the_mean_squared_residual_of_the_ensemble_mean():
    pred = np.array([[[1.0, 2.0], [3.0, 4.0]], [[3.0, 2.0], [5.0, 8.0]]])     # mean [[2, 2], [4, 6]]
    tau = np.array([[1.0, 1.0], [4.0, 0.0]])
    np.testing.assert_allclose(aq.residual_noise(pred, tau, np.ones(2)), [0.5, 18.5])
    np.testing.assert_allclose(aq.residual_noise(pred, tau, np.array([[1.0, 0.0], [1.0, 1.0]])), [0.5, 36.0])
