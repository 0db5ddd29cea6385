"""Planner benchmark: stage-2 TSP solvers side by side, and stage-1 planning time.

Run: ``python3 bench/planner.py [--seeds 3] [--gls-s 3]``

TSP: open paths start -> n random ROI centres -> dock in a 1 km square, for
n = 5, 10, 20, 50, 100, 200 and several seeds. Solvers:

- ``exact``: Held–Karp (n <= 12 only);
- ``ours``: the planner's iterated local search (default settings);
- ``ort-default``: OR-Tools routing, path cheapest arc + default local search;
- ``ort-gls``: OR-Tools with guided local search for ``--gls-s`` seconds;
- ``best known``: the best of all of the above and of long runs of ours
  (three more seeds, five times the kicks).

Gaps are to the best known; times are wall seconds on this machine, measured
in the same run. Stage 1: a zig-zag over the simulator's ``big`` lake
(about 1 km^2, three islands), and the stage-2 plan for its ROIs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from operators.domain.boat import load_boat  # noqa: E402
from operators.planner.coverage import plan_coverage  # noqa: E402
from operators.planner.energy import EnergyModel, budget_wh  # noqa: E402
from operators.planner.fine import plan_fine_survey  # noqa: E402
from operators.planner.roi import extract_rois  # noqa: E402
from operators.planner.routing import (EXACT_MAX, path_cost, solve_exact,  # noqa: E402
                                       solve_heuristic, solve_ortools)
from operators.planner.water import WaterMap  # noqa: E402

SIZES = (5, 10, 20, 50, 100, 200)


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def bench_tsp(seeds: int, gls_s: float, console: Console) -> dict:
    table = Table(title="Stage-2 TSP: open path start -> n ROIs -> dock (gap to best known, time)")
    for col in ("n", "seed", "best known m", "exact", "ours", "ort-default", f"ort-gls {gls_s:g}s"):
        table.add_column(col, justify="right")
    summary = {}
    for n in SIZES:
        rows = []
        for seed in range(seeds):
            rng = np.random.default_rng([n, seed])
            pts = rng.uniform(0.0, 1000.0, (n + 2, 2))
            d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
            s, e = 0, n + 1
            res = {}
            if n <= EXACT_MAX:
                res["exact"] = _timed(lambda: path_cost(d, solve_exact(d, s, e)))
            res["ours"] = _timed(lambda: path_cost(d, solve_heuristic(d, s, e, seed=seed)))
            res["ort-default"] = _timed(lambda: path_cost(d, solve_ortools(d, s, e)))
            res["ort-gls"] = _timed(lambda: path_cost(
                d, solve_ortools(d, s, e, metaheuristic="gls", time_limit_s=gls_s)))
            best = min(c for c, _ in res.values())
            if n > EXACT_MAX:
                for extra in range(1, 4):
                    c = path_cost(d, solve_heuristic(d, s, e, seed=100 + extra,
                                                     max_kicks=300 * n))
                    best = min(best, c)
            rows.append((seed, best, res))

            def cell(key):
                if key not in res:
                    return "-"
                c, t = res[key]
                return f"{100 * (c / best - 1):.2f}% {t:.3f}s"

            table.add_row(str(n), str(seed), f"{best:.1f}", cell("exact"), cell("ours"),
                          cell("ort-default"), cell("ort-gls"))
        summary[n] = rows
    console.print(table)
    return summary


def report_targets(summary: dict, console: Console) -> None:
    t = Table(title="TSP targets")
    for col in ("target", "measured", "met"):
        t.add_column(col)
    small = [(r, n) for n, rows in summary.items() if n <= EXACT_MAX for r in rows]
    opt = all(abs(res["ours"][0] - res["exact"][0]) <= 1e-6 * res["exact"][0]
              for (_, _, res), _ in small)
    t.add_row("optimal for n <= 12 (auto uses exact; ours also checked)",
              f"ours == exact on {len(small)} instances: {opt}", "yes" if opt else "NO")
    rows = summary.get(200, [])
    if rows:
        gaps = [100 * (res["ours"][0] / best - 1) for _, best, res in rows]
        t_ours = [res["ours"][1] for _, _, res in rows]
        t_ort = [res["ort-default"][1] for _, _, res in rows]
        ok_gap = max(gaps) <= 0.5
        ok_time = all(a <= b for a, b in zip(t_ours, t_ort))
        t.add_row("n = 200 within 0.5 % of best known",
                  f"max gap {max(gaps):.2f}% (mean {np.mean(gaps):.2f}%)", "yes" if ok_gap else "NO")
        t.add_row("n = 200 in no more time than OR-Tools default",
                  f"ours {np.mean(t_ours):.2f}s vs ort-default {np.mean(t_ort):.2f}s (mean); "
                  f"ours faster on {sum(a <= b for a, b in zip(t_ours, t_ort))}/{len(rows)}",
                  "yes" if ok_time else "NO")
        gap_ort = [100 * (res["ort-default"][0] / best - 1) for _, best, res in rows]
        gap_gls = [100 * (res["ort-gls"][0] / best - 1) for _, best, res in rows]
        t.add_row("(reference) OR-Tools at n = 200",
                  f"default mean gap {np.mean(gap_ort):.2f}%, GLS mean gap {np.mean(gap_gls):.2f}%", "")
    console.print(t)


def bench_stage1(console: Console, repeats: int = 3) -> None:
    from operators.domain.area import make_lake

    lake = make_lake("big", seed=0)
    t = Table(title=f"Stage 1 on lake 'big' ({lake.polygon.area / 1e6:.2f} km^2, "
                    f"{len(lake.polygon.interiors)} islands), spacing 20 m, margin 5 m")
    for col in ("run", "water map s", "zig-zag s", "total s", "lanes", "length m",
                "direction deg", "coverage", "< 0.5 s"):
        t.add_column(col, justify="right")
    from shapely.geometry import LineString

    for k in range(repeats):
        (water, tw) = _timed(lambda: WaterMap(lake.polygon, 5.0))
        (plan, tp) = _timed(lambda: plan_coverage(lake.polygon, water, 20.0,
                                                  start_m=water.nearest_safe(lake.dock_en)))
        cov = LineString(plan.waypoints_m).buffer(15.0).intersection(water.safe).area / water.safe.area
        total = tw + tp
        t.add_row(str(k), f"{tw:.3f}", f"{tp:.3f}", f"{total:.3f}", str(plan.n_lanes),
                  f"{plan.length_m:.0f}", f"{plan.direction_deg:.1f}", f"{100 * cov:.2f}%",
                  "yes" if total < 0.5 else "NO")
    console.print(t)

    # Stage 2 on the same lake: ROIs from random "predictions" and a budget
    # that cannot take them all.
    rng = np.random.default_rng(0)
    minx, miny, maxx, maxy = lake.polygon.bounds
    sites = rng.uniform((minx, miny), (maxx, maxy), (3000, 2))
    sites = sites[[water.contains_point(p) for p in sites]]
    hot = np.hypot(*(sites - sites[0]).T) < 200
    p_fish = np.where(hot | (rng.uniform(size=len(sites)) < 0.1), 0.8, 0.2)
    model = EnergyModel(hotel_w=load_boat().power.hotel_load_w)  # the shipped boat's
    t2 = Table(title="Stage 2 on lake 'big' (k = 5, 8 strips)")
    for col in ("battery Wh", "budget Wh", "visited", "dropped", "energy Wh", "length m", "plan s"):
        t2.add_column(col, justify="right")
    rois = extract_rois(sites, p_fish, 0.5, 5, water, seed=0)
    for battery in (2000.0, 150.0, 60.0):
        b = budget_wh(battery, 0.2)
        plan, tp = _timed(lambda: plan_fine_survey(lake.dock_en, lake.dock_en, rois, water,
                                                   model, b))
        t2.add_row(f"{battery:.0f}", f"{b:.0f}", str(plan.visited), str(plan.dropped),
                   f"{plan.energy_wh:.1f}", f"{plan.length_m:.0f}", f"{tp:.2f}")
    console.print(t2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--gls-s", type=float, default=3.0)
    args = ap.parse_args()
    console = Console()
    summary = bench_tsp(args.seeds, args.gls_s, console)
    report_targets(summary, console)
    bench_stage1(console)


if __name__ == "__main__":
    main()
