"""CPU per mission second of the default mission: this checkout against an older commit.

The machine's speed drifts by tens of percent within an hour, so two
``bench/mission.py`` runs minutes apart cannot show what a change saved.
This bench runs the default dataflow (``dataflow.yaml``, at its own speedup) of both
checkouts in turn, alternating, for ``--rounds`` rounds, with the stores and
the recording in a temporary directory. In each run it
takes every process's CPU time (user + system, psutil) at two wall times
after launch (``--window``, by default 8 s and 45 s: stage 1's survey, when
every sensor stream and the pilot run), and reads the mission time at both
from the simulator's ClockTicks. It prints each process's CPU milliseconds
per mission second, the mean over the rounds for each checkout, and the ratio.
The older commit is checked out in a temporary git worktree, removed at the end.

    python3 bench/mission_ab.py --against 185958a [--rounds 3] [--window 8 45]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from oboat.worker import worker_of  # noqa: E402

ROUTER = "tcp/127.0.0.1:7447"  # the default dataflow's shore router


class MissionClock:
    """The newest ClockTick's mission time, from a client of the mission's router."""

    def __init__(self):
        import zenoh

        from oboat import codec
        from oboat.messages import ClockTick
        from oboat.session import base_config

        dec = codec.decoder(ClockTick)
        conf = base_config()
        conf.insert_json5("mode", json.dumps("client"))
        conf.insert_json5("connect/endpoints", json.dumps([ROUTER]))
        self.t = None
        self._lock = threading.Lock()

        def on_tick(sample):
            with self._lock:
                self.t = dec.decode(sample.payload.to_bytes()).t

        self.session = zenoh.open(conf)
        self.sub = self.session.declare_subscriber("oboat/*/sim/clock", on_tick)

    def now(self):
        with self._lock:
            return self.t

    def close(self):
        self.sub.undeclare()
        self.session.close()


def cpu_by_process(root: psutil.Process) -> collections.Counter:
    out = collections.Counter()
    for p in [root] + root.children(recursive=True):
        try:
            cpu = p.cpu_times()
            argv = p.cmdline()
        except psutil.Error:
            continue
        w = worker_of(argv)
        name = "launcher" if w is None else f"{w.operator}@{w.host}"
        out[name] += cpu.user + cpu.system
    return out


def wait_port_free(port: int, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            # As a listener would bind it: connections in TIME_WAIT do not count.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
                return
            except OSError:
                time.sleep(0.5)
    sys.exit(f"port {port} still in use")


def bench_flow(checkout: Path, out: Path) -> Path:
    """The checkout's ``dataflow.yaml`` with its stores and recording in ``out``, no report.

    So that the runs leave nothing in the checkout's ``out/`` (where ``oboat
    run`` would rename the user's mission store first).
    """
    import yaml

    from oboat import dataflow

    src = checkout / "dataflow.yaml"
    # The dataflow's own YAML rules: plain YAML 1.1 would read the key "on" as true.
    flow = dataflow.read_yaml(src.read_text(), str(src))
    flow["mission"].pop("report", None)
    for name, op in flow["operators"].items():
        with_ = op.get("with") or {}
        for field in ("path", "save"):  # a recorder's store, the viewer's .rrd
            if field in with_:
                with_[field] = str(out / f"{name}-{Path(with_[field]).name}")
    path = out / "dataflow.yaml"
    path.write_text(yaml.safe_dump(flow, sort_keys=False))
    return path


def run_once(checkout: Path, window: tuple[float, float]) -> tuple[dict, float, float]:
    """CPU ms per mission s by process, mission s and wall s of the window."""
    for port in (7447, 5601, 5604):
        wait_port_free(port)
    env = dict(os.environ, PYTHONPATH=str(checkout))
    out = Path(tempfile.mkdtemp(prefix="oboat-ab-run-"))
    proc = subprocess.Popen([sys.executable, "-m", "oboat.cli", "run",
                             str(bench_flow(checkout, out))],
                            cwd=checkout, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.monotonic()
    clock = None
    try:
        while clock is None:  # the router comes up a moment after the launch
            try:
                clock = MissionClock()
            except Exception:
                if time.monotonic() - t0 > 20.0:
                    raise
                time.sleep(0.5)
        root = psutil.Process(proc.pid)
        while clock.now() is None and time.monotonic() - t0 < 60.0:
            time.sleep(0.2)  # the simulator's first tick
        samples = []
        for at in window:
            time.sleep(max(0.0, t0 + at - time.monotonic()))
            samples.append((cpu_by_process(root), clock.now(), time.monotonic()))
        (a, ma, wa), (b, mb, wb) = samples
        if ma is None or mb is None or mb <= ma:
            sys.exit(f"{checkout}: no mission time in the window ({ma}, {mb})")
        mission_s = mb - ma
        return {k: (b[k] - a.get(k, 0.0)) / mission_s * 1e3 for k in b}, mission_s, wb - wa
    finally:
        if clock is not None:
            clock.close()
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(30)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", required=True, help="the older commit")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--window", type=float, nargs=2, default=(8.0, 45.0))
    args = ap.parse_args()

    from rich.console import Console
    from rich.table import Table

    rev = subprocess.run(["git", "rev-parse", "--short", args.against], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="oboat-ab-")) / rev
    subprocess.run(["git", "worktree", "add", "--detach", "-q", str(tmp), rev], cwd=ROOT,
                   check=True)
    runs: dict[str, list] = {rev: [], "this": []}
    try:
        for r in range(args.rounds):
            for label, checkout in ((rev, tmp), ("this", ROOT)):
                cpu, mission_s, wall_s = run_once(checkout, tuple(args.window))
                runs[label].append((cpu, mission_s, wall_s))
                print(f"round {r + 1} {label}: {sum(cpu.values()):.1f} CPU ms per mission s, "
                      f"{mission_s:.0f} mission s in {wall_s:.1f} wall s "
                      f"({mission_s / wall_s:.1f}x)", flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tmp)], cwd=ROOT)

    def mean(label: str, name: str) -> float:
        return sum(c.get(name, 0.0) for c, _, _ in runs[label]) / len(runs[label])

    names = sorted({k for c, _, _ in runs["this"] for k in c}, key=lambda k: -mean(rev, k))
    table = Table(title=f"CPU ms per mission second, stage 1 ({args.window[0]:.0f}-"
                        f"{args.window[1]:.0f} s after launch), mean of {args.rounds} "
                        f"alternating runs each")
    for col in ("process", f"{rev}", f"this ({head})", "this / old"):
        table.add_column(col, justify="right")
    for name in names:
        old, new = mean(rev, name), mean("this", name)
        table.add_row(name, f"{old:.2f}", f"{new:.2f}", f"{new / old:.2f}" if old else "-")
    old_t = sum(mean(rev, k) for k in names)
    new_t = sum(mean("this", k) for k in names)
    table.add_row("all", f"{old_t:.2f}", f"{new_t:.2f}", f"{new_t / old_t:.2f}")
    Console(width=150).print(table)
    for label in (rev, "this"):
        rtf = [m / w for _, m, w in runs[label]]
        print(f"{label}: real-time factor in the window {' '.join(f'{x:.1f}' for x in rtf)}x; "
              f"at 2 cores this CPU per mission second allows at most "
              f"{2000.0 / (sum(mean(label, k) for k in names)):.0f}x")


if __name__ == "__main__":
    main()
