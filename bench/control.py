"""Pilot benchmark: LOS vs integral LOS in cross currents, thruster failure
detection (ESC telemetry vs the motion test), and the pure pilot's step time.

Run: python3 bench/control.py [tracking|failures|step]  (default: all three)

The boat (operators.sim.dynamics) follows a 60 m x 40 m zig-zag (10 m
spacing) at 1.5 m/s with noisy GPS (0.3 m, 5 Hz) and compass (0.5 deg,
10 Hz); the current flows north, across the east-west legs. Cross-track
error is the true track's distance from the straight legs, leaving out 8 m
around each waypoint (the corners).

Failures: a thruster of the active pair gives no thrust from a time on
(six times from 30 s to 155 s: legs and corners, one seed each) in a
0.2 m/s cross current. Delay is from the failure to the pilot's
``thruster_failure`` event. Healthy runs (no failure) count false
detections: the zig-zag in 0.0-0.4 m/s currents and a run whose route
speed changes every 25 s. Motor link down: the thrusters hold the last
command they got and send no telemetry, for 20 s or 60 s from a time on.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import msgspec
import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from operators.control.failsafe import Geofence  # noqa: E402
from operators.control.los import LosParams  # noqa: E402
from operators.control.pilot import PilotParams  # noqa: E402
from operators.control.redundancy import MotionParams  # noqa: E402
from operators.domain.boat import Boat, default_boat  # noqa: E402
from operators.sim.closed_loop import (ClosedLoop, SimConfig, cross_track_stats,  # noqa: E402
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


FAIL_TIMES = (30.0, 55.0, 80.0, 105.0, 130.0, 155.0)
HEALTHY_CURRENTS = (0.0, 0.2, 0.3, 0.4)
HEALTHY_SEEDS = (0, 1)
SPEED_STEPS = (1.5, 0.6, 2.0, 1.0, 1.8)
#: (name, SimConfig overrides, motion parameters): the ESC row has telemetry, the others none.
DETECTORS = (
    ("ESC telemetry, 5 Hz", {}, MotionParams()),
    ("motion", {"telemetry_hz": 0.0}, MotionParams()),
    ("motion, headings only (no ROT)", {"telemetry_hz": 0.0, "rate_of_turn": False},
     MotionParams()),
    ("motion, 0.2 s lag not modelled", {"telemetry_hz": 0.0, "command_lag_s": 0.2},
     MotionParams()),
    ("motion, 0.2 s lag modelled", {"telemetry_hz": 0.0, "command_lag_s": 0.2},
     MotionParams(actuator_lag_s=0.2)),
)
#: Simulated hulls unlike the one the pilot's motion model describes.
HULL_ERRORS = (
    ("mass +25 %", {"mass_kg": 18.75}),
    ("mass -25 %", {"mass_kg": 11.25}),
    ("yaw inertia +40 %", {"inertia_kgm2": 1.68}),
    ("yaw inertia -40 %", {"inertia_kgm2": 0.72}),
    ("surge/sway damping +30 %", {"damp_lin_surge_nspm": 2.6, "damp_quad_surge_ns2pm2": 6.5,
                                  "damp_lin_sway_nspm": 2.6, "damp_quad_sway_ns2pm2": 6.5}),
    ("surge/sway damping -30 %", {"damp_lin_surge_nspm": 1.4, "damp_quad_surge_ns2pm2": 3.5,
                                  "damp_lin_sway_nspm": 1.4, "damp_quad_sway_ns2pm2": 3.5}),
    ("yaw damping +50 %", {"damp_lin_yaw_nms": 3.0, "damp_quad_yaw_nms2": 4.5}),
    ("yaw damping -50 %", {"damp_lin_yaw_nms": 1.0, "damp_quad_yaw_nms2": 1.5}),
)


def _detections(cl):
    return [(t, text) for t, k, text in cl.trace.events if k == "thruster_failure"]


def _failure_run(cfg_kw, motion, thruster, fail_t, seed, hull: Boat | None = None):
    """(delay s or None, right thruster named first, route done) of one failure mid-route."""
    cfg = SimConfig(current_ne_mps=(0.2, 0.0), seed=seed, **cfg_kw)
    cl = ClosedLoop(params=PilotParams(motion=motion), cfg=cfg, start_en=START, sim_boat=hull)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)

    def hook(c):
        if c.t >= fail_t and not c.failed:
            c.failed.add(thruster)

    cl.run(900.0, until=lambda c: c.pilot.route_done, hook=hook)
    ev = _detections(cl)
    if not ev:
        return None, False, cl.pilot.route_done
    return ev[0][0] - fail_t, ev[0][1].startswith(f"thruster {thruster} "), cl.pilot.route_done


def _healthy_run(cfg_kw, motion, current_mps, seed, speeds=(1.5,), hull: Boat | None = None):
    """(false detections, simulated s, strongest evidence at a loss >= threshold) of a healthy run.

    One speed: the zig-zag to its end; several: the route re-sent at each for 25 s."""
    cfg = SimConfig(current_ne_mps=(current_mps, 0.0), seed=seed, **cfg_kw)
    cl = ClosedLoop(params=PilotParams(motion=motion), cfg=cfg, start_en=START, sim_boat=hull)
    worst = [0.0]

    def hook(c):
        m = c.pilot.motion
        strong = m.loss >= m.params.loss_threshold
        if strong.any():
            worst[0] = max(worst[0], float(m.evidence[strong].max()))

    if len(speeds) == 1:
        cl.pilot.on_route(cl.route(zigzag_en(), speed_mps=speeds[0]), 0.0)
        cl.run(900.0, until=lambda c: c.pilot.route_done, hook=hook)
    else:
        for route_id, v in enumerate(speeds, start=1):
            cl.pilot.on_route(cl.route(zigzag_en(), route_id=route_id, speed_mps=v), cl.t)
            cl.run(25.0, hook=hook)
    return len(_detections(cl)), cl.t, worst[0]


def _link_down_run(down_at_s, down_s, seed):
    """(thruster failures declared, no working set left at some point, thrusters re-admitted,
    no working set left at the end, route done) with the motor link down."""
    cl = ClosedLoop(cfg=SimConfig(current_ne_mps=(0.2, 0.0), seed=seed), start_en=START)
    cl.pilot.on_route(cl.route(zigzag_en()), 0.0)

    def hook(c):
        c.link_on = not down_at_s <= c.t < down_at_s + down_s

    cl.run(900.0, until=lambda c: c.pilot.route_done, hook=hook)
    texts = [text for _, _, text in cl.trace.events]
    return (len(_detections(cl)), any("no working thruster set left" in x for x in texts),
            any("re-admitted" in x for x in texts), cl.pilot.active is None, cl.pilot.route_done)


def _delay_cells(results) -> tuple[str, str]:
    """'median / max' of the right detections, and 'right/all (wrong w, missed m)'."""
    d = [r[0] for r in results if r[0] is not None and r[1]]
    wrong = sum(1 for r in results if r[0] is not None and not r[1])
    missed = sum(1 for r in results if r[0] is None)
    cell = f"{np.median(d):.2f} / {max(d):.2f}" if d else "-"
    found = f"{len(d)}/{len(results)}" + (f" (wrong {wrong})" if wrong else "") + \
        (f" (missed {missed})" if missed else "")
    return cell, found


def _healthy_set(cfg_kw, motion, hull: Boat | None = None):
    runs = [_healthy_run(cfg_kw, motion, cur, seed, hull=hull)
            for cur in HEALTHY_CURRENTS for seed in HEALTHY_SEEDS]
    runs.append(_healthy_run(cfg_kw, motion, 0.4, 3, speeds=SPEED_STEPS, hull=hull))
    return sum(r[0] for r in runs), len(runs), sum(r[1] for r in runs), max(r[2] for r in runs)


def bench_failures(console: Console) -> None:
    mp = MotionParams()
    table = Table(title="Thruster failure mid-route: detection delay (s, median / max over "
                        f"{len(FAIL_TIMES)} failure times) and false detections on healthy runs")
    for col in ("detector", "thr 0 delay s", "thr 0 found", "thr 1 delay s", "thr 1 found",
                "routes done", "healthy: false / runs (sim s)", "healthy max evidence"):
        table.add_column(col, justify="right")
    for name, cfg_kw, motion in DETECTORS:
        cells, done, n = [], 0, 0
        for k in (0, 1):
            res = [_failure_run(cfg_kw, motion, k, ft, seed)
                   for seed, ft in enumerate(FAIL_TIMES)]
            cells += list(_delay_cells(res))
            done += sum(r[2] for r in res)
            n += len(res)
        false, runs, sim_s, worst = _healthy_set(cfg_kw, motion)
        evidence = f"{worst:.0f}" if cfg_kw else "-"  # the motion test does not run with telemetry
        table.add_row(name, *cells, f"{done}/{n}", f"{false} / {runs} ({sim_s:.0f})", evidence)
    console.print(table)
    console.print(f"Motion test: window {mp.window_s} s, failed at loss >= {mp.loss_threshold} "
                  f"with evidence >= {mp.min_evidence:.0f} for {mp.persist_s} s (net). Healthy "
                  f"runs: zig-zag in {list(HEALTHY_CURRENTS)} m/s x seeds {list(HEALTHY_SEEDS)}, "
                  f"and speeds {list(SPEED_STEPS)} m/s (25 s each) in 0.4 m/s.")

    table = Table(title="Motion test (no telemetry) when the hull differs from the pilot's model")
    for col in ("simulated hull", "thr 0 delay s", "thr 1 delay s",
                "healthy: false / runs", "healthy max evidence"):
        table.add_column(col, justify="right")
    no_esc = {"telemetry_hz": 0.0}
    for name, kw in HULL_ERRORS:
        base = default_boat()
        hull = msgspec.structs.replace(base, hull=msgspec.structs.replace(base.hull, **kw))
        delays = []
        for k in (0, 1):
            d, right, _ = _failure_run(no_esc, mp, k, 60.0, 2, hull=hull)
            delays.append(f"{d:.2f}" if d is not None and right else
                          ("missed" if d is None else f"wrong ({d:.2f})"))
        runs = [_healthy_run(no_esc, mp, cur, 1, hull=hull) for cur in (0.0, 0.3)]
        table.add_row(name, *delays, f"{sum(r[0] for r in runs)} / {len(runs)}",
                      f"{max(r[2] for r in runs):.0f}")
    console.print(table)
    console.print("Failure at 60 s (seed 2), 0.2 m/s current; healthy: zig-zag in 0.0 and "
                  "0.3 m/s (seed 1).")

    table = Table(title="Motor link down mid-route (ESC telemetry 5 Hz otherwise; the motion "
                        "test runs once it is 2 s old)")
    for col in ("link down s", "runs", "runs with a failure declared", "no working set left",
                "thrusters re-admitted", "no working set at the end", "routes done"):
        table.add_column(col, justify="right")
    for down_s in (20.0, 60.0):
        res = [_link_down_run(50.0 + 15.0 * seed, down_s, seed) for seed in range(4)]
        table.add_row(f"{down_s:.0f}", str(len(res)), str(sum(r[0] > 0 for r in res)),
                      *(str(sum(r[i] for r in res)) for i in (1, 2, 3, 4)))
    console.print(table)
    console.print("Down from 50, 65, 80 or 95 s (seeds 0-3), 0.2 m/s current. Commands do not "
                  "reach the thrusters, so the motion no longer follows them; with no working set "
                  f"left the pilot re-admits the thrusters after {PilotParams().retry_after_s:.0f} s.")


def _follow_step_times(fence, telemetry_hz: float = 5.0) -> np.ndarray:
    """Wall time (us) of every pilot step during 60 s of closed-loop route following."""
    cl = ClosedLoop(cfg=SimConfig(seed=0, telemetry_hz=telemetry_hz), start_en=START, fence=fence)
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
    for name, fence, hz in (("no geofence", None, 5.0), ("geofence (square)", square, 5.0),
                            ("no ESC telemetry (motion test)", None, 0.0)):
        w = _follow_step_times(fence, hz)
        table.add_row(name, str(w.size), f"{np.median(w):.0f}", f"{np.percentile(w, 99):.0f}",
                      f"{w.max():.0f}")
    console.print(table)


SECTIONS = {"tracking": bench_tracking, "failures": bench_failures, "step": bench_step_time}


def main() -> None:
    console = Console(width=170)
    names = sys.argv[1:] or list(SECTIONS)
    for name in names:
        if name not in SECTIONS:
            sys.exit(f"unknown section {name!r}; choose from {', '.join(SECTIONS)}")
    for name in names:
        SECTIONS[name](console)


if __name__ == "__main__":
    main()
