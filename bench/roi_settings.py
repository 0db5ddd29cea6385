"""Which ROI settings put stage 2 where the fish are: a re-plan of one recorded mission.

Reads a mission's shore store (default: the coarse-to-fine run of
``bench/mission.py``), takes its stage-1 site predictions, the boat's true
position and energy when stage 2 began, and re-plans stage 2 offline for
each (threshold, k) pair with the planner's own functions
(``extract_rois``, ``plan_fine_survey``). Each route is scored by the
simulator's hidden fish probability (the truth the fish schools are drawn
from) averaged along it, every 2 m, and compared with the lake's mean: a
lawnmower over the whole lake scores about the lake mean.

    python3 bench/roi_settings.py [--store out/bench/c2f.db] [--flow out/bench/c2f.yaml]
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import msgspec
import numpy as np
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from oboat import dataflow  # noqa: E402
from operators.domain.boat import load_boat  # noqa: E402
from operators.domain.area import load_area  # noqa: E402
from operators.planner.energy import budget_wh  # noqa: E402
from operators.planner.fine import plan_fine_survey  # noqa: E402
from operators.planner.mission import Mission, PlannerParams  # noqa: E402
from operators.planner.roi import extract_rois  # noqa: E402
from operators.recorder.store import MissionStore  # noqa: E402
from operators.sim.world import World, WorldParams  # noqa: E402

THRESHOLDS = (0.5, 0.6, 0.7, 0.8)
KS = (5, 8)
PASSES = (1, 3)  # max_passes: one pass per ROI, or energy left over spent on more


def points_along(wps: np.ndarray, step_m: float = 2.0) -> np.ndarray:
    """Points every ``step_m`` along a polyline of waypoints (east/north m)."""
    out = []
    for a, b in zip(wps[:-1], wps[1:]):
        k = max(1, int(np.hypot(*(b - a)) / step_m))
        out.append(a + (b - a) * np.linspace(0.0, 1.0, k, endpoint=False)[:, None])
    return np.vstack(out + [wps[-1:]])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--store", default=str(ROOT / "out/bench/c2f.db"))
    ap.add_argument("--flow", default=str(ROOT / "out/bench/c2f.yaml"))
    args = ap.parse_args()
    flow = dataflow.read_yaml(Path(args.flow).read_text(), args.flow)
    seed = int(flow["mission"]["seed"])
    ww = flow["operators"]["world"]["with"]
    area = load_area(flow["mission"]["area"], seed)
    world = World(area, msgspec.convert(ww.get("world") or {}, WorldParams), seed=seed,
                  boat=load_boat(ww.get("boat") or flow["mission"].get("boat")))
    params = msgspec.convert(flow["operators"]["planner"].get("with") or {}, PlannerParams)
    store = MissionStore(Path(args.store), readonly=True)
    try:
        sites = sorted(store.messages("SitePredictions"), key=lambda s: s.t)
        poses = store.messages("TruePose")
        status = store.messages("MissionStatus")
    finally:
        store.close()
    stage2 = [s.t for s in status if s.stage == 2]
    if not sites or not stage2 or not poses:
        print("the store holds no stage-1 sites or no stage 2: nothing to re-plan")
        return 1
    mission = Mission(params, "b1", area, seed)
    frame = mission.frame
    sp = sites[0]  # the stage-1 predictions (later ones are stage-2 held-out sites)
    e, n = frame.to_local(np.asarray(sp.lat_deg), np.asarray(sp.lon_deg))
    site_m = np.column_stack([e, n])
    pose = min(poses, key=lambda p: abs(p.t - min(stage2)))
    start_m = np.array(frame.to_local(pose.lat_deg, pose.lon_deg), float)
    # The planner's reserve is a fraction of the battery's capacity.
    capacity = float(world.battery("b1")[2])
    budget = budget_wh(pose.energy_wh, params.reserve_fraction, capacity)

    def true_p(pts: np.ndarray) -> np.ndarray:
        return world.truth.probability(world.fields.sample(pts[:, 0], pts[:, 1], 0.0))

    grid = world.truth_grid
    lake_mean = float(np.nanmean(np.where(grid["water"], grid["p"], np.nan)))
    con = Console(width=150)
    con.print(f"store {args.store}: {len(site_m)} stage-1 sites, stage 2 from t = {pose.t:.0f} s "
              f"with {pose.energy_wh:.1f} Wh (budget {budget:.1f} Wh); mission settings: "
              f"threshold {params.threshold}, k {params.k}, {params.strips} strips")
    con.print(f"lake mean of the true fish probability: {lake_mean:.3f}; "
              f"along the stage-1 sites: {float(true_p(site_m).mean()):.3f}")
    t = Table(title="stage 2 re-planned from the same stage-1 predictions")
    for c in ("threshold", "k", "max passes", "ROIs", "radii m", "passes", "route m", "Wh",
              "mean true p along", "x lake mean"):
        t.add_column(c)
    for thr, k, passes in itertools.product(THRESHOLDS, KS, PASSES):
        rois = extract_rois(site_m, np.asarray(sp.p_fish, float), thr, k, mission.water, seed=seed,
                            value_mode=params.value_mode, min_radius_m=params.min_roi_radius_m)
        if not rois:
            t.add_row(str(thr), str(k), str(passes), "0", "", "", "", "", "", "")
            continue
        plan = plan_fine_survey(start_m, mission.dock_m, rois, mission.water, mission.energy_model(),
                                budget, n_strips=params.strips, seed=seed, max_passes=passes)
        wps = np.asarray(plan.waypoints_m, float)
        p = float(true_p(points_along(wps)).mean())
        flown = " ".join(str(plan.passes[i]) for i in plan.visited)
        t.add_row(str(thr), str(k), str(passes), str(len(rois)),
                  " ".join(f"{r.radius_m:.0f}" for r in rois), flown,
                  f"{np.sum(np.hypot(*np.diff(wps, axis=0).T)):.0f}", f"{plan.energy_wh:.1f}",
                  f"{p:.3f}", f"{p / lake_mean:.2f}")
    con.print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
