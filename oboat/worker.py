"""One operator process: ``python -m oboat.worker DATAFLOW OPERATOR HOST``.

Started by the launcher (spawned, never forked after Zenoh is open). It opens
one Zenoh session from its host's configuration, runs the operator's
:class:`~oboat.runtime.Node`, and exits cleanly on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import os
import signal
import sys
import threading
from typing import Optional, Sequence

#: Exit code of a worker that could not start (bad configuration): not restarted,
#: and the launcher ends the mission (sysexits' EX_CONFIG).
EXIT_CONFIG = 78
#: Exit code of a worker whose operator's ``start()`` crashed on something other
#: than its configuration (a port busy, a device missing): restarted with back-off.
EXIT_START_CRASHED = 70
#: What the one line of a worker that cannot start begins with after its label
#: (the launcher quotes that line as the reason the mission ended).
CANNOT_START = "cannot start:"
#: The module a worker process runs (``python -m``), which marks its command line.
MODULE = "oboat.worker"


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this process when the launcher dies (no orphans)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def setup_logging(prefix: str = "") -> None:
    level = os.environ.get("OBOAT_LOG", "INFO").upper()
    logging.basicConfig(
        level=getattr(logging, level, logging.INFO), stream=sys.stderr,
        format=f"{prefix}%(levelname)s %(name)s: %(message)s",
    )
    # Zenoh's own Rust logs are off unless RUST_LOG asks for them.


def command_line(dataflow: str, operator: str, host: str,
                 connect: Sequence[str] = ()) -> list[str]:
    """The command line the launcher starts the worker of ``operator`` on ``host`` with.

    ``connect``: router endpoints to use instead of the host's own.
    """
    argv = [sys.executable, "-m", MODULE, dataflow, operator, host]
    for ep in connect:
        argv += ["--connect", ep]
    return argv


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """The worker's arguments (``dataflow``, ``operator``, ``host``, ``connect``)."""
    ap = argparse.ArgumentParser(prog=MODULE)
    ap.add_argument("dataflow")
    ap.add_argument("operator")
    ap.add_argument("host")
    ap.add_argument("--connect", action="append", default=None,
                    help="router endpoint(s) to use instead of the host's (set by the launcher)")
    return ap.parse_args(argv)


def worker_of(cmdline: Sequence[str]) -> Optional[argparse.Namespace]:
    """The worker's arguments in a process's command line; None if it is not a worker."""
    cmdline = list(cmdline)
    if MODULE not in cmdline:
        return None
    rest = cmdline[cmdline.index(MODULE) + 1:]
    return parse_args(rest) if len(rest) >= 3 else None


def main(argv=None) -> int:
    args = parse_args(argv)
    _die_with_parent()
    setup_logging()
    log = logging.getLogger("oboat.worker")

    from . import dataflow as df
    from .clock import SimClock, UtcClock

    label = f"{args.operator}@{args.host}"
    try:
        flow = df.load(args.dataflow, check_modules=False)
        cls = df.operator_class(flow, args.operator)
        spec = flow.operators[args.operator]
        params = df.operator_params(flow, args.operator, cls)
    except (df.DataflowError, ValueError, TypeError) as exc:
        log.error("%s %s %s", label, CANNOT_START, exc)
        return EXIT_CONFIG

    if spec.nice:
        # Before any thread exists: Linux applies niceness per thread, and new ones inherit it.
        os.nice(spec.nice)
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    import zenoh

    from .runtime import Node
    from .session import client_config

    session = zenoh.open(client_config(flow, args.host, args.connect))
    clock = SimClock() if flow.clock == "sim" else UtcClock()
    node = Node(session, cls, name=args.operator, boat=flow.boat_of(args.operator),
                host=args.host, params=params, seed=flow.mission.seed, clock=clock,
                placement=spec.hosts, mission=flow.mission.context())
    try:
        node.start()
        # A standby's start() runs when it takes over, so a failure is watched for throughout.
        while node.start_error is None and not stop.wait(0.2):
            pass
    finally:
        node.close()
        session.close()
    exc = node.start_error
    if exc is None:
        return 0
    if isinstance(exc, ValueError) and not node.start_was_takeover:
        log.error("%s %s %s", label, CANNOT_START, exc)
        log.debug("%s: start() raised", label, exc_info=exc)
        return EXIT_CONFIG
    if isinstance(exc, ValueError):
        # A standby that cannot take over must not end the mission of a boat under
        # way (its pilot and drivers run on): restarted, it stands by again.
        log.error("%s: cannot take over: %s", label, exc)
    else:
        log.error("%s: start() crashed: %s: %s", label, type(exc).__name__, exc, exc_info=exc)
    return EXIT_START_CRASHED


if __name__ == "__main__":
    sys.exit(main())
