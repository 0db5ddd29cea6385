"""Lockstep against process mode, side by side in one run, on the default mission.

Runs ``oboat run`` on copies of ``dataflow.yaml`` (stores, recording and report
in a temporary directory): in lockstep with everything on, in lockstep with
``--no-viz``, and in process mode (the dataflow's ``clock: sim`` at its
speedup) unless ``--skip-process``. For each it prints wall and mission time,
the real-time factor (of the whole command: start-up, run and report; and,
for lockstep, of the run alone as its summary line says), the CPU time per
mission second (this process's children: the launcher and every worker),
the boat's waits (stage 1's last waypoint to stage 2's route; docked to the
final model), the failsafes and thruster failures the pilot declared, and
the ROIs visited, and in process mode how often (and how much wall time) the
world waited for a late heading, fix, ESC reading or thruster command; then where a lockstep run's wall time went, per operator
(its summary line). ``--against DIR`` also runs each lockstep mode from
another checkout (e.g. a worktree of main), alternately with this one, so
that a change is judged by ratios measured side by side. Then the jobs
that lockstep charged (kind, samples, wall time at 1x in this single
process, charged time), with the least-squares cost model ``job_s +
per_sample_s * samples`` that they give: what ``mission.compute.costs``
defaults to (docs/simulator.md). ``--one-process-too`` also runs both
lockstep modes with ``--one-process`` (the stores and the viewer in the run's
own process instead of the sink process), alternately with the others.

Usage: python3 bench/lockstep.py [--skip-process | --only-process] [--rounds 1] [--against DIR] [--keep NEW_DIR]
                                 [--one-process-too]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec
import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from oboat.messages import Event, Metrics  # noqa: E402

TARGET_RTF = {"lockstep": 200.0, "lockstep --no-viz": 400.0}
FAULT_EVENTS = ("failsafe", "thruster_failure", "low_battery")
RUN_LINE = re.compile(r"lockstep\s+\| \w[\w ]* at t = ([\d.]+) s after ([\d.]+) s of wall time")
BY_OP_LINE = re.compile(r"lockstep\s+\| (wall ms per mission s by operator: [^\n]*)")
SINK_LINE = re.compile(r"lockstep\s+\| (sink process \(its own core\): [^\n]*)")
WAIT_LINE = re.compile(r"world: waited (\d+) times, ([\d.]+) s of wall time, for late streams "
                       r"\(([^)]*)\)(; let go of silent ones: [^\n]*)?")
JOB_LINE = re.compile(r"job (\S+) by (\S+) at t = ([\d.]+) s: (\d+) samples, ([\d.]+) s of wall "
                      r"time, charged ([\d.]+) s")
console = Console(width=160)


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_mode(mode: str, tmp: Path, root: Path = ROOT, label: str = "") -> dict:
    d = tmp / (mode.replace(" ", "").replace("-", "") + label)
    d.mkdir(parents=True)
    path = d / "dataflow.yaml"
    path.write_text((root / "dataflow.yaml").read_text().replace("out/", f"{d}/"))
    argv = [sys.executable, "-m", "oboat.cli", "run", str(path)]
    if mode.startswith("lockstep"):
        argv.append("--lockstep")
    if "no-viz" in mode:
        argv.append("--no-viz")
    if "one-process" in mode:
        argv.append("--one-process")
    cpu0, wall0 = _children_cpu_s(), time.monotonic()
    proc = subprocess.run(argv, cwd=root, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(root)})
    wall = time.monotonic() - wall0
    cpu = _children_cpu_s() - cpu0
    (d / "run.log").write_text(proc.stdout + proc.stderr)
    res = {"mode": mode + (f" [{label}]" if label else ""), "wall_s": wall, "cpu_s": cpu, "code": proc.returncode,
           "jobs": [m.groups() for m in JOB_LINE.finditer(proc.stdout)]}
    run = RUN_LINE.search(proc.stdout)  # lockstep: the run alone (no start-up, no report)
    res["run_wall_s"] = float(run.group(2)) if run else float("nan")
    by_op = BY_OP_LINE.search(proc.stdout)
    res["by_op"] = by_op.group(1) if by_op else ""
    sink = SINK_LINE.search(proc.stdout)
    res["by_op"] += f"; {sink.group(1)}" if sink else ""
    waits = WAIT_LINE.search(proc.stdout + proc.stderr)  # process mode: the world waited for late streams
    res["world_waits"] = f"{waits.group(1)} ({waits.group(2)} s)" if waits else (
        "0" if mode.startswith("process") else "")
    res["waits_by_stream"] = (waits.group(3) + (waits.group(4) or "")) if waits else ""
    res.update(_from_store(d / "demo-lake-boat.db"))
    m = re.search(r"visited ROIs (\[[^\]]*\])", proc.stdout)
    res["visited"] = m.group(1) if m else "?"
    if proc.returncode != 0:
        console.print(proc.stdout[-2000:], proc.stderr[-2000:])
    return res


def _from_store(db: Path) -> dict:
    """Mission length, the two waits and the faults, from the boat's store.

    The waits are between what the pilot did (its events carry its own time):
    stage 1's route done to its accepting the stage-2 route, and docking to the
    final model's metrics *arriving* (the mission time of the row stored just
    before them: a message's own ``t`` may be when its work began).
    """
    with sqlite3.connect(db) as c:
        def rows(typ):
            return c.execute("SELECT id, payload FROM messages WHERE type = ? ORDER BY id",
                             (typ,)).fetchall()

        events = [msgspec.msgpack.decode(p, type=Event) for _, p in rows("Event")]
        finals = [i for i, p in rows("Metrics")
                  if msgspec.msgpack.decode(p, type=Metrics).name == "final"]
        final_t = (c.execute("SELECT max(t) FROM messages WHERE id < ?", (finals[0],)).fetchone()[0]
                   if finals else None)
        t_end = c.execute("SELECT max(t) FROM messages").fetchone()[0] or 0.0
    done1 = next((e.t for e in events if e.kind == "route_done" and e.text.startswith("route 1 ")),
                 None)
    stage2 = next((e.t for e in events if e.kind == "route_accepted" and "(stage 2)" in e.text),
                  None)
    docked = next((e.t for e in events if e.kind == "docked"
                   or (e.kind == "mode" and "-> docked" in e.text)), None)
    faults = [e for e in events if e.kind in FAULT_EVENTS]
    return {"mission_s": t_end,
            "wait_stage2_s": (stage2 - done1) if None not in (done1, stage2) else float("nan"),
            "wait_final_s": (final_t - docked) if None not in (docked, final_t) else float("nan"),
            "faults": len(faults), "fault_kinds": sorted({e.kind for e in faults}),
            "fault_events": [f"t={e.t:.1f} s {e.kind}: {e.text}" for e in faults]}


def fit_costs(jobs: list[tuple]) -> dict[str, tuple[float, float]]:
    """Least squares ``wall = job_s + per_sample_s * samples`` per kind (clipped at 0)."""
    out = {}
    for kind in sorted({j[0] for j in jobs}):
        n = np.array([float(j[3]) for j in jobs if j[0] == kind])
        w = np.array([float(j[4]) for j in jobs if j[0] == kind])
        if len(set(n.tolist())) >= 2:
            slope, icpt = np.polyfit(n, w, 1)
            out[kind] = (max(0.0, float(icpt)), max(0.0, float(slope)))
        else:
            out[kind] = (float(w.mean()), 0.0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-process", action="store_true")
    ap.add_argument("--only-process", action="store_true")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--against", type=Path, default=None,
                    help="another checkout whose lockstep modes run alternately with this one's")
    ap.add_argument("--one-process-too", action="store_true",
                    help="also each lockstep mode with --one-process (no sink process)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep each run's files and output (run.log) under this directory")
    args = ap.parse_args()
    if args.keep is not None and args.keep.exists() and any(args.keep.iterdir()):
        ap.error(f"--keep: {args.keep} is not empty; give a new or empty directory")
    lock = ["lockstep", "lockstep --no-viz"]
    if args.one_process_too:
        lock = ["lockstep", "lockstep --one-process", "lockstep --no-viz",
                "lockstep --no-viz --one-process"]
    modes = ([] if args.only_process else lock) + (
        [] if args.skip_process else ["process (sim)"])
    results = []
    with tempfile.TemporaryDirectory(prefix="oboat-bench-lockstep-") as tmp:
        if args.keep is not None:
            tmp = args.keep.resolve()
        for r in range(args.rounds):
            for mode in modes:
                console.print(f"round {r + 1}: {mode} ...")
                results.append(run_mode(mode, Path(tmp) / f"r{r}",
                                        label="this" if args.against else ""))
                if args.against and mode.startswith("lockstep"):
                    console.print(f"round {r + 1}: {mode} from {args.against} ...")
                    results.append(run_mode(mode, Path(tmp) / f"r{r}", args.against.resolve(),
                                            args.against.name))
    t = Table(title="default mission: lockstep vs process mode (same machine, one run)")
    t.add_column("mode", no_wrap=True)  # whole, or the modes cannot be told apart
    for col in ("exit", "mission s", "wall s", "RTF", "target", "run only: wall s, RTF",
                "CPU s / mission s",
                "wait stage 1 -> 2, s", "wait docked -> final, s", "failsafes", "ROIs visited",
                "world waits (wall s)"):
        t.add_column(col)
    for r in results:
        rtf = r["mission_s"] / r["wall_s"]
        tgt = TARGET_RTF.get(r["mode"].split(" [")[0].replace(" --one-process", ""))
        met = "" if tgt is None else (f">= {tgt:.0f}x " + ("[green]MET[/green]" if rtf >= tgt
                                                            else "[red]NOT MET[/red]"))
        # escape: rich took the "[this]" / "[main]" tags for markup and dropped them.
        t.add_row(escape(r["mode"]), str(r["code"]), f"{r['mission_s']:.0f}", f"{r['wall_s']:.1f}",
                  f"{rtf:.1f}x", met,
                  "" if r["run_wall_s"] != r["run_wall_s"] else
                  f"{r['run_wall_s']:.1f}, {r['mission_s'] / r['run_wall_s']:.1f}x",
                  f"{r['cpu_s'] / max(r['mission_s'], 1e-9):.4f}",
                  f"{r['wait_stage2_s']:.1f}", f"{r['wait_final_s']:.1f}",
                  f"{r['faults']} {r['fault_kinds'] or ''}", r["visited"], r["world_waits"])
    console.print(t)
    base = next((r for r in results if r["mode"].startswith("process")), None)
    for r in results:
        if base is not None and not r["mode"].startswith("process"):
            console.print(f"{escape(r['mode'])}: {base['wall_s'] / r['wall_s']:.2f}x less wall time and "
                          f"{(base['cpu_s'] / base['mission_s']) / (r['cpu_s'] / r['mission_s']):.2f}x "
                          "less CPU per mission second than process mode")
    for r in results:
        if r["waits_by_stream"]:
            console.print(f"{escape(r['mode'])}: the world waited for {r['waits_by_stream']}")
        for ev in r.get("fault_events", []):
            console.print(f"{escape(r['mode'])}: {escape(ev)}")
    for r in results:
        if r["by_op"]:
            console.print(f"{escape(r['mode'])}: {r['by_op']}")
    other = f" [{args.against.name}]" if args.against else None
    jobs = [j for r in results if r["mode"].startswith("lockstep")
            and not (other and r["mode"].endswith(other)) for j in r["jobs"]]
    jt = Table(title="jobs charged in lockstep (wall time measured at 1x in the lockstep process)")
    for col in ("kind", "operator", "t s", "samples", "wall s", "charged s"):
        jt.add_column(col)
    for j in jobs:
        jt.add_row(j[0], j[1], j[2], j[3], j[4], j[5])
    console.print(jt)
    for kind, (job_s, per_s) in fit_costs(jobs).items():
        console.print(f"cost model from these jobs: {kind}: job_s {job_s:.3f}, "
                      f"per_sample_s {per_s:.6f}")
    return 0 if all(r["code"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
