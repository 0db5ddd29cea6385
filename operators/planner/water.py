"""Where the boat may go: the water polygon shrunk by a safety margin, and
shortest paths inside it.

Everything is in local east/north metres (see :mod:`operators.geodesy`).
A straight leg is used whenever it stays in the safe water; otherwise the
leg follows the shortest path of the *visibility graph* of the safe water's
reflex corners (the only places where a shortest path inside a polygon with
holes can bend).
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.ops import nearest_points
from shapely.geometry.base import BaseGeometry

#: How much further in than the margin the visibility-graph corners sit, so
#: that paths around corners stay strictly inside the safe water, metres.
CORNER_INSET_M = 0.05
#: Tolerance of the "is this leg in safe water" test, metres.
CHECK_TOL_M = 1e-3


def shrink(area: BaseGeometry, margin_m: float) -> BaseGeometry:
    """The part of ``area`` at least ``margin_m`` from land (mitred offset).

    A mitred offset contains no point closer than ``margin_m`` to the
    original boundary (it is a subset of the round offset) and keeps few
    vertices, which keeps the visibility graph small.
    """
    if margin_m < 0:
        raise ValueError(f"margin_m must be >= 0, got {margin_m}")
    if margin_m == 0:
        return shapely.make_valid(area)
    return area.buffer(-margin_m, join_style="mitre", mitre_limit=4.0)


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [] if geom.is_empty else [geom]
    if isinstance(geom, MultiPolygon):
        return [g for g in geom.geoms if not g.is_empty]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


def _reflex_corners(poly: Polygon) -> list[tuple[float, float]]:
    """Corners of ``poly`` where its interior angle exceeds 180 degrees."""
    out = []
    poly = shapely.geometry.polygon.orient(poly, 1.0)  # exterior CCW, holes CW
    for ring in [poly.exterior, *poly.interiors]:
        xy = np.asarray(ring.coords)[:-1]
        if len(xy) < 3:
            continue
        prev = np.roll(xy, 1, axis=0)
        nxt = np.roll(xy, -1, axis=0)
        a = xy - prev
        b = nxt - xy
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        # With the interior on the left, a right turn (cross < 0) is reflex.
        out.extend(map(tuple, xy[cross < -1e-9]))
    return out


class WaterMap:
    """The safe water of a lake and shortest water paths in it.

    Parameters
    ----------
    water : shapely Polygon or MultiPolygon
        The lake's water, east/north metres (islands as holes).
    margin_m : float
        Minimum distance from land of every leg, metres.
    """

    def __init__(self, water: BaseGeometry, margin_m: float = 5.0):
        if water is None or water.is_empty or water.area <= 0:
            raise ValueError("water area is empty")
        self.water = shapely.make_valid(water)
        self.margin_m = float(margin_m)
        self.safe = shrink(self.water, self.margin_m)
        if self.safe.is_empty:
            raise ValueError(f"no water is {margin_m} m from land: margin too large")
        if self.margin_m > CHECK_TOL_M:
            self._check = shrink(self.water, self.margin_m - CHECK_TOL_M)
        else:
            self._check = self.water.buffer(CHECK_TOL_M)
        shapely.prepare(self._check)
        self._convex = all(
            len(p.interiors) == 0 and p.convex_hull.area - p.area <= 1e-9 * max(p.area, 1.0)
            for p in _polygons(self.safe)
        ) and len(_polygons(self.safe)) == 1
        inner = shrink(self.water, self.margin_m + CORNER_INSET_M)
        corners = [c for p in _polygons(inner) for c in _reflex_corners(p)]
        self.nodes = np.array(corners, dtype=float).reshape(-1, 2)
        self._build_graph()

    # ------------------------------------------------------------ geometry
    def contains_point(self, xy) -> bool:
        """True when the point (east, north) is in the safe water."""
        return bool(self._check.covers(Point(float(xy[0]), float(xy[1]))))

    def clear(self, a, b) -> bool:
        """True when the straight leg a -> b stays in the safe water."""
        return bool(self._clear_many(np.asarray([a], float), np.asarray([b], float))[0])

    def _clear_many(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        if self._convex:
            # In a convex area a segment between two safe points is safe.
            return shapely.covers(self._check, shapely.points(a)) & shapely.covers(
                self._check, shapely.points(b)
            )
        same = np.all(np.abs(a - b) < 1e-12, axis=1)
        coords = np.stack([a, b + same[:, None] * 1e-9], axis=1)
        lines = shapely.linestrings(coords)
        return shapely.covers(self._check, lines)

    def nearest_safe(self, xy) -> np.ndarray:
        """The point of the safe water nearest to ``xy`` (itself when it is safe)."""
        p = Point(float(xy[0]), float(xy[1]))
        if self._check.covers(p):
            return np.array([p.x, p.y])
        inner = shrink(self.water, self.margin_m + CORNER_INSET_M)
        if inner.is_empty:
            inner = self.safe
        q = nearest_points(inner, p)[0]
        return np.array([q.x, q.y])

    # --------------------------------------------------------------- graph
    def _build_graph(self) -> None:
        n = len(self.nodes)
        self._node_dist = np.zeros((n, n))
        self._pred = np.full((n, n), -9999, dtype=int)
        if n == 0 or self._convex:
            return
        i, j = np.triu_indices(n, 1)
        ok = self._clear_many(self.nodes[i], self.nodes[j])
        w = np.full((n, n), np.inf)
        d = np.hypot(*(self.nodes[i] - self.nodes[j]).T)
        w[i[ok], j[ok]] = d[ok]
        w[j[ok], i[ok]] = d[ok]
        np.fill_diagonal(w, 0.0)
        dense = np.where(np.isinf(w), 0.0, w)
        self._node_dist, self._pred = shortest_path(
            dense, method="D", directed=False, return_predecessors=True
        )

    def _visible(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances from ``p`` to every graph corner (inf when hidden)."""
        n = len(self.nodes)
        if n == 0:
            return np.zeros(0), np.zeros(0, dtype=bool)
        ok = self._clear_many(np.repeat(p[None, :], n, axis=0), self.nodes)
        d = np.hypot(*(self.nodes - p).T)
        return np.where(ok, d, np.inf), ok

    def distance(self, a, b) -> float:
        """Length of the shortest safe-water path a -> b, metres (inf when none)."""
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        if self.clear(a, b):
            return float(np.hypot(*(b - a)))
        da, _ = self._visible(a)
        db, _ = self._visible(b)
        if len(da) == 0:
            return float("inf")
        return float(np.min(da[:, None] + self._node_dist + db[None, :]))

    def path(self, a, b) -> np.ndarray:
        """The shortest safe-water path a -> b as an (m, 2) array from a to b.

        Raises
        ------
        ValueError
            When ``b`` cannot be reached from ``a`` in the safe water.
        """
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        if self.clear(a, b):
            return np.stack([a, b])
        da, _ = self._visible(a)
        db, _ = self._visible(b)
        if len(da) == 0:
            raise ValueError(f"no safe-water path from {a.tolist()} to {b.tolist()}")
        total = da[:, None] + self._node_dist + db[None, :]
        i, j = np.unravel_index(np.argmin(total), total.shape)
        if not np.isfinite(total[i, j]):
            raise ValueError(f"no safe-water path from {a.tolist()} to {b.tolist()}")
        chain = [j]
        while chain[-1] != i:
            chain.append(int(self._pred[i, chain[-1]]))
        chain.reverse()
        return np.vstack([a, self.nodes[chain], b])

    def distances(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Shortest safe-water distances between paired rows of ``a`` and ``b`` (m, 2), metres."""
        a = np.asarray(a, float).reshape(-1, 2)
        b = np.asarray(b, float).reshape(-1, 2)
        out = np.hypot(*(a - b).T)
        if self._convex or len(a) == 0:
            return out
        bad = np.flatnonzero(~self._clear_many(a, b))
        if len(bad) and len(self.nodes) == 0:
            out[bad] = np.inf
            return out
        cache: dict[tuple[float, float], np.ndarray] = {}

        def reach(p):
            key = (float(p[0]), float(p[1]))
            if key not in cache:
                cache[key] = self._visible(p)[0]
            return cache[key]

        for k in bad:
            out[k] = float(np.min(reach(a[k])[:, None] + self._node_dist + reach(b[k])[None, :]))
        return out

    def distance_matrix(self, points: np.ndarray) -> np.ndarray:
        """Pairwise shortest safe-water distances between ``points`` (n, 2), metres."""
        pts = np.asarray(points, float).reshape(-1, 2)
        n = len(pts)
        straight = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
        if self._convex or n < 2:
            return straight
        i, j = np.triu_indices(n, 1)
        ok = self._clear_many(pts[i], pts[j])
        out = straight.copy()
        bad = ~ok
        if bad.any():
            m = len(self.nodes)
            if m == 0:
                out[i[bad], j[bad]] = np.inf
                out[j[bad], i[bad]] = np.inf
                return out
            vis = np.full((n, m), np.inf)
            reach = np.full((n, m), np.inf)  # shortest a -> corner j via any corner
            need = np.unique(np.concatenate([i[bad], j[bad]]))
            for k in need:
                vis[k], _ = self._visible(pts[k])
                reach[k] = np.min(vis[k][:, None] + self._node_dist, axis=0)
            a, b = i[bad], j[bad]
            d = np.min(reach[a] + vis[b], axis=1)
            out[a, b] = d
            out[b, a] = d
        return out

    def route_path(self, points: np.ndarray) -> np.ndarray:
        """Join consecutive ``points`` by safe-water paths; returns the dense polyline."""
        pts = np.asarray(points, float).reshape(-1, 2)
        if len(pts) < 2:
            return pts.copy()
        out = [pts[:1]]
        for a, b in zip(pts[:-1], pts[1:]):
            out.append(self.path(a, b)[1:])
        return np.vstack(out)


def polyline_length_m(points: np.ndarray) -> float:
    """Length of a polyline (n, 2), metres."""
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
