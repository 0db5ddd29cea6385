"""``oboat export``: a mission store to CSV and/or Parquet (one file per message type).

``export_main(argv)`` is the entry function the ``oboat`` CLI calls::

    oboat export out/mission.db --csv out/csv --parquet out/parquet
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from typing import Optional, Sequence

from .store import MissionStore, export_csv, export_parquet


def export_main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the export; returns the process exit code (0 ok, 2 bad arguments or file)."""
    ap = argparse.ArgumentParser(prog="oboat export",
                                 description="Export a mission store to CSV and/or Parquet.")
    ap.add_argument("db", help="the mission's SQLite file")
    ap.add_argument("--csv", metavar="DIR", help="write one CSV per message type here")
    ap.add_argument("--parquet", metavar="DIR", help="write one Parquet file per message type here")
    args = ap.parse_args(argv)
    if not (args.csv or args.parquet):
        print("oboat export: give --csv DIR and/or --parquet DIR", file=sys.stderr)
        return 2
    try:
        store = MissionStore(args.db, readonly=True)
        counts = store.counts_by_type()
        store.close()
        done = []
        if args.csv:
            done.append(("csv", export_csv(args.db, args.csv)))
        if args.parquet:
            done.append(("parquet", export_parquet(args.db, args.parquet)))
    except (FileNotFoundError, sqlite3.Error) as exc:
        print(f"oboat export: cannot read {args.db}: {exc}", file=sys.stderr)
        return 2
    for kind, files in done:
        for tname, path in files.items():
            print(f"{kind}: {path} ({counts[tname]} rows)")
    if not counts:
        print(f"oboat export: {args.db} holds no messages")
    return 0


def add_export_command(sub) -> None:
    """Register ``oboat export`` on the CLI's subparsers (entry point ``oboat.commands``)."""
    from oboat.cli import add_passthrough

    add_passthrough(sub, "export", export_main, "export a mission store to CSV/Parquet")


if __name__ == "__main__":
    sys.exit(export_main())
