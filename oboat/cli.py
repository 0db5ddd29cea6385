"""The ``oboat`` command line."""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Optional

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: Exit code of a bad argument (a key expression, an endpoint, an id), as argparse's.
EXIT_USAGE = 2
#: Wall seconds a command waits for a router before it gives up.
CONNECT_TIMEOUT_S = 3.0


class CliError(Exception):
    """What a command prints as its one ``error:`` line, and its exit code."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def _zenoh_reason(exc: Exception) -> str:
    # Zenoh's messages end with the Rust source position, of no use to a user.
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()


def _flow(path: str):
    from . import dataflow as df

    try:
        return df.load(path)
    except df.DataflowError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None


def cmd_check(args) -> int:
    from . import dataflow as df

    flow = _flow(args.dataflow)
    print(f"{args.dataflow}: ok — mission {flow.mission.name!r}, seed {flow.mission.seed}, clock {flow.clock}")
    for name, host in flow.hosts.items():
        role = f"boat {host.boat}" if host.boat else "shore"
        net = []
        if host.listen:
            net.append("router on " + ", ".join(host.listen))
        if host.connect:
            net.append("connects to " + ", ".join(host.connect))
        print(f"  host {name} ({role}): {'; '.join(net)}")
        for op, h in df.placement(flow, [name]):
            spec = flow.operators[op]
            where = spec.hosts
            role_txt = "" if len(where) == 1 else (
                " [active]" if where[0] == name else f" [standby for {where[0]}]")
            print(f"    {op:<12} {spec.run} (boat {flow.boat_of(op)}){role_txt}")
    return 0


def _sqlite_files(path: Path) -> list[Path]:
    """A database file and the ``-wal`` and ``-shm`` files SQLite keeps beside it."""
    return [Path(f"{path}{side}") for side in ("", "-wal", "-shm")]


def set_aside_mission_files(flow, hosts: Optional[list[str]] = None) -> list[tuple[Path, Path]]:
    """Rename the files an earlier mission left where this one's operators write.

    For each operator placed on ``hosts`` (all when None), each of its
    ``mission_files`` that exists becomes ``<stem>.<its mtime, UTC>`` plus
    the suffix, together with SQLite's ``-wal`` and ``-shm`` beside it.
    Returns (old, new) for each file moved.
    """
    from . import dataflow as df

    moved: list[tuple[Path, Path]] = []
    seen: set[Path] = set()
    for name, _host in df.placement(flow, hosts):
        cls = df.operator_class(flow, name)
        for f in cls.mission_files(cls.decode_params(flow.operators[name].with_)):
            path = Path(f)
            if path.resolve() in seen or not path.exists():
                continue
            seen.add(path.resolve())
            stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(path.stat().st_mtime))
            new = path.with_name(f"{path.stem}.{stamp}{path.suffix}")
            k = 2
            while new.exists():
                new = path.with_name(f"{path.stem}.{stamp}-{k}{path.suffix}")
                k += 1
            for old, to in zip(_sqlite_files(path), _sqlite_files(new)):
                if old.exists():
                    old.rename(to)
            moved.append((path, new))
    return moved


def cmd_run(args) -> int:
    from . import launcher
    from .worker import setup_logging

    setup_logging()
    flow = _flow(args.dataflow)
    lockstep = args.lockstep or flow.mission.clock == "lockstep"
    if not lockstep and (args.charge or args.no_viz):
        print("oboat run: --free-compute, --measured-compute and --no-viz need --lockstep",
              file=sys.stderr)
        return 2
    if lockstep and args.host:
        print("oboat run: --lockstep runs the whole dataflow in this process; drop --host",
              file=sys.stderr)
        return 2
    if lockstep:
        from .lockstep import LockstepError, check_runnable

        skip = tuple(n for n, op in flow.operators.items()
                     if args.no_viz and op.run.startswith("operators.viz"))
        try:
            check_runnable(flow, skip)
        except LockstepError as exc:
            print(f"oboat run: {exc}", file=sys.stderr)
            return 2
    if not args.append:
        # One file per mission: a second run must not add its rows to the first one's.
        for old, new in set_aside_mission_files(flow, args.host):
            print(f"an earlier mission's {old} is now {new}")
    if lockstep:
        from .lockstep import run_flow

        # The same wall-time limit as in process mode: lockstep runs at least as fast.
        timeout_s = args.timeout if args.timeout is not None else launcher.mission_timeout_s(flow)
        code, _, watch = run_flow(flow, skip=skip, charge=args.charge, timeout_s=timeout_s,
                                  end_when_done=flow.mission.end_when_done and not args.no_end)
        watch.print_summary()
        _report(flow)
        return code
    until = None
    if flow.mission.end_when_done and not args.no_end:
        from .mission_watch import MissionWatch

        watch = MissionWatch(flow, args.host)

        def until(la):
            done = watch.done(la)
            watch.progress(la)
            return done
    else:
        watch = None
    timeout_s = args.timeout if args.timeout is not None else launcher.mission_timeout_s(flow)
    if flow.mission.timeout_s is None and args.timeout is None:
        print(f"mission {flow.mission.name}: stops after {timeout_s:.0f} s of wall time at most "
              "(timeout_s derived from the mission; docs/dataflow.md)")
    reasons: list[str] = []
    try:
        code = launcher.run(flow, args.host, until=until, timeout_s=timeout_s, reasons=reasons)
    finally:
        if watch is not None:
            watch.close()
    if watch is not None:
        watch.print_summary()
    for why in reasons:
        print(f"mission ended early: {why}")
    _report(flow)
    return code


def _report(flow) -> None:
    rep = flow.mission.report
    if rep is not None and Path(rep.store).exists():
        argv = [rep.store, "--out", rep.out]
        if flow.mission.area is not None:
            argv += ["--area", flow.mission.area]  # the store has the seed that shapes a sim lake
        from operators.viz.cli import report_main

        report_main(argv)


def _session(args):
    import zenoh

    from .dataflow import DataflowError, check_endpoint
    from .session import open_client

    endpoints = args.connect or [DEFAULT_CONNECT]
    for ep in endpoints:
        try:
            check_endpoint(ep, "--connect")
        except DataflowError as exc:
            raise CliError(EXIT_USAGE, str(exc)) from None
    try:
        return open_client(endpoints, timeout_s=CONNECT_TIMEOUT_S)
    except zenoh.ZError as exc:
        raise CliError(1, f"no router at {', '.join(endpoints)} within {CONNECT_TIMEOUT_S:g} s "
                          f"({_zenoh_reason(exc)}); start one with `oboat run` or name it "
                          "with --connect") from None


def _key_expr(key: str) -> str:
    """The user's key expression, or CliError (exit 2) saying what is wrong with it."""
    import zenoh

    from . import keys

    try:
        zenoh.KeyExpr(key)
    except zenoh.ZError as exc:
        raise CliError(EXIT_USAGE, f"bad key expression {key!r}: {_zenoh_reason(exc)}") from None
    try:
        return keys.check_selector(key)
    except ValueError as exc:
        raise CliError(EXIT_USAGE, str(exc)) from None


