"""``oboat report``: the mission report (HTML + PNG) from a mission store.

``report_main(argv)`` is the entry function the ``oboat`` CLI calls::

    oboat report out/mission.db --out out/report [--area demo | --area lake.geojson]

``oboat run`` passes the dataflow's ``mission.area``; a store reported on
its own takes ``--area`` (a simulator lake is shaped by the mission seed
the store recorded).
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
    ap.add_argument("--area", default="",
                    help="the survey area (a simulator lake name or a GeoJSON path): its shoreline "
                         "and islands on the maps, the maps in its frame")
    args = ap.parse_args(argv)
    area = None
    try:
        if args.area:
            from operators.domain.area import load_area
            from operators.recorder.store import MissionStore

            st = MissionStore(args.db, readonly=True)
            try:
                seed = int((st.mission() or {}).get("seed") or 0)
            finally:
                st.close()
            area = load_area(args.area, seed)
        path = make_report(args.db, args.out, area=area)
    except (FileNotFoundError, sqlite3.Error, ValueError) as exc:
        print(f"oboat report: {exc}", file=sys.stderr)
        return 2
    print(f"report: {path}")
    return 0


def add_report_command(sub) -> None:
    """Register ``oboat report`` on the CLI's subparsers (entry point ``oboat.commands``)."""
    from oboat.cli import add_passthrough

    add_passthrough(sub, "report", report_main, "HTML report of a mission store")


if __name__ == "__main__":
    sys.exit(report_main())
