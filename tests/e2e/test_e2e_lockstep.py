"""Whole missions in lockstep: the same seed gives the same mission, and the
default dataflow runs end to end (each run is its own ``oboat run --lockstep``
process, so that nothing but the seed is shared, string hashing included)."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import msgspec
import yaml

from operators.sim.evaluate import EVALUATED_KEYS, EVALUATED_TYPES, evaluate_mission, mission_content
from operators.sim.missions import write_mission

ROOT = Path(__file__).resolve().parents[2]
#: Pilot events that mean something went wrong on the boat.
FAULT_EVENTS = ("failsafe", "thruster_failure", "low_battery")


def _lockstep_mission(tmp: Path, name: str, judge: bool = False) -> Path:
    m = write_mission(tmp, name=name)
    raw = yaml.safe_load(m.path.read_text())
    raw["mission"]["clock"] = "lockstep"
    if judge:  # a store as a sweep keeps it: only what the evaluation reads
        raw["operators"]["store-judge"] = {
            "run": "operators.recorder.recorder_op", "on": "shore",
            "with": {"path": str(tmp / f"{name}-judge.db"), "include": list(EVALUATED_KEYS),
                     "types": list(EVALUATED_TYPES)}}
    # The default dataflow's rates (2 Hz GPS, 0.1 s physics): what the CI budget allows.
    raw["operators"]["world"]["with"].update(gps_period_s=0.5, truth_period_s=1.0)
    raw["operators"]["world"]["with"].setdefault("world", {})["physics_dt_s"] = 0.1
    m.path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return m.path


def _oboat_run(path: Path, *args: str, timeout_s: float = 240) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "oboat.cli", "run", str(path), *args],
                          cwd=path.parent, capture_output=True, text=True, timeout=timeout_s)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _events(db: Path) -> list[tuple[str, str]]:
    import msgspec

    from oboat.messages import Event

    with sqlite3.connect(db) as c:
        rows = c.execute("SELECT payload FROM messages WHERE type = 'Event' ORDER BY id").fetchall()
    evs = [msgspec.msgpack.decode(p, type=Event) for (p,) in rows]
    return [(e.kind, e.text) for e in evs]


def test_two_lockstep_runs_of_one_seed_store_the_same_mission(tmp_path):
    stores = []
    # Run a keeps its stores in its own process, run b in the sink process.
    for run, args in (("a", ("--one-process",)), ("b", ())):
        path = _lockstep_mission(tmp_path / run, "ls", judge=True)
        out = _oboat_run(path, *args).stdout
        assert "stage 4 done" in out, out[-2000:]
        assert ("sink process (its own core)" in out) == (run == "b"), out[-2000:]
        stores.append((tmp_path / run / "ls-shore.db", tmp_path / run / "ls-boat.db"))
    for i, side in enumerate(("shore", "boat")):
        a, b = mission_content(stores[0][i]), mission_content(stores[1][i])
        assert len(a) > 5000, f"{side} store too small to mean anything: {len(a)}"
        types = {t for _, t, _ in a}
        assert {"GpsFix", "WaterSample", "ThrusterCommand" if side == "boat" else "Route",
                "NavState", "StagePlan", "HabitatModel", "SitePredictions"} <= types
        first = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), None)
        assert first is None and len(a) == len(b), (
            f"{side} stores differ at row {first}: {a[first][:2] if first is not None else ''} "
            f"({len(a)} vs {len(b)} rows)")
    faults = [e for e in _events(stores[0][1]) if e[0] in FAULT_EVENTS]
    assert faults == [], f"failsafes on a healthy mission: {faults}"
    # The sweep's store (evaluated keys and types only) judges the mission as the
    # whole shore store does, with a fraction of its rows.
    from oboat import dataflow as df
    from operators.sim.sweep import mission_world

    world = mission_world(df.load(path))
    whole = evaluate_mission(stores[1][0], world)
    judged = evaluate_mission(tmp_path / "b" / "ls-judge.db", world)
    assert whole.n_samples > 100 and whole.rois_found > 0
    assert msgspec.json.encode(judged) == msgspec.json.encode(whole)  # NaN as null
    with sqlite3.connect(tmp_path / "b" / "ls-judge.db") as c:
        kept = {t for (t,) in c.execute("SELECT DISTINCT type FROM messages")}
    assert {"TruePose", "WaterSample", "HabitatModel"} <= kept <= set(EVALUATED_TYPES)


def test_the_default_dataflow_runs_end_to_end_in_lockstep(tmp_path):
    text = (ROOT / "dataflow.yaml").read_text().replace("out/", f"{tmp_path}/")
    path = tmp_path / "dataflow.yaml"
    path.write_text(text)
    out = _oboat_run(path, "--lockstep", timeout_s=300).stdout
    assert "stage 4 done" in out, out[-3000:]
    assert (tmp_path / "report" / "report.html").exists()
    assert (tmp_path / "demo-lake.rrd").stat().st_size > 100_000
    faults = [e for e in _events(tmp_path / "demo-lake-boat.db") if e[0] in FAULT_EVENTS]
    assert faults == [], f"failsafes on a healthy mission: {faults}"
