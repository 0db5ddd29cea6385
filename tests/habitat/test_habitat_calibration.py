"""Named features, calibrated probabilities, quadratic terms, arrival order, stratified grouped CV."""

import numpy as np
import pytest
from scipy.special import expit

from oboat.messages import WaterSample
from operators.habitat.features import features_matrix, sample_columns
from operators.habitat.model import HabitatClassifier
from operators.habitat.validate import (block_size_m, calibration_line,
                                        capped_density_weights, cross_validate,
                                        decluster_weights, density_weights, reliability,
                                        stage2_capped_weights,
                                        spatial_blocks, stage_density)

NAMES = ["temp_c", "salinity_psu", "chlorophyll_ugl"]


def rare(seed, n=4000, b=-4.5):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3))
    y = (rng.random(n) < expit(b + X @ np.array([1.0, -0.7, 0.9]))).astype(int)
    return X, y


def test_unnamed_columns_are_refused_and_names_come_from_the_caller_or_a_dataframe():
    import pandas as pd

    X, y = rare(0)
    with pytest.raises(ValueError, match="unnamed columns"):
        HabitatClassifier().fit(X[:, :3], y)
    with pytest.raises(ValueError, match="unnamed columns"):
        HabitatClassifier().fit(np.column_stack([X, X[:, :1]]), y)  # four: no water names
    m = HabitatClassifier().fit(pd.DataFrame(X, columns=NAMES), y)
    assert m.feature_names_ == NAMES
    assert HabitatClassifier("positional").fit(X, y).feature_names_ == ["x0", "x1", "x2"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prior_correction_brings_mean_p_to_the_prevalence(seed):
    X, y = rare(seed)
    assert 0.01 < y.mean() < 0.05
    raw = HabitatClassifier(NAMES, calibration="none").fit(X, y).p_fish(X)
    cal = HabitatClassifier(NAMES).fit(X, y).p_fish(X)
    assert raw.mean() > 4 * y.mean()  # the balanced fit's p is no probability
    assert cal.mean() == pytest.approx(y.mean(), rel=0.2)
    slope, _ = calibration_line(y, cal)
    assert 0.8 <= slope <= 1.25
    # Without class weights there is nothing to correct.
    plain = HabitatClassifier(NAMES, class_weight=None)
    assert plain.fit(X, y).prior_shift_ == 0.0


def test_reliability_bins_follow_the_truth_when_calibrated():
    X, y = rare(3, n=20000, b=-2.5)
    p = HabitatClassifier(NAMES).fit(X, y).p_fish(X)
    rel = reliability(y, p, n_bins=10)
    assert sum(rel["n"]) == y.size and len(rel["mean_p"]) == 10
    assert np.allclose(rel["mean_p"], rel["observed"], atol=0.04)


def test_quadratic_term_finds_a_hump_and_survives_the_message():
    rng = np.random.default_rng(4)
    t = rng.uniform(5, 25, 3000)
    s = rng.normal(size=3000)
    y = (rng.random(3000) < expit(2.0 - 0.08 * (t - 15.0) ** 2 + 0.3 * s)).astype(int)
    X = np.column_stack([t, s])
    lin = HabitatClassifier(["temp_c", "s"]).fit(X, y)
    quad = HabitatClassifier(["temp_c", "s"], quadratic=("temp_c",)).fit(X, y)
    assert quad.terms_ == ["temp_c", "s", "temp_c^2"] and quad.coef_[2] < 0
    from sklearn.metrics import log_loss
    assert log_loss(y, quad.p_fish(X)) < log_loss(y, lin.p_fish(X)) - 0.05
    back = HabitatClassifier.from_message(quad.to_message(boat="b1", t=0.0))
    assert np.array_equal(back.p_fish(X), quad.p_fish(X))
    with pytest.raises(ValueError, match="not among the features"):
        HabitatClassifier(["a", "b"], quadratic=("c",)).fit(X, y)
    cols = {"temp_c": t, "s": s}
    assert np.array_equal(features_matrix(cols, back.terms_)[:, 2], t * t)


def test_results_do_not_depend_on_arrival_order():
    X, y = rare(5, n=1500, b=-2.0)
    e = np.random.default_rng(5).uniform(0, 2000, y.size)
    n = np.random.default_rng(6).uniform(0, 1000, y.size)
    perm = np.random.default_rng(7).permutation(y.size)
    a = HabitatClassifier(NAMES).fit(X, y)
    b = HabitatClassifier(NAMES).fit(X[perm], y[perm])
    assert np.array_equal(a.coef_, b.coef_) and a.intercept_ == b.intercept_
    ga, gb = spatial_blocks(e, n, 200.0), spatial_blocks(e[perm], n[perm], 200.0)
    va, _ = cross_validate(X, y, groups=ga, estimator=a)
    vb, _ = cross_validate(X[perm], y[perm], groups=gb, estimator=b)
    assert va == pytest.approx(vb, nan_ok=True, rel=1e-12)
    assert block_size_m(e, n, X) == block_size_m(e[perm], n[perm], X[perm])


def test_grouped_cv_scores_every_row_when_fish_sit_in_few_blocks():
    # Fish in two 50 m blocks only (a boat loitering over two spots).
    rng = np.random.default_rng(8)
    e, n = rng.uniform(0, 1000, 2000), rng.uniform(0, 1000, 2000)
    X = np.column_stack([e / 1000 + rng.normal(0, 0.1, 2000), rng.normal(size=2000)])
    y = ((np.hypot(e - 225, n - 225) < 20) | (np.hypot(e - 825, n - 725) < 20)).astype(int)
    g = spatial_blocks(e, n, 50.0)
    v, _ = cross_validate(X, y, groups=g, n_splits=5, estimator=HabitatClassifier(["a", "b"]))
    assert np.unique(g[y == 1]).size == 2
    assert v["n_splits"] == 2 and v["n_unscored"] == 0 and np.isfinite(v["auc"])
    assert v["n"] == y.size


def test_block_size_follows_the_extent_and_the_correlation_range():
    rng = np.random.default_rng(9)
    for scale in (1.0, 40.0):  # a pond and a lake 40 times its size
        e, n = rng.uniform(0, 1000 * scale, 3000), rng.uniform(0, 500 * scale, 3000)
        X = np.column_stack([np.sin(e / (150 * scale)), np.cos(n / (150 * scale))])
        block, how = block_size_m(e, n, X)
        assert 1000 * scale / 20 < block <= np.hypot(1000, 500) * scale / 10 + 1e-9
        assert "correlation range" in how
    _, how = block_size_m(e, n)
    assert "extent" in how


def test_density_weights_give_each_cell_the_same_weight():
    e = np.concatenate([np.full(90, 5.0), np.arange(10) * 100.0 + 50])
    n = np.zeros(100)
    w = density_weights(e, n, 20.0)
    assert w.mean() == pytest.approx(1.0)
    assert w[:90].sum() == pytest.approx(w[90])


def _survey_and_hot_spots(rng):
    """A sparse survey (300 samples) and three spots sampled densely on top of it (600)."""
    e1, n1 = rng.uniform(0, 300, 300), rng.uniform(0, 200, 300)
    centres = rng.uniform(20, 180, (3, 2))
    e2 = np.concatenate([c[0] + rng.normal(0, 6, 200) for c in centres])
    n2 = np.concatenate([c[1] + rng.normal(0, 6, 200) for c in centres])
    return e1, n1, np.concatenate([e1, e2]), np.concatenate([n1, n2])


@pytest.mark.parametrize("seed", range(5))
def test_capped_and_declustered_weights_cap_each_cell_at_the_survey_density(seed):
    rng = np.random.default_rng(seed)
    e1, n1, e, n = _survey_and_hot_spots(rng)
    t = rng.permutation(e.size).astype(float)
    cap = stage_density(e1, n1, 20.0)
    assert 1.0 <= cap < 5.0
    g = spatial_blocks(e, n, 20.0)
    w = capped_density_weights(e, n, 20.0, cap)
    assert w.mean() == pytest.approx(1.0)
    cells, counts = np.unique(g, return_counts=True)
    totals = np.array([w[g == c].sum() for c in cells])
    # Each cell weighs min(k, cap) samples' worth (the same scale for all cells).
    np.testing.assert_allclose(totals / np.minimum(counts, cap),
                               (totals / np.minimum(counts, cap))[0])
    d = decluster_weights(e, n, t, 20.0, int(round(cap)))
    assert set(np.unique(d)) <= {0.0, 1.0}
    for c, k in zip(cells, counts):
        kept = (g == c) & (d == 1)
        assert kept.sum() == min(k, int(round(cap)))
        assert t[kept].max() < t[(g == c) & (d == 0)].min() if (k > kept.sum()) else True


@pytest.mark.parametrize("seed", range(5))
def test_stage2_capped_weights_keep_the_survey_and_cap_what_stage2_added(seed):
    rng = np.random.default_rng(seed)
    e1, n1, e, n = _survey_and_hot_spots(rng)
    stage = np.r_[np.ones(300, int), np.full(600, 2)]
    cap = stage_density(e1, n1, 20.0)
    w = stage2_capped_weights(e, n, stage, 20.0, cap)
    assert w.mean() == pytest.approx(1.0) and np.all(w > 0)
    s1 = stage == 1
    # The survey keeps one weight, the unit; no stage-2 sample weighs more than it.
    unit = w[0]
    np.testing.assert_allclose(w[s1], unit)
    assert np.all(w[~s1] <= unit * (1 + 1e-12))
    g = spatial_blocks(e, n, 20.0)
    for c in np.unique(g[~s1]):
        k = int(((g == c) & ~s1).sum())
        total = w[(g == c) & ~s1].sum() / unit
        assert total == pytest.approx(min(k, cap))
    # The dense ROIs weigh far less than unweighted, far more than decluster's nothing.
    assert cap * 3 < w[~s1].sum() / unit < 600
    # A stage-2 sample without a position weighs nothing; the order does not matter.
    e[-1] = np.nan
    w = stage2_capped_weights(e, n, stage, 20.0, cap)
    assert w[-1] == 0.0
    perm = rng.permutation(e.size)
    np.testing.assert_allclose(stage2_capped_weights(e[perm], n[perm], stage[perm], 20.0, cap),
                               w[perm])
    with pytest.raises(ValueError, match="cap must be > 0"):
        stage2_capped_weights(e, n, stage, 20.0, 0.0)
    with pytest.raises(ValueError, match="stage has shape"):
        stage2_capped_weights(e, n, stage[:-1], 20.0, cap)


def test_sample_columns_carry_fields_and_extras():
    s = [WaterSample(boat="b", t=1.0, ph=7.0, extra={"salinity_psu": 0.3}),
         WaterSample(boat="b", t=2.0, temp_c=9.0, extra={"depth_m": 2.0})]
    c = sample_columns(s)
    assert c["ph"][0] == 7.0 and np.isnan(c["ph"][1]) and c["salinity_psu"][0] == 0.3
    assert np.isnan(c["depth_m"][0]) and c["depth_m"][1] == 2.0 and list(c["t"]) == [1.0, 2.0]
    with pytest.raises(KeyError, match="unknown feature"):
        features_matrix(c, ["chlorophyll_ugl"])
