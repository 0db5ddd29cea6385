"""``oboat sweep``: a grid of lockstep missions, and what they say together.

One claim, one mission is noise: a sweep runs the default dataflow (or
another one) over seeds x lakes x planners x any dataflow parameter, each
mission in lockstep (repeatable), up to one per core at a time, and writes

* ``sweep.csv`` — one row per mission: its grid point, mission and wall time,
  fish-positive samples per km, the map's error against the simulator's truth
  (at its samples, over the lake, inside the true hotspots), energy used,
  ROIs found / visited / dropped (:mod:`operators.sim.evaluate`);
* ``sweep.html`` — the paired coarse-to-fine / lawnmower ratios (same lake,
  seed and parameters) with their mean and 95 % bootstrap interval, per lake
  and overall, plots, and every run.

A grid point that cannot run (an unknown lake or planner, a parameter that
names no operator) is refused with one line before any mission starts. The
viewer, the boat's store and the report are left out of sweep missions: they
do not change what the boat does, and the shore store keeps only what is
judged (:data:`~operators.sim.evaluate.EVALUATED_KEYS`).

Usage::

    oboat sweep --seeds 0-19 --lakes demo small big --planners c2f lawnmower \
        --param operators.planner.with.threshold=0.6,0.7 --out out/sweep
"""

from __future__ import annotations

import argparse
import base64
import csv
import html
import io
import itertools
import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Optional

import numpy as np
import yaml

#: Planner settings of each planner name (the lawnmower is dataflows/baseline.yaml's).
PLANNERS = {"c2f": {}, "lawnmower": {"mode": "lawnmower", "lawnmower_spacing_m": 10.0}}
#: Operators a sweep leaves out (they do not change the mission).
LEFT_OUT = ("operators.viz",)
BOOTSTRAP_DRAWS = 10000
FIGURES = ("mission_s", "wall_s", "rtf", "distance_km", "energy_wh", "n_samples",
           "n_fish_positive", "fish_per_km", "rmse_samples", "rmse_lake", "rmse_hotspots",
           "rois_found", "rois_visited", "rois_dropped", "exit_code")
#: Paired figures: (column, what the ratio c2f / lawnmower says).
PAIRED = (("fish_per_km", "fish-positive samples per km"), ("rmse_lake", "map RMSE over the lake"),
          ("rmse_hotspots", "map RMSE in the true hotspots"), ("energy_wh", "energy used"))


def _result_keys() -> frozenset:
    from .evaluate import MissionResult

    return frozenset(MissionResult.__struct_fields__) | set(FIGURES) | {"error"}


class SweepError(ValueError):
    """A sweep that cannot run (the message is the one line the user sees)."""