def _ids(**values) -> None:
    """Check ids given on the command line (operator, host, boat): CliError, exit 2."""
    from . import keys

    for what, value in values.items():
        if value is not None:
            try:
                keys.check_id(value, what)
            except ValueError as exc:
                raise CliError(EXIT_USAGE, str(exc)) from None


def cmd_echo(args) -> int:
    from . import codec

    key = _key_expr(args.key)
    s = _session(args)
    n = {"count": 0}
    done = threading.Event()

    def cb(sample):
        key = str(sample.key_expr)
        try:
            msg = codec.decode(sample.payload.to_bytes())
            text = json.dumps(_jsonable(msg))
        except Exception as exc:  # show, never crash, on a bad payload
            text = f"<undecodable {len(sample.payload.to_bytes())} bytes: {exc}>"
        print(f"{key} {text}", flush=True)
        n["count"] += 1
        if args.count and n["count"] >= args.count:
            done.set()

    sub = s.declare_subscriber(key, cb)
    try:
        done.wait(args.timeout) if args.timeout else done.wait()
    except KeyboardInterrupt:
        pass
    sub.undeclare()
    s.close()
    if args.timeout and n["count"] < max(args.count, 1):
        want = f"{args.count} messages" if args.count else "a message"
        raise CliError(1, f"{n['count']} messages on {key} in {args.timeout:g} s, wanted {want}")
    return 0


def _jsonable(msg):
    import msgspec

    return msgspec.to_builtins(msg, enc_hook=lambda b: b.hex() if isinstance(b, bytes) else str(b))


