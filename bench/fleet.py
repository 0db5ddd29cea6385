"""Fleet benchmark: three boats on the small lake, one boat's host killed in stage 2.

Prints when the boat was stopped and declared lost (mission s), which ROIs it
had and who took them over, how close each taker's GPS track came to each
ROI centre, when each survivor ended, the longest gap between each boat's
stored NavStates (what ``lost_after_s`` must exceed on this machine) and the
run's wall time. One launcher per host; the stopped host's launcher and operators are
killed with SIGKILL. ``python3 bench/fleet.py [--speedup 15] [--lost-after 30] [--keep DIR]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from operators.sim.missions import (boat_messages, closest_approach_m,  # noqa: E402
                                run_fleet_with_a_boat_stopped)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=15.0)
    ap.add_argument("--lost-after", type=float, default=30.0, help="mission s of silence")
    ap.add_argument("--keep", type=Path, default=None, help="keep the files and logs here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="oboat-fleet-") as d:
        where = args.keep or Path(d)
        r = run_fleet_with_a_boat_stopped(where, speedup=args.speedup,
                                          lost_after_s=args.lost_after)
        before = {s.boat: s for s in r.before.shares}
        final = {s.boat: s for s in r.final.shares}
        rois = {x.roi_id: x for x in r.final.rois}
        lost_t = final[r.stopped].lost_t
        ends = {}
        for b in final:
            st = boat_messages(r.store, b, "MissionStatus")
            ends[b] = (st[-1].state, st[-1].t) if st else ("none", float("nan"))
        taken = {i: b for b, s in final.items() if b != r.stopped for i in s.roi_ids}
        closest = {i: closest_approach_m(r.store, taken[i], rois[i], since_t=lost_t)
                   for i in before[r.stopped].roi_ids if i in taken}
        # How far apart the boats' NavStates came (the margin lost_after_s needs).
        gaps = {}
        for b in final:
            ts = [n.t for n in boat_messages(r.store, b, "NavState")]
            gaps[b] = max((y - x for x, y in zip(ts, ts[1:])), default=float("nan"))
    con = Console()
    t = Table(title=f"fleet of {len(final)}, small lake, {args.speedup:g}x, "
                    f"lost after {args.lost_after:g} s of silence")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("stopped boat", r.stopped)
    t.add_row("stopped at (mission s)", f"{r.stopped_at_s:.1f}")
    t.add_row("declared lost at (mission s)", f"{lost_t:.1f}")
    t.add_row("detection delay (mission s)", f"{lost_t - r.stopped_at_s:.1f}")
    t.add_row("its ROIs when stopped", str(before[r.stopped].roi_ids))
    for i, b in sorted(taken.items()):
        if i in closest:
            t.add_row(f"ROI {i} taken by", f"{b}, came {closest[i]:.1f} m from its centre "
                                            f"(radius {rois[i].radius_m:.1f} m)")
    t.add_row("ROIs no boat could afford", str(r.final.unassigned_rois))
    for b, (state, at) in sorted(ends.items()):
        t.add_row(f"boat {b} ended", f"{state} at {at:.0f} s")
    for b, gap in sorted(gaps.items()):
        t.add_row(f"boat {b}: longest gap between NavStates (mission s)", f"{gap:.1f}")
    t.add_row("shore run exit code", str(r.shore_code))
    t.add_row("wall time (s)", f"{r.wall_s:.1f}")
    con.print(t)
    return 0 if r.shore_code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
