"""The logistic model, its message form, validation and maps, on a known logistic truth."""

import warnings

import msgspec
import numpy as np
import pytest
from sklearn.base import clone
from sklearn.cluster import KMeans
from sklearn.metrics import roc_auc_score

from oboat.messages import HabitatModel, ProbabilityMap, Roi
from operators.habitat.model import HabitatClassifier, probability
from operators.habitat.surface import (fit_probability_map, grid_around, grid_of,
                                       interpolate_fields, map_to_arrays)
from operators.habitat.validate import (classification_metrics, compare_cv, evaluate_heldout,
                                        spatial_blocks, train_one_predict_rest)
from operators.sim.synthetic_habitat import FEATURES, FRAME, Lake, sample_route, zigzag

TRUE_W = (3.0, -2.0, 4.0, -1.6)


def survey(seed, w=TRUE_W, b=-3.0):
    """Stage 1 over 300 x 200 m and a stage 2 in 4 ROIs, labels drawn from the truth."""
    lake = Lake(seed, w=w, b=b)
    rng = np.random.default_rng(seed + 100)
    _, e, n = sample_route(zigzag(0, 0, 300, 200, 11), 1.5, 3.0)
    X = lake.fields(e, n) + rng.normal(0, 0.02, (e.size, 4)) * lake.SD
    y = (rng.random(e.size) < lake.p_fish(e, n)).astype(int)
    return lake, rng, e, n, X, y


def stage2(lake, rng, model, e, n, X, radius_m=30.0, k=4):
    hot = model.p_fish(X) > 0.6
    km = KMeans(k, n_init=4, random_state=0).fit(np.column_stack([e[hot], n[hot]]))
    out = {"e": [], "n": [], "X": [], "y": [], "g": [], "p_true": []}
    for g, c in enumerate(km.cluster_centers_):
        _, ee, nn = sample_route(zigzag(c[0] - radius_m, c[1] - radius_m, c[0] + radius_m,
                                        c[1] + radius_m, 8), 1.5, 2.0)
        p = lake.p_fish(ee, nn)
        for key, v in (("e", ee), ("n", nn), ("X", lake.fields(ee, nn)), ("p_true", p),
                       ("y", (rng.random(p.size) < p).astype(int)), ("g", np.full(p.size, g))):
            out[key].append(v)
    return {k: np.concatenate(v) for k, v in out.items()}, km.cluster_centers_


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_signs_recovered_and_heldout_roi_auc(seed):
    lake, rng, e, n, X, y = survey(seed)
    model = HabitatClassifier(FEATURES).fit(X, y)
    assert np.array_equal(np.sign(model.coef_), np.sign(TRUE_W))
    s2, _ = stage2(lake, rng, model, e, n, X)
    values, cm = evaluate_heldout(model, s2["X"], s2["y"], s2["g"])
    assert values["auc"] >= 0.8
    # Within reach of the truth's own AUC on the same labels.
    assert values["auc"] >= roc_auc_score(s2["y"], s2["p_true"]) - 0.03
    assert sum(map(sum, cm)) == s2["y"].size
    assert all(f"auc_{g}" in values for g in range(4))
    # Train on one ROI, predict on the others (the paper's evaluation).
    rest = train_one_predict_rest(s2["X"], s2["y"], s2["g"])
    assert "all_heldout" in rest and len(rest) == 4


def test_grouped_cv_reported_beside_random_cv_and_is_not_more_optimistic():
    # A spatially structured residual (a patch of fish the fields do not explain)
    # is where random CV flatters the model; grouped CV should not score higher.
    lake, rng, e, n, X, y = survey(1)
    patch = np.hypot(e - 220, n - 60) < 40
    y = np.where(patch, (rng.random(y.size) < 0.9).astype(int), y)
    groups = spatial_blocks(e, n, 50.0)
    res = compare_cv(X, y, groups, n_splits=5, seed=0)
    g, r = res["cv_grouped"][0], res["cv_random"][0]
    for v in (g, r):
        assert {"auc", "tss", "brier", "precision", "recall", "accuracy"} <= set(v)
        assert v["n"] == y.size and v["n_unscored"] == 0
    assert g["n_splits"] == 5 and r["n_splits"] == 5
    assert g["auc"] <= r["auc"] + 0.01


