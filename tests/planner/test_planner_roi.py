import itertools

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from operators.planner.roi import choose_k, extract_rois, minimum_enclosing_circle
from operators.planner.water import WaterMap


def brute_force_circle(pts):
    """Smallest of all circles through 2 or 3 points that contain every point."""
    pts = np.unique(np.asarray(pts, float), axis=0)
    if len(pts) == 1:
        return pts[0], 0.0
    best = (None, np.inf)

    def consider(c, r):
        nonlocal best
        if r < best[1] and np.all(np.hypot(*(pts - c).T) <= r * (1 + 1e-9) + 1e-9):
            best = (c, r)

    for a, b in itertools.combinations(pts, 2):
        c = (a + b) / 2
        consider(c, np.hypot(*(a - c)))
    for a, b, c in itertools.combinations(pts, 3):
        m = np.array([b - a, c - a])
        det = 2 * np.linalg.det(m)
        if abs(det) < 1e-12:
            continue
        rhs = np.array([np.dot(b - a, b - a), np.dot(c - a, c - a)])
        u = np.linalg.solve(2 * m, rhs)
        consider(a + u, np.hypot(*u))
    return best


@pytest.mark.parametrize("seed", range(30))
def test_mec_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 25))
    kind = seed % 3
    if kind == 0:
        pts = rng.normal(0, 50, (n, 2))
    elif kind == 1:  # collinear
        t = rng.uniform(-100, 100, n)
        pts = np.c_[t, 0.5 * t + 3]
    else:  # many duplicates on a small grid
        pts = rng.integers(0, 4, (n, 2)).astype(float) * 10
    c, r = minimum_enclosing_circle(pts, seed=seed)
    _, r_ref = brute_force_circle(pts)
    assert r == pytest.approx(r_ref, rel=1e-9, abs=1e-9)
    assert np.all(np.hypot(*(pts - c).T) <= r * (1 + 1e-9) + 1e-9)


def test_mec_order_independent_and_bad_input():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 100, (200, 2))
    radii = {round(minimum_enclosing_circle(pts, seed=s)[1], 9) for s in range(5)}
    assert len(radii) == 1
    with pytest.raises(ValueError):
        minimum_enclosing_circle(np.zeros((0, 2)))
    with pytest.raises(ValueError):
        minimum_enclosing_circle([[0, 0], [np.nan, 1]])


def _blobs(rng, centres, n=40, sd=15.0):
    pts = np.vstack([rng.normal(c, sd, (n, 2)) for c in centres])
    return pts


def test_extract_rois_threshold_clusters_and_values():
    rng = np.random.default_rng(0)
    centres = [(100, 100), (400, 120), (250, 400)]
    hot = _blobs(rng, centres)
    cold = rng.uniform(0, 500, (300, 2))
    sites = np.vstack([hot, cold])
    p = np.r_[np.full(len(hot), 0.9), np.full(len(cold), 0.1)]
    rois = extract_rois(sites, p, threshold=0.5, k=3, seed=1)
    assert len(rois) == 3
    found = sorted(tuple(np.round(r.centre_m, -2)) for r in rois)
    assert found == sorted((float(round(x, -2)), float(round(y, -2))) for x, y in centres)
    for r in rois:
        members = hot[np.hypot(*(hot - r.centre_m).T) <= r.radius_m + 1e-6]
        assert r.n_sites == 40 and len(members) >= 40
        assert r.value == pytest.approx(0.9 * 40)
    assert [r.value for r in rois] == sorted((r.value for r in rois), reverse=True)
    mean = extract_rois(sites, p, threshold=0.5, k=3, seed=1, value_mode="mean")
    assert all(r.value == pytest.approx(0.9) for r in mean)
    assert extract_rois(sites, p, threshold=0.95, k=3) == []


def test_choose_k_automatically():
    rng = np.random.default_rng(2)
    centres = [(0, 0), (500, 0), (0, 500), (500, 500)]
    pts = _blobs(rng, centres, sd=20.0)
    assert choose_k(pts, seed=0) == 4
    rois = extract_rois(pts, np.ones(len(pts)), 0.5, k=None, seed=0)
    assert len(rois) == 4
    # By radius: the smallest k whose circles are all under 100 m.
    assert choose_k(pts, seed=0, max_radius_m=100.0) == 4


def test_k_capped_and_bad_values_ignored():
    sites = np.array([[0, 0], [0, 0], [10, 10], [np.nan, 3]])
    p = np.array([0.9, 0.9, 0.9, 0.9])
    rois = extract_rois(sites, p, 0.5, k=5)
    assert len(rois) == 2
    assert all(r.radius_m == 10.0 for r in rois)  # min radius for single-site clusters
    with pytest.raises(ValueError):
        extract_rois(sites, p[:2], 0.5)


def test_rois_validated_against_lake():
    lake = Polygon([(0, 0), (300, 0), (300, 300), (0, 300)], [Point(150, 150).buffer(60).exterior.coords])
    water = WaterMap(lake, 5.0)
    # One cluster centred on the island (moved into water), one far out of the lake (dropped).
    rng = np.random.default_rng(3)
    ang = rng.uniform(0, 2 * np.pi, 30)
    ring = np.c_[150 + 70 * np.cos(ang), 150 + 70 * np.sin(ang)]
    away = rng.normal((900, 900), 5, (30, 2))
    rois = extract_rois(np.vstack([ring, away]), np.ones(60), 0.5, k=2, water=water, seed=0)
    assert len(rois) == 1
    assert water.contains_point(rois[0].centre_m)
