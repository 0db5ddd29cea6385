"""The refined habitat map against the simulator's truth, on simulated missions.

Runs the default mission (``dataflow.yaml``) in lockstep for each seed
(repeatable; other ports, stores under ``--dir``; a seed whose store is
there already is not run again), then feeds each mission's recorded
habitat inputs to the habitat logic once per refined-fit correction
(``operators.habitat.replay``: the samples are the mission's own, the
route does not depend on the refined model), and judges the stage-1 model
and each refined model against the truth with ``operators.sim.evaluate``:
RMSE of p_fish over the lake grid, inside the true hotspots (p > 0.5) and
inside the ROIs the planner chose (the lake cells within the circles of the
RoiSet the habitat logic held at the refined fit: what stage 2 surveyed).

Printed: per seed, the ROIs visited, the samples and their fish-positive
fraction per stage, the survey's sampling density (the cap of the capped
corrections), the live models' RMSEs; per seed and method the stage-1 and
refined RMSEs (``--calibration prior``: both models refitted
with the prior correction instead of the mission's calibration; the live
models' figures stay those of the run); then per method the means over the
seeds whose stage 2 visited ROIs (only there is the sampling preferential),
and whether the issue's target is met: refined no worse than stage 1 over
the lake and better inside the ROIs (on the means, and per seed). The
hotspot figures are printed beside them, not judged. Last, per method, the
mean signed error (map minus truth) per region: which way the maps are off.

    python3 bench/refined_map.py [--seeds 7,3,4,5,6] [--dir /tmp/oboat-refined-map]
        [--calibration prior]   # both models refitted prior-calibrated
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from oboat import dataflow  # noqa: E402
from operators.domain.area import load_area  # noqa: E402
from operators.domain.boat import load_boat  # noqa: E402
from operators.habitat.mission import HabitatParams  # noqa: E402
from operators.habitat.replay import replay_store  # noqa: E402
from operators.habitat.validate import stage_density  # noqa: E402
from operators.recorder.store import MissionStore  # noqa: E402
from operators.habitat.model import HabitatClassifier  # noqa: E402
from operators.sim.evaluate import grid_bias, grid_rmse, lake_p, model_rmse  # noqa: E402
from operators.sim.world import World, WorldParams  # noqa: E402
from operators.sim.world_op import DEFAULT_PORTS  # noqa: E402

METHODS = ("none", "density", "sqrt_density", "capped_density", "decluster",
           "stage2_capped_density")


def make_flow(seed: int, out: Path) -> tuple[dict, Path]:
    """The default mission with ``seed``, its own ports and stores under ``out``; (flow, yaml)."""
    src = ROOT / "dataflow.yaml"
    flow = dataflow.read_yaml(src.read_text(), str(src))
    flow["mission"].update(seed=seed, name=f"refined-map-{seed}")
    flow["mission"].pop("report", None)
    ops = flow["operators"]
    ops.pop("viz", None)
    shift = 600 + 20 * seed  # ports apart from the default mission's and each other's
    ops["world"]["with"]["devices"] = {k: v + shift for k, v in DEFAULT_PORTS.items()}
    ops["water"].setdefault("with", {}).update(
        {f"{k}_url": f"socket://127.0.0.1:{DEFAULT_PORTS[k] + shift}"
         for k in ("ph", "do", "ec", "rtd", "turbidity")})
    for name, dev in (("gps", "gps"), ("heading", "heading"), ("sonar", "sonar"),
                      ("motors", "motor")):
        ops[name]["with"]["port"] = f"socket://127.0.0.1:{DEFAULT_PORTS[dev] + shift}"
    zport = 7900 + seed
    for host in flow["hosts"].values():
        for k in ("listen", "connect"):
            if k in host:
                host[k] = [f"tcp/127.0.0.1:{zport}"]
    ops["store-shore"]["with"]["path"] = str(out / "shore.db")
    ops["store-boat"]["with"]["path"] = str(out / "boat.db")
    import yaml

    path = out / "flow.yaml"
    path.write_text(yaml.safe_dump(flow, sort_keys=False))
    return flow, path


def run_mission(seed: int, root: Path) -> tuple[dict, Path, float]:
    """Run (or reuse) one seed's mission; (flow, shore store, wall s or NaN when reused)."""
    out = root / f"seed{seed}"
    out.mkdir(parents=True, exist_ok=True)
    flow, path = make_flow(seed, out)
    db = out / "shore.db"
    if db.exists() and (out / "done").exists():
        return flow, db, float("nan")
    for p in out.glob("*.db*"):
        p.unlink()
    t0 = time.monotonic()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with open(out / "run.log", "w") as log:
        code = subprocess.call([sys.executable, "-m", "oboat.cli", "run", str(path),
                                "--lockstep", "--no-viz"], cwd=ROOT, env=env, stdout=log,
                               stderr=subprocess.STDOUT)
    if code != 0:
        raise SystemExit(f"seed {seed}: the mission exited {code} (see {out / 'run.log'})")
    (out / "done").write_text("")
    return flow, db, time.monotonic() - t0