def test_message_round_trip_gives_bit_identical_predictions():
    _, _, e, n, X, y = survey(3)
    model = HabitatClassifier(FEATURES, C=0.3, calibration="none").fit(X, y)
    msg = model.to_message(boat="b1", t=12.0, trained_on="stage 1", version=1)
    wire = msgspec.msgpack.encode(msg)
    back = msgspec.msgpack.decode(wire, type=HabitatModel)
    assert back == msg
    reloaded = HabitatClassifier.from_message(back)
    rng = np.random.default_rng(0)
    Q = X[rng.permutation(len(X))] + rng.normal(0, 0.1, X.shape)
    assert np.array_equal(model.p_fish(Q), reloaded.p_fish(Q))
    assert np.array_equal(model.predict(Q), reloaded.predict(Q))
    # The stored numbers agree with scikit-learn's own pipeline (to rounding).
    from sklearn.linear_model import LogisticRegression
    from sklearn.preprocessing import StandardScaler
    sc = StandardScaler().fit(X)
    lr = LogisticRegression(C=0.3, class_weight="balanced", max_iter=1000).fit(sc.transform(X), y)
    assert np.allclose(lr.predict_proba(sc.transform(Q))[:, 1], model.p_fish(Q), atol=1e-6)
    assert back.n_train == len(y) and back.n_positive == int(y.sum()) and back.c == 0.3


def test_estimator_contract():
    from sklearn.utils.estimator_checks import check_estimator
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = check_estimator(HabitatClassifier("positional", calibration="none"),
                                  on_fail=None)
        prior = check_estimator(HabitatClassifier("positional"), on_fail=None)
    failed = [r["check_name"] for r in results if r["status"] == "failed"]
    assert failed == []
    # The prior correction undoes class weights on purpose: that check alone must fail.
    failed = [r["check_name"] for r in prior if r["status"] == "failed"]
    assert failed == ["check_class_weight_classifiers"]
    m = HabitatClassifier(C=2.0, feature_names=["a", "b"])
    c = clone(m)
    assert c.get_params() == m.get_params() and c is not m
    assert c.set_params(C=5.0).C == 5.0


def test_missing_values_dropped_for_training_and_nan_at_prediction():
    _, _, _, _, X, y = survey(5)
    Xm = X.copy()
    Xm[::7, 2] = np.nan
    m = HabitatClassifier(FEATURES).fit(Xm, y)
    assert m.n_dropped_ == len(range(0, len(y), 7)) and m.n_train_ == len(y) - m.n_dropped_
    ref = HabitatClassifier(FEATURES).fit(X[~np.isnan(Xm).any(1)], y[~np.isnan(Xm).any(1)])
    assert np.array_equal(m.coef_, ref.coef_)
    p = m.p_fish(Xm)
    assert np.isnan(p[::7]).all() and np.isfinite(np.delete(p, np.s_[::7])).all()


def test_bad_inputs_give_clear_errors():
    X = np.random.default_rng(0).normal(size=(50, 4))
    with pytest.raises(ValueError, match="2 classes"):
        HabitatClassifier(FEATURES).fit(X, np.zeros(50, int))
    with pytest.raises(ValueError, match="feature_names"):
        HabitatClassifier(feature_names=["ph"]).fit(X, np.arange(50) % 2)
    bad = HabitatModel(boat="b", t=0, feature_names=["ph"], mean=[0.0], scale=[0.0],
                       coef=[1.0], intercept=0.0, n_train=1, n_positive=1, c=1.0)
    with pytest.raises(ValueError, match="scale"):
        HabitatClassifier.from_message(bad)
    with pytest.raises(ValueError, match="disagree"):
        HabitatClassifier.from_message(msgspec.structs.replace(bad, mean=[0.0, 1.0]))


def test_probability_formula():
    X = np.array([[1.0, 2.0], [3.0, -1.0]])
    p = probability(X, [1.0, 0.0], [2.0, 1.0], [0.5, -1.0], 0.25)
    z = 0.25 + 0.5 * (X[:, 0] - 1) / 2 - 1.0 * X[:, 1]
    assert np.allclose(p, 1 / (1 + np.exp(-z)))


def test_metrics_against_hand_counts():
    y = np.array([1, 1, 0, 0, 0, 1])
    p = np.array([0.9, 0.4, 0.6, 0.1, 0.2, 0.8])
    v, cm = classification_metrics(y, p)
    assert cm == [[2, 1], [1, 2]]
    assert v["precision"] == pytest.approx(2 / 3) and v["recall"] == pytest.approx(2 / 3)
    assert v["tss"] == pytest.approx(2 / 3 + 2 / 3 - 1)
    assert v["brier"] == pytest.approx(np.mean((p - y) ** 2))
    v1, _ = classification_metrics(np.zeros(4, int), np.full(4, 0.2))
    assert np.isnan(v1["auc"])


