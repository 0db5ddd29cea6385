"""Simulated lakes: a shoreline polygon (with islands) around a geographic origin.

A :class:`Lake` holds its polygon twice: as lat/lon rings (GeoJSON order,
``[lon, lat]``) and as a shapely Polygon in local east/north metres from
:class:`operators.geodesy.LocalFrame` at the lake's origin. The dock is a
point in the water a few metres from the shore.

Factories
---------
``make_lake(name, seed)``: ``demo`` (about 300 m x 200 m, one island),
``small`` (about 120 m x 80 m, no island, for fast end-to-end tests),
``big`` (about 1 km^2, three islands, for the planner benchmark). The shape
varies with the seed (same seed, same lake). The default origin is
59.91 N, 10.75 E (Oslo).

GeoJSON
-------
``lake_from_geojson`` reads a Polygon geometry, or a Feature / a
FeatureCollection whose first feature is one: exterior ring = shore,
further rings = islands. Feature properties (all optional): ``dock``
``[lon, lat]`` (a point in the water; default: 3 m inside the shore from
the exterior's first vertex), ``origin`` ``[lon, lat]`` (default: the
exterior's centroid), ``name``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from operators.geodesy import LocalFrame

DEFAULT_ORIGIN_DEG = (59.91, 10.75)
LAKE_NAMES = ("demo", "small", "big")


@dataclass(frozen=True)
class Lake:
    """A lake in local metres and in degrees.

    Attributes
    ----------
    name : str
    frame : LocalFrame
        East/north frame at the lake's origin.
    polygon : shapely Polygon
        Water area in east/north metres (holes = islands).
    dock_en : (float, float)
        Dock position, east/north metres (inside the water).
    """

    name: str
    frame: LocalFrame
    polygon: Polygon
    dock_en: tuple[float, float]

    def __post_init__(self):
        if not self.polygon.is_valid or self.polygon.is_empty:
            raise ValueError(f"lake {self.name!r}: polygon is not a valid area")
        if not self.polygon.contains(Point(self.dock_en)):
            raise ValueError(f"lake {self.name!r}: dock {self.dock_en} is not in the water")
        shapely.prepare(self.polygon)

    # ---------------------------------------------------------------- geometry
    @property
    def origin_deg(self) -> tuple[float, float]:
        return (self.frame.lat0_deg, self.frame.lon0_deg)

    @property
    def dock_deg(self) -> tuple[float, float]:
        """Dock as (lat, lon) degrees."""
        lat, lon = self.frame.to_geodetic(*self.dock_en)
        return (float(lat), float(lon))

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)

    @property
    def bounds_en(self) -> tuple[float, float, float, float]:
        """(min_east, min_north, max_east, max_north), metres."""
        return tuple(float(b) for b in self.polygon.bounds)

    def contains(self, east_m, north_m) -> np.ndarray:
        """True where (east, north) metres is water (vectorised)."""
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        return shapely.contains_xy(self.polygon, e, n)

    def contains_point(self, east_m: float, north_m: float) -> bool:
        """:meth:`contains` for one point (no arrays made)."""
        return bool(shapely.contains_xy(self.polygon, east_m, north_m))

    def shore_distance_m(self, east_m, north_m) -> np.ndarray:
        """Distance to the nearest shore (lake edge or island), metres (vectorised)."""
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        pts = shapely.points(e, n)
        return shapely.distance(self.polygon.boundary, pts)

    def rings_deg(self) -> list[list[tuple[float, float]]]:
        """Exterior then island rings as (lat, lon) lists, closed."""
        out = []
        for ring in [self.polygon.exterior, *self.polygon.interiors]:
            xy = np.asarray(ring.coords)
            lat, lon = self.frame.to_geodetic(xy[:, 0], xy[:, 1])
            out.append([(float(a), float(b)) for a, b in zip(lat, lon)])
        return out

    def to_geojson(self) -> dict:
        """A GeoJSON Feature (``[lon, lat]``) that :func:`lake_from_geojson` reads back."""
        rings = [[[lon, lat] for lat, lon in r] for r in self.rings_deg()]
        dlat, dlon = self.dock_deg
        return {
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": rings},
            "properties": {"name": self.name, "dock": [dlon, dlat],
                           "origin": [self.frame.lon0_deg, self.frame.lat0_deg]},
        }


# ----------------------------------------------------------------- factories


def _blob(rng: np.random.Generator, a_m: float, b_m: float, n: int = 96,
          wobble: float = 0.12, harmonics: int = 5) -> np.ndarray:
    """An irregular closed curve: an ellipse with random low harmonics on its radius."""
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rad = np.ones(n)
    for k in range(2, 2 + harmonics):
        rad += rng.uniform(-1, 1) * wobble / (k - 1) * np.cos(k * th + rng.uniform(0, 2 * np.pi))
    rad = np.clip(rad, 0.6, 1.4)
    return np.column_stack([a_m * rad * np.cos(th), b_m * rad * np.sin(th)])


_SPECS = {
    # name: (half-width east, half-height north, islands [(east frac, north frac, radius m)])
    "demo": (150.0, 100.0, [(0.25, 0.15, 14.0)]),
    "small": (60.0, 40.0, []),
    "big": (700.0, 470.0, [(-0.45, 0.2, 45.0), (0.1, -0.35, 60.0), (0.5, 0.3, 40.0)]),
}


def make_lake(name: str = "demo", seed: int = 0,
              origin_deg: tuple[float, float] = DEFAULT_ORIGIN_DEG) -> Lake:
    """Make a named test lake.

    Parameters
    ----------
    name : {"demo", "small", "big"}
    seed : int
        Shapes the shoreline and the islands.
    origin_deg : (lat, lon)
        Geographic origin of the local frame (the lake's centre).
    """
    if name not in _SPECS:
        raise ValueError(f"unknown lake {name!r}: expected one of {', '.join(LAKE_NAMES)}")
    a, b, islands = _SPECS[name]
    rng = np.random.default_rng([seed, LAKE_NAMES.index(name), 0x1A4E])
    shore = _blob(rng, a, b)
    holes = []
    for fe, fn, r in islands:
        c = np.array([fe * a, fn * b]) + rng.uniform(-0.05, 0.05, 2) * [a, b]
        holes.append(_blob(rng, r, r * rng.uniform(0.6, 1.0), n=32, wobble=0.2, harmonics=3) + c)
    poly = Polygon(shore, holes)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
        if poly.geom_type != "Polygon":  # keep the largest water body
            poly = max(poly.geoms, key=lambda g: g.area)
    # Dock: on the southern shore, 3 m into the water.
    south = np.asarray(poly.exterior.coords)[:-1]
    k = int(np.argmin(south[:, 1] + 0.3 * np.abs(south[:, 0])))
    dock = _inside_from(poly, south[k], 3.0)
    return Lake(name=name, frame=LocalFrame(*origin_deg), polygon=poly, dock_en=dock)


def load_lake(name: str, seed: int = 0,
              origin_deg: tuple[float, float] = DEFAULT_ORIGIN_DEG) -> Lake:
    """A lake by name (``make_lake``) or GeoJSON path (``lake_from_geojson``).

    Raises
    ------
    ValueError
        ``no lake 'demoo' (demo, small, big or a .geojson path)`` for a name
        that is neither, and the loader's reason for a file that does not
        parse or whose polygon or dock is not valid.
    """
    if name in LAKE_NAMES:
        return make_lake(name, seed, origin_deg)
    if isinstance(name, str) and name.endswith((".geojson", ".json")):
        return lake_from_geojson(name)
    raise ValueError(f"no lake {name!r} ({', '.join(LAKE_NAMES)} or a .geojson path)")


def _inside_from(poly: Polygon, p_en, dist_m: float) -> tuple[float, float]:
    """The first point towards the lake's interior that is ``dist_m`` from any shore."""
    c = np.asarray(poly.representative_point().coords[0])
    p = np.asarray(p_en, dtype=float)
    d = c - p
    length = float(np.linalg.norm(d))
    d /= max(length, 1e-9)
    for k in range(1, int(length / 0.5) + 1):
        q = p + d * 0.5 * k
        if poly.contains(Point(q)) and poly.boundary.distance(Point(q)) >= dist_m:
            return (float(q[0]), float(q[1]))
    return (float(c[0]), float(c[1]))


def lake_from_geojson(src: Union[str, Path, dict], name: Optional[str] = None) -> Lake:
    """Load a lake from a GeoJSON file path or mapping (see the module docstring)."""
    if isinstance(src, (str, Path)):
        try:
            doc = json.loads(Path(src).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read lake GeoJSON {src}: {exc}") from exc
    else:
        doc = src
    props: dict = {}
    if doc.get("type") == "FeatureCollection":
        feats = doc.get("features") or []
        if not feats:
            raise ValueError("lake GeoJSON: FeatureCollection has no features")
        doc = feats[0]
    if doc.get("type") == "Feature":
        props = doc.get("properties") or {}
        doc = doc.get("geometry") or {}
    if doc.get("type") != "Polygon":
        raise ValueError(f"lake GeoJSON: expected a Polygon geometry, got {doc.get('type')!r}")
    rings = doc.get("coordinates") or []
    if not rings or len(rings[0]) < 4:
        raise ValueError("lake GeoJSON: the exterior ring needs at least 4 positions")
    try:
        rings = [np.asarray(r, dtype=float)[:, :2] for r in rings]
    except (ValueError, IndexError) as exc:
        raise ValueError(f"lake GeoJSON: bad coordinates: {exc}") from exc
    if "origin" in props:
        lon0, lat0 = (float(v) for v in props["origin"])
    else:
        ext = rings[0]
        lon0, lat0 = float(ext[:-1, 0].mean()), float(ext[:-1, 1].mean())
    frame = LocalFrame(lat0, lon0)
    en = []
    for r in rings:
        e, n = frame.to_local(r[:, 1], r[:, 0])
        en.append(np.column_stack([e, n]))
    poly = Polygon(en[0], en[1:])
    if not poly.is_valid:
        raise ValueError(f"lake GeoJSON: polygon is invalid ({shapely.is_valid_reason(poly)})")
    if "dock" in props:
        dlon, dlat = (float(v) for v in props["dock"])
        de, dn = frame.to_local(dlat, dlon)
        dock = (float(de), float(dn))
        if not poly.contains(Point(dock)):
            raise ValueError(f"lake GeoJSON: dock {props['dock']} is not in the water")
    else:
        dock = _inside_from(poly, en[0][0], 3.0)
    return Lake(name=name or str(props.get("name", "geojson")), frame=frame,
                polygon=poly, dock_en=dock)


def grid_points(lake: Lake, cell_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A regular grid over the lake's bounds.

    Returns
    -------
    east_m, north_m : ndarray, shape (ny, nx)
    water : ndarray of bool, shape (ny, nx)
        True where the cell centre is in the water.
    """
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0, got {cell_m}")
    e0, n0, e1, n1 = lake.bounds_en
    es = np.arange(e0 + cell_m / 2, e1, cell_m)
    ns = np.arange(n0 + cell_m / 2, n1, cell_m)
    ee, nn = np.meshgrid(es, ns)
    return ee, nn, lake.contains(ee, nn)
