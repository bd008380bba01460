"""Per-pose predictive spread and its calibration (pkd_jax.experiment.uncertainty): the scale
sees the selection split only, it recovers the Gaussian quantile when the spread is the true
sigma, and coverage / sharpness / the spread itself equal hand-computed values."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from pkd_jax.experiment.uncertainty import band, calibrate, calibration_report, coverage, ensemble_spread, min_rows, sharpness


def _ensemble(rng, m, n_rows, n):
    """Members scattered around a truth; the truth is measured with noise."""
    truth = rng.normal(0, 1, (n_rows, n))
    preds = truth + rng.normal(0, 0.3, (m, n_rows, n)) + rng.normal(0, 0.2, (1, n_rows, n))
    tau = truth + rng.normal(0, 0.1, (n_rows, n))
    ptm = truth + rng.normal(0, 0.4, (n_rows, n))
    return preds, tau, ptm


def test_the_scale_uses_the_selection_split_only():
    rng = np.random.default_rng(0)
    ps, ts, ks = _ensemble(rng, 5, 80, 6)
    pt, tt, kt = _ensemble(rng, 5, 200, 6)
    rep = calibration_report(ps, ts, pt, tt, ks, kt, level=0.9)
    scrambled = rng.permutation(tt) * 3.0 + rng.normal(0, 5.0, tt.shape)   # test torques replaced
    rep2 = calibration_report(ps, ts, pt, scrambled, ks, kt, level=0.9)
    assert rep2["scale"] == rep["scale"]
    assert rep2["selection"] == rep["selection"]
    assert rep2["test"] != rep["test"]            # the test numbers do read the test torques
    # and the selection rows are covered at the level, joint by joint (the conformal rank)
    assert min(rep["selection"]["coverage_per_joint"]) >= 0.9


@pytest.mark.parametrize("level", [0.9, 0.5])
def test_gaussian_errors_give_the_normal_quantile_and_fresh_coverage(level):
    rng = np.random.default_rng(1)
    n_sel, n_new, n = 20000, 20000, 3
    sig_sel = rng.uniform(0.1, 2.0, (n_sel, n))   # a heteroscedastic spread, known exactly
    sig_new = rng.uniform(0.1, 2.0, (n_new, n))
    err_sel = rng.normal(0, 1, (n_sel, n)) * sig_sel
    err_new = rng.normal(0, 1, (n_new, n)) * sig_new
    scale = calibrate(sig_sel, err_sel, level)
    z = norm.ppf(0.5 + level / 2)                 # 1.645 at 90 %
    # the quantile estimate's standard error: sqrt(p (1 - p) / N) / f(z), f the density of |Z|
    dens = 2 * norm.pdf(z)
    se_scale = np.sqrt(level * (1 - level) / n_sel) / dens
    np.testing.assert_allclose(scale, z, atol=4 * se_scale)
    if level == 0.9:
        assert abs(z - 1.645) < 1e-3
    per, avg = coverage(err_new, sig_new, scale)
    se_cov = np.sqrt(level * (1 - level) / n_new + (dens * se_scale) ** 2)
    np.testing.assert_allclose(per, level, atol=4 * se_cov)
    assert avg == pytest.approx(per.mean())


def test_coverage_sharpness_calibrate_and_band_on_a_hand_made_example():
    err = np.array([[0.5, -2.0], [1.5, 0.1], [-1.0, 3.0], [0.9, -1.2]])
    spread = np.array([[1.0, 1.0], [1.0, 1.0], [2.0, 1.0], [1.0, 0.5]])
    scale = np.array([1.0, 2.0])
    # joint 1: |e|/s = .5, 1.5, .5, .9 <= 1 -> 3 of 4; joint 2: |e| <= 2 s: 2 <= 2 (the edge
    # counts), .1 <= 2, not 3 <= 2, not 1.2 <= 1 -> 2 of 4
    per, avg = coverage(err, spread, scale)
    np.testing.assert_array_equal(per, [0.75, 0.5])
    assert avg == 0.625
    per_m, _ = coverage(err, spread, scale, mask=np.array([1, 1, 0, 0]))
    np.testing.assert_array_equal(per_m, [0.5, 1.0])
    tau = np.array([[1.0, 2.0], [-1.0, 2.0], [1.0, -2.0], [-1.0, 2.0]])    # RMS 1 and 2
    sh, sh_avg = sharpness(spread, scale, tau)
    # width 2 c s: joint 1 mean(2, 2, 4, 2) = 2.5 / 1; joint 2 mean(4, 4, 4, 2) = 3.5 / 2
    np.testing.assert_allclose(sh, [2.5, 1.75])
    assert sh_avg == pytest.approx(2.125)
    lo, hi = band(np.zeros((4, 2)), spread, scale)
    np.testing.assert_allclose(hi, spread * scale)
    np.testing.assert_allclose(lo, -spread * scale)
    # calibrate: 9 rows, level 0.8 -> the ceil(10 * 0.8) = 8th smallest ratio
    ratio = np.array([0.3, 0.1, 0.9, 0.5, 0.7, 0.2, 0.8, 0.4, 0.6])
    got = calibrate(np.full((9, 1), 2.0), (2.0 * ratio * np.where(np.arange(9) % 2, 1, -1))[:, None], 0.8)
    np.testing.assert_allclose(got, [0.8])


def test_the_spread_combines_member_variance_and_the_teacher_gap():
    preds = np.array([[[1.0, 0.0]], [[3.0, 0.0]]])          # M = 2, N = 1, n = 2
    ptm = np.array([[0.0, 1.0]])
    mean, s = ensemble_spread(preds, ptm)                    # var (ddof 1) = 2, 0; gap = 2, -1
    np.testing.assert_allclose(mean, [[2.0, 0.0]])
    np.testing.assert_allclose(s, [[np.sqrt(6.0), 1.0]])
    _, s0 = ensemble_spread(preds, ptm, gap_weight=0.0)
    np.testing.assert_allclose(s0, [[np.sqrt(2.0), 0.0]])
    _, s_members = ensemble_spread(preds)
    np.testing.assert_allclose(s_members, s0)
    _, s_one = ensemble_spread(preds[:1], ptm)               # one member: the gap alone
    np.testing.assert_allclose(s_one, [[1.0, 1.0]])


def test_bad_shapes_and_levels_raise():
    s = np.ones((20, 2))
    with pytest.raises(ValueError, match="level"):
        calibrate(s, s, 1.0)
    with pytest.raises(ValueError, match="level"):
        calibrate(s, s, 0.0)
    with pytest.raises(ValueError, match="must match"):
        calibrate(s, np.ones((20, 3)))
    with pytest.raises(ValueError, match="too few.*at least 9"):
        calibrate(s[:8], s[:8], 0.9)
    assert min_rows(0.9) == 9 and min_rows(0.5) == 1 and min_rows(0.95) == 19
    np.testing.assert_array_equal(calibrate(s[:9], 0.5 * s[:9], 0.9), [0.5, 0.5])   # 9 rows: the largest ratio
    with pytest.raises(ValueError, match="> 0"):
        calibrate(np.zeros((20, 2)), s)
    with pytest.raises(ValueError, match="3 dimensions"):
        ensemble_spread(np.ones((4, 2)))
    with pytest.raises(ValueError, match="one member and no teacher"):
        ensemble_spread(np.ones((1, 4, 2)))
    with pytest.raises(ValueError, match="scale"):
        coverage(s, s, np.ones(3))
    with pytest.raises(ValueError, match="mask"):
        sharpness(s, 1.0, s, mask=np.ones(3))
    with pytest.raises(ValueError, match="NaN"):
        coverage(np.full((2, 2), np.nan), np.ones((2, 2)), 1.0)


def test_band_along_writes_a_png_and_reports_the_coverage(tmp_path):
    from pkd_jax.experiment.plots import band_along
    rng = np.random.default_rng(3)
    tau = rng.normal(0, 1, (40, 4))
    mean = tau + rng.normal(0, 0.3, tau.shape)
    half = np.full(tau.shape, 0.3)
    lo, hi = mean - half, mean + half
    cov = band_along(tmp_path / "band.png", tau, mean, lo, hi, "test band")
    want = ((lo <= tau) & (tau <= hi)).mean(0)
    np.testing.assert_array_equal(cov, want)
    assert 0 < want.min() and want.max() < 1     # rows inside and outside
    png = (tmp_path / "band.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(png) < 400_000
    cov2 = band_along(tmp_path / "time.png", tau, mean, lo, hi, "in time order", order=np.arange(40)[::-1])
    np.testing.assert_array_equal(cov2, want)    # the order moves rows, not the coverage
    assert (tmp_path / "time.png").stat().st_size > 5_000
    with pytest.raises(ValueError, match="order must be a permutation"):
        band_along(tmp_path / "x.png", tau, mean, lo, hi, "x", order=np.zeros(40, int))
    with pytest.raises(ValueError, match="lower has shape"):
        band_along(tmp_path / "x.png", tau, mean, lo[:, :3], hi, "x")
    with pytest.raises(ValueError, match="lower > upper"):
        band_along(tmp_path / "x.png", tau, mean, hi, lo, "x")
    assert not (tmp_path / "x.png").exists()
