"""oboat sweep: the grid, the pairing, the bootstrap, bad input, and a two-mission sweep."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from oboat.dataflow import read_yaml
from operators.sim import sweep
from operators.sim.evaluate import EVALUATED_KEYS, EVALUATED_TYPES

ROOT = Path(__file__).resolve().parents[2]


def test_seeds_parse_ranges_and_lists_and_refuse_the_rest():
    assert sweep.parse_seeds("0-3,7,2") == [0, 1, 2, 3, 7]
    for bad in ("a", "5-2", "1-x", ""):
        with pytest.raises(sweep.SweepError, match="--seeds"):
            sweep.parse_seeds(bad)


def test_a_grid_is_the_product_and_unknown_lakes_or_planners_are_refused():
    pts = sweep.grid([1, 2], ["small", "demo"], ["c2f", "lawnmower"],
                     [("operators.planner.with.k", [6, 8])])
    assert len(pts) == 16 and len({tuple(sorted(p.items())) for p in pts}) == 16
    with pytest.raises(sweep.SweepError, match="no lake 'demoo'"):
        sweep.grid([1], ["demoo"], ["c2f"], [])
    with pytest.raises(sweep.SweepError, match="no planner 'spiral'"):
        sweep.grid([1], ["demo"], ["spiral"], [])
    with pytest.raises(sweep.SweepError, match="missing.geojson"):
        sweep.grid([1], ["missing.geojson"], ["c2f"], [])


def test_a_grid_point_becomes_a_lockstep_dataflow_with_its_lake_and_planner(tmp_path):
    base = read_yaml((ROOT / "dataflow.yaml").read_text())
    geo = str(ROOT / "dataflows" / "farm-lake.geojson")
    raw = sweep.mission_flow(base, {"lake": geo, "seed": 4, "planner": "lawnmower",
                                    "operators.planner.with.k": 6}, tmp_path)
    ops = raw["operators"]
    assert raw["mission"]["clock"] == "lockstep" and raw["mission"]["seed"] == 4
    assert "viz" not in ops and "store-boat" not in ops  # left out: they do not change the mission
    # The lake is the mission's area, and no operator has one of its own.
    assert raw["mission"]["area"] == geo
    assert not any({"lake", "lake_geojson", "geojson"} & set(op.get("with") or {})
                   for op in ops.values())
    assert ops["planner"]["with"]["mode"] == "lawnmower"
    assert ops["planner"]["with"]["k"] == 6
    assert ops["store-shore"]["with"]["path"] == str(tmp_path / "mission.db")
    # The store keeps what the evaluation reads, not the control loop's traffic.
    assert ops["store-shore"]["with"]["include"] == list(EVALUATED_KEYS)
    assert ops["store-shore"]["with"]["types"] == list(EVALUATED_TYPES)
    assert not any(k.startswith(("sensor/heading", "cmd/thrusters", "state/nav", "**"))
                   for k in ops["store-shore"]["with"]["include"])
    assert sweep.mission_flow(base, {"lake": "big", "seed": 1, "planner": "c2f"},
                              tmp_path)["mission"]["area"] == "big"
    with pytest.raises(sweep.SweepError, match="no operators.nosuch"):
        sweep.mission_flow(base, {"lake": "demo", "seed": 1, "planner": "c2f",
                                  "operators.nosuch.with.k": 1}, tmp_path)


def test_pairs_are_matched_by_lake_seed_and_parameters():
    rows = [{"lake": "a", "seed": s, "planner": pl, "fish_per_km": v}
            for s, pl, v in ((1, "c2f", 6.0), (1, "lawnmower", 2.0), (2, "c2f", 3.0),
                             (2, "lawnmower", 3.0), (3, "c2f", 9.0))]  # seed 3 has no pair
    got = sweep.paired_ratios(rows, "fish_per_km")
    assert sorted(got["a"].tolist()) == [1.0, 3.0] and sorted(got["all"].tolist()) == [1.0, 3.0]


def test_the_bootstrap_interval_holds_the_mean_and_narrows_with_more_pairs():
    rng = np.random.default_rng(5)
    small, large = rng.normal(2.0, 0.5, 10), rng.normal(2.0, 0.5, 400)
    m1, lo1, hi1 = sweep.bootstrap_mean(small)
    m2, lo2, hi2 = sweep.bootstrap_mean(large)
    assert lo1 < m1 < hi1 and lo2 < m2 < hi2
    assert hi2 - lo2 < (hi1 - lo1) / 3  # about sqrt(40) narrower
    assert lo2 < 2.0 < hi2
    assert sweep.bootstrap_mean(small) == (m1, lo1, hi1)  # seeded
    assert all(np.isnan(sweep.bootstrap_mean(np.array([np.nan]))))


def test_bad_input_is_one_line_before_anything_runs(tmp_path):
    for args, match in ((["--lakes", "demoo"], "no lake 'demoo'"),
                        (["--planners", "spiral"], "no planner 'spiral'"),
                        (["--param", "operators.nosuch.with.k=1"], "no operators.nosuch"),
                        (["--dataflow", str(ROOT / "dataflows" / "field.yaml")], "cannot run in lockstep")):
        p = subprocess.run([sys.executable, "-m", "oboat.cli", "sweep", *args, "--out",
                            str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and match in lines[0], p.stderr
        assert not (tmp_path / "out" / "runs").exists()


def test_a_sweep_of_one_pair_writes_its_rows_and_ratio(tmp_path):
    from tests.e2e.test_e2e_lockstep import _lockstep_mission

    flow = _lockstep_mission(tmp_path / "base", "sw")
    out = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "oboat.cli", "sweep", "--dataflow", str(flow),
                        "--seeds", "7", "--lakes", "small", "--jobs", "2", "--out", str(out)],
                       capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert sorted(r["planner"] for r in rows) == ["c2f", "lawnmower"]
    for r in rows:
        assert r["exit_code"] == "0" and float(r["fish_per_km"]) > 0
        assert float(r["distance_km"]) > 0.2 and 0 <= float(r["rmse_lake"]) < 1
    c2f, lawn = sorted(rows, key=lambda r: r["planner"])
    ratio = float(c2f["fish_per_km"]) / float(lawn["fish_per_km"])
    assert f"{ratio:.3f}" in p.stdout  # the printed paired ratio is this pair's
    assert "Paired ratios" in (out / "sweep.html").read_text()
