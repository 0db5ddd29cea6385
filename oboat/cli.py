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
#: Entry-point group of the commands the concerns add (pyproject.toml): each
#: ``NAME = "module:function"`` adds the sub-parser of command NAME.
COMMANDS_GROUP = "oboat.commands"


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


def sqlite_files(path: Path) -> list[Path]:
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
            for old, to in zip(sqlite_files(path), sqlite_files(new)):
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
    if not lockstep and (args.charge or args.no_viz or args.one_process):
        print("oboat run: --free-compute, --measured-compute, --no-viz and --one-process need "
              "--lockstep",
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
                                  end_when_done=flow.mission.end_when_done and not args.no_end,
                                  sink_process=not args.one_process)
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
        # The report is a concern's command (operators.viz): run by name, not imported.
        dispatch(["report", *argv])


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


def add_passthrough(sub, name: str, main, help: str) -> None:
    """Add command ``name`` that parses its own options: ``main(argv)`` gets what follows it.

    For a concern's command with its own parser (``oboat export``,
    ``oboat report``, ``oboat sweep``); returns main's exit code.
    """
    # In the parser for --help only: dispatch() hands it the rest before argparse sees it.
    sub.add_parser(name, help=help, add_help=False).set_defaults(passthrough=main)


def _plugins(group: str) -> list:
    from importlib.metadata import entry_points

    return sorted(entry_points(group=group), key=lambda ep: ep.name)


def _add_plugin(sub, ep) -> None:
    """Add the command of entry point ``ep``; one that does not load only says so when run."""
    try:
        ep.load()(sub)
        if ep.name in sub.choices:
            return
        raise LookupError(f"it adds no command {ep.name!r}")
    except Exception as exc:  # a concern that cannot load loses its command, not the CLI
        reason = f"{ep.value} does not load ({type(exc).__name__}: {exc})"

    def unavailable(_argv):
        raise CliError(1, f"command {ep.name!r} is unavailable: {reason}")

    p = sub.choices.get(ep.name) or sub.add_parser(ep.name, help="(unavailable)", add_help=False)
    p.set_defaults(passthrough=unavailable)


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The ``oboat`` parser: the runtime's commands and the concerns' (entry points).

    With ``command`` one of the concerns', only its entry point is loaded;
    with a runtime command none; otherwise (help, a typo) all of them.
    ``.commands`` of the result maps each command to its parser.
    """
    ap = argparse.ArgumentParser(prog="oboat", description="Oboat: survey boat dataflow")
    sub = ap.add_subparsers(dest="cmd", required=True)
    ap.commands = sub.choices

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
    p.add_argument("--one-process", action="store_true",
                   help="lockstep: the stores and the viewer too in the run's process (by "
                        "default they run in a second one, on the other core)")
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

    p = sub.add_parser("certs", help="make a CA and a TLS certificate per host")
    p.add_argument("hosts", nargs="*")
    p.add_argument("--dataflow", help="make one for every host of this dataflow")
    p.add_argument("--out", default="certs")
    p.add_argument("--ip", action="append", help="IP address the certificates name (repeatable)")
    p.set_defaults(fn=cmd_certs)
    if command not in sub.choices:  # a runtime command needs no plug-in
        plugins = _plugins(COMMANDS_GROUP)
        for ep in [ep for ep in plugins if ep.name == command] or plugins:
            _add_plugin(sub, ep)
    return ap


def dispatch(argv: list[str]) -> int:
    """Parse ``argv`` (without the program name) and run its command."""
    ap = build_parser(argv[0] if argv else None)
    cmd = ap.commands.get(argv[0]) if argv else None
    own = cmd.get_default("passthrough") if cmd is not None else None
    if own is not None:
        return own(argv[1:]) or 0
    if argv and not argv[0].startswith("-") and cmd is None and not _plugins(COMMANDS_GROUP):
        raise CliError(EXIT_USAGE, f"no command {argv[0]!r}, and no concern's command is "
                                   f"installed (no {COMMANDS_GROUP!r} entry points): "
                                   "reinstall with `pip install -e .`")
    args = ap.parse_args(argv)
    return args.fn(args) or 0


def main(argv: Optional[list[str]] = None) -> int:
    """Run one command; a bad input ends it with one ``error:`` line and an exit code.

    1: the command could not do its work (no router, a file that is not a
    dataflow or a store); 2: a bad argument (as argparse). A traceback is
    shown only with ``OBOAT_TRACEBACK=1``.
    """
    from .dataflow import DataflowError
    from .launcher import LaunchError

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        return dispatch(argv)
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


def console() -> int:
    """The ``oboat`` command: :func:`main` in a process of its own."""
    argv = sys.argv[1:]
    if argv[:1] not in (["run"], ["replay"]) and hasattr(signal, "SIGPIPE"):
        # `oboat check | head`: end quietly when the reader goes, as Unix tools do.
        # Not for the launchers, which must stop their operators first; and not
        # in main(), which tests call in their own process.
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    return main(argv)


if __name__ == "__main__":
    sys.exit(console())
