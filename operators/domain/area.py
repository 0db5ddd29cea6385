"""The survey area: the water a mission may use, described once for every operator.

An :class:`Area` is the water as a shapely Polygon in local east/north
metres (:class:`operators.geodesy.LocalFrame` at the area's origin), the
outer shoreline as its exterior and each island as a hole; the dock, a
point in the water; a name; and the margin from land the water itself asks
for (``fence_margin_m``: nets, reeds, rocks along the shore), which the
pilot's geofence keeps on top of its own.

A dataflow declares it once, ``mission: {area: ...}`` (docs/dataflow.md),
and :func:`load_area` reads that declaration:

- a simulator lake name: ``demo`` (about 300 m x 200 m, one island),
  ``small`` (about 120 m x 80 m, no island, for fast end-to-end tests),
  ``big`` (about 1 km^2, three islands, for the planner benchmark), shaped
  by the mission seed (same seed, same lake) around
  :data:`DEFAULT_ORIGIN_DEG`;
- a GeoJSON file (``.geojson`` or ``.json``): a Polygon geometry, or a
  Feature / a FeatureCollection whose first feature is one; exterior ring =
  shore, further rings = islands. Feature properties (all optional):
  ``dock`` ``[lon, lat]`` (a point in the water; default: 3 m into the water
  from the exterior's first vertex), ``origin`` ``[lon, lat]`` (default:
  the exterior's mean vertex), ``name``, ``fence_margin_m`` (default 0).

Pure: numpy, shapely and :mod:`operators.geodesy`. The simulator builds its
water, depth and fish on an Area; the pilot, the planner, the viewer and
the report read the same one.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from operators.geodesy import LocalFrame

#: Origin (lat, lon degrees) of the simulator's lakes: Oslo.
DEFAULT_ORIGIN_DEG = (59.91, 10.75)
#: The simulator's lake names.
LAKE_NAMES = ("demo", "small", "big")
#: File suffixes read as GeoJSON.
GEOJSON_SUFFIXES = (".geojson", ".json")


@dataclass(frozen=True)
class Area:
    """The survey area in local metres and in degrees.

    Attributes
    ----------
    name : str
    frame : LocalFrame
        East/north frame at the area's origin.
    polygon : shapely Polygon
        Water in east/north metres (holes = islands).
    dock_en : (float, float)
        Dock position, east/north metres (in the water).
    fence_margin_m : float
        Distance from land the water asks every track to keep, metres (0: none
        beyond the pilot's own margin).
    """

    name: str
    frame: LocalFrame
    polygon: Polygon
    dock_en: tuple[float, float]
    fence_margin_m: float = 0.0

    def __post_init__(self):
        if not isinstance(self.polygon, Polygon) or self.polygon.is_empty \
                or not self.polygon.is_valid:
            why = shapely.is_valid_reason(self.polygon) if isinstance(self.polygon, Polygon) \
                else type(self.polygon).__name__
            raise ValueError(f"area {self.name!r}: the polygon is not a valid area ({why})")
        if not self.polygon.contains(Point(self.dock_en)):
            raise ValueError(f"area {self.name!r}: dock {self.dock_en} (east, north m) "
                             "is not on the water")
        if not (self.fence_margin_m >= 0 and math.isfinite(self.fence_margin_m)):
            raise ValueError(f"area {self.name!r}: fence_margin_m must be a distance >= 0 m, "
                             f"got {self.fence_margin_m}")
        shapely.prepare(self.polygon)

    # ---------------------------------------------------------------- geometry
    @property
    def origin_deg(self) -> tuple[float, float]:
        """Origin of the frame, (lat, lon) degrees."""
        return (self.frame.lat0_deg, self.frame.lon0_deg)

    @property
    def dock_deg(self) -> tuple[float, float]:
        """Dock as (lat, lon) degrees."""
        lat, lon = self.frame.to_geodetic(*self.dock_en)
        return (float(lat), float(lon))

    @property
    def area_m2(self) -> float:
        """Water surface, m^2 (islands excluded)."""
        return float(self.polygon.area)

    @property
    def bounds_en(self) -> tuple[float, float, float, float]:
        """(min_east, min_north, max_east, max_north), metres."""
        return tuple(float(b) for b in self.polygon.bounds)

    @property
    def islands(self) -> int:
        """Number of islands (holes of the polygon)."""
        return len(self.polygon.interiors)

    def contains(self, east_m, north_m) -> np.ndarray:
        """True where (east, north) metres is water (vectorised)."""
        return shapely.contains_xy(self.polygon, np.asarray(east_m, dtype=float),
                                   np.asarray(north_m, dtype=float))

    def contains_point(self, east_m: float, north_m: float) -> bool:
        """:meth:`contains` for one point (no arrays made)."""
        return bool(shapely.contains_xy(self.polygon, east_m, north_m))

    def shore_distance_m(self, east_m, north_m) -> np.ndarray:
        """Distance to the nearest shore (outer shoreline or island), metres (vectorised)."""
        pts = shapely.points(np.asarray(east_m, dtype=float), np.asarray(north_m, dtype=float))
        return shapely.distance(self.polygon.boundary, pts)

    def rings_en(self) -> list[np.ndarray]:
        """Shoreline then island rings, each (n, 2) east/north metres, closed."""
        return [np.asarray(r.coords)[:, :2] for r in [self.polygon.exterior,
                                                     *self.polygon.interiors]]

    def rings_deg(self) -> list[list[tuple[float, float]]]:
        """Shoreline then island rings as (lat, lon) lists, closed."""
        out = []
        for xy in self.rings_en():
            lat, lon = self.frame.to_geodetic(xy[:, 0], xy[:, 1])
            out.append([(float(a), float(b)) for a, b in zip(lat, lon)])
        return out

    def to_geojson(self) -> dict:
        """A GeoJSON Feature (``[lon, lat]``) that :func:`area_from_geojson` reads back."""
        rings = [[[lon, lat] for lat, lon in r] for r in self.rings_deg()]
        dlat, dlon = self.dock_deg
        return {
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": rings},
            "properties": {"name": self.name, "dock": [dlon, dlat],
                           "origin": [self.frame.lon0_deg, self.frame.lat0_deg],
                           "fence_margin_m": self.fence_margin_m},
        }


def grid_points(area: Area, cell_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A regular grid of ``cell_m`` cells over the area's bounds.

    Returns
    -------
    east_m, north_m : ndarray, shape (ny, nx)
        Cell centres, metres.
    water : ndarray of bool, shape (ny, nx)
        True where the cell centre is on the water.
    """
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0, got {cell_m}")
    e0, n0, e1, n1 = area.bounds_en
    ee, nn = np.meshgrid(np.arange(e0 + cell_m / 2, e1, cell_m),
                         np.arange(n0 + cell_m / 2, n1, cell_m))
    return ee, nn, area.contains(ee, nn)


# ----------------------------------------------------------------- loaders


def load_area(spec: str, seed: int = 0) -> Area:
    """The area a dataflow's ``mission.area`` declares.

    Parameters
    ----------
    spec : str
        A simulator lake name (:data:`LAKE_NAMES`) or a GeoJSON path (``.geojson``
        or ``.json``, relative to the working directory).
    seed : int
        The mission seed; shapes a simulator lake (a file ignores it).

    Raises
    ------
    ValueError
        ``no lake 'demoo' (demo, small, big or a .geojson path)`` for a spec
        that is neither, ``no GeoJSON file ...`` for a path that does not
        exist, and the loader's reason for a file that does not parse or
        whose polygon or dock is not valid.
    """
    if spec in LAKE_NAMES:
        return make_lake(spec, seed)
    if isinstance(spec, str) and spec.endswith(GEOJSON_SUFFIXES):
        return area_from_geojson(spec)
    raise ValueError(f"no lake {spec!r} ({', '.join(LAKE_NAMES)} or a .geojson path)")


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
              origin_deg: tuple[float, float] = DEFAULT_ORIGIN_DEG) -> Area:
    """A simulator lake: a seeded shoreline (and islands) around ``origin_deg``.

    Parameters
    ----------
    name : {"demo", "small", "big"}
    seed : int
        Shapes the shoreline and the islands.
    origin_deg : (lat, lon)
        Geographic origin of the local frame (the lake's centre), degrees.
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
    return Area(name=name, frame=LocalFrame(*origin_deg), polygon=poly, dock_en=dock)


def _inside_from(poly: Polygon, p_en, dist_m: float) -> tuple[float, float]:
    """The first point towards the area's interior that is ``dist_m`` from any shore."""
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


