"""`oboat analyze` and the docs/surveys.md walk-through: sonde CSV + GPX + marks -> report,
GeoJSON, GeoTIFF and a stage-2 plan, with every output where it belongs on the map."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from oboat import cli

from . import fixtures

ROOT = Path(__file__).resolve().parents[2]


def doc_commands():
    """The walk-through's three commands, as docs/surveys.md writes them."""
    text = (ROOT / "docs" / "surveys.md").read_text()
    block = re.search(r"<!-- walkthrough -->\s*```\n(.*?)```", text, re.S).group(1)
    return [line.split()[1:] for line in block.splitlines() if line.startswith("oboat ")]


def write_lake(path, frame):
    """A lake polygon 30 m around the survey, with its dock in the south-west corner."""
    ring = [frame.to_geodetic(e, n) for e, n in ((-30, -30), (430, -30), (430, 330),
                                                  (-30, 330), (-30, -30))]
    dock_lat, dock_lon = frame.to_geodetic(-20, -20)
    path.write_text(json.dumps({
        "type": "Feature", "properties": {"dock": [float(dock_lon), float(dock_lat)]},
        "geometry": {"type": "Polygon",
                     "coordinates": [[[float(lon), float(lat)] for lat, lon in ring]]}}))
    return path


@pytest.fixture(scope="module")
def walked(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("walk")
    sonde, track, marks, truth = fixtures.walkthrough(tmp, n_legs=7)
    lake = write_lake(tmp / "lake.geojson", truth["frame"])
    cmds = doc_commands()
    assert [c[0] for c in cmds] == ["import", "analyze", "analyze"]
    # The documented file names, in this test's directory.
    names = {"sonde.csv": str(sonde), "track.gpx": str(track), "marks.csv": str(marks),
             "lake.geojson": str(lake), "survey.db": str(tmp / "survey.db"),
             "out/": str(tmp / "out"), "out-lake/": str(tmp / "out-lake")}
    codes = [cli.main([names.get(a, a) for a in c]) for c in cmds]
    return tmp, truth, codes


def test_the_documented_commands_run(walked):
    _, _, codes = walked
    assert codes == [0, 0, 0]


def test_outputs_are_written_and_say_where_the_area_came_from(walked):
    tmp, truth, _ = walked
    out = tmp / "out"
    for name in ("report.html", "rois.geojson", "track.geojson", "p_fish.tif", "p_fish.csv",
                 "summary.json", "map.png", "reliability.png"):
        assert (out / name).stat().st_size > 0, name
    s = json.loads((out / "summary.json").read_text())
    assert "convex hull" in s["area"] and "no --area" in s["area"]
    report = (out / "report.html").read_text()
    assert "convex hull" in report and "grouped CV" in report and "Brier" in report
    assert "turbidity_fnu below 0" in report  # the implausible readings, counted
    assert s["implausible"]["turbidity_fnu below 0"] == truth["n_negative_turbidity"]
    assert s["n_samples"] == truth["n_samples"]
    # Each mark labels its own sample; samples with a bad turbidity are left out.
    assert 0.9 * truth["n_fish"] <= s["n_fish"] <= truth["n_fish"]
    g = s["cv_grouped"]
    assert g["n_unscored"] == 0 and g["n_splits"] >= 2 and g["auc"] > 0.7
    # Calibrated: mean p within 20 % of the prevalence, out of fold.
    assert abs(g["mean_p"] / g["prevalence"] - 1) < 0.2
    assert s["block_m"] > 0 and s["block_how"]


def test_geotiff_and_csv_are_in_the_right_place(walked):
    import rasterio

    tmp, truth, _ = walked
    out = tmp / "out"
    with rasterio.open(out / "p_fish.tif") as src:
        assert src.crs.to_epsg() == 4326 and src.count == 2
        p = src.read(1)
        b = src.bounds
        # The survey's corners (0, 0) and (400, 200) m lie inside the raster.
        for e, n in ((0.0, 0.0), (400.0, 200.0), (200.0, 100.0)):
            lat, lon = truth["frame"].to_geodetic(e, n)
            assert b.left < lon < b.right and b.bottom < lat < b.top
            row, col = src.index(float(lon), float(lat))
            assert np.isfinite(p[row, col])  # a sample is near: data there
        far_lat, far_lon = truth["frame"].to_geodetic(-500.0, -500.0)
        assert not (b.left < far_lon < b.right and b.bottom < far_lat < b.top)
        assert np.nanmin(p) >= 0 and np.nanmax(p) <= 1
    rows = np.loadtxt(out / "p_fish.csv", delimiter=",", skiprows=1)
    assert rows.shape[1] == 4 and len(rows) == int(np.isfinite(p).sum())
    assert b.bottom < rows[:, 0].min() and rows[:, 0].max() < b.top


def test_rois_and_plan_geojson(walked):
    from shapely.geometry import LineString, Point, shape

    tmp, truth, _ = walked
    out = tmp / "out"
    rois = json.loads((out / "rois.geojson").read_text())["features"]
    tracks = {f["properties"]["kind"]: f for f in
              json.loads((out / "track.geojson").read_text())["features"]}
    assert rois, "the survey has fish hot spots: some ROI"
    survey = LineString(tracks["survey"]["geometry"]["coordinates"])
    for f in rois:
        poly, pr = shape(f["geometry"]), f["properties"]
        assert poly.contains(Point(pr["lon_deg"], pr["lat_deg"]))
        assert poly.distance(survey) < 0.001  # on the surveyed water, not in Norway's demo lake
    plan = tracks["stage2_plan"]["properties"]
    assert plan["visited"] and plan["energy_wh"] <= plan["budget_wh"]
    lon, lat = np.asarray(tracks["stage2_plan"]["geometry"]["coordinates"]).T
    assert abs(lat.mean() - 59.9) < 0.01 and abs(lon.mean() - 10.7) < 0.01


def test_the_lake_file_gives_the_plan_from_its_dock(walked):
    from shapely.geometry import Point, shape

    tmp, truth, _ = walked
    s = json.loads((tmp / "out-lake" / "summary.json").read_text())
    assert s["area"] == f"area: {tmp / 'lake.geojson'}"
    lake = shape(json.loads((tmp / "lake.geojson").read_text())["geometry"])
    route = [f for f in json.loads((tmp / "out-lake" / "track.geojson").read_text())["features"]
             if f["properties"]["kind"] == "stage2_plan"][0]["geometry"]["coordinates"]
    dock_lat, dock_lon = truth["frame"].to_geodetic(-20, -20)
    assert Point(route[0]).distance(Point(float(dock_lon), float(dock_lat))) < 1e-4
    assert all(lake.buffer(1e-6).contains(Point(p)) for p in route)


def test_features_quadratic_terms_and_clear_errors(walked, tmp_path, capsys):
    tmp, truth, _ = walked
    out = tmp_path / "o"
    assert cli.main(["analyze", str(tmp / "survey.db"), "--out", str(out),
                     "--label-tolerance-s", "1", "--features", "temp_c,turbidity_fnu",
                     "--quadratic", "temp_c"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["model"]["terms"] == ["temp_c", "turbidity_fnu", "temp_c^2"]
    capsys.readouterr()
    assert cli.main(["analyze", str(tmp / "survey.db"), "--out", str(out),
                     "--features", "salinity_psu,chlorophyll_ugl"]) == 1
    assert "not in the store" in capsys.readouterr().err
    assert cli.main(["analyze", str(tmp_path / "none.db"), "--out", str(out)]) == 1
    assert "no mission store" in capsys.readouterr().err


def test_the_stage2_plan_is_for_the_given_boat(walked, tmp_path, capsys):
    from operators.domain.boat import load_boat, resolve_boat_path

    tmp, _, _ = walked
    plan_of = lambda out: [f for f in json.loads((out / "track.geojson").read_text())["features"]  # noqa: E731
                           if f["properties"]["kind"] == "stage2_plan"][0]["properties"]
    # The documented run planned for the shipped boat: its battery less the 20 % reserve.
    assert plan_of(tmp / "out")["budget_wh"] == pytest.approx(0.8 * load_boat().battery.capacity_wh)
    small = tmp_path / "small.yaml"
    small.write_text(resolve_boat_path(None).read_text().replace("capacity_wh: 250.0",
                                                                 "capacity_wh: 30.0"))
    out = tmp_path / "o"
    capsys.readouterr()
    assert cli.main(["analyze", str(tmp / "survey.db"), "--out", str(out),
                     "--label-tolerance-s", "1", "--boat", str(small)]) == 0
    assert "30 Wh less the 20% reserve" in capsys.readouterr().out
    assert plan_of(out)["budget_wh"] == pytest.approx(24.0)
    assert cli.main(["analyze", str(tmp / "survey.db"), "--out", str(out),
                     "--boat", str(tmp_path / "nope.yaml")]) == 1
    assert "nope.yaml" in capsys.readouterr().err