def cmd_hz(args) -> int:
    key = _key_expr(args.key)
    s = _session(args)
    stamps: dict[str, deque] = {}
    lock = threading.Lock()

    def cb(sample):
        with lock:
            stamps.setdefault(str(sample.key_expr), deque(maxlen=1000)).append(time.monotonic())

    sub = s.declare_subscriber(key, cb)
    t_end = time.monotonic() + args.duration if args.duration else None
    try:
        while t_end is None or time.monotonic() < t_end:
            time.sleep(args.window)
            now = time.monotonic()
            with lock:
                for key, d in sorted(stamps.items()):
                    recent = [t for t in d if now - t <= args.window]
                    rate = len(recent) / args.window
                    print(f"{key}: {rate:.1f} Hz (wall) over {args.window:.1f} s", flush=True)
    except KeyboardInterrupt:
        pass
    sub.undeclare()
    s.close()
    return 0


def cmd_ls(args) -> int:
    from . import keys

    s = _session(args)
    rows = []
    for reply in s.liveliness().get("oboat/*/op/*/*", timeout=args.timeout):
        if reply.ok is not None:
            rows.append(keys.parse_op_token(str(reply.ok.key_expr)))
    for boat, op, host in sorted(rows):
        role = ""
        for r in s.get(keys.op_service(boat, op, host, "stats"), timeout=args.timeout):
            if r.ok is not None:
                role = json.loads(r.ok.payload.to_string()).get("role", "")
        print(f"{boat:<8} {op:<14} {host:<10} {role}")
    if not rows:
        print("no live operators")
    s.close()
    return 0


def cmd_migrate(args) -> int:
    from . import codec, keys
    from .messages import MissionCommand

    _ids(**{"operator id": args.operator, "host name": args.to})
    if args.boat is not None:
        try:
            keys.check_boat(args.boat)
        except ValueError as exc:
            raise CliError(EXIT_USAGE, str(exc)) from None
    s = _session(args)
    boats = [args.boat] if args.boat else sorted({
        keys.parse_op_token(str(r.ok.key_expr))[0]
        for r in s.liveliness().get(f"oboat/*/op/{args.operator}/*", timeout=2.0) if r.ok is not None})
    if not boats:
        print(f"error: no live instance of {args.operator!r}", file=sys.stderr)
        s.close()
        return 1
    for boat in boats:
        cmd = MissionCommand(boat=boat, t=time.time(), action="migrate",
                             operator=args.operator, to_host=args.to, sender="cli")
        s.put(keys.cmd(boat, "mission"), codec.encode(cmd))
        print(f"asked {args.operator} of boat {boat} to move to {args.to}")
    time.sleep(0.2)  # let the put leave before the session closes
    s.close()
    return 0


def cmd_certs(args) -> int:
    from .security import make_certs

    hosts = args.hosts
    if not hosts and args.dataflow:
        hosts = list(_flow(args.dataflow).hosts)
    if not hosts:
        print("error: name hosts or give --dataflow", file=sys.stderr)
        return 1
    paths = make_certs(Path(args.out), hosts, ips=args.ip or ["127.0.0.1"])
    for name, p in paths.items():
        print(f"{name}: {p}")
    return 0


def cmd_export(args) -> int:
    from operators.recorder.cli import export_main

    return export_main(args.rest)


def cmd_sweep(args) -> int:
    from operators.sim.sweep import main as sweep_main

    return sweep_main(args.rest)


def cmd_report(args) -> int:
    from operators.viz.cli import report_main

    return report_main(args.rest)


