"""Preferential sampling: the refined (stage-2) model against the simulator's truth.

Stage 1 is a zig-zag over a 300 x 200 m lake; stage 2 samples four ROIs
(30 m circles around the stage-1 model's hot sites) densely. Fish are drawn
from a known logistic truth of four water fields (operators/sim/synthetic_habitat.py).
The refined model is fitted on all samples: unweighted, with inverse
sampling-density weights (each 20 m cell weighs the
same, ``operators.habitat.validate.density_weights``) and with their square
root (half-way); each prior-calibrated, and the stage-1 and refined models
also uncalibrated (the balanced fit, the live operator's default). Printed
per scenario, means over seeds: the mean absolute error of p_fish against
the truth over the whole lake grid and inside the ROIs, and whether each
refined model meets the target (no worse than stage 1 over the lake,
better inside the ROIs). The same judged on simulated missions, with every
correction the habitat operator offers: bench/refined_map.py.

Scenarios: "specified" (the model sees the four fields the truth uses) and
"one missing" (it sees three: the fourth leaves a spatial residual, as real
habitat always does).

    python3 bench/preferential.py [--seeds 6] [--cell-m 20]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from operators.habitat.model import HabitatClassifier  # noqa: E402
from operators.habitat.validate import density_weights  # noqa: E402
from operators.sim.synthetic_habitat import Lake, sample_route, zigzag  # noqa: E402

NAMES = ["ph", "temp_c", "do_mgl", "turbidity_ntu"]


def run(seed: int, cols: list[int], cell_m: float) -> dict[str, tuple[float, float]]:
    from sklearn.cluster import KMeans

    lake = Lake(seed, w=(1.5, -1.0, 2.0, -0.8), b=-2.5)
    rng = np.random.default_rng(seed + 7)
    _, e1, n1 = sample_route(zigzag(0, 0, 300, 200, 11), 1.5, 3.0)
    X1 = lake.fields(e1, n1)
    y1 = (rng.random(e1.size) < lake.p_fish(e1, n1)).astype(int)
    names = [NAMES[c] for c in cols]
    m1 = HabitatClassifier(names).fit(X1[:, cols], y1)
    m1_raw = HabitatClassifier(names, calibration="none").fit(X1[:, cols], y1)
    p1 = m1.p_fish(X1[:, cols])
    hot = p1 >= np.quantile(p1, 0.9)
    centres = KMeans(4, n_init=4, random_state=0).fit(np.column_stack([e1[hot], n1[hot]])) \
        .cluster_centers_
    e2, n2 = [], []
    for cx, cy in centres:
        _, ee, nn = sample_route(zigzag(cx - 30, cy - 30, cx + 30, cy + 30, 8), 1.5, 1.0)
        keep = np.hypot(ee - cx, nn - cy) <= 30
        e2.append(ee[keep])
        n2.append(nn[keep])
    e2, n2 = np.concatenate(e2), np.concatenate(n2)
    X2 = lake.fields(e2, n2)
    y2 = (rng.random(e2.size) < lake.p_fish(e2, n2)).astype(int)
    e, n = np.concatenate([e1, e2]), np.concatenate([n1, n2])
    X, y = np.vstack([X1, X2])[:, cols], np.concatenate([y1, y2])
    plain = HabitatClassifier(names).fit(X, y)
    raw = HabitatClassifier(names, calibration="none").fit(X, y)
    w = density_weights(e, n, cell_m)
    weighted = HabitatClassifier(names).fit(X, y, sample_weight=w)
    sw = np.sqrt(w) / np.sqrt(w).mean()
    tempered = HabitatClassifier(names).fit(X, y, sample_weight=sw)
    tempered_raw = HabitatClassifier(names, calibration="none").fit(X, y, sample_weight=sw)
    ge, gn = np.meshgrid(np.arange(0, 300, 5.0), np.arange(0, 200, 5.0))
    ge, gn = ge.ravel(), gn.ravel()
    truth = lake.p_fish(ge, gn)
    G = lake.fields(ge, gn)[:, cols]
    in_roi = np.zeros(ge.size, bool)
    for cx, cy in centres:
        in_roi |= np.hypot(ge - cx, gn - cy) <= 30
    out = {}
    for name, m in (("stage 1", m1), ("refined", plain), ("refined, weighted", weighted),
                    ("refined, sqrt weights", tempered), ("stage 1, uncalibrated", m1_raw),
                    ("refined, uncalibrated", raw),
                    ("refined, sqrt, uncal.", tempered_raw)):
        err = np.abs(m.p_fish(G) - truth)
        out[name] = (float(err.mean()), float(err[in_roi].mean()))
    out["_n"] = (float(len(y1)), float(len(y2)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--cell-m", type=float, default=20.0)
    args = ap.parse_args()
    for label, cols in (("specified", [0, 1, 2, 3]), ("one missing", [0, 1, 2])):
        runs = [run(s, cols, args.cell_m) for s in range(args.seeds)]
        n1, n2 = np.mean([r["_n"] for r in runs], axis=0)
        print(f"{label}: {args.seeds} seeds, {n1:.0f} stage-1 and {n2:.0f} stage-2 samples, "
              f"density cell {args.cell_m:g} m")
        print(f"  {'model':<22} {'MAE lake':>9} {'MAE in ROIs':>12}")
        res = {}
        for name in ("stage 1", "refined", "refined, weighted", "refined, sqrt weights",
                     "stage 1, uncalibrated", "refined, uncalibrated", "refined, sqrt, uncal."):
            lake_err, roi_err = np.mean([r[name] for r in runs], axis=0)
            res[name] = (lake_err, roi_err)
            print(f"  {name:<22} {lake_err:9.4f} {roi_err:12.4f}")
        s1 = res["stage 1"]
        for name in ("refined", "refined, weighted", "refined, sqrt weights"):
            r = res[name]
            print(f"  target for {name!r} (lake <= stage 1, ROIs < stage 1): "
                  + ("met" if r[0] <= s1[0] and r[1] < s1[1] else "NOT met"))

if __name__ == "__main__":
    main()
