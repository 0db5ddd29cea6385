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

#: Exit code of a worker that could not start (bad configuration): not restarted.
EXIT_CONFIG = 78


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="oboat.worker")
    ap.add_argument("dataflow")
    ap.add_argument("operator")
    ap.add_argument("host")
    ap.add_argument("--connect", action="append", default=None,
                    help="router endpoint(s) to use instead of the host's (set by the launcher)")
    args = ap.parse_args(argv)
    _die_with_parent()
    setup_logging()
    log = logging.getLogger("oboat.worker")

    from . import dataflow as df
    from .clock import SimClock, UtcClock

    try:
        flow = df.load(args.dataflow, check_modules=False)
        cls = df.operator_class(flow, args.operator)
        spec = flow.operators[args.operator]
        params = cls.decode_params(spec.with_)
    except (df.DataflowError, ValueError, TypeError) as exc:
        log.error("cannot start %s: %s", args.operator, exc)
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
                placement=spec.hosts)
    try:
        node.start()
        while not stop.wait(0.5):
            pass
    finally:
        node.close()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
