"""``oboat report``: the mission report (HTML + PNG) from a mission store.

``report_main(argv)`` is the entry function the ``oboat`` CLI calls::

    oboat report out/mission.db --out out/report [--lake demo --lake-seed 7]
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from typing import Optional, Sequence

from .report import make_report


def report_main(argv: Optional[Sequence[str]] = None) -> int:
    """Write the report; returns the process exit code (0 ok, 2 bad arguments or file)."""
    ap = argparse.ArgumentParser(prog="oboat report", description="Write a mission report (HTML + PNG maps).")
    ap.add_argument("db", help="the mission's SQLite file")
    ap.add_argument("--out", default="out/report", help="output directory (default out/report)")
    ap.add_argument("--lake", default="", help="simulator lake name: draws its shoreline, maps in its frame")
    ap.add_argument("--lake-seed", type=int, default=None,
                    help="seed of that lake (default: the mission's seed from the store)")
    args = ap.parse_args(argv)
    lake = None
    try:
        if args.lake:
            from operators.recorder.store import MissionStore
            from operators.sim.lake import make_lake

            seed = args.lake_seed
            if seed is None:
                st = MissionStore(args.db, readonly=True)
                seed = int((st.mission() or {}).get("seed") or 0)
                st.close()
            lake = make_lake(args.lake, seed)
        path = make_report(args.db, args.out, truth=lake)
    except (FileNotFoundError, sqlite3.Error, ValueError) as exc:
        print(f"oboat report: {exc}", file=sys.stderr)
        return 2
    print(f"report: {path}")
    return 0


def check_report_lake(flow) -> None:
    """The report's lake, checked before the mission it ends (entry point ``oboat.checks``).

    Raises :class:`oboat.dataflow.DataflowError` naming where in the dataflow.
    """
    rep = flow.mission.report
    if rep is None or not rep.lake:
        return
    from oboat import dataflow as df
    from operators.sim.lake import load_lake

    try:
        load_lake(rep.lake, flow.mission.seed)
    except ValueError as exc:
        raise df.DataflowError(f"{df.where(flow, 'mission', 'report', 'lake')}: {exc}") from None


def add_report_command(sub) -> None:
    """Register ``oboat report`` on the CLI's subparsers (entry point ``oboat.commands``)."""
    from oboat.cli import add_passthrough

    add_passthrough(sub, "report", report_main, "HTML report of a mission store")


if __name__ == "__main__":
    sys.exit(report_main())