def cmd_replay(args) -> int:
    """Re-run the planner and habitat model on a recorded mission's sensor streams."""
    import os
    import tempfile

    from . import dataflow as df, launcher
    from .mission_watch import MissionWatch
    from .worker import setup_logging
    from operators.recorder.store import MissionStore

    setup_logging()
    src = Path(args.store).resolve()
    import sqlite3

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
    for old in _sqlite_files(db):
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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="oboat", description="Oboat: survey boat dataflow")
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("run", help="run a dataflow (all hosts, or --host NAME)")
    p.add_argument("dataflow", nargs="?", default="dataflow.yaml")
    p.add_argument("--host", action="append", help="run only this host's part (repeatable)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit, s")
    p.add_argument("--no-end", action="store_true", help="keep running when the mission is done")
    p.add_argument("--append", action="store_true",
                   help="go on writing the mission files already there (a host restarted "
                        "mid-mission); by default an earlier mission's are renamed first")
    p.add_argument("--lockstep", action="store_true",
                   help="every operator in one process, mission time advanced by a scheduler: "
                        "repeatable and as fast as the CPU allows (also mission.clock: lockstep)")
    cost = p.add_mutually_exclusive_group()
    cost.add_argument("--free-compute", dest="charge", action="store_const", const="free",
                      help="lockstep: long jobs (fits, plans) cost no mission time")
    cost.add_argument("--measured-compute", dest="charge", action="store_const",
                      const="measured",
                      help="lockstep: long jobs cost the wall time they took (runs then differ)")
    p.add_argument("--no-viz", action="store_true",
                   help="lockstep: leave out the viewer (operators running operators.viz...)")
    p.set_defaults(fn=cmd_run)

    p = sub.add_parser("check", help="validate a dataflow and print what runs where")
    p.add_argument("dataflow", nargs="?", default="dataflow.yaml")
    p.set_defaults(fn=cmd_check)

    for name, fn, hlp in (("echo", cmd_echo, "print decoded messages on a key"),
                          ("hz", cmd_hz, "message rate on a key")):
        p = sub.add_parser(name, help=hlp)
        p.add_argument("key")
        p.add_argument("--connect", action="append")
        if name == "echo":
            p.add_argument("--count", type=int, default=0)
            p.add_argument("--timeout", type=float, default=0)
        else:
            p.add_argument("--window", type=float, default=1.0)
            p.add_argument("--duration", type=float, default=0)
        p.set_defaults(fn=fn)

    p = sub.add_parser("ls", help="live operators (from liveliness)")
    p.add_argument("--connect", action="append")
    p.add_argument("--timeout", type=float, default=1.0)
    p.set_defaults(fn=cmd_ls)

    p = sub.add_parser("migrate", help="move an operator to another host")
    p.add_argument("operator")
    p.add_argument("--to", required=True)
    p.add_argument("--boat")
    p.add_argument("--connect", action="append")
    p.set_defaults(fn=cmd_migrate)
    for name, fn, hlp in (("export", cmd_export, "export a mission store to CSV/Parquet"),
                          ("report", cmd_report, "HTML report of a mission store"),
                          ("sweep", cmd_sweep, "a grid of lockstep missions: seeds x lakes x "
                                               "planners x parameters, sweep.csv and sweep.html")):
        p = sub.add_parser(name, help=hlp, add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER)
        p.set_defaults(fn=fn)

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

    from operators.sensors.decode import add_parser as add_decode_parser
    add_decode_parser(sub)

    p = sub.add_parser("certs", help="make a CA and a TLS certificate per host")
    p.add_argument("hosts", nargs="*")
    p.add_argument("--dataflow", help="make one for every host of this dataflow")
    p.add_argument("--out", default="certs")
    p.add_argument("--ip", action="append", help="IP address the certificates name (repeatable)")
    p.set_defaults(fn=cmd_certs)
    from operators.survey.cli import add_survey_commands  # import, analyze: docs/surveys.md

    add_survey_commands(sub)
    return ap


def main(argv: Optional[list[str]] = None) -> int:
    """Run one command; a bad input ends it with one ``error:`` line and an exit code.

    1: the command could not do its work (no router, a file that is not a
    dataflow or a store); 2: a bad argument (as argparse). A traceback is
    shown only with ``OBOAT_TRACEBACK=1``.
    """
    from .dataflow import DataflowError
    from .launcher import LaunchError

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] not in (["run"], ["replay"]) and hasattr(signal, "SIGPIPE"):
        # `oboat check | head`: end quietly when the reader goes, as Unix tools do.
        # Not for the launchers, which must stop their operators first.
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    try:
        # export/report/sweep take their own options (operators.recorder.cli,
        # operators.viz.cli, operators.sim.sweep).
        own = {"export": cmd_export, "report": cmd_report, "sweep": cmd_sweep}
        if argv and argv[0] in own:
            return own[argv[0]](argparse.Namespace(rest=argv[1:])) or 0
        args = build_parser().parse_args(argv)
        return args.fn(args) or 0
    except CliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.code
    except (DataflowError, LaunchError) as exc:
        print(f"error: {_zenoh_reason(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # the last net: one line, not a traceback
        if os.environ.get("OBOAT_TRACEBACK"):
            raise
        print(f"error: {type(exc).__name__}: {_zenoh_reason(exc)} (OBOAT_TRACEBACK=1 shows where)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
