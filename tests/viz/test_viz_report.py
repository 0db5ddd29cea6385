"""The mission report from a synthetic store: sections, images, figures; and the CLI entries."""

import re

import numpy as np
import pytest
from PIL import Image

from oboat.messages import Event, GpsFix, TruePose
from operators.geodesy import LocalFrame
from operators.recorder.cli import export_main
from operators.domain.area import load_area, make_lake
from operators.recorder.store import MissionStore
from operators.viz import scene
from operators.viz.cli import report_main
from operators.viz.odometer import odometer_m
from operators.viz.report import SECTIONS, _base_axes, make_report
from tests.viz.synth_mission import LAKE, write_store, write_two_island_lake


def _cell(html_text, name):
    m = re.search(rf"<tr><td>{re.escape(name)}</td><td>([^<]*)</td></tr>", html_text)
    assert m, f"no row {name!r}"
    return m.group(1)


@pytest.mark.parametrize("seed", [0, 1])
def test_report_has_every_section_and_real_images(tmp_path, seed):
    msgs = write_store(tmp_path / "m.db", seed)
    path = make_report(tmp_path / "m.db", tmp_path / "rep", area=make_lake(LAKE, 0))
    text = path.read_text()
    for sid in SECTIONS:
        assert f'<section id="{sid}">' in text
    imgs = re.findall(r'<img src="([^"]+)"', text)
    assert set(imgs) == {"route.png", "water.png", "fish.png", "rois.png", "maps.png"}
    for name in imgs:
        with Image.open(tmp_path / "rep" / name) as im:
            assert im.format == "PNG" and im.size[0] > 200 and im.size[1] > 200
            # Not a blank canvas: a map has many colours.
            assert len(im.convert("RGB").getcolors(maxcolors=1 << 20)) > 20

    # The figures are the mission's.
    fixes = [x for _, x in msgs if isinstance(x, GpsFix)]
    fr = make_lake(LAKE, 0).frame
    dist = odometer_m([f.t for f in fixes],
                      scene.to_local(fr, [f.lat_deg for f in fixes], [f.lon_deg for f in fixes]))
    assert _cell(text, "distance driven (GPS, noise filtered)").startswith(f"{dist:.1f} m (")
    n = lambda name: sum(type(x).__name__ == name for _, x in msgs)  # noqa: E731
    assert _cell(text, "water samples") == str(n("WaterSample"))
    assert _cell(text, "fish events") == str(n("FishEvent"))
    bat = [x for _, x in msgs if type(x).__name__ == "Battery"]
    assert _cell(text, "energy used (battery)") == f"{bat[0].energy_wh - bat[-1].energy_wh:.2f} Wh"
    assert _cell(text, "duration") == f"{max(x.t for _, x in msgs) - min(x.t for _, x in msgs):.1f} s"
    assert _cell(text, "messages stored") == str(len(msgs))
    assert _cell(text, "auc") == "0.85" and "confusion matrix" in text


def test_report_of_an_empty_store_says_no_data(tmp_path):
    MissionStore(tmp_path / "e.db").close()
    text = make_report(tmp_path / "e.db", tmp_path / "rep").read_text()
    for sid in SECTIONS:
        assert f'<section id="{sid}">' in text
    assert "no probability maps recorded" in text and "no model metrics recorded" in text
    assert not (tmp_path / "rep" / "maps.png").exists()
    assert _cell(text, "water samples") == "0"


