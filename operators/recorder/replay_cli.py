"""``oboat replay``: re-run the planner and habitat model on a recorded mission.

The recorded sensor streams are played back (``operators.recorder.replay_op``)
into a planner and a habitat model launched on this host; their outputs go to
a new store, ``OUT/replay.db``::

    oboat replay out/mission.db --out out/replay [--speedup 30] [--planner-with JSON]
"""

from __future__ import annotations

import json
import os
import sqlite3
import sys
import tempfile
from pathlib import Path


def add_replay_command(sub) -> None:
    """Register ``oboat replay`` on the CLI's subparsers (entry point ``oboat.commands``)."""
    p = sub.add_parser("replay", help="re-run planner and habitat model on a recorded mission")
    p.add_argument("store", help="the recorded mission store (SQLite)")
    p.add_argument("--speedup", type=float, default=30.0, help="mission s per wall s")
    p.add_argument("--out", default="out/replay", help="directory of the new store (replay.db)")
    p.add_argument("--area", default="", help="the mission's survey area: a simulator lake name "
                                              "or a .geojson path")
    p.add_argument("--planner-with", default="{}",
                   help="planner parameters as JSON (the recorded mission's, e.g. its energy model)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit, s")
    p.set_defaults(fn=cmd_replay)


def cmd_replay(args) -> int:
    """Re-run the planner and habitat model on a recorded mission's sensor streams."""
    from oboat import dataflow as df, launcher
    from oboat.cli import sqlite_files
    from oboat.mission_watch import MissionWatch
    from oboat.worker import setup_logging

    from .store import MissionStore

    setup_logging()
    src = Path(args.store).resolve()
    try:
        st = MissionStore(src, readonly=True)
        try:
            info = st.mission() or {}
            span = st.time_range()
            simulated = st.count("TruePose") > 0
        finally:
            st.close()
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except sqlite3.DatabaseError as exc:
        print(f"error: {src}: not a mission store ({exc})", file=sys.stderr)
        return 1
    if span is None:
        print(f"error: {src} holds no messages", file=sys.stderr)
        return 1
    boat = info.get("boat") or "b1"
    if boat in ("*", "fleet"):
        print(f"error: {src} is a fleet-wide store; replay needs one boat's", file=sys.stderr)
        return 1
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    db = out / "replay.db"
    for old in sqlite_files(db):
        if old.exists():  # a second replay must not mix with the first one's rows
            print(f"replacing {old}")
            old.unlink()
    try:
        planner = json.loads(args.planner_with)
    except json.JSONDecodeError as exc:
        print(f"error: --planner-with is not JSON: {exc}", file=sys.stderr)
        return 1
    if not isinstance(planner, dict):
        print("error: --planner-with must be a JSON object", file=sys.stderr)
        return 1
    if not args.area:
        # The store does not say which water it was: the planner is never given one unasked.
        kind = "a simulated mission" if simulated else "not a simulated mission"
        print(f"error: {src} is {kind}: give its survey area with --area (a simulator lake "
              "name or a .geojson path)" + ("" if simulated else ", or use oboat analyze"),
              file=sys.stderr)
        return 1
    replay_with = {"store": str(src), "speedup": args.speedup, "boat": boat,
                   "wait_for_status": True, "lead_wall_s": 3.0}
    ops = {
        "replay": {"run": "operators.recorder.replay_op", "on": "shore", "with": replay_with},
        "planner": {"run": "operators.planner.planner_op", "on": "shore", "with": planner},
        "habitat": {"run": "operators.habitat.habitat_op", "on": "shore"},
        "store": {"run": "operators.recorder.recorder_op", "on": "shore",
                  "with": {"path": str(db), "mission": f"{info.get('name') or src.stem}-replay"}},
    }
    timeout = args.timeout if args.timeout is not None else \
        (span[1] - span[0]) / args.speedup * 1.5 + 300.0
    flow_doc = {
        "mission": {"name": f"{info.get('name') or src.stem}-replay", "seed": int(info.get("seed") or 0),
                    # A file is resolved here: the operators may run in another folder.
                    "area": str(Path(args.area).resolve()) if Path(args.area).is_file() else args.area,
                    "clock": "sim", "end_when_done": True, "timeout_s": timeout},
        # The shore host plays the boat, so the mission watch knows whose mission ends.
        "hosts": {"shore": {"boat": boat, "listen": ["tcp/127.0.0.1:0"]}},
        "operators": ops,
    }
    with tempfile.TemporaryDirectory(prefix="oboat-replay-") as tmp:
        path = os.path.join(tmp, "replay.yaml")
        Path(path).write_text(json.dumps(flow_doc, indent=1))  # JSON is YAML
        try:
            flow = df.load(path)
        except df.DataflowError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(f"replaying {src} (mission {info.get('name')!r}, seed {info.get('seed')}, boat {boat}, "
              f"t {span[0]:.0f}..{span[1]:.0f} s) at {args.speedup:g}x")
        watch = MissionWatch(flow)

        def until(la):
            done = watch.done(la)
            watch.progress(la)
            return done

        try:
            code = launcher.run(flow, until=until, timeout_s=timeout)
        finally:
            watch.close()
    watch.print_summary()
    if not db.exists():
        print(f"error: no store written at {db}", file=sys.stderr)
        return code or 1
    st = MissionStore(db, readonly=True)
    try:
        latest = {m.name: m for m in st.messages("Metrics")}
        print(f"new store: {db} ({st.count()} messages)")
    finally:
        st.close()
    if not latest:
        print("habitat metrics: none recorded")
    for name, m in sorted(latest.items()):
        print(f"habitat metrics {name}: " + ", ".join(
            f"{k} {v:.3f}" for k, v in sorted(m.values.items()) if isinstance(v, float)))
    return code