# ------------------------------------------------------------------- the grid
def parse_seeds(text: str) -> list[int]:
    """``0-19``, ``3,5,8`` or a mix (``0-4,10``)."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part[1:]:
                a, b = part.split("-", 1) if not part.startswith("-") else part[1:].split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                out += list(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise SweepError(f"--seeds: {part!r} is not a seed or a range like 0-19") from None
    if not out:
        raise SweepError("--seeds: no seed given")
    return sorted(set(out))


def check_lake(lake: str) -> None:
    from operators.domain.area import LAKE_NAMES, load_area

    if lake in LAKE_NAMES:
        return
    try:
        load_area(lake)
    except ValueError as exc:
        raise SweepError(f"--lakes: {exc}") from None


def parse_param(text: str) -> tuple[str, list[Any]]:
    """``operators.planner.with.threshold=0.6,0.7`` -> (path, [0.6, 0.7])."""
    key, sep, values = text.partition("=")
    if not sep or not key or not values:
        raise SweepError(f"--param {text!r}: expected DOTTED.KEY=V1,V2,...")
    return key, [yaml.safe_load(v) for v in values.split(",")]


def _set(raw: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = raw
    for i, p in enumerate(parts[:-1]):
        if p not in node or not isinstance(node[p], dict):
            if i < 2:  # operators.<id> or mission must exist; deeper mappings may be new
                raise SweepError(f"--param {dotted}: the dataflow has no {'.'.join(parts[:i + 1])}")
            node[p] = {}
        node = node[p]
    node[parts[-1]] = value


def grid(seeds: list[int], lakes: list[str], planners: list[str],
         params: list[tuple[str, list[Any]]]) -> list[dict]:
    """Every grid point, as a dict of its coordinates."""
    for p in planners:
        if p not in PLANNERS:
            raise SweepError(f"--planners: no planner {p!r} ({', '.join(PLANNERS)})")
    for lake in lakes:
        check_lake(lake)
    keys = [k for k, _ in params]
    points = []
    for lake, seed, planner, *vals in itertools.product(lakes, seeds, planners,
                                                        *[v for _, v in params]):
        points.append({"lake": lake, "seed": seed, "planner": planner, **dict(zip(keys, vals))})
    return points


def mission_flow(base: dict, point: dict, run_dir: Path) -> dict:
    """The dataflow mapping of one grid point, its store in ``run_dir``."""
    from oboat import dataflow as df
    from operators.domain.area import LAKE_NAMES

    from .evaluate import EVALUATED_KEYS, EVALUATED_TYPES

    raw = yaml.safe_load(yaml.safe_dump(base))  # a deep copy
    raw["mission"].update(seed=point["seed"], clock="lockstep", report=None,
                          name=f"sweep-{point['planner']}-{point['seed']}")
    ops = raw["operators"]
    for name in [n for n, op in ops.items() if op["run"].startswith(LEFT_OUT)]:
        del ops[name]
    stores = [n for n, op in ops.items() if op["run"] == "operators.recorder.recorder_op"]
    shore = next((n for n in stores if "shore" in n), stores[0] if stores else None)
    if shore is None:
        raise SweepError("the dataflow has no recorder: a sweep judges the shore store")
    for n in stores:
        if n != shore:
            del ops[n]
    # The store keeps what the evaluation reads, nothing more: the control loop's
    # traffic was ~75 % of its rows (docs/simulator.md, "oboat sweep").
    ops[shore].setdefault("with", {})["path"] = str(run_dir / "mission.db")
    ops[shore]["with"]["include"] = list(EVALUATED_KEYS)
    ops[shore]["with"]["types"] = list(EVALUATED_TYPES)
    lake = point["lake"]
    # The grid's lake is the mission's area, declared once for every operator.
    raw["mission"]["area"] = lake if lake in LAKE_NAMES else str(Path(lake).resolve())
    for op in ops.values():
        if op["run"] == "operators.planner.planner_op":
            op.setdefault("with", {}).update(PLANNERS[point["planner"]])
    for key, value in point.items():
        if key not in ("lake", "seed", "planner"):
            _set(raw, key, value)
    try:
        df.parse(yaml.safe_dump(raw), "sweep grid point", check_modules=False)
    except df.DataflowError as exc:
        raise SweepError(f"grid point {point}: {exc}") from None
    return raw


# ---------------------------------------------------------------- one mission
def mission_world(flow):
    """The simulated world (its truth) of a loaded dataflow's mission."""
    import msgspec

    from operators.domain.area import load_area

    from .world import World, WorldParams

    world_op = next(op for op in flow.operators.values() if op.run == "operators.sim.world_op")
    return World(load_area(flow.mission.area, flow.mission.seed),
                 msgspec.convert(world_op.with_.get("world") or {}, WorldParams),
                 seed=flow.mission.seed)


