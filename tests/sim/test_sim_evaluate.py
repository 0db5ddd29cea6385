"""The map's error against the truth: over the lake, in the hotspots, inside given ROIs."""

import numpy as np
import pytest

from oboat.messages import HabitatModel, Roi
from operators.domain.area import make_lake
from operators.habitat.model import HabitatClassifier
from operators.sim.evaluate import (grid_bias, grid_rmse, in_circles, lake_p, lake_rmse, model_rmse,
                                    roi_circles, roi_rmse)
from operators.sim.world import World


@pytest.fixture(scope="module")
def world():
    return World(make_lake("small", 4), seed=4)


def truth_model(world, shift=0.0) -> HabitatModel:
    """The truth's own logistic, its intercept moved by ``shift`` (0: the truth)."""
    t = world.truth
    return HabitatModel(boat="b1", t=0.0, feature_names=list(t.feature_names),
                        mean=list(t.mean), scale=list(t.scale), coef=list(t.coef),
                        intercept=float(t.intercept) + shift, n_train=10, n_positive=2,
                        c=1.0, version=1)


def roi_at(world, east_m, north_m, radius_m, roi_id=1) -> Roi:
    lat, lon = world.frame.to_geodetic(east_m, north_m)
    return Roi(roi_id=roi_id, lat_deg=float(lat), lon_deg=float(lon), radius_m=radius_m)


def test_in_circles_takes_the_union_and_the_edge():
    e = np.array([0.0, 3.0, 10.0, 20.0, 5.0])
    n = np.zeros(5)
    inside = in_circles(e, n, [[0.0, 0.0], [20.0, 0.0]], [3.0, 1.0])
    assert inside.tolist() == [True, True, False, True, False]
    assert not in_circles(e, n, np.zeros((0, 2)), []).any()
    with pytest.raises(ValueError, match="2 centres but 1 radii"):
        in_circles(e, n, [[0.0, 0.0], [1.0, 1.0]], [1.0])


def test_the_truth_itself_has_no_error_anywhere(world):
    g = world.truth_grid
    w = g["water"]
    e, n = g["east_m"][w], g["north_m"][w]
    rois = [roi_at(world, e[0], n[0], 30.0), roi_at(world, e[-1], n[-1], 20.0, 2)]
    lake, hot, roi = model_rmse(world, truth_model(world), rois)
    assert lake < 1e-9 and hot < 1e-9 and roi < 1e-9
    p = lake_p(world, HabitatClassifier.from_message(truth_model(world)),
               truth_model(world).feature_names)
    assert np.allclose(grid_bias(world, p, rois), 0.0, atol=1e-9)
    # A model with more fish everywhere is above the truth in every region.
    more = lake_p(world, HabitatClassifier.from_message(truth_model(world, 1.0)),
                  truth_model(world).feature_names)
    assert all(b > 0 for b in grid_bias(world, more, rois))


def test_roi_rmse_is_the_rmse_over_the_lake_cells_inside_the_circles(world):
    rng = np.random.default_rng(18)
    g = world.truth_grid
    w = g["water"]
    e, n = g["east_m"][w], g["north_m"][w]
    i, j = rng.choice(e.size, 2, replace=False)
    rois = [roi_at(world, e[i], n[i], 25.0), roi_at(world, e[j], n[j], 15.0, 2)]
    msg = truth_model(world, shift=0.8)
    model = HabitatClassifier.from_message(msg)
    p = lake_p(world, model, msg.feature_names)
    err = p - g["p"][w]
    near = (np.hypot(e - e[i], n - n[i]) <= 25.0) | (np.hypot(e - e[j], n - n[j]) <= 15.0)
    assert 0 < near.sum() < e.size
    want = np.sqrt(np.mean(err[near] ** 2))
    assert roi_rmse(world, model, msg.feature_names, rois) == pytest.approx(want, rel=1e-9)
    lake, hot, roi = model_rmse(world, msg, rois)
    assert roi == pytest.approx(want, rel=1e-9)
    assert (lake, hot) == lake_rmse(world, model, msg.feature_names)
    assert lake == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-9)
    # The circles come back where they were put.
    centres, radii = roi_circles(world, rois)
    assert np.allclose(centres, [[e[i], n[i]], [e[j], n[j]]], atol=1e-6)
    assert radii.tolist() == [25.0, 15.0]


def test_one_circle_over_the_whole_lake_is_the_lake_and_none_or_off_lake_is_nan(world):
    g = world.truth_grid
    w = g["water"]
    e, n = g["east_m"][w], g["north_m"][w]
    ce, cn = float(e.mean()), float(n.mean())
    big = 2.0 * float(np.hypot(e - ce, n - cn).max())
    p = lake_p(world, HabitatClassifier.from_message(truth_model(world, -1.0)),
               truth_model(world).feature_names)
    lake, _, roi = grid_rmse(world, p, [roi_at(world, ce, cn, big)])
    assert roi == pytest.approx(lake, rel=1e-12)
    assert np.isnan(grid_rmse(world, p)[2])
    far = roi_at(world, float(e.max()) + 10 * big, float(n.max()) + 10 * big, 5.0)
    assert np.isnan(grid_rmse(world, p, [far])[2])
    with pytest.raises(ValueError, match="the lake has"):
        grid_rmse(world, p[:-1])
