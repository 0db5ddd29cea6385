"""Reports of field stores: times from the first message (t is UTC epoch s), implausible counts."""

from pathlib import Path

from oboat import dataflow
from oboat.messages import ClockTick, Event, GpsFix, Metrics, WaterSample
from oboat.mission_watch import MissionWatch
from operators.recorder.store import MissionStore
from operators.viz.report import make_report

EPOCH = 1634813204.0  # the replayed store started here
ROOT = Path(__file__).resolve().parents[2]


def test_mission_watch_counts_mission_time_from_the_first_tick():
    w = MissionWatch(dataflow.load(str(ROOT / "dataflow.yaml")))
    assert w.elapsed_s() == 0.0
    for dt in (0.0, 30.0, 120.0):
        w._on_clock(ClockTick(boat="b1", t=EPOCH + dt, speedup=30.0))
    assert w.elapsed_s() == 120.0
    line = w.summary_lines()[0]
    assert " 120 s of mission time" in line and "1634813" not in line


def test_report_times_count_from_the_first_message(tmp_path):
    st = MissionStore(tmp_path / "m.db")
    for i in range(5):
        st.insert(GpsFix(boat="b1", t=EPOCH + i, lat_deg=59.9 + i * 1e-5, lon_deg=10.7),
                  "oboat/b1/sensor/gps")
    st.insert(Event(boat="b1", t=EPOCH + 3.0, kind="note", text="x"), "oboat/b1/state/event")
    st.insert(Metrics(boat="b1", t=EPOCH + 4.0, name="cv_grouped", values={"auc": 0.7}),
              "oboat/b1/habitat/metrics")
    st.close()
    text = make_report(tmp_path / "m.db", tmp_path / "rep").read_text()
    assert "<td>3.0</td>" in text and "(t = 4.0 s)" in text
    assert "1634813" not in text


def test_report_counts_implausible_water_values(tmp_path):
    st = MissionStore(tmp_path / "m.db")
    for i in range(4):
        st.insert(GpsFix(boat="b1", t=float(i), lat_deg=59.9 + i * 1e-5, lon_deg=10.7),
                  "oboat/b1/sensor/gps")
        st.insert(WaterSample(boat="b1", t=i + 0.5, ph=15.0 if i == 1 else 7.0,
                              extra={"turbidity_fnu": -0.3 * i}), "oboat/b1/sensor/water")
    st.close()
    text = make_report(tmp_path / "m.db", tmp_path / "rep").read_text()
    assert "ph above 14: 1, turbidity_fnu below 0: 3" in text
