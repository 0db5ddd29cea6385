"""Bathymetry of the simulated lake: a smooth depth field, shallow at every shore.

``depth = min + (max - min) * (1 - exp(-d / shelf)) * m(x)`` where ``d`` is
the distance to the nearest shore (lake edge or island) and ``m`` in
``[0.55, 1]`` is a smooth random modulation (basins and shoals). The field is
precomputed on a grid and interpolated bilinearly, so queries are cheap;
points on land have depth 0.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from operators.domain.area import Area

from .randomfield import RandomField


class BathymetryParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the depth field.

    Parameters
    ----------
    min_depth_m, max_depth_m : float
        Depth at the shore and the deepest possible point, metres.
    shelf_m : float
        Distance from shore over which the bottom drops (e-folding), metres.
    length_m : float
        Length scale of the basins/shoals modulation, metres.
    cell_m : float
        Grid cell of the precomputed field, metres.
    """

    min_depth_m: float = 1.0
    max_depth_m: float = 12.0
    shelf_m: float = 30.0
    length_m: float = 60.0
    cell_m: float = 2.0

    def __post_init__(self):
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ValueError("need 0 < min_depth_m < max_depth_m")
        for k in ("shelf_m", "length_m", "cell_m"):
            if not getattr(self, k) > 0:
                raise ValueError(f"BathymetryParams.{k} must be > 0")


class Bathymetry:
    """Water depth (m) over a lake.

    Parameters
    ----------
    lake : operators.domain.area.Area
    params : BathymetryParams
    seed : int
    """

    def __init__(self, lake: Area, params: BathymetryParams = BathymetryParams(), seed: int = 0):
        self.lake = lake
        self.params = params
        rng = np.random.default_rng([seed, 0xBA7])
        mod = RandomField(rng, params.length_m, n_features=48)
        e0, n0, e1, n1 = lake.bounds_en
        c = params.cell_m
        self._e0, self._n0, self._c = e0 - c, n0 - c, c
        es = np.arange(e0 - c, e1 + 2 * c, c)
        ns = np.arange(n0 - c, n1 + 2 * c, c)
        ee, nn = np.meshgrid(es, ns)
        water = lake.contains(ee, nn)
        d = np.zeros_like(ee)
        d[water] = lake.shore_distance_m(ee[water], nn[water])
        m = 0.775 + 0.225 * np.tanh(mod(ee, nn))
        depth = params.min_depth_m + (params.max_depth_m - params.min_depth_m) * (
            1.0 - np.exp(-d / params.shelf_m)) * m
        self.grid_depth_m = np.where(water, depth, 0.0)
        self.grid_water = water
        self.grid_east_m, self.grid_north_m = es, ns

    def depth_at_m(self, east_m: float, north_m: float) -> float:
        """:meth:`depth_m` at one point, in plain floats (the sonar's ping under the boat).

        The same bilinear read and water mask; numpy's per-call overhead on
        one point cost more than the rest of a sonar ping.
        """
        g = self.grid_depth_m
        fx = (east_m - self._e0) / self._c
        fy = (north_m - self._n0) / self._c
        ix = min(max(math.floor(fx), 0), g.shape[1] - 2)
        iy = min(max(math.floor(fy), 0), g.shape[0] - 2)
        tx = min(max(fx - ix, 0.0), 1.0)
        ty = min(max(fy - iy, 0.0), 1.0)
        wsum = val = 0.0
        for c, w in ((g[iy, ix], (1 - tx) * (1 - ty)), (g[iy, ix + 1], tx * (1 - ty)),
                     (g[iy + 1, ix], (1 - tx) * ty), (g[iy + 1, ix + 1], tx * ty)):
            if c > 0:  # land cells hold 0: the water corners carry the value
                wsum += w
                val += w * float(c)
        val = val / wsum if wsum > 0 else 0.0
        if not self.lake.contains_point(east_m, north_m):
            return 0.0
        return max(val, self.params.min_depth_m)

    def depth_m(self, east_m, north_m) -> np.ndarray:
        """Depth at points, metres (0 on land, bilinear inside; vectorised).

        The water mask is exact (the polygon), so a point just inside the
        shore reads at least ``min_depth_m`` even where the grid is coarse.
        """
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        g = self.grid_depth_m
        fx = (e - self._e0) / self._c
        fy = (n - self._n0) / self._c
        ix = np.clip(np.floor(fx).astype(int), 0, g.shape[1] - 2)
        iy = np.clip(np.floor(fy).astype(int), 0, g.shape[0] - 2)
        tx = np.clip(fx - ix, 0.0, 1.0)
        ty = np.clip(fy - iy, 0.0, 1.0)
        # Land cells hold 0; use the nearest water value there instead so
        # depth near the shore does not dip towards 0.
        corners = np.stack([g[iy, ix], g[iy, ix + 1], g[iy + 1, ix], g[iy + 1, ix + 1]])
        w = np.stack([(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty])
        wet = corners > 0
        wsum = np.sum(w * wet, axis=0)
        val = np.where(wsum > 0, np.sum(w * corners * wet, axis=0) / np.where(wsum > 0, wsum, 1), 0)
        inside = self.lake.contains(e, n)
        return np.where(inside, np.maximum(val, self.params.min_depth_m), 0.0)
