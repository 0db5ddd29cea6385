"""Calibration of the habitat model's p_fish on seeded synthetic data, 2-20 % prevalence.

For each prevalence: fish drawn from a known logistic truth of four
standardised fields, the model fitted on 3000 samples and scored on 20000
others. Printed side by side: the balanced fit as it was ("none") and with
the prior correction ("prior"): mean p against the true prevalence (target
within +-20 %) and the calibration slope (target 0.8-1.2), and the share of
samples above the planner's 0.5 threshold and how many of those have fish.

    python3 bench/calibration.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from scipy.optimize import brentq
from scipy.special import expit

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from operators.habitat.model import HabitatClassifier  # noqa: E402
from operators.habitat.validate import calibration_line  # noqa: E402

W = np.array([1.2, -0.8, 1.5, -0.6])
NAMES = ["a", "b", "c", "d"]


def draw(rng, n, b):
    X = rng.normal(size=(n, 4))
    p = expit(b + X @ W)
    return X, (rng.random(n) < p).astype(int), p


def intercept_for(prevalence: float) -> float:
    z = np.random.default_rng(12345).normal(size=(200_000, 4)) @ W
    return brentq(lambda b: expit(b + z).mean() - prevalence, -20, 5)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--n-train", type=int, default=3000)
    args = ap.parse_args()
    print(f"{'prev':>5} {'calib':>6} {'mean p':>7} {'ratio':>6} {'slope':>6} "
          f"{'>0.5':>6} {'fish|>0.5':>9}   (means over {args.seeds} seeds; "
          f"{args.n_train} train, 20000 test)")
    ok_all = True
    for prev in (0.02, 0.05, 0.10, 0.20):
        b = intercept_for(prev)
        for calib in ("none", "prior"):
            rows = []
            for seed in range(args.seeds):
                rng = np.random.default_rng(seed)
                X, y, _ = draw(rng, args.n_train, b)
                Xt, yt, pt = draw(rng, 20_000, b)
                m = HabitatClassifier(NAMES, calibration=calib).fit(X, y)
                p = m.p_fish(Xt)
                slope, _ = calibration_line(yt, p)
                above = p > 0.5
                rows.append((p.mean(), pt.mean(), slope, above.mean(),
                             yt[above].mean() if above.any() else np.nan))
            mp, tp, slope, above, hit = np.nanmean(np.array(rows), axis=0)
            ratio = mp / tp
            if calib == "prior":
                ok_all &= bool(0.8 <= ratio <= 1.2 and 0.8 <= slope <= 1.2)
            print(f"{prev:5.2f} {calib:>6} {mp:7.4f} {ratio:6.2f} {slope:6.2f} "
                  f"{above:6.3f} {hit:9.3f}")
    print("targets (prior): mean p / prevalence in 0.8-1.2, slope in 0.8-1.2: "
          + ("met" if ok_all else "NOT met"))


if __name__ == "__main__":
    main()