def test_report_without_truth_uses_the_first_fix_and_escapes_text(tmp_path):
    st = MissionStore(tmp_path / "m.db")
    fr = LocalFrame(45.0, 7.0)
    for i in range(101):
        lat, lon = fr.to_geodetic(float(i), 0.0)
        st.insert(GpsFix(boat="b1", t=float(i), lat_deg=float(lat), lon_deg=float(lon)), "oboat/b1/sensor/gps")
    st.insert(Event(boat="b1", t=3.0, kind="failsafe", text="<script>x</script>"), "oboat/b1/state/event")
    st.close()
    text = make_report(tmp_path / "m.db", tmp_path / "rep").read_text()
    assert "45.000000, 7.000000" in text
    assert "<script>" not in text and "&lt;script&gt;" in text
    driven = float(_cell(text, "distance driven (GPS, noise filtered)").split(" m")[0])
    assert 95.0 <= driven <= 100.0  # 100 m; the averaging shortens the ends by a metre or two


def test_the_distance_driven_leaves_out_the_gps_noise_of_a_wait_at_the_dock(tmp_path):
    # 200 m along a lane, then an hour at the dock with the receiver's jitter and wander.
    rng = np.random.default_rng(5)
    st = MissionStore(tmp_path / "m.db")
    fr = LocalFrame(45.0, 7.0)
    bias = np.zeros(2)
    for i in range(400 + 7200):
        t = 0.5 * i
        e = min(t * 1.0, 200.0)
        bias = np.exp(-0.5 / 60) * bias + rng.normal(0, 1.5 * np.sqrt(1 - np.exp(-1 / 60)), 2)
        ne = np.array([e, 0.0]) + bias + rng.normal(0, 0.6, 2)
        lat, lon = fr.to_geodetic(float(ne[0]), float(ne[1]))
        st.insert(GpsFix(boat="b1", t=t, lat_deg=float(lat), lon_deg=float(lon)), "oboat/b1/sensor/gps")
        if i % 2 == 0:
            lat, lon = fr.to_geodetic(e, 0.0)
            st.insert(TruePose(boat="b1", t=t, lat_deg=float(lat), lon_deg=float(lon), heading_deg=90.0,
                               speed_mps=0.0, energy_wh=0.0, east_m=e, north_m=0.0), "oboat/b1/sim/truth")
    st.close()
    text = make_report(tmp_path / "m.db", tmp_path / "rep").read_text()
    truth = float(_cell(text, "distance driven (simulator truth)").split(" m")[0])
    driven = float(_cell(text, "distance driven (GPS, noise filtered)").split(" m")[0])
    assert abs(truth - 200.0) < 1.0
    # What is left is the wander out of the dead band (tens of m an hour); the plain sum: over 7 km.
    assert abs(driven - truth) < 100.0, driven


def test_report_cli(tmp_path, capsys):
    write_store(tmp_path / "m.db", 0)
    assert report_main([str(tmp_path / "m.db"), "--out", str(tmp_path / "r"), "--area", LAKE]) == 0
    assert "survey area: small," in (tmp_path / "r" / "report.html").read_text()
    assert report_main([str(tmp_path / "missing.db"), "--out", str(tmp_path / "r2")]) == 2
    assert "no mission store" in capsys.readouterr().err
    assert report_main([str(tmp_path / "m.db"), "--area", "atlantis", "--out", str(tmp_path / "r3")]) == 2
    assert "no lake 'atlantis'" in capsys.readouterr().err


