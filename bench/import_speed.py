"""Import speed: a 100k-row sonde CSV (KorEXO layout, with positions) into a mission store.

Prints the time of each step (read the table and build messages, write the
store) and the whole, against the target of 5 s for 100k rows, and the same
for a 10k-row file beside it (the per-row cost should not grow with size).
Beside each, in the same run, a baseline that no import can beat by much:
one ``csv.reader`` pass over the same file (read, decode, split into cells,
``float()`` of every number cell), and the import's times as multiples of
it, so that a loaded machine shows in both (this machine is shared); and
the CPU seconds of the process beside the wall seconds (what a loaded
machine inflates least).

    python3 bench/import_speed.py [--rows 100000]
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from operators.survey import importer  # noqa: E402

HEADER = ("Date (MM/DD/YYYY),Time (HH:mm:ss),Time (Fract. Sec),Site Name,Cond µS/cm,"
          "ODO % sat,ODO mg/L,Turbidity FNU,Temp °C,pH,Chlorophyll µg/L,Depth m,"
          "GPS Latitude °,GPS Longitude °")


def write_csv(path: str, rows: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    t0 = 1622534400  # 2021-06-01T08:00:00Z
    with open(path, "w", encoding="utf-8") as f:
        f.write("KOR Export File\n\n" + HEADER + "\n")
        for i in range(rows):
            ts = time.gmtime(t0 + i // 2)
            f.write(f"{ts.tm_mon:02d}/{ts.tm_mday:02d}/{ts.tm_year},"
                    f"{ts.tm_hour:02d}:{ts.tm_min:02d}:{ts.tm_sec:02d},{0.5 * (i % 2)},Lake,"
                    f"{120 + rng.normal():.2f},{100 + rng.normal():.1f},"
                    f"{9 + rng.normal(0, .1):.2f},"
                    f"{2 + rng.normal():.2f},{15 + rng.normal():.2f},{7.2 + rng.normal(0, .1):.2f},"
                    f"{3 + rng.normal():.2f},{1 + rng.random():.2f},"
                    f"{59.9 + i * 1e-6:.7f},{10.7 + i * 1e-6:.7f}\n")


def baseline_s(path: str) -> float:
    """Seconds of one plain csv.reader pass over the file, every number cell float()ed."""
    t0 = time.perf_counter()
    with open(path, "rb") as fh:
        lines = fh.read().decode("utf-8").splitlines()[3:]
    n = 0
    for row in csv.reader(lines):
        n += len([float(c) for c in row[4:]])
    return time.perf_counter() - t0


def run(rows: int, tmp: str) -> dict[str, float]:
    csv_path = os.path.join(tmp, f"sonde{rows}.csv")
    write_csv(csv_path, rows)
    store = os.path.join(tmp, f"survey{rows}.db")
    base = baseline_s(csv_path)
    c0, t0 = time.process_time(), time.perf_counter()
    res = importer.read_survey_file(csv_path, tz="UTC")
    c1, t1 = time.process_time(), time.perf_counter()
    counts = importer.write_store([res], store, name="bench", boat="b1")
    c2, t2 = time.process_time(), time.perf_counter()
    assert res.counts["water_samples"] == rows and not res.issues, res.counts
    return {"rows": rows, "messages": counts["new"], "read_s": t1 - t0, "write_s": t2 - t1,
            "total_s": t2 - t0, "base_s": base,
            "read_cpu_s": c1 - c0, "write_cpu_s": c2 - c1}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=100_000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="oboat-import-bench-") as tmp:
        small = run(args.rows // 10, tmp)
        big = run(args.rows, tmp)
    print(f"{'rows':>8} {'messages':>9} {'read+messages s':>16} {'store s':>8} {'total s':>8} "
          f"{'us/row':>7} {'csv pass s':>11} {'read/csv':>9} {'store/csv':>10} {'total/csv':>10} "
          f"{'read cpu s':>10} {'store cpu s':>11}")
    for r in (small, big):
        b = r["base_s"]
        print(f"{r['rows']:8d} {r['messages']:9d} {r['read_s']:16.2f} {r['write_s']:8.2f} "
              f"{r['total_s']:8.2f} {1e6 * r['total_s'] / r['rows']:7.1f} {b:11.2f} "
              f"{r['read_s'] / b:8.1f}x {r['write_s'] / b:9.1f}x {r['total_s'] / b:9.1f}x "
              f"{r['read_cpu_s']:10.2f} {r['write_cpu_s']:11.2f}")
    ratio = (big["total_s"] / big["rows"]) / (small["total_s"] / small["rows"])
    print(f"per-row cost {args.rows} vs {args.rows // 10} rows: {ratio:.2f}x")
    print(f"target: {args.rows} rows in <= 5 s: "
          + ("met" if big["total_s"] <= 5.0 * args.rows / 100_000 else "NOT met")
          + f" ({big['total_s']:.2f} s)")


if __name__ == "__main__":
    main()
