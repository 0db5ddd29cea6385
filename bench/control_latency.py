"""Control latency through the runtime: a heading sample in -> a thruster command out.

A Zenoh router in this process, the pilot operator in its own process
(`python -m oboat.worker`), and this process as the sensors: it publishes a
GPS fix and then heading samples at 10 Hz (wall) while the pilot follows a
route, and measures the time from each heading put to the thruster command
it causes (the pilot commands once per heading update). The pure pilot's
step time is printed by bench/control.py.

    python3 bench/control_latency.py [--n 500]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from oboat import codec  # noqa: E402
from oboat.messages import GpsFix, Heading, Route, Waypoint  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=500)
    args = ap.parse_args()

    from rich.console import Console

    from oboat import dataflow as df
    from oboat.launcher import Launcher
    from oboat.testing import Router, wait_until
    from operators.domain.area import make_lake

    con = Console()
    router = Router()
    lake = make_lake("small", 7)
    frame = lake.frame
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "flow.yaml"
        path.write_text(textwrap.dedent(f"""
            mission: {{name: latency, seed: 7, area: small, clock: utc, end_when_done: false}}
            hosts:
              boat-1: {{boat: b1, connect: ["{router.endpoint}"]}}
            operators:
              pilot: {{run: operators.control.pilot_op, on: boat-1}}
            """))
        lines: list[str] = []
        la = Launcher(df.load(path), out=lines.append).start()
        s = router.client()
        lat_ns: list[int] = []
        lock = threading.Lock()
        state = {"pending": None, "commands": 0}

        def on_cmd(sample):
            now = time.monotonic_ns()
            with lock:
                t0 = state["pending"]
                state["pending"] = None
                state["commands"] += 1
            if t0 is not None:
                lat_ns.append(now - t0)

        sub = s.declare_subscriber("oboat/b1/cmd/thrusters", on_cmd)
        pub_h = s.declare_publisher("oboat/b1/sensor/heading")
        pub_g = s.declare_publisher("oboat/b1/sensor/gps")
        e0, n0 = lake.dock_en
        lat, lon = frame.to_geodetic(e0, n0)
        fix = GpsFix(boat="b1", t=time.time(), lat_deg=float(lat), lon_deg=float(lon), hdop=0.8)
        wp_lat, wp_lon = frame.to_geodetic(e0, n0 + 30.0)
        route = Route(boat="b1", t=time.time(), route_id=1, stage=1,
                      waypoints=[Waypoint(float(wp_lat), float(wp_lon))])
        def poke() -> bool:
            pub_g.put(codec.encode(fix))
            pub_h.put(codec.encode(Heading(boat="b1", t=time.time(), heading_deg=0.0)))
            return state["commands"] > 0

        wait_until(poke, 60, interval_s=0.2, what="pilot commanding")
        s.put("oboat/b1/cmd/route", codec.encode(route))
        for i in range(args.n):
            pub_g.put(codec.encode(GpsFix(boat="b1", t=time.time(), lat_deg=float(lat),
                                          lon_deg=float(lon), hdop=0.8)))
            with lock:
                state["pending"] = time.monotonic_ns()
            pub_h.put(codec.encode(Heading(boat="b1", t=time.time(), heading_deg=float(i % 360),
                                           rate_dps=0.0)))
            time.sleep(0.1)
        sub.undeclare()
        la.stop()
    router.close()
    lat_ms = np.array(lat_ns) / 1e6
    con.print(f"heading in -> thruster command out, through the runtime ({len(lat_ms)} of {args.n} "
              f"samples answered): p50 {np.percentile(lat_ms, 50):.3f} ms, "
              f"p99 {np.percentile(lat_ms, 99):.3f} ms, max {lat_ms.max():.3f} ms")


if __name__ == "__main__":
    main()
