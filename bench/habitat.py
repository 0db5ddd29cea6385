"""Habitat benchmark: model fit and prediction time at 10k and 100k samples, map time per ROI.

Run: python3 bench/habitat.py

Data: a seeded synthetic lake (smooth random fields, known logistic truth),
the same generator as the tests. Times are wall-clock medians of a few runs
on this machine; the ratios between rows are measured in the same run.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from oboat.messages import Roi  # noqa: E402
from operators.habitat.labels import label_samples  # noqa: E402
from operators.habitat.model import HabitatClassifier  # noqa: E402
from operators.habitat.surface import fit_probability_map  # noqa: E402
from operators.habitat.detect import detect_fish  # noqa: E402
from operators.habitat.validate import compare_cv, spatial_blocks  # noqa: E402
from operators.sim.synthetic_habitat import (FEATURES, FRAME, Lake, make_echogram, match_detections,  # noqa: E402
                                 sample_route, zigzag)


def median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> None:
    lake = Lake(0, w=(3.0, -2.0, 4.0, -1.6), b=-3.0)
    rng = np.random.default_rng(0)
    console = Console()

    fit_table = Table(title="Habitat model: fit and predict (median of runs)")
    for col in ("samples", "label s", "fit s", "predict s", "predict µs/sample",
                "fit ratio vs 10k"):
        fit_table.add_column(col, justify="right")
    base_fit = None
    for n in (10_000, 100_000):
        e = rng.uniform(0, 300, n)
        nn = rng.uniform(0, 200, n)
        X = lake.fields(e, nn)
        y = (rng.random(n) < lake.p_fish(e, nn)).astype(int)
        ts = np.sort(rng.uniform(0, 10 * n, n))
        te = ts[y == 1] + rng.uniform(-0.5, 0.5, int(y.sum())) + 3.0
        reps = 5 if n <= 10_000 else 3
        t_label = median_time(lambda: label_samples(ts, te, 1.0, offset_s=3.0), reps)
        model = HabitatClassifier(FEATURES)
        t_fit = median_time(lambda: model.fit(X, y), reps)
        t_pred = median_time(lambda: model.p_fish(X), reps)
        base_fit = base_fit or t_fit
        fit_table.add_row(f"{n:,}", f"{t_label:.4f}", f"{t_fit:.3f}", f"{t_pred:.4f}",
                          f"{1e6 * t_pred / n:.3f}", f"{t_fit / base_fit:.1f}x")
    console.print(fit_table)

    model = HabitatClassifier(FEATURES).fit(X, y)
    map_table = Table(title="Probability map per ROI (radius 30 m, GP on each of 4 fields "
                            "+ 64 Monte Carlo draws)")
    for col in ("samples in ROI", "GP points used", "cell m", "cells", "map s"):
        map_table.add_column(col, justify="right")
    for dt_s, max_points, cell_m in ((4.0, 150, 5.0), (2.0, 300, 5.0), (1.0, 600, 5.0),
                                     (2.0, 300, 2.0)):
        ce, cn = 150.0, 100.0
        _, ee, nn2 = sample_route(zigzag(ce - 28, cn - 28, ce + 28, cn + 28, 8), 1.5, dt_s)
        Xr = lake.fields(ee, nn2)
        lat, lon = FRAME.to_geodetic(ce, cn)
        roi = Roi(roi_id=1, lat_deg=float(lat), lon_deg=float(lon), radius_m=30.0)
        out = {}

        def fit_map():
            out["m"] = fit_probability_map(model, FRAME, roi, ee, nn2, Xr, cell_m=cell_m,
                                           boat="b1", t=0.0, max_points=max_points)

        t_map = median_time(fit_map, 3)
        m = out["m"]
        map_table.add_row(f"{ee.size}", f"{min(ee.size, max_points)}", f"{cell_m:g}",
                          f"{m.nx * m.ny}", f"{t_map:.2f}")
    console.print(map_table)
    quality_tables(console)
    console.print(f"cpu count {os.cpu_count()}, load average "
                  f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}")


def quality_tables(console: Console) -> None:
    """Detection and validation quality on the seeded synthetic data (not timings)."""
    det_table = Table(title="Fish detection on synthetic echograms (2000 pings, 250 fish)")
    for col in ("seed", "noise sd dB", "recall", "false fraction", "detect s"):
        det_table.add_column(col, justify="right")
    for seed, sd in ((0, 2.0), (1, 3.0), (2, 3.5)):
        t, amp, fish, _ = make_echogram(seed, noise_sd_db=sd)
        t0 = time.perf_counter()
        det = detect_fish(t, amp, 0.05)
        dt = time.perf_counter() - t0
        found, false = match_detections(det, fish, t, 0.05)
        det_table.add_row(str(seed), f"{sd:g}", f"{found / len(fish):.3f}",
                          f"{false / max(1, len(det)):.3f}", f"{dt:.2f}")
    console.print(det_table)

    cv_table = Table(title="Grouped (50 m blocks) vs random 5-fold CV, stage-1 zig-zag")
    for col in ("lake", "samples", "AUC grouped", "AUC random", "Brier grouped",
                "Brier random"):
        cv_table.add_column(col, justify="right")
    for seed, patch in ((0, False), (1, False), (1, True)):
        lake = Lake(seed, w=(3.0, -2.0, 4.0, -1.6), b=-3.0)
        rng = np.random.default_rng(seed + 100)
        _, e, n = sample_route(zigzag(0, 0, 300, 200, 11), 1.5, 3.0)
        X = lake.fields(e, n)
        y = (rng.random(e.size) < lake.p_fish(e, n)).astype(int)
        if patch:  # fish the fields do not explain, in one 40 m patch
            inside = np.hypot(e - 220, n - 60) < 40
            y = np.where(inside, (rng.random(y.size) < 0.9).astype(int), y)
        res = compare_cv(X, y, spatial_blocks(e, n, 50.0))
        g, r = res["cv_grouped"][0], res["cv_random"][0]
        cv_table.add_row(f"{seed}{' + patch' if patch else ''}", str(y.size),
                         f"{g['auc']:.3f}", f"{r['auc']:.3f}", f"{g['brier']:.3f}",
                         f"{r['brier']:.3f}")
    console.print(cv_table)


if __name__ == "__main__":
    main()
