"""Simulator speed: real-time factor (sim seconds per wall second).

Measured side by side in one run, on the same seed:
- physics alone (World.step with a held command, one boat),
- physics plus every device query at its default rate (GPS 5 Hz, heading 10 Hz,
  water 1 Hz, sonar ping with detections + echogram 5 Hz, ESC/battery 10 Hz,
  ground truth 2 Hz),
- the same for a three-boat fleet,
- the world operator's own loop (paced: false, devices emitted to servers
  without clients), which is what runs at ``speedup``.
Also: world construction time per lake, and the integration error of the
hull's physics step (0.05 s, the library default, and 0.1 s, the default
dataflow's) against 0.01 s steps over the same manoeuvres. Target: >= 100x
real time.

Usage: python3 bench/sim.py [--sim-s 300]
"""

from __future__ import annotations

import argparse
import math
import time

from rich.console import Console
from rich.table import Table

from oboat.harness import Harness
from oboat.messages import ThrusterCommand
from oboat.operator import MissionContext
from operators.domain.area import make_lake
from operators.domain.boat import default_boat
from operators.sim.dynamics import BoatState, step_boat
from operators.sim.world import World
from operators.sim.world_op import DEFAULT_PORTS, WorldOp

CMD = [10.0, -10.0, 0.0]


def physics_only(w: World, sim_s: float) -> float:
    boats = list(w.boats)
    t0 = time.perf_counter()
    w.step(sim_s, {b: CMD for b in boats})
    return sim_s / (time.perf_counter() - t0)


def with_queries(w: World, sim_s: float) -> float:
    boats = list(w.boats)
    for b in boats:
        w.command(b, CMD)
    dt = w.params.physics_dt_s
    n = int(round(sim_s / dt))
    t0 = time.perf_counter()
    for k in range(n):
        w.step(dt)
        for b in boats:
            if k % 2 == 0:  # 10 Hz: compass, ESC telemetry
                w.heading(b)
                w.esc(b)
                w.battery(b)
            if k % 4 == 0:  # 5 Hz: GPS epoch, sonar ping with echogram, MTW
                w.gnss_fix(b)
                w.sonar_ping(b)
                w.water(b)
            if k % 10 == 0:  # 2 Hz: ground truth
                w.pose(b)
            if k % 20 == 0:  # 1 Hz: water probes
                w.water_reading(b)
    return sim_s / (time.perf_counter() - t0)


def operator_loop(sim_s: float, lake: str) -> float:
    # Every device served but the motor controller: the command comes over Zenoh.
    devices = {**{k: 0 for k in DEFAULT_PORTS}, "motor": -1}
    h = Harness(WorldOp, {"paced": False, "devices": devices}, seed=7,
                mission=MissionContext(seed=7, area=lake)).start()
    try:
        h.feed("thrusters", ThrusterCommand(
            boat="b1", t=0.0, thrust_n=CMD))
        t0 = time.perf_counter()
        h.op.run_for(sim_s)
        return sim_s / (time.perf_counter() - t0)
    finally:
        h.stop()


def manoeuvre_error(dt_s: float, ref_dt_s: float = 0.01, sim_s: float = 120.0):
    """Position (m) and heading (deg) error after ``sim_s`` of hard manoeuvres, vs ``ref_dt_s``.

    Full thrust that switches between two yaw-heavy settings every 10 s, in a
    current and a wind: the worst case for the step, not a survey's straight lanes.
    """
    hull = default_boat()

    def run(dt):
        s, t = BoatState(), 0.0
        for _ in range(int(round(sim_s / dt))):
            thrust = [20.0, -5.0, 10.0] if (t % 20.0) < 10.0 else [-10.0, 20.0, 5.0]
            s = step_boat(s, thrust, hull, dt, (0.05, 0.02), (1.0, 2.0), set())
            t += dt
        return s

    a, b = run(dt_s), run(ref_dt_s)
    dpsi = math.degrees(math.remainder(a.heading_rad - b.heading_rad, 2 * math.pi))
    return math.hypot(a.north_m - b.north_m, a.east_m - b.east_m), abs(dpsi), b


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim-s", type=float, default=300.0, help="sim seconds per measurement")
    args = ap.parse_args()
    con = Console()

    build = Table(title="World construction (seed 7)")
    build.add_column("lake")
    build.add_column("area m^2", justify="right")
    build.add_column("schools", justify="right")
    build.add_column("hotspots", justify="right")
    build.add_column("build s", justify="right")
    worlds = {}
    for lake in ("small", "demo", "big"):
        t0 = time.perf_counter()
        w = World(make_lake(lake, 7), seed=7)
        dt = time.perf_counter() - t0
        worlds[lake] = w
        build.add_row(lake, f"{w.area.area_m2:,.0f}", str(len(w.schools)),
                      str(len(w.truth.hotspots_en)), f"{dt:.2f}")
    con.print(build)

    rt = Table(title=f"Real-time factor (sim s per wall s, {args.sim_s:.0f} sim s each, dt 0.05 s)")
    rt.add_column("lake")
    rt.add_column("physics only", justify="right")
    rt.add_column("+ device queries", justify="right")
    rt.add_column("3 boats + queries", justify="right")
    rt.add_column("operator loop", justify="right")
    rt.add_column("queries / physics", justify="right")
    for lake in ("small", "demo", "big"):
        area = make_lake(lake, 7)
        p = physics_only(World(area, seed=7), args.sim_s)
        q = with_queries(World(area, seed=7), args.sim_s)
        f = with_queries(World(area, seed=7, boats=["b1", "b2", "b3"]), args.sim_s)
        o = operator_loop(args.sim_s, lake)
        rt.add_row(lake, f"{p:,.0f}x", f"{q:,.0f}x", f"{f:,.0f}x", f"{o:,.0f}x", f"{q / p:.2f}")
    con.print(rt)
    con.print("target: >= 100x real time (the default dataflow asks for 60x)")

    acc = Table(title="Physics step: error after 120 s of full-thrust manoeuvres, vs 0.01 s steps")
    for col in ("step s", "position error m", "heading error deg", "end point from start m"):
        acc.add_column(col, justify="right")
    for dt in (0.05, 0.1):
        pos, hdg, ref = manoeuvre_error(dt)
        acc.add_row(f"{dt:g}", f"{pos:.2f}", f"{hdg:.2f}", f"{math.hypot(ref.north_m, ref.east_m):.1f}")
    con.print(acc)


if __name__ == "__main__":
    main()