def run_point(base: dict, point: dict, run_dir: str, max_mission_s: float) -> dict:
    """Run one grid point in lockstep and judge it (in a worker process)."""
    from oboat import dataflow as df
    from oboat.lockstep import run_flow

    from .evaluate import evaluate_mission

    logging.basicConfig(level=logging.ERROR)
    rd = Path(run_dir)
    rd.mkdir(parents=True, exist_ok=True)
    raw = mission_flow(base, point, rd)
    path = rd / "dataflow.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    flow = df.load(path)
    lines: list[str] = []
    t0 = time.monotonic()
    # One process per mission: the sweep already runs a mission on every core.
    code, run, _ = run_flow(flow, max_mission_s=max_mission_s, sink_process=False,
                            out=lines.append)
    wall = time.monotonic() - t0
    (rd / "run.log").write_text("\n".join(lines) + "\n")
    res = evaluate_mission(rd / "mission.db", mission_world(flow))
    row = dict(point)
    row.update({f: getattr(res, f) for f in res.__struct_fields__ if f != "model_note"})
    row.update(fish_per_km=res.fish_per_km, wall_s=wall, exit_code=code,
               rtf=res.mission_s / wall if wall > 0 else float("nan"))
    return row


# ------------------------------------------------------------------ summary
def bootstrap_mean(values: np.ndarray, seed: int = 0, draws: int = BOOTSTRAP_DRAWS
                   ) -> tuple[float, float, float]:
    """Mean and its 95 % percentile bootstrap interval (NaN when empty)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(draws, len(v)))].mean(axis=1)
    return float(v.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


_RESULT_KEYS = _result_keys()


def paired_ratios(rows: list[dict], column: str) -> dict[str, np.ndarray]:
    """c2f / lawnmower of ``column`` per pair (same lake, seed and parameters), by lake."""
    def point_key(r):  # the grid point but its planner
        return tuple(sorted((k, str(v)) for k, v in r.items()
                            if k not in _RESULT_KEYS and k != "planner"))

    by = {}
    for r in rows:
        by.setdefault(point_key(r), {})[r["planner"]] = r
    out: dict[str, list[float]] = {}
    for pair in by.values():
        a, b = pair.get("c2f"), pair.get("lawnmower")
        if a is None or b is None:
            continue
        ratio = a[column] / b[column] if b[column] else float("nan")
        out.setdefault(a["lake"], []).append(ratio)
        out.setdefault("all", []).append(ratio)
    return {k: np.array(v, float) for k, v in out.items()}


def summarise(rows: list[dict]) -> list[dict]:
    """One line per (figure, lake): n pairs, mean ratio and its interval."""
    out = []
    for col, what in PAIRED:
        for lake, ratios in sorted(paired_ratios(rows, col).items(), key=lambda kv: kv[0] == "all"):
            mean, lo, hi = bootstrap_mean(ratios)
            out.append({"figure": what, "lake": lake, "pairs": int(np.isfinite(ratios).sum()),
                        "mean": mean, "lo": lo, "hi": hi})
    return out


def write_csv(rows: list[dict], path: Path) -> None:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode()


def write_html(rows: list[dict], summary: list[dict], path: Path, wall_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = []
    for col, what in PAIRED[:3]:
        ratios = paired_ratios(rows, col)
        lakes = [k for k in ratios if k != "all"]
        if not lakes:
            continue
        fig, ax = plt.subplots(figsize=(5, 3))
        ax.boxplot([ratios[k][np.isfinite(ratios[k])] for k in lakes])
        ax.set_xticks(range(1, len(lakes) + 1), lakes)
        ax.axhline(1.0, color="grey", lw=0.8)
        ax.set_title(f"c2f / lawnmower: {what}")
        figs.append(_png(fig))
        plt.close(fig)
    esc = html.escape

    def table(items, cols, fmt=lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)):
        head = "".join(f"<th>{esc(c)}</th>" for c in cols)
        body = "".join("<tr>" + "".join(f"<td>{esc(fmt(r.get(c, '')))}</td>" for c in cols)
                       + "</tr>" for r in items)
        return f"<table><tr>{head}</tr>{body}</table>"

    run_cols = list(dict.fromkeys(k for r in rows for k in r))
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>oboat sweep</title>
<style>body{{font-family:sans-serif}} td,th{{border:1px solid #ccc;padding:2px 6px}}
table{{border-collapse:collapse;margin-bottom:1em}}</style></head><body>
<h1>oboat sweep: {len(rows)} lockstep missions in {wall_s:.0f} s</h1>
<h2>Paired ratios, coarse-to-fine / lawnmower (mean, 95 % bootstrap interval)</h2>
{table(summary, ["figure", "lake", "pairs", "mean", "lo", "hi"])}
{''.join(f'<img src="data:image/png;base64,{p}">' for p in figs)}
<h2>Every mission</h2>
{table(rows, run_cols)}
</body></html>"""
    path.write_text(doc)


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="oboat sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataflow", default="dataflow.yaml", help="the mission to vary")
    ap.add_argument("--seeds", default="0-19", help="seeds: 0-19, 3,5,8 ...")
    ap.add_argument("--lakes", nargs="+", default=["demo", "small", "big"],
                    help="simulator lake names or GeoJSON lake files")
    ap.add_argument("--planners", nargs="+", default=list(PLANNERS), help=", ".join(PLANNERS))
    ap.add_argument("--param", action="append", default=[],
                    help="a grid axis DOTTED.KEY=V1,V2 (e.g. operators.planner.with.k=6,8)")
    ap.add_argument("--max-mission-s", type=float, default=30000.0,
                    help="end a mission that has not ended by then (exit_code 3 in sweep.csv)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="missions at once")
    ap.add_argument("--out", default="out/sweep", help="folder for sweep.csv, sweep.html, runs/")
    return ap


def add_sweep_command(sub) -> None:
    """Register ``oboat sweep`` on the CLI's subparsers (entry point ``oboat.commands``)."""
    from oboat.cli import add_passthrough

    add_passthrough(sub, "sweep", main, "a grid of lockstep missions: seeds x lakes x planners "
                                        "x parameters, sweep.csv and sweep.html")


def main(argv: Optional[list[str]] = None) -> int:
    import sys

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from oboat import dataflow as df
    from oboat.lockstep import LockstepError, check_runnable

    args = build_parser().parse_args(argv)
    try:
        flow = df.load(args.dataflow)
        base = df.read_yaml(Path(args.dataflow).read_text(), args.dataflow)
        check_runnable(flow)
        points = grid(parse_seeds(args.seeds), args.lakes, args.planners,
                      [parse_param(p) for p in args.param])
        out = Path(args.out)
        for point in points[:1] + points[-1:]:  # a bad parameter fails here, not in a worker
            mission_flow(base, point, out)
        if args.jobs < 1:
            raise SweepError(f"--jobs must be >= 1, got {args.jobs}")
    except (SweepError, df.DataflowError, LockstepError) as exc:
        print(f"oboat sweep: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    t0 = time.monotonic()
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn()) as bar, \
            ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
        task = bar.add_task("lockstep missions", total=len(points))
        futs = {pool.submit(run_point, base, p, str(out / "runs" / f"{i:04d}"),
                            args.max_mission_s): p
                for i, p in enumerate(points)}
        for fut in as_completed(futs):
            try:
                rows.append(fut.result())
            except Exception as exc:  # one mission's failure is a row, not the end of the sweep
                rows.append({**futs[fut], "exit_code": -1, "error": str(exc)})
            bar.advance(task)
    wall = time.monotonic() - t0
    rows.sort(key=lambda r: (r["lake"], r["seed"], r["planner"], str(r)))
    summary = summarise(rows)
    write_csv(rows, out / "sweep.csv")
    write_html(rows, summary, out / "sweep.html", wall)
    print(f"{len(rows)} missions in {wall:.0f} s ({args.jobs} at once): "
          f"{out / 'sweep.csv'}, {out / 'sweep.html'}")
    for s in summary:
        print(f"  {s['figure']:32s} {s['lake']:>12s}: c2f/lawnmower {s['mean']:.3f} "
              f"[{s['lo']:.3f}, {s['hi']:.3f}] over {s['pairs']} pairs")
    failed = [r for r in rows if r.get("exit_code") != 0]
    if failed:
        print(f"  {len(failed)} missions did not end done (exit_code in sweep.csv)")
    return 1 if failed else 0
