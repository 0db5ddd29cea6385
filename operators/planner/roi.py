"""Regions of interest: sites above a threshold -> k-means clusters -> minimum enclosing circles.

Sites are local east/north metres with a value each (a predicted fish
probability or an observed fish count). ``k`` is given (the paper uses 5) or
chosen automatically (see :func:`choose_k`). Each cluster's exact minimum
enclosing circle (Welzl's algorithm, randomised incremental form, seeded)
becomes a region of interest, validated against the lake: the centre is moved
into safe water if needed and a circle mostly on land is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import Point

from .water import WaterMap

_REL_EPS = 1e-10


def _circle_two(a: np.ndarray, b: np.ndarray):
    c = (a + b) / 2.0
    return c, float(np.hypot(*(a - c)))


def _circle_three(a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Circumcircle of a, b, c; for (near-)collinear points the circle on the farthest pair."""
    bx, by = b - a
    cx, cy = c - a
    d = 2.0 * (bx * cy - by * cx)
    scale = max(bx * bx + by * by, cx * cx + cy * cy, 1e-300)
    if abs(d) <= 1e-12 * scale:
        pairs = [(a, b), (a, c), (b, c)]
        p, q = max(pairs, key=lambda pq: float(np.hypot(*(pq[0] - pq[1]))))
        return _circle_two(p, q)
    ux = (cy * (bx * bx + by * by) - by * (cx * cx + cy * cy)) / d
    uy = (bx * (cx * cx + cy * cy) - cx * (bx * bx + by * by)) / d
    centre = a + np.array([ux, uy])
    return centre, float(np.hypot(ux, uy))


def _inside(p: np.ndarray, centre: np.ndarray, r: float) -> bool:
    return float(np.hypot(*(p - centre))) <= r * (1.0 + _REL_EPS) + 1e-9


