"""The survey area: simulator lakes, GeoJSON files, determinism, geometry, errors."""

import json

import numpy as np
import pytest
from shapely.geometry import Point

from operators.domain.area import (DEFAULT_ORIGIN_DEG, LAKE_NAMES, area_from_geojson, grid_points,
                                   load_area, make_lake)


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
    assert DEFAULT_ORIGIN_DEG == (59.91, 10.75) and lake.origin_deg == DEFAULT_ORIGIN_DEG
    assert abs(np.mean(lat) - 59.91) < 0.002


def test_geojson_round_trip_keeps_shape_islands_and_dock(tmp_path):
    lake = make_lake("big", 5)
    path = tmp_path / "lake.geojson"
    path.write_text(json.dumps(lake.to_geojson()))
    back = area_from_geojson(path)
    # Same origin property -> same local coordinates.
    assert back.polygon.symmetric_difference(lake.polygon).area < 1e-3
    assert len(back.polygon.interiors) == 3
    assert np.allclose(back.dock_en, lake.dock_en, atol=1e-6)


def test_geojson_without_dock_or_origin_gets_defaults():
    sq = [[10.75, 59.91], [10.752, 59.91], [10.752, 59.911], [10.75, 59.911], [10.75, 59.91]]
    lake = area_from_geojson({"type": "Polygon", "coordinates": [sq]})
    assert lake.polygon.contains(Point(lake.dock_en))
    assert abs(lake.area_m2 - 112 * 111.3) < 400  # ~112 m x 111 m at 59.9 N


@pytest.mark.parametrize("doc,match", [
    ({"type": "Point", "coordinates": [0, 0]}, "expected a Polygon"),
    ({"type": "Polygon", "coordinates": [[[0, 0], [1, 1]]]}, "at least 4"),
    ({"type": "FeatureCollection", "features": []}, "no features"),
    ({"type": "Feature", "properties": {"dock": [11.0, 60.0]}, "geometry": {
        "type": "Polygon", "coordinates": [[[10.75, 59.91], [10.752, 59.91], [10.752, 59.911],
                                            [10.75, 59.91]]]}}, "not on the water"),
])
def test_bad_geojson_gets_a_specific_error(doc, match):
    with pytest.raises(ValueError, match=match):
        area_from_geojson(doc)


def test_grid_and_shore_distance():
    lake = make_lake("small", 0)
    ee, nn, water = grid_points(lake, 2.0)
    assert ee.shape == water.shape and 0.6 < water.mean() < 0.95
    d = lake.shore_distance_m(ee[water], nn[water])
    assert np.all(d >= 0) and d.max() < 45.0
    assert set(LAKE_NAMES) == {"demo", "small", "big"}


def test_load_area_reads_a_lake_name_with_the_seed_or_a_file(tmp_path):
    assert load_area("demo", 3).polygon.equals(make_lake("demo", 3).polygon)
    path = tmp_path / "two.geojson"
    ring = [[10.75, 59.91], [10.754, 59.91], [10.754, 59.912], [10.75, 59.912], [10.75, 59.91]]
    isl = [[[10.7510, 59.9105], [10.7515, 59.9105], [10.7515, 59.9108], [10.7510, 59.9105]],
           [[10.7525, 59.9110], [10.7530, 59.9110], [10.7530, 59.9113], [10.7525, 59.9110]]]
    path.write_text(json.dumps({"type": "Feature", "geometry": {
        "type": "Polygon", "coordinates": [ring, *isl]},
        "properties": {"name": "farm", "fence_margin_m": 6.5}}))
    area = load_area(str(path), seed=99)  # a file: the seed changes nothing
    assert area.name == "farm" and area.islands == 2 and area.fence_margin_m == 6.5
    assert len(area.rings_en()) == 3 and area.contains_point(*area.dock_en)
    back = area_from_geojson(area.to_geojson())
    assert back.fence_margin_m == 6.5 and back.polygon.symmetric_difference(area.polygon).area < 1e-3


@pytest.mark.parametrize("spec,match", [
    ("demoo", r"no lake 'demoo' \(demo, small, big or a \.geojson path\)"),
    ("missing.geojson", "no GeoJSON file 'missing.geojson'"),
])
def test_load_area_says_what_is_wrong(spec, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=match):
        load_area(spec)


def test_an_invalid_polygon_or_margin_is_refused(tmp_path):
    bow = [[10.75, 59.91], [10.752, 59.911], [10.752, 59.91], [10.75, 59.911], [10.75, 59.91]]
    with pytest.raises(ValueError, match="polygon is invalid"):
        area_from_geojson({"type": "Polygon", "coordinates": [bow]})
    sq = [[10.75, 59.91], [10.752, 59.91], [10.752, 59.911], [10.75, 59.911], [10.75, 59.91]]
    with pytest.raises(ValueError, match="fence_margin_m must be a distance"):
        area_from_geojson({"type": "Feature", "properties": {"fence_margin_m": -1},
                           "geometry": {"type": "Polygon", "coordinates": [sq]}})
    (tmp_path / "bad.geojson").write_text("{not json")
    with pytest.raises(ValueError, match="cannot read area GeoJSON"):
        load_area(str(tmp_path / "bad.geojson"))