def judge(seed: int, flow: dict, db: Path, calibration: str) -> dict:
    ops = flow["operators"]
    w = ops["world"]["with"]
    world = World(load_area(flow["mission"]["area"], seed),
                  msgspec.convert(w.get("world") or {}, WorldParams), seed=seed,
                  boat=load_boat(w.get("boat") or flow["mission"].get("boat")))
    params = msgspec.convert(ops["habitat"].get("with") or {}, HabitatParams)
    if calibration:
        params = msgspec.structs.replace(params, calibration=calibration)
    mission = replay_store(db, params, seed=seed, until_final=True)
    store = MissionStore(db, readonly=True)
    try:
        live = {m.version: m for m in store.messages("HabitatModel")}
    finally:
        store.close()
    ds = mission.dataset()
    # The ROIs the habitat logic held at the refined fit: the planner's, stage 2's circles.
    rois = mission.rois.rois if mission.rois is not None else []
    fish = {k: float(ds["label"][ds["stage"] == k].mean()) if (ds["stage"] == k).any()
            else float("nan") for k in (1, 2)}
    survey = ds["stage"] == 1
    rows = {"_": dict(rois=len(rois), fish1=fish[1], fish2=fish[2], cell=params.density_cell_m,
                      density=stage_density(ds["east"][survey], ds["north"][survey],
                                            params.density_cell_m),
                      n1=int((ds["stage"] == 1).sum()), n2=int((ds["stage"] == 2).sum()),
                      live1=model_rmse(world, live[1], rois) if 1 in live else (np.nan,) * 3,
                      live2=model_rmse(world, live[2], rois) if 2 in live else (np.nan,) * 3)}
    names = list(mission.model1.feature_names)
    p1 = lake_p(world, HabitatClassifier.from_message(mission.model1), names)
    s1, bias1 = grid_rmse(world, p1, rois), grid_bias(world, p1, rois)
    for method in METHODS:
        p = lake_p(world, mission.fit_refined(method), names)
        rows[method] = dict(s1=s1, fin=grid_rmse(world, p, rois), bias1=bias1,
                            bias=grid_bias(world, p, rois))
    return rows


def met(s1, fin) -> bool:
    """The issue's target: the refined map no worse than stage 1's over the lake and
    better inside the ROIs (``(lake, hotspots, ROIs)`` RMSEs)."""
    return bool(fin[0] <= s1[0] and fin[2] < s1[2])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="7,3,4,5,6")
    ap.add_argument("--dir", default="/tmp/oboat-refined-map")
    ap.add_argument("--calibration", choices=("", "none", "prior"), default="",
                    help="refit both models with this calibration (default: the mission's)")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    root = Path(args.dir)
    results = {}
    for seed in seeds:
        flow, db, wall = run_mission(seed, root)
        results[seed] = judge(seed, flow, db, args.calibration)
        r = results[seed]["_"]
        print(f"seed {seed}: mission {'reused' if wall != wall else f'{wall:.0f} s wall'}, "
              f"{r['rois']} ROIs, {r['n1']} stage-1 and {r['n2']} stage-2 samples (with "
              f"fish: {r['fish1']:.3f}, {r['fish2']:.3f}; the survey's density "
              f"{r['density']:.1f} per {r['cell']:.0f} m square); the live "
              f"models' RMSE lake | hotspots | ROIs: v1 {fmt3(r['live1'])}, "
              f"v2 {fmt3(r['live2'])}", flush=True)
    print(f"\nRMSE of p_fish against the truth (lake grid | hotspots p > 0.5 | ROIs the "
          f"planner chose), calibration {args.calibration or 'of the mission'}; target: "
          f"refined lake <= stage 1 lake and refined ROIs < stage 1 ROIs")
    print(f"{'seed':>4} {'method':<21} {'stage 1 lake':>12} {'hot':>6} {'ROIs':>6} "
          f"{'refined lake':>13} {'hot':>6} {'ROIs':>6} {'met':>4}")
    for seed in seeds:
        for method in METHODS:
            r = results[seed][method]
            print(f"{seed:4d} {method:<21} {r['s1'][0]:12.3f} {r['s1'][1]:6.3f} "
                  f"{r['s1'][2]:6.3f} {r['fin'][0]:13.3f} {r['fin'][1]:6.3f} "
                  f"{r['fin'][2]:6.3f} {'yes' if met(r['s1'], r['fin']) else 'no':>4}")
    with_rois = [s for s in seeds if results[s]["_"]["rois"] > 0]
    print(f"\nmeans over the {len(with_rois)} seeds with ROIs visited {with_rois}:")
    print(f"{'method':<21} {'stage 1 lake':>12} {'hot':>6} {'ROIs':>6} {'refined lake':>13} "
          f"{'hot':>6} {'ROIs':>6} {'lake ratio':>10} {'hot ratio':>9} {'ROI ratio':>9} "
          f"{'seeds met':>9}  target")
    for method in METHODS:
        s1 = np.mean([results[s][method]["s1"] for s in with_rois], axis=0)
        fin = np.mean([results[s][method]["fin"] for s in with_rois], axis=0)
        n_met = sum(met(results[s][method]["s1"], results[s][method]["fin"]) for s in with_rois)
        print(f"{method:<21} {s1[0]:12.3f} {s1[1]:6.3f} {s1[2]:6.3f} {fin[0]:13.3f} "
              f"{fin[1]:6.3f} {fin[2]:6.3f} {fin[0] / s1[0]:10.2f} {fin[1] / s1[1]:9.2f} "
              f"{fin[2] / s1[2]:9.2f} {n_met:5d}/{len(with_rois)}  "
              + ("met" if met(s1, fin) else "NOT met"))
    # Which way the maps are off: the correction moves the refit's level, mostly.
    print(f"\nmean signed error (map - truth) lake | hotspots | ROIs, means over {with_rois}:")
    bias1 = np.mean([results[s][METHODS[0]]["bias1"] for s in with_rois], axis=0)
    print(f"{'stage 1':<21} {fmt3(bias1, '+.3f')}")
    for method in METHODS:
        bias = np.mean([results[s][method]["bias"] for s in with_rois], axis=0)
        print(f"{method:<21} {fmt3(bias, '+.3f')}")


def fmt3(v, spec: str = ".3f") -> str:
    return " | ".join(f"{x:{spec}}" for x in v)

if __name__ == "__main__":
    main()
