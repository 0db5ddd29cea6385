"""Probability maps over a survey area, and the files GIS software opens.

:func:`probability_grid` lays a grid regular in latitude and longitude
(EPSG:4326, cells about ``cell_m`` square at the area's latitude) over the
area, interpolates each feature at the cell centres with the habitat code's
Gaussian process (:func:`operators.habitat.surface.interpolate_fields`), and
gives the model's p_fish there with its Monte Carlo sd. Cells outside the
area, or farther than ``max_gap_m`` from every sample, are no data: a map
does not claim what no sample near it says.

Writers: GeoTIFF (rasterio, two bands p_fish and sd, EPSG:4326, nodata NaN,
north-up), CSV (``lat_deg, lon_deg, p_fish, sd`` per cell with data), and
GeoJSON (RFC 7946: WGS 84 lon/lat) for ROIs and tracks.
"""

from __future__ import annotations

import csv
import json
import math
from typing import Optional

import msgspec
import numpy as np
import shapely
from shapely.geometry import Point

from operators.geodesy import LocalFrame

#: Metres per degree of latitude (WGS 84 mean, enough for a cell size).
M_PER_DEG = 111_320.0


class Grid(msgspec.Struct):
    """A north-up lat/lon grid: row 0 is the northern edge."""

    west_deg: float
    north_deg: float
    dlon_deg: float
    dlat_deg: float
    nx: int
    ny: int
    p_fish: np.ndarray  # (ny, nx), NaN = no data
    sd: np.ndarray

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) of the cell centres, (ny, nx) each."""
        lon = self.west_deg + (np.arange(self.nx) + 0.5) * self.dlon_deg
        lat = self.north_deg - (np.arange(self.ny) + 0.5) * self.dlat_deg
        return np.meshgrid(lat, lon, indexing="ij")


def probability_grid(model, frame: LocalFrame, area_m, east_m, north_m, X, *, cell_m: float,
                     max_gap_m: float, n_draws: int = 32, seed: int = 0,
                     max_points: int = 300, max_cells: int = 250_000) -> Grid:
    """The model's p_fish over ``area_m`` (a shapely geometry in ``frame``'s metres).

    Parameters
    ----------
    model : fitted HabitatClassifier
    east_m, north_m, X : the samples (positions, m, and features, (n, f))
    cell_m : cell size, m (enlarged when the grid would exceed ``max_cells``)
    max_gap_m : cells farther than this from every sample are no data, m
    """
    from scipy.spatial import cKDTree

    from operators.habitat.surface import interpolate_fields, propagate

    minx, miny, maxx, maxy = area_m.bounds
    lat_s, lon_w = frame.to_geodetic(minx, miny)
    lat_n, lon_e = frame.to_geodetic(maxx, maxy)
    cell = float(cell_m)
    while ((maxx - minx) / cell) * ((maxy - miny) / cell) > max_cells:
        cell *= 1.5
    dlat = cell / M_PER_DEG
    dlon = cell / (M_PER_DEG * math.cos(math.radians(frame.lat0_deg)))
    nx = max(1, int(math.ceil((float(lon_e) - float(lon_w)) / dlon)))
    ny = max(1, int(math.ceil((float(lat_n) - float(lat_s)) / dlat)))
    grid = Grid(float(lon_w), float(lat_n), dlon, dlat, nx, ny,
                np.full((ny, nx), np.nan), np.full((ny, nx), np.nan))
    lat, lon = grid.centres()
    ce, cn = frame.to_local(lat.ravel(), lon.ravel())
    ce, cn = np.asarray(ce), np.asarray(cn)
    inside = shapely.contains_xy(area_m, ce, cn)
    dist, _ = cKDTree(np.column_stack([east_m, north_m])).query(np.column_stack([ce, cn]))
    use = inside & (dist <= max_gap_m)
    if not use.any():
        return grid
    extent = max(maxx - minx, maxy - miny, cell)
    mean, sd = interpolate_fields(east_m, north_m, X, ce[use], cn[use],
                                  length_scale_m=max(cell, extent / 10),
                                  bounds_m=(cell, 2 * extent), max_points=max_points)
    p, sp = propagate(model, mean, sd, n_draws=n_draws, seed=seed)
    flat_p, flat_sd = grid.p_fish.ravel(), grid.sd.ravel()
    flat_p[use], flat_sd[use] = p, sp
    grid.p_fish, grid.sd = flat_p.reshape(ny, nx), flat_sd.reshape(ny, nx)
    return grid


def write_geotiff(grid: Grid, path: str) -> None:
    """Two float32 bands (p_fish, sd), EPSG:4326, north-up, nodata NaN."""
    import rasterio
    from rasterio.transform import Affine

    # North-up: x = west + col * dlon, y = north - row * dlat (cell corners).
    transform = Affine(grid.dlon_deg, 0.0, grid.west_deg, 0.0, -grid.dlat_deg, grid.north_deg)
    with rasterio.open(path, "w", driver="GTiff", width=grid.nx, height=grid.ny, count=2,
                       dtype="float32", crs="EPSG:4326", transform=transform,
                       nodata=float("nan")) as dst:
        dst.write(grid.p_fish.astype(np.float32), 1)
        dst.write(grid.sd.astype(np.float32), 2)
        dst.set_band_description(1, "p_fish")
        dst.set_band_description(2, "sd")


def write_grid_csv(grid: Grid, path: str) -> int:
    """One row per cell with data: ``lat_deg, lon_deg, p_fish, sd``; returns the rows."""
    lat, lon = grid.centres()
    ok = np.isfinite(grid.p_fish)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["lat_deg", "lon_deg", "p_fish", "sd"])
        for a, b, p, s in zip(lat[ok], lon[ok], grid.p_fish[ok], grid.sd[ok]):
            w.writerow([f"{a:.7f}", f"{b:.7f}", f"{p:.5f}", f"{s:.5f}"])
    return int(ok.sum())


def circle_lonlat(frame: LocalFrame, centre_m, radius_m: float, n: int = 64) -> list:
    """A circle's ring as [lon, lat] pairs (closed, counter-clockwise)."""
    ring = Point(float(centre_m[0]), float(centre_m[1])).buffer(radius_m, n // 4).exterior
    xy = np.asarray(ring.coords)
    lat, lon = frame.to_geodetic(xy[:, 0], xy[:, 1])
    return [[float(a), float(b)] for a, b in zip(lon, lat)]


def line_lonlat(frame: LocalFrame, east_m, north_m) -> list:
    lat, lon = frame.to_geodetic(np.asarray(east_m, float), np.asarray(north_m, float))
    return [[float(a), float(b)] for a, b in zip(np.atleast_1d(lon), np.atleast_1d(lat))]


def write_geojson(features: list[dict], path: str, name: Optional[str] = None) -> None:
    """A FeatureCollection (RFC 7946: WGS 84 longitude, latitude)."""
    doc = {"type": "FeatureCollection", "features": features}
    if name:
        doc["name"] = name
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
