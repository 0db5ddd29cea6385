"""Does a change leave the missions alone? This checkout against another, side by side.

Runs one ``oboat sweep`` grid (lockstep missions: deterministic) in this
checkout and in ``--against DIR`` (another checkout, e.g. a git worktree of
an older commit) at the same time, one mission at a time each, then prints:

- per mission, whether the two stores hold the same mission, message for
  message: every stored message on the ``sensor/``, ``cmd/``, ``state/``,
  ``plan/`` and ``habitat/`` keys equal by key, type and payload bytes, in
  order (`operators.sim.evaluate.mission_content`, the determinism test's),
  or where they first differ;
- each sweep's paired coarse-to-fine / lawnmower ratios (fish-positive
  samples per km, map RMSE, energy), as ``oboat sweep`` printed them;
- each mission's wall time in both, and the ratio of the totals (the two
  sweeps share the machine, so the ratio is fairer than either figure).

    python3 bench/same_missions.py --against /work/wt-old [--this DIR] [--seeds 0-2]
        [--lakes small]
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from operators.sim.evaluate import mission_content  # noqa: E402


def first_difference(a: list, b: list) -> str:
    """'same' or where ``a`` and ``b`` first differ, on the keys both stores keep.

    A sweep's store keeps only the keys its evaluation reads since 854dbbf
    (the control loop's traffic is not stored): an older checkout's stores
    hold more keys, which are left out of the comparison and counted.
    """
    keys_a, keys_b = {r[0] for r in a}, {r[0] for r in b}
    common = keys_a & keys_b
    a = [r for r in a if r[0] in common]
    b = [r for r in b if r[0] in common]
    only = len(keys_a ^ keys_b)
    note = f", {only} keys kept by one store only left out" if only else ""
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            what = "payload" if x[:2] == y[:2] else "key/type"
            return f"differ at message {i} ({what}: {x[0]} {x[1]} vs {y[0]} {y[1]}){note}"
    if len(a) != len(b):
        return f"differ in length ({len(a)} vs {len(b)} messages){note}"
    return f"same ({len(a)} messages{note})"


def run_dirs(out: Path) -> dict[tuple[str, str, str], Path]:
    """A sweep's run folders by (lake, seed, planner), read from each run's dataflow."""
    found = {}
    for flow_path in sorted((out / "runs").glob("*/dataflow.yaml")):
        flow = yaml.safe_load(flow_path.read_text())
        mode = ((flow["operators"]["planner"].get("with") or {}).get("mode")) or "coarse_to_fine"
        planner = "lawnmower" if mode == "lawnmower" else "c2f"
        # Before mission.area (#21) the lake was the world's parameter.
        lake = flow["mission"].get("area") or flow["operators"]["world"]["with"].get("lake")
        found[(str(lake), str(flow["mission"]["seed"]), planner)] = flow_path.parent
    return found


def sweep(checkout: Path, out: Path, args) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    cmd = [sys.executable, "-m", "oboat.cli", "sweep", "--seeds", args.seeds, "--lakes",
           *args.lakes, "--planners", "c2f", "lawnmower", "--jobs", "1", "--out", str(out)]
    return subprocess.Popen(cmd, cwd=checkout, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="the other checkout")
    ap.add_argument("--this", default=str(ROOT), help="this checkout (default: the bench's own)")
    ap.add_argument("--seeds", default="0-2")
    ap.add_argument("--lakes", nargs="+", default=["small"])
    ap.add_argument("--dir", default="", help="where the sweeps go (default: a temporary folder)")
    args = ap.parse_args()
    this, other = Path(args.this).resolve(), Path(args.against).resolve()
    for checkout in (this, other):
        if not (checkout / "oboat" / "cli.py").is_file():
            print(f"error: {checkout} is not an oboat checkout", file=sys.stderr)
            return 2
    base = Path(args.dir or tempfile.mkdtemp(prefix="oboat-same-"))
    sides = {"this": (this, base / "this"), "other": (other, base / "other")}
    procs = {name: sweep(ck, out, args) for name, (ck, out) in sides.items()}
    printed = {name: p.communicate()[0] for name, p in procs.items()}
    for name, p in procs.items():
        if p.returncode != 0:
            print(printed[name][-3000:])
            print(f"error: the sweep in {sides[name][0]} failed (exit {p.returncode})")
            return 1
    rows = {name: list(csv.DictReader(open(out / "sweep.csv"))) for name, (_, out) in sides.items()}
    print(f"this checkout {this}, other {other}; sweeps in {base}")
    print(f"{'lake':>8} {'seed':>4} {'planner':>9}  {'wall s this':>11} {'other':>7}  mission content")
    dirs = {name: run_dirs(out) for name, (_, out) in sides.items()}
    same = 0
    for a, b in zip(rows["this"], rows["other"]):
        point = (a["lake"], a["seed"], a["planner"])
        assert point == (b["lake"], b["seed"], b["planner"]), (point, b)
        verdict = first_difference(mission_content(dirs["this"][point] / "mission.db"),
                                   mission_content(dirs["other"][point] / "mission.db"))
        same += verdict.startswith("same")
        print(f"{a['lake']:>8} {a['seed']:>4} {a['planner']:>9}  {float(a['wall_s']):11.1f} "
              f"{float(b['wall_s']):7.1f}  {verdict}")
    wall = {n: sum(float(r["wall_s"]) for r in rs) for n, rs in rows.items()}
    print(f"{same} of {len(rows['this'])} missions the same; wall time this / other: "
          f"{wall['this']:.1f} / {wall['other']:.1f} s = {wall['this'] / wall['other']:.3f}")
    for name in sides:
        print(f"-- {name}: what oboat sweep printed")
        for line in printed[name].splitlines():
            if "c2f/lawnmower" in line and " all:" in line:
                print("  " + line.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
