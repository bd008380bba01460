"""The learned band beside constant bands (pkd_jax.experiment.uncertainty.compare_bands and
constant_band_scale): a spread that knows the error scale is sharper at equal coverage and
ranks the errors, a spread of pure noise is not and does not, the constant band's scale is the
conformal quantile, its coverage on exchangeable data is the level, and the selection-side
scales never read the test split."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import spearmanr

from pkd_jax.experiment.uncertainty import (
    _spearman,
    calibrate,
    compare_bands,
    constant_band_scale,
    coverage,
    ensemble_spread,
)


def _heteroscedastic(rng, m, n_rows, n):
    """Members scattered around the truth with a per-pose, per-joint scale sig (a 50-fold range);
    the ensemble mean's error is sig / sqrt(m) * N(0, 1), and the members' spread (independent of
    their mean for Gaussian members) estimates that scale. The teacher agrees with the mean up to
    a tiny noise, so the gap adds nothing."""
    truth = rng.normal(0, 1, (n_rows, n))
    sig = np.exp(rng.uniform(np.log(0.02), np.log(1.0), (n_rows, n)))
    preds = truth + sig * rng.normal(0, 1, (m, n_rows, n))
    ptm = preds.mean(0) + 0.01 * sig * rng.normal(0, 1, (n_rows, n))
    return preds, truth, ptm


def _homoscedastic(rng, m, n_rows, n):
    """Errors of one scale everywhere; the members' scatter and the teacher gap have a random,
    per-pose scale unrelated to the errors (the spread is pure noise)."""
    noise = rng.uniform(0.05, 1.0, (n_rows, n))
    preds = rng.normal(0, 1, (1, n_rows, n)) + noise * rng.normal(0, 1, (m, n_rows, n))
    mean = preds.mean(0)
    ptm = mean + noise * rng.normal(0, 1, (n_rows, n))
    tau = mean + rng.normal(0, 0.3, (n_rows, n))
    return preds, tau, ptm


def _compare(gen, seed, n_sel, n_test, m=8, n=6, **kw):
    rng = np.random.default_rng(seed)
    ps, ts, ks = gen(rng, m, n_sel, n)
    pt, tt, kt = gen(rng, m, n_test, n)
    return compare_bands(ps, ts, pt, tt, ks, kt, **kw), (ps, ts, ks, pt, tt, kt)


def test_a_spread_that_knows_the_error_scale_is_sharper_at_equal_coverage_and_ranks_the_errors():
    rep, (_, _, _, pt, tt, kt) = _compare(_heteroscedastic, 0, 200, 1500, m=16, draws=500)
    eq = rep["equal_coverage"]
    assert eq["ratio_learned_over_constant_avg"] < 0.85            # seen 0.78
    assert max(eq["ratio_learned_over_constant_per_joint"]) < 0.95
    assert rep["learned_sharper_at_equal_coverage"] == {"per_joint": [True] * 6, "overall": True}
    rk = rep["ranking"]
    assert min(lo for lo, _ in rk["spearman_per_joint_ci95"]) > 0.5     # seen 0.74 on average
    assert rk["spearman_avg_ci95"][0] > 0.6
    # the rank correlation is scipy's on the test rows
    mean, sp = ensemble_spread(pt, kt)
    want = [spearmanr(sp[:, j], np.abs(mean - tt)[:, j]).statistic for j in range(6)]
    np.testing.assert_allclose(rk["spearman_per_joint"], want, atol=1e-4)
    # the oracle rescaling covers ceil(N level) / N of the test rows for both bands (up to the
    # rows its 4-decimal rounding moves across the edge)
    k_eq = int(np.ceil(1500 * 0.9))
    assert eq["coverage"] == round(k_eq / 1500, 4)
    per, _ = coverage(mean - tt, sp, eq["scale_learned"])
    np.testing.assert_allclose(per, k_eq / 1500, atol=4 / 1500)
    per, _ = coverage(mean - tt, np.ones_like(tt), eq["scale_constant"])
    np.testing.assert_allclose(per, k_eq / 1500, atol=4 / 1500)
    assert "oracle" in rep["note"] and "test rows" in rep["note"]
    json.dumps(rep, allow_nan=False)                                   # plain JSON


def test_b_a_spread_of_pure_noise_is_no_sharper_and_does_not_rank():
    rep, _ = _compare(_homoscedastic, 1, 200, 400, draws=1000)
    eq = rep["equal_coverage"]
    assert eq["ratio_learned_over_constant_avg"] >= 1.0               # seen 2.1: noise costs width
    assert min(eq["ratio_learned_over_constant_per_joint"]) >= 0.95
    assert rep["learned_sharper_at_equal_coverage"]["overall"] is False
    rk = rep["ranking"]
    lo, hi = rk["spearman_avg_ci95"]
    assert lo < 0 < hi
    assert max(abs(r) for r in rk["spearman_per_joint"]) < 0.15       # N = 400: one sd is 0.05
    # and as calibrated, the learned band is the wider one
    assert rep["width_ratio_learned_over_constant_avg"] > 1.0


def test_c_the_constant_scale_is_the_conformal_quantile_of_the_absolute_error():
    err = np.array([[0.5, -3.0], [-2.0, 0.2], [1.5, 1.1], [0.1, -0.4], [-1.0, 2.5]])
    # 5 rows at level 0.5: the ceil(6 * 0.5) = 3rd smallest |err|
    np.testing.assert_array_equal(constant_band_scale(err, 0.5), [1.0, 1.1])
    # masked to rows 0, 1, 3 (|err| .5, 2, .1 and 3, .2, .4): the ceil(4 * 0.5) = 2nd smallest
    np.testing.assert_array_equal(constant_band_scale(err, 0.5, mask=np.array([1, 1, 0, 1, 0])), [0.5, 0.4])
    # 19 rows at 0.9: the ceil(20 * 0.9) = 18th smallest, i.e. the second largest
    col = np.arange(1.0, 20.0) * np.where(np.arange(19) % 3, 1, -1)
    np.testing.assert_array_equal(constant_band_scale(col[:, None], 0.9), [18.0])
    with pytest.raises(ValueError, match="too few.*at least 9"):
        constant_band_scale(err, 0.9)
    with pytest.raises(ValueError, match="level"):
        constant_band_scale(err, 1.0)
    # it is calibrate with a spread of one everywhere
    e = np.random.default_rng(2).normal(0, 1, (37, 3))
    np.testing.assert_array_equal(constant_band_scale(e, 0.8), calibrate(np.ones_like(e), e, 0.8))


def test_d_constant_bands_cover_the_level_on_exchangeable_data():
    # 4000 selection rows: the scales' own sampling error (which the bootstrap over test poses
    # does not see) is small beside the test split's
    rep, _ = _compare(_homoscedastic, 3, 4000, 1000, draws=1000)
    for name in ("constant", "teacher", "learned"):
        b = rep["bands"][name]
        lo, hi = b["coverage_avg_ci95"]
        assert lo <= 0.9 <= hi, (name, b["coverage_avg"], lo, hi)
        np.testing.assert_allclose(b["coverage_per_joint"], 0.9, atol=0.035)
        # the bootstrap interval has the binomial width: 2 * 1.96 * sqrt(.9 * .1 / 1000) = 0.037
        widths = [hi - lo for lo, hi in b["coverage_per_joint_ci95"]]
        assert 0.025 < min(widths) and max(widths) < 0.05, widths
        for (lo, hi), c in zip(b["coverage_per_joint_ci95"], b["coverage_per_joint"]):
            assert lo <= c <= hi


def test_e_scrambling_the_test_torques_leaves_the_selection_scales_alone():
    rng = np.random.default_rng(4)
    ps, ts, ks = _heteroscedastic(rng, 8, 80, 6)
    pt, tt, kt = _heteroscedastic(rng, 8, 300, 6)
    rep = compare_bands(ps, ts, pt, tt, ks, kt, draws=200)
    scrambled = rng.permutation(tt) * 3.0 + rng.normal(0, 5.0, tt.shape)
    rep2 = compare_bands(ps, ts, pt, scrambled, ks, kt, draws=200)
    for name in ("learned", "constant", "teacher"):
        assert rep2["bands"][name]["scale"] == rep["bands"][name]["scale"]
        assert rep2["bands"][name]["coverage_per_joint"] != rep["bands"][name]["coverage_per_joint"]
    assert rep2["equal_coverage"] != rep["equal_coverage"]            # the oracle does read the test split
    # a masked test row is as good as an absent one
    keep = np.arange(300) % 4 != 0
    rep_m = compare_bands(ps, ts, pt, tt, ks, kt, draws=200, mask_test=keep.astype(float))
    rep_s = compare_bands(ps, ts, pt[:, keep], tt[keep], ks, kt[keep], draws=200)
    assert rep_m == rep_s


def test_f_bad_shapes_name_the_argument():
    rng = np.random.default_rng(5)
    ps, ts, ks = _homoscedastic(rng, 4, 20, 3)
    pt, tt, kt = _homoscedastic(rng, 4, 30, 3)
    ok = {"preds_sel": ps, "tau_sel": ts, "preds_test": pt, "tau_test": tt, "ptm_sel": ks, "ptm_test": kt}
    bad = {"preds_sel": ps[0], "preds_test": pt[:3], "tau_sel": ts[:5], "tau_test": tt[:, :2],
           "ptm_sel": ks[:, :2], "ptm_test": kt[:7]}
    for name, value in bad.items():
        with pytest.raises(ValueError, match=name):
            compare_bands(**{**ok, name: value}, draws=10)
    with pytest.raises(ValueError, match="mask_sel"):
        compare_bands(**ok, mask_sel=np.ones(19), draws=10)
    with pytest.raises(ValueError, match="mask_test"):
        compare_bands(**ok, mask_test=np.zeros(30), draws=10)
    with pytest.raises(ValueError, match="draws"):
        compare_bands(**ok, draws=0)
    with pytest.raises(ValueError, match="level"):
        compare_bands(**ok, level=1.5, draws=10)
    with pytest.raises(ValueError, match="err_sel"):
        constant_band_scale(np.ones(5))


def test_the_rank_correlation_of_a_resample_counts_repeated_rows_and_ties():
    rng = np.random.default_rng(6)
    x = rng.integers(0, 4, 40).astype(float)          # many ties
    y = x + rng.integers(0, 3, 40)
    idx = rng.integers(0, 40, (20, 40))
    counts = np.stack([np.bincount(i, minlength=40) for i in idx]).astype(float)
    want = [spearmanr(x[i], y[i]).statistic for i in idx]
    np.testing.assert_allclose(_spearman(x, y, counts), want, rtol=1e-12)
    assert np.isnan(_spearman(x, np.ones(40), np.ones((1, 40)))[0])   # a constant variable: none