def test_the_report_draws_a_geojson_area_with_its_islands(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    write_store(tmp_path / "m.db", 0)
    geo = write_two_island_lake(tmp_path / "farm.geojson")
    assert report_main([str(tmp_path / "m.db"), "--out", str(tmp_path / "r"), "--area", str(geo)]) == 0
    text = (tmp_path / "r" / "report.html").read_text()
    assert re.search(r'<p id="area">survey area: two-islands, [\d,]+ m² of water, 2 islands', text)
    area = load_area(str(geo))
    fig, ax = plt.subplots()
    _base_axes(ax, area.frame, area, "t")
    gids = sorted(line.get_gid() for line in ax.get_lines())
    plt.close(fig)
    assert gids == ["island-0", "island-1", "shoreline"]


def test_export_cli(tmp_path, capsys):
    msgs = write_store(tmp_path / "m.db", 0)
    assert export_main([str(tmp_path / "m.db"), "--csv", str(tmp_path / "c"), "--parquet", str(tmp_path / "p")]) == 0
    out = capsys.readouterr().out
    assert f"({sum(type(x).__name__ == 'GpsFix' for _, x in msgs)} rows)" in out
    assert (tmp_path / "c" / "water_sample.csv").exists() and (tmp_path / "p" / "gps_fix.parquet").exists()
    assert export_main([str(tmp_path / "m.db")]) == 2  # nothing asked
    assert export_main([str(tmp_path / "nope.db"), "--csv", str(tmp_path / "c")]) == 2


def test_the_report_gives_stage_2_as_a_whole_and_says_degraded(tmp_path):
    from tests.runtime.test_runtime_mission_outcome import ROIS, _plan, _status

    st = MissionStore(tmp_path / "m.db")
    for key, msg in [("plan/rois", ROIS), ("plan/stage2", _plan(4300.0, 2, [], range(8), "8 ROIs")),
                     ("state/mission", _status(1000.0, 1, "survey_done")),
                     ("state/mission", _status(4400.0, 4, "done"))]:
        st.insert(msg, f"oboat/b1/{key}")
    st.close()
    text = make_report(tmp_path / "m.db", tmp_path / "rep").read_text()
    assert _cell(text, "mission outcome").startswith(
        "degraded: stage 2 surveyed no ROI of 8, planned 3300 s after stage 1 ended")
    assert _cell(text, "stage 2 plan 1 (route 2, t 4300 s)").startswith("100 m, 5.0 Wh, ROIs []")
    assert _cell(text, "stage 2 dropped ROI 7").startswith("over the energy budget")


def test_the_metrics_are_explained_and_the_heldout_calibration_shown(tmp_path):
    from oboat.messages import Metrics, Roi, RoiSet, SitePredictions

    fr = LocalFrame(45.0, 7.0)
    lat, lon = fr.to_geodetic(np.array([0.0, 1.0, 2.0, 100.0, 101.0]), np.zeros(5))
    st = MissionStore(tmp_path / "m.db")
    rois = [Roi(roi_id=4, lat_deg=float(lat[0]), lon_deg=float(lon[0]), radius_m=10.0),
            Roi(roi_id=9, lat_deg=float(lat[3]), lon_deg=float(lon[3]), radius_m=10.0)]
    st.insert(GpsFix(boat="b1", t=0.0, lat_deg=45.0, lon_deg=7.0), "oboat/b1/sensor/gps")
    st.insert(RoiSet(boat="b1", t=1.0, rois=rois, threshold=0.7, k=2), "oboat/b1/plan/rois")
    st.insert(SitePredictions(boat="b1", t=2.0, model_version=1, stage=2, lat_deg=[float(x) for x in lat],
                              lon_deg=[float(x) for x in lon], p_fish=[0.9, 0.8, 0.7, 0.6, 0.8],
                              observed=[1, 0, 0, 1, -1]), "oboat/b1/habitat/sites")
    for name in ("cv_grouped", "heldout_rois", "final"):
        st.insert(Metrics(boat="b1", t=3.0, name=name, values={"auc": 0.5}), "oboat/b1/habitat/metrics")
    st.close()
    text = make_report(tmp_path / "m.db", tmp_path / "rep").read_text()
    assert "cross-validated over 50 m blocks" in text and "a whole ROI is left out" in text
    assert "0.5 = no ranking" in text
    # ROI 4: three samples, mean p 0.8, one with fish; ROI 9: one labelled sample.
    assert "<tr><td>4</td><td>3</td><td>0.800</td><td>0.333</td></tr>" in text
    assert "<tr><td>9</td><td>1</td><td>0.600</td><td>1.000</td></tr>" in text
    assert "<tr><td>all</td><td>4</td><td>0.750</td><td>0.500</td></tr>" in text