def test_spatial_blocks():
    e = np.array([0.0, 49.0, 50.0, 120.0, np.nan])
    n = np.array([0.0, 10.0, 0.0, 99.0, 0.0])
    g = spatial_blocks(e, n, 50.0)
    assert g[0] == g[1] != g[2] and g[3] not in g[:3] and g[4] == -1


@pytest.mark.parametrize("seed", range(3))
def test_gp_interpolation_recovers_a_smooth_field_and_sd_grows_off_data(seed):
    rng = np.random.default_rng(seed)
    e, n = rng.uniform(0, 60, (2, 200))

    def f(a, b):
        return np.sin(a / 15.0) + np.cos(b / 20.0)

    q_in = rng.uniform(10, 50, (2, 100))
    mean, sd = interpolate_fields(e, n, (f(e, n) + rng.normal(0, 0.01, 200))[:, None],
                                  *q_in, length_scale_m=15.0)
    assert mean.shape == sd.shape == (100, 1)
    assert np.max(np.abs(mean[:, 0] - f(*q_in))) < 0.1
    _, sd_far = interpolate_fields(e, n, f(e, n)[:, None], [200.0], [200.0],
                                   length_scale_m=15.0)
    assert sd_far[0, 0] > 5 * np.median(sd[:, 0])


def test_probability_map_layout_and_round_trip():
    lake, rng, e, n, X, y = survey(0)
    model = HabitatClassifier(FEATURES).fit(X, y)
    ce, cn = 150.0, 100.0
    lat, lon = FRAME.to_geodetic(ce, cn)
    roi = Roi(roi_id=7, lat_deg=float(lat), lon_deg=float(lon), radius_m=30.0)
    _, ee, nn = sample_route(zigzag(ce - 30, cn - 30, ce + 30, cn + 30, 8), 1.5, 2.0)
    Xr = lake.fields(ee, nn)
    pm = fit_probability_map(model, FRAME, roi, ee, nn, Xr, cell_m=5.0, boat="b1", t=1.0,
                             n_draws=32, max_points=150)
    pm = msgspec.msgpack.decode(msgspec.msgpack.encode(pm), type=ProbabilityMap)
    east, north, p, sd = map_to_arrays(pm)
    assert p.shape == (pm.ny, pm.nx) == (12, 12) and sd.shape == p.shape
    assert np.all((p >= 0) & (p <= 1)) and np.all(sd >= 0)
    # Row-major north-major: p[iy, ix] is the model at (east[ix], north[iy]).
    ee2, nn2 = np.meshgrid(east, north)
    truth = model.p_fish(lake.fields(ee2.ravel(), nn2.ravel())).reshape(p.shape)
    assert np.corrcoef(truth.ravel(), p.ravel())[0, 1] > 0.9
    assert np.allclose(east.mean(), ce) and np.allclose(north.mean(), cn)
    g, want = grid_of(pm), grid_around(ce, cn, 30.0, 5.0)
    assert (g.nx, g.ny, g.cell_m) == (want.nx, want.ny, want.cell_m)
    # The ROI centre went through lat/lon and back: equal to well under a millimetre.
    assert abs(g.east0_m - want.east0_m) < 1e-6 and abs(g.north0_m - want.north0_m) < 1e-6


def test_map_uncertainty_is_higher_where_data_are_sparse():
    lake, rng, e, n, X, y = survey(2)
    model = HabitatClassifier(FEATURES).fit(X, y)
    lat, lon = FRAME.to_geodetic(150.0, 100.0)
    roi = Roi(roi_id=1, lat_deg=float(lat), lon_deg=float(lon), radius_m=40.0)
    # Samples only in the western half of the circle.
    _, ee, nn = sample_route(zigzag(110, 60, 150, 140, 8), 1.5, 2.0)
    pm = fit_probability_map(model, FRAME, roi, ee, nn, lake.fields(ee, nn), cell_m=5.0,
                             boat="b1", t=0.0, max_points=150)
    east, _, _, sd = map_to_arrays(pm)
    assert sd[:, east > 175].mean() > 2 * sd[:, (east > 115) & (east < 145)].mean()


def test_map_to_arrays_rejects_inconsistent_maps():
    bad = ProbabilityMap(boat="b", t=0, roi_id=1, lat0_deg=0, lon0_deg=0, cell_m=1, nx=2,
                         ny=2, east0_m=0, north0_m=0, p_fish=[0.1] * 3, sd=[])
    with pytest.raises(ValueError):
        map_to_arrays(bad)
