"""Lakes: factories, determinism, geometry, GeoJSON round trip."""

import json

import numpy as np
import pytest
from shapely.geometry import Point

from operators.sim.lake import LAKE_NAMES, grid_points, lake_from_geojson, make_lake


@pytest.mark.parametrize("name,lo_m2,hi_m2,islands", [
    ("demo", 3.0e4, 6.5e4, 1), ("small", 5.0e3, 1.1e4, 0), ("big", 0.85e6, 1.2e6, 3)])
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_lake_size_islands_and_dock(name, lo_m2, hi_m2, islands, seed):
    lake = make_lake(name, seed)
    assert lo_m2 < lake.area_m2 < hi_m2
    assert len(lake.polygon.interiors) == islands
    assert lake.polygon.is_valid
    dock = Point(lake.dock_en)
    assert lake.polygon.contains(dock)
    # Just inside the water: a few metres from the shore, not in the middle.
    assert 2.5 <= lake.polygon.boundary.distance(dock) <= 10.0


def test_same_seed_same_lake_different_seed_different():
    a, b, c = make_lake("demo", 3), make_lake("demo", 3), make_lake("demo", 4)
    assert a.polygon.equals(b.polygon) and a.dock_en == b.dock_en
    assert not a.polygon.equals(c.polygon)
    assert a.polygon.symmetric_difference(c.polygon).area > 100.0


def test_unknown_lake_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown lake 'pond'.*demo"):
        make_lake("pond")


def test_latlon_rings_map_back_to_the_local_polygon():
    lake = make_lake("demo", 2)
    rings = lake.rings_deg()
    assert len(rings) == 1 + len(lake.polygon.interiors)
    lat, lon = np.array(rings[0]).T
    e, n = lake.frame.to_local(lat, lon)
    assert np.allclose(np.column_stack([e, n]), np.asarray(lake.polygon.exterior.coords), atol=1e-6)
    # Default origin: 59.91 N, 10.75 E, roughly at the lake's centre.
    assert abs(lake.origin_deg[0] - 59.91) < 1e-12 and abs(lake.origin_deg[1] - 10.75) < 1e-12
    assert abs(np.mean(lat) - 59.91) < 0.002


def test_geojson_round_trip_keeps_shape_islands_and_dock(tmp_path):
    lake = make_lake("big", 5)
    path = tmp_path / "lake.geojson"
    path.write_text(json.dumps(lake.to_geojson()))
    back = lake_from_geojson(path)
    # Same origin property -> same local coordinates.
    assert back.polygon.symmetric_difference(lake.polygon).area < 1e-3
    assert len(back.polygon.interiors) == 3
    assert np.allclose(back.dock_en, lake.dock_en, atol=1e-6)


def test_geojson_without_dock_or_origin_gets_defaults():
    sq = [[10.75, 59.91], [10.752, 59.91], [10.752, 59.911], [10.75, 59.911], [10.75, 59.91]]
    lake = lake_from_geojson({"type": "Polygon", "coordinates": [sq]})
    assert lake.polygon.contains(Point(lake.dock_en))
    assert abs(lake.area_m2 - 112 * 111.3) < 400  # ~112 m x 111 m at 59.9 N


@pytest.mark.parametrize("doc,match", [
    ({"type": "Point", "coordinates": [0, 0]}, "expected a Polygon"),
    ({"type": "Polygon", "coordinates": [[[0, 0], [1, 1]]]}, "at least 4"),
    ({"type": "FeatureCollection", "features": []}, "no features"),
    ({"type": "Feature", "properties": {"dock": [11.0, 60.0]}, "geometry": {
        "type": "Polygon", "coordinates": [[[10.75, 59.91], [10.752, 59.91], [10.752, 59.911],
                                            [10.75, 59.91]]]}}, "not in the water"),
])
def test_bad_geojson_gets_a_specific_error(doc, match):
    with pytest.raises(ValueError, match=match):
        lake_from_geojson(doc)


def test_grid_and_shore_distance():
    lake = make_lake("small", 0)
    ee, nn, water = grid_points(lake, 2.0)
    assert ee.shape == water.shape and 0.6 < water.mean() < 0.95
    d = lake.shore_distance_m(ee[water], nn[water])
    assert np.all(d >= 0) and d.max() < 45.0
    assert set(LAKE_NAMES) == {"demo", "small", "big"}