def _read_geojson(path: Path) -> dict:
    if not path.is_file():
        raise ValueError(f"no GeoJSON file {str(path)!r} (paths are relative to the "
                         f"working directory, {Path.cwd()})")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read area GeoJSON {path}: {exc}") from None


def area_from_geojson(src: Union[str, Path, dict], name: Optional[str] = None) -> Area:
    """An area from a GeoJSON file path or mapping (see the module docstring)."""
    doc = _read_geojson(Path(src)) if isinstance(src, (str, Path)) else src
    if not isinstance(doc, dict):
        raise ValueError(f"area GeoJSON: expected an object, got {type(doc).__name__}")
    props: dict = {}
    if doc.get("type") == "FeatureCollection":
        feats = doc.get("features") or []
        if not feats:
            raise ValueError("area GeoJSON: the FeatureCollection has no features")
        doc = feats[0]
    if doc.get("type") == "Feature":
        props = doc.get("properties") or {}
        doc = doc.get("geometry") or {}
    if doc.get("type") != "Polygon":
        raise ValueError(f"area GeoJSON: expected a Polygon geometry, got {doc.get('type')!r}")
    rings = doc.get("coordinates") or []
    if not rings or len(rings[0]) < 4:
        raise ValueError("area GeoJSON: the exterior ring needs at least 4 positions")
    try:
        rings = [np.asarray(r, dtype=float)[:, :2] for r in rings]
        if "origin" in props:
            lon0, lat0 = (float(v) for v in props["origin"])
        else:
            lon0, lat0 = float(rings[0][:-1, 0].mean()), float(rings[0][:-1, 1].mean())
        margin = float(props.get("fence_margin_m", 0.0))
    except (ValueError, IndexError, TypeError) as exc:
        raise ValueError(f"area GeoJSON: bad coordinates or properties: {exc}") from None
    frame = LocalFrame(lat0, lon0)
    en = [np.column_stack(frame.to_local(r[:, 1], r[:, 0])) for r in rings]
    poly = Polygon(en[0], en[1:])
    if not poly.is_valid:
        raise ValueError(f"area GeoJSON: the polygon is invalid ({shapely.is_valid_reason(poly)})")
    if "dock" in props:
        dlon, dlat = (float(v) for v in props["dock"])
        de, dn = frame.to_local(dlat, dlon)
        dock = (float(de), float(dn))
        if not poly.contains(Point(dock)):
            raise ValueError(f"area GeoJSON: dock {props['dock']} is not on the water")
    else:
        dock = _inside_from(poly, en[0][0], 3.0)
    return Area(name=name or str(props.get("name", "geojson")), frame=frame, polygon=poly,
                dock_en=dock, fence_margin_m=margin)