def minimum_enclosing_circle(points, seed: int = 0) -> tuple[np.ndarray, float]:
    """The smallest circle containing every point (Welzl, randomised incremental).

    Expected O(n) time; exact up to floating point. Duplicates and collinear
    points are handled (a degenerate triple falls back to its farthest pair).

    Parameters
    ----------
    points : array (n, 2)
        Points, metres; n >= 1.
    seed : int
        Seed of the random insertion order.

    Returns
    -------
    centre : ndarray (2,), radius : float (metres)
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("minimum_enclosing_circle needs at least one point")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    pts = np.unique(pts, axis=0)
    pts = pts[np.random.default_rng(seed).permutation(len(pts))]
    centre, r = pts[0].copy(), 0.0
    for i in range(1, len(pts)):
        if _inside(pts[i], centre, r):
            continue
        centre, r = pts[i].copy(), 0.0
        for j in range(i):
            if _inside(pts[j], centre, r):
                continue
            centre, r = _circle_two(pts[i], pts[j])
            for k in range(j):
                if not _inside(pts[k], centre, r):
                    centre, r = _circle_three(pts[i], pts[j], pts[k])
    return centre, r


@dataclass(frozen=True)
class RegionOfInterest:
    """A circle to survey finely, east/north metres."""

    roi_id: int
    centre_m: np.ndarray
    radius_m: float
    value: float
    n_sites: int


def choose_k(points: np.ndarray, k_max: int = 8, seed: int = 0,
             max_radius_m: float | None = None) -> int:
    """Choose the number of clusters.

    With ``max_radius_m``: the smallest k in 1..k_max whose clusters' enclosing
    circles are all at most that radius (k_max when none is). Otherwise: the
    k in 2..k_max with the best silhouette score (1 when there are too few
    distinct points).
    """
    n = len(np.unique(points, axis=0))
    k_max = max(1, min(k_max, n))
    if max_radius_m is not None:
        for k in range(1, k_max + 1):
            labels = _kmeans(points, k, seed)
            radii = [minimum_enclosing_circle(points[labels == c], seed)[1] for c in range(k)]
            if max(radii) <= max_radius_m:
                return k
        return k_max
    if n < 3:
        return 1
    from sklearn.metrics import silhouette_score  # see _kmeans

    best_k, best_s = 1, -np.inf
    for k in range(2, min(k_max, n - 1) + 1):
        labels = _kmeans(points, k, seed)
        if len(np.unique(labels)) < 2:
            continue
        s = silhouette_score(points, labels)
        if s > best_s + 1e-12:
            best_k, best_s = k, s
    return best_k


def _kmeans(points: np.ndarray, k: int, seed: int) -> np.ndarray:
    if k <= 1:
        return np.zeros(len(points), dtype=int)
    # Imported when first needed: scikit-learn (and pandas through it) is the
    # largest import of the planner, and a standby planner on the boat never
    # clusters unless it takes over before the ROIs are chosen.
    from sklearn.cluster import KMeans

    return KMeans(n_clusters=k, n_init=4, random_state=seed).fit_predict(points)


def extract_rois(sites_m, values, threshold: float, k: int | None = 5,
                 water: WaterMap | None = None, seed: int = 0, value_mode: str = "sum",
                 min_radius_m: float = 10.0, min_water_fraction: float = 0.5,
                 k_max: int = 8, max_radius_m: float | None = None) -> list[RegionOfInterest]:
    """Regions of interest from valued sites.

    Parameters
    ----------
    sites_m : array (n, 2)
        Site positions, east/north metres.
    values : array (n,)
        Value of each site (probability or count); NaN sites are ignored.
    threshold : float
        Keep sites whose value is strictly above it (the paper's epsilon).
    k : int or None
        Number of clusters; None chooses it (:func:`choose_k`). It is capped at
        the number of distinct kept sites.
    water : WaterMap, optional
        When given, a ROI's centre is moved into safe water if it is not, and
        a ROI with less than ``min_water_fraction`` of its disc in safe water
        is dropped.
    seed : int
        Seeds k-means and Welzl's algorithm.
    value_mode : "sum" or "mean"
        ROI value: the sum (default: favours many likely sites) or the mean of
        its sites' values.
    min_radius_m : float
        Smallest radius given to a ROI (a one-site cluster has radius 0), metres.

    Returns
    -------
    list of RegionOfInterest, ids 0.. in decreasing value.
    """
    pts = np.asarray(sites_m, float).reshape(-1, 2)
    vals = np.asarray(values, float).reshape(-1)
    if len(pts) != len(vals):
        raise ValueError(f"{len(pts)} sites but {len(vals)} values")
    if value_mode not in ("sum", "mean"):
        raise ValueError(f"value_mode must be 'sum' or 'mean', got {value_mode!r}")
    if k is not None and k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    ok = np.isfinite(vals) & np.all(np.isfinite(pts), axis=1) & (vals > threshold)
    pts, vals = pts[ok], vals[ok]
    if len(pts) == 0:
        return []
    n_distinct = len(np.unique(pts, axis=0))
    if k is None:
        k = choose_k(pts, k_max=k_max, seed=seed, max_radius_m=max_radius_m)
    k = min(k, n_distinct)
    labels = _kmeans(pts, k, seed)
    rois = []
    for c in range(k):
        members = labels == c
        if not members.any():
            continue
        centre, r = minimum_enclosing_circle(pts[members], seed)
        r = max(r, min_radius_m)
        if water is not None:
            if not water.contains_point(centre):
                centre = water.nearest_safe(centre)
            disc = Point(*centre).buffer(r, 32)
            if disc.intersection(water.safe).area < min_water_fraction * disc.area:
                continue
        v = float(vals[members].sum() if value_mode == "sum" else vals[members].mean())
        rois.append((v, centre, r, int(members.sum())))
    rois.sort(key=lambda t: -t[0])
    return [RegionOfInterest(i, np.asarray(c, float), float(r), v, n)
            for i, (v, c, r, n) in enumerate(rois)]
