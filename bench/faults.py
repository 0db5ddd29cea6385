"""Link-cut benchmark: boat and shore in two network namespaces, the link cut once.

Prints the failover time (planner and habitat active on the boat after the
cut, wall s and mission s), the reconnect time after the link returns (the
boat's standby hands back to the shore), and the sensor samples lost and
duplicated on shore, with and without the recorder's catch-up, side by side.

Root only (network namespaces). ``python3 bench/faults.py [--speedup 20] [--only-catch-up]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from operators.sim.missions import netns_available, run_link_cut  # noqa: E402


def _fmt(x, unit="", scale=1.0):
    return "—" if x is None else f"{x * scale:.2f}{unit}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--cut-at", type=float, default=150.0, help="mission s of the cut")
    ap.add_argument("--cut-wall", type=float, default=14.0, help="shortest cut, wall s")
    ap.add_argument("--only-catch-up", action="store_true", help="skip the run without catch-up")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep each run's files and logs under this folder")
    args = ap.parse_args()
    why = netns_available()
    if why:
        print(f"bench/faults.py: cannot run: {why}")
        return 1
    runs = []
    for catch_up in ([True] if args.only_catch_up else [True, False]):
        with tempfile.TemporaryDirectory(prefix="oboat-faults-") as d:
            where = args.keep / ("catch-up" if catch_up else "no-catch-up") if args.keep else Path(d)
            r = run_link_cut(where, speedup=args.speedup, cut_at_s=args.cut_at,
                             cut_mission_s=60.0, cut_min_wall_s=args.cut_wall, catch_up=catch_up)
        runs.append((catch_up, r))
    t = Table(title=f"link cut at {args.cut_at:.0f} s of mission time, speedup {args.speedup:g}x")
    t.add_column("figure")
    for catch_up, _ in runs:
        t.add_column("catch-up on" if catch_up else "catch-up off", justify="right")
    rows = [
        ("cut length (wall s)", lambda r: _fmt(r.cut_wall_s)),
        ("cut length (mission s)", lambda r: _fmt(r.cut_mission_s)),
        ("planner active on boat after cut (wall s)", lambda r: _fmt(r.planner_failover_s)),
        ("planner active on boat after cut (mission s)",
         lambda r: _fmt(r.planner_failover_s, scale=r.speedup)),
        ("habitat active on boat after cut (wall s)", lambda r: _fmt(r.habitat_failover_s)),
        ("habitat active on boat after cut (mission s)",
         lambda r: _fmt(r.habitat_failover_s, scale=r.speedup)),
        ("reconnect: boat hands back after link up (wall s)", lambda r: _fmt(r.reconnect_s)),
        ("pilot in heading/GPS failsafe during the cut (wall s)",
         lambda r: _fmt(r.failsafe_s_in_cut)),
        ("boat sensor samples", lambda r: str(r.boat_sensor_rows)),
        ("lost on shore (up to the mission's done)", lambda r: str(r.lost)),
        ("sampled after done, not on shore", lambda r: str(r.tail)),
        ("duplicated on shore", lambda r: str(r.duplicated)),
        ("route ids (boat store)", lambda r: ",".join(map(str, r.route_ids))),
        ("route ids with two contents", lambda r: str(r.conflicting_routes)),
        ("routes the pilot took up", lambda r: ",".join(map(str, r.accepted_route_ids))),
        ("boat mission done", lambda r: str(r.boat_done)),
        ("mission wall time (s)", lambda r: _fmt(r.wall_s)),
    ]
    for name, f in rows:
        t.add_row(name, *[f(r) for _, r in runs])
    Console().print(t)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
