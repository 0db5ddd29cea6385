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


if __name__ == "__main__":
    sys.exit(report_main())
