"""Pilot benchmark: LOS vs integral LOS in cross currents, and the pure pilot's step time.

Run: python3 bench/control.py

The boat (operators.sim.dynamics) follows a 60 m x 40 m zig-zag (10 m
spacing) at 1.5 m/s with noisy GPS (0.3 m, 5 Hz) and compass (0.5 deg,
10 Hz); the current flows north, across the east-west legs. Cross-track
error is the true track's distance from the straight legs, leaving out 8 m
around each waypoint (the corners).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from operators.control.failsafe import Geofence  # noqa: E402
from operators.control.los import LosParams  # noqa: E402
from operators.control.pilot import PilotParams  # noqa: E402
from tests.control.closed_loop import (ClosedLoop, SimConfig, cross_track_stats,  # noqa: E402
                                       min_pass_distance, zigzag_en)

START = (-5.0, -5.0)
SEEDS = (0, 1, 2)


def run(current_mps: float, sigma: float, seed: int):
    params = PilotParams(los=LosParams(integral_gain_mps=sigma))
    cl = ClosedLoop(params=params, cfg=SimConfig(current_ne_mps=(current_mps, 0.0), seed=seed),
                    start_en=START)
    wps = zigzag_en()
    cl.pilot.on_route(cl.route(wps, speed_mps=1.5), 0.0)
    cl.run(900.0, until=lambda c: c.pilot.route_done)
    rms, mx = cross_track_stats(cl.trace, wps, START)
    return rms, mx, float(min_pass_distance(cl.trace, wps).max()), cl.pilot.route_done, cl.t


def bench_tracking(console: Console) -> None:
    table = Table(title="Cross-track error on a zig-zag at 1.5 m/s "
                        f"(mean over seeds {list(SEEDS)})")
    for col in ("current m/s", "LOS rms m", "ILOS rms m", "ILOS/LOS rms", "LOS max m",
                "ILOS max m", "worst wp pass m (LOS / ILOS)", "route time s (LOS / ILOS)"):
        table.add_column(col, justify="right")
    sigma = PilotParams().los.integral_gain_mps
    for cur in (0.0, 0.2, 0.4):
        rows = {}
        for name, s in (("los", 0.0), ("ilos", sigma)):
            res = [run(cur, s, seed) for seed in SEEDS]
            if not all(r[3] for r in res):
                console.print(f"[red]{name} at {cur} m/s: route not completed in some runs")
            rows[name] = np.mean([r[:3] for r in res], axis=0), np.mean([r[4] for r in res])
        (l_rms, l_max, l_wp), l_t = rows["los"]
        (i_rms, i_max, i_wp), i_t = rows["ilos"]
        table.add_row(f"{cur:.1f}", f"{l_rms:.2f}", f"{i_rms:.2f}", f"{i_rms / l_rms:.2f}",
                      f"{l_max:.2f}", f"{i_max:.2f}", f"{l_wp:.2f} / {i_wp:.2f}",
                      f"{l_t:.0f} / {i_t:.0f}")
    console.print(table)
    console.print(f"ILOS gain sigma = {sigma} m/s, look-ahead {PilotParams().los.lookahead_m} m")


def _follow_step_times(fence) -> np.ndarray:
    """Wall time (us) of every pilot step during 60 s of closed-loop route following."""
    cl = ClosedLoop(cfg=SimConfig(seed=0), start_en=START, fence=fence)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)
    times = []
    step = cl.pilot.step

    def timed(t_s):
        t0 = time.perf_counter()
        out = step(t_s)
        times.append(time.perf_counter() - t0)
        return out

    cl.pilot.step = timed
    cl.run(60.0)
    return np.array(times) * 1e6


def bench_step_time(console: Console) -> None:
    table = Table(title="Pure pilot step time while following a route (this machine)")
    for col in ("case", "steps", "median us", "p99 us", "max us"):
        table.add_column(col, justify="right")
    square = Geofence([(-100, -100), (100, -100), (100, 100), (-100, 100)], margin_m=3.0)
    for name, fence in (("no geofence", None), ("geofence (square)", square)):
        w = _follow_step_times(fence)
        table.add_row(name, str(w.size), f"{np.median(w):.0f}", f"{np.percentile(w, 99):.0f}",
                      f"{w.max():.0f}")
    console.print(table)


def main() -> None:
    console = Console(width=150)
    bench_tracking(console)
    bench_step_time(console)


if __name__ == "__main__":
    main()
