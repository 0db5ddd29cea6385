"""Seeded random lake shapes for the planner tests (east/north metres)."""

import numpy as np
from shapely.geometry import MultiPoint, Point, Polygon

from oboat.operator import MissionContext


def on_demo(seed: int = 0) -> MissionContext:
    """A mission on the simulator's demo lake (the planner operator's area)."""
    return MissionContext(seed=seed, area="demo")


def convex_lake(rng: np.random.Generator, size_m: float = 400.0) -> Polygon:
    pts = rng.uniform(0, size_m, (12, 2))
    return MultiPoint([tuple(p) for p in pts]).convex_hull


def star_lake(rng: np.random.Generator, r_m: float = 250.0, n: int = 14) -> Polygon:
    """A non-convex star-shaped lake (deep bays)."""
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = r_m * rng.uniform(0.45, 1.0, n)
    return Polygon(np.c_[rad * np.cos(ang), rad * np.sin(ang)]).buffer(0)


def island_lake(rng: np.random.Generator, size_m: float = 500.0, n_islands: int = 3) -> Polygon:
    """A rectangle with round-ish, well separated islands."""
    h_m = 0.7 * size_m
    holes: list = []
    centres: list = []
    while len(holes) < n_islands:
        c = rng.uniform([0.2 * size_m, 0.2 * h_m], [0.8 * size_m, 0.8 * h_m])
        r = rng.uniform(0.04, 0.09) * size_m
        if all(np.hypot(*(c - c2)) > r + r2 + 40 for c2, r2 in centres):
            centres.append((c, r))
            holes.append(Point(*c).buffer(r, 5).exterior.coords)
    return Polygon([(0, 0), (size_m, 0), (size_m, h_m), (0, h_m)], holes)
