"""``oboat import`` and ``oboat analyze``: their arguments and what they print.

:func:`add_survey_commands` adds both subcommands to the ``oboat`` parser
(one call in ``oboat/cli.py``); the work is in :mod:`.importer` and
:mod:`.analyze`, imported when a command runs so that ``oboat --help``
stays light.
"""

from __future__ import annotations

import argparse
import sys

#: Issues printed per file; the full list goes to the import log beside the store.
PRINT_ISSUES = 20


def _pairs(values, what: str) -> dict[str, str]:
    out = {}
    for v in values or []:
        if "=" not in v:
            raise SystemExit(f"oboat import: {what} {v!r} must be COLUMN=VALUE")
        k, _, val = v.partition("=")
        out[k.strip()] = val.strip()
    return out


def cmd_import(args) -> int:
    from .importer import read_survey_file, write_store

    mapping, units = _pairs(args.map, "--map"), _pairs(args.units, "--units")
    results = []
    for path in args.files:
        try:
            res = read_survey_file(path, boat=args.boat, mapping=mapping, units=units,
                                   tz=args.tz, time_format=args.time_format,
                                   delimiter=args.delimiter)
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        results.append(res)
    try:
        counts = write_store(results, args.out, name=args.name or "import", boat=args.boat,
                             append=args.append)
    except FileExistsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    log_path = args.out + ".import.txt"
    with open(log_path, "w", encoding="utf-8") as log:
        for res in results:
            _report(res, log)
    print(f"store {args.out}: {counts['new']} messages written"
          + (f", {counts['already_stored']} already there" if counts["already_stored"] else ""))
    print(f"every row left out, by line and reason: {log_path}")
    return 0


def _report(res, log) -> None:
    head = f"{res.path}: {res.kind}"
    counts = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in res.counts.items() if v)
    lines = [head + (f" ({counts})" if counts else "")]
    if res.variables:
        lines.append("  variables: " + ", ".join(res.variables))
    lines += [f"  derived: {d}" for d in res.derived]
    lines += [f"  note: {w}" for w in res.warnings]
    if res.implausible:
        lines.append("  implausible (kept in the store, left out of fits): " + ", ".join(
            f"{k}: {v}" for k, v in res.implausible.items()))
    lines.append(f"  rows left out or cells missing: {len(res.issues)}")
    for line in lines:
        print(line)
        log.write(line + "\n")
    for i, issue in enumerate(res.issues):
        if i < PRINT_ISSUES:
            print(f"    {issue}")
        log.write(f"    {issue}\n")
    if len(res.issues) > PRINT_ISSUES:
        print(f"    ... {len(res.issues) - PRINT_ISSUES} more in the import log")


def cmd_analyze(args) -> int:
    from .analyze import analyze_main

    return analyze_main(args)


def add_survey_commands(sub) -> None:
    """Add ``import`` and ``analyze`` to the ``oboat`` subparsers ``sub``."""
    add_import_command(sub)
    add_analyze_command(sub)


def add_import_command(sub) -> None:
    """Register ``oboat import`` on the CLI's subparsers (entry point ``oboat.commands``)."""
    p = sub.add_parser("import", help="survey files (sonde CSV, GPX, NMEA, marks, stations) "
                                      "-> a mission store")
    p.add_argument("files", nargs="+", help="the survey files (kind read from the content)")
    p.add_argument("--out", required=True, help="the mission store to write (SQLite)")
    p.add_argument("--boat", default="b1", help="boat id of the messages")
    p.add_argument("--name", default="", help="mission name in the store")
    p.add_argument("--map", action="append", metavar="COLUMN=VARIABLE",
                   help="read a column as this variable or role (time, lat, lon, presence, "
                        "count, note, ignore); repeatable")
    p.add_argument("--units", action="append", metavar="COLUMN=UNIT",
                   help="the unit of a column (overrides its header); repeatable")
    p.add_argument("--tz", default="", help="zone of times without one (Europe/Oslo, +02:00); "
                                            "default UTC, reported")
    p.add_argument("--time-format", default="", help="strptime format of the time column(s)")
    p.add_argument("--delimiter", default=None, help="cell delimiter (default: sniffed)")
    p.add_argument("--append", action="store_true", help="add to an existing store")
    p.set_defaults(fn=cmd_import)


def add_analyze_command(sub) -> None:
    """Register ``oboat analyze`` on the CLI's subparsers (entry point ``oboat.commands``)."""
    p = sub.add_parser("analyze", help="habitat model, validation, maps, ROIs and a stage-2 "
                                       "plan from a mission store")
    p.add_argument("store", help="a mission store (from oboat import or a mission)")
    p.add_argument("--out", required=True, help="directory of the outputs")
    p.add_argument("--area", default="", help="survey area, as a dataflow's mission.area: a "
                                               "GeoJSON path or a simulator lake name (default: "
                                               "the survey's convex hull, said so)")
    p.add_argument("--features", default="", help="comma-separated variables (default: every "
                                                   "variable most samples have)")
    p.add_argument("--quadratic", default="", help="comma-separated features with a squared term")
    p.add_argument("--threshold", type=float, default=None,
                   help="p_fish above which a site is of interest (default: twice the "
                        "prevalence; p is calibrated)")
    p.add_argument("--label-tolerance-s", type=float, default=5.0,
                   help="a sample has fish when an event is this close in time, s")
    p.add_argument("--keep-implausible", action="store_true",
                   help="fit on implausible values too (default: left out, counted)")
    p.add_argument("--cell-m", type=float, default=0.0,
                   help="map cell size, m (default: about 100 cells across the area)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--boat", default="", help="the boat to plan stage 2 for, a boat description "
                                              "as a dataflow's mission.boat (default: the "
                                              "shipped boats/oboat-round.yaml)")
    p.set_defaults(fn=cmd_analyze)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="oboat")
    add_survey_commands(ap.add_subparsers(dest="cmd", required=True))
    args = ap.parse_args(argv)
    return args.fn(args) or 0
