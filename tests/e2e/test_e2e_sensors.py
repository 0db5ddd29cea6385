"""The simulator and the real drivers, end to end through the runtime.

The world serves its emulated devices on TCP ports; the GPS, heading,
sonar and water operators read them with the same code as real serial ports
and publish on the boat's keys. Checked from a subscriber on the mission's
router: every message type arrives at its configured mission-time rate, and
the values follow the simulator's seeded fields at the boat's true position.
"""

import numpy as np
import pytest
import yaml

from oboat import dataflow as df
from oboat.launcher import Launcher
from oboat.messages import Depth, GpsFix, Heading, TruePose, WaterSample
from oboat.session import open_client
from oboat.testing import Collector, wait_until
from operators.domain.area import make_lake
from operators.sim.world import World, WorldParams
from operators.sim.missions import write_mission

pytestmark = pytest.mark.timeout(240)

SENSORS = ("world", "gps", "heading", "sonar", "water")


@pytest.fixture(scope="module")
def streams(tmp_path_factory):
    d = tmp_path_factory.mktemp("sensors")
    m = write_mission(d, name="sensors", speedup=20.0)
    flow = yaml.safe_load(m.path.read_text())
    flow["operators"] = {k: v for k, v in flow["operators"].items() if k in SENSORS}
    flow["mission"]["end_when_done"] = False
    m.path.write_text(yaml.safe_dump(flow, sort_keys=False))
    lines = []
    la = Launcher(df.load(m.path), out=lines.append).start()
    try:
        session = wait_until(lambda: _open(m.shore_endpoint), 30, what="router")
        got = {
            "gps": Collector(session, "oboat/b1/sensor/gps", GpsFix),
            "heading": Collector(session, "oboat/b1/sensor/heading", Heading),
            "sonar": Collector(session, "oboat/b1/sensor/sonar", Depth),
            "water": Collector(session, "oboat/b1/sensor/water", WaterSample),
            "truth": Collector(session, "oboat/b1/sim/truth", TruePose),
        }
        # 120 s of mission time once the water samples flow.
        wait_until(lambda: len(got["water"].messages) >= 3, 90, what="water samples")
        t0 = got["water"].messages[0].t
        wait_until(lambda: got["truth"].messages and got["truth"].messages[-1].t > t0 + 120, 120,
                   what="120 s of mission time")
        out = {k: list(c.messages) for k, c in got.items()}
        session.close()
    finally:
        la.stop()
    return out, lines


def _open(endpoint):
    try:
        return open_client([endpoint])
    except Exception:
        return None


def _rate_hz(msgs, t_from, t_to):
    n = sum(1 for m in msgs if t_from <= m.t < t_to)
    return n / (t_to - t_from)


@pytest.mark.parametrize("kind, hz", [("gps", 5.0), ("heading", 5.0), ("sonar", 2.0), ("water", 0.5)])
def test_each_stream_arrives_at_its_configured_rate(streams, kind, hz):
    got, _ = streams
    t0 = got["water"][0].t
    rate = _rate_hz(got[kind], t0 + 10, t0 + 110)
    # The water operator polls every 2 s and a poll of five probes takes
    # part of a mission second at this speedup: allow for it.
    assert hz * 0.6 <= rate <= hz * 1.1, (kind, rate)


def test_values_follow_the_seeded_fields(streams):
    got, _ = streams
    world = World(make_lake("small", 7), WorldParams(), 7, ["b1"])
    truth = got["truth"]
    tt = np.array([p.t for p in truth])
    errs = {"ph": [], "temp_c": [], "do_mgl": []}
    for w in got["water"]:
        i = int(np.argmin(np.abs(tt - w.t)))
        if abs(tt[i] - w.t) > 1.0:
            continue
        ref = world.fields.sample(np.array([truth[i].east_m]), np.array([truth[i].north_m]), w.t)
        for k in errs:
            if getattr(w, k) is not None:
                errs[k].append(getattr(w, k) - float(ref[k][0]))
    for k, e in errs.items():
        assert len(e) >= 20, k
        # EZO readings are rounded by the emulator and the boat drifts a little between
        # the probe reading and the truth sample: small errors, no bias.
        assert np.median(np.abs(e)) < {"ph": 0.05, "temp_c": 0.2, "do_mgl": 0.2}[k], (k, np.median(np.abs(e)))
    # GPS fixes are the true position plus a few metres of receiver error.
    frame = world.area.frame
    d = []
    for g in got["gps"][::10]:
        i = int(np.argmin(np.abs(tt - g.t)))
        e, n = frame.to_local(g.lat_deg, g.lon_deg)
        d.append(np.hypot(e - truth[i].east_m, n - truth[i].north_m))
    assert 0.1 < np.median(d) < 6.0
