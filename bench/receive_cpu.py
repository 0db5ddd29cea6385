"""CPU a process spends per message it receives, at a sensor-like rate.

A router in this process publishes N small GpsFix messages at a fixed rate
(spaced, not in bursts: at 30x a mission's 5 Hz streams arrive a few hundred
a second, each on its own); a receiver process counts them, and reports the
CPU (user + system) it used from its subscription to the last message. Side
by side in one run, alternating: raw zenoh-python vs an Oboat runtime node,
each with Zenoh's default thread pools and with the pools the launcher gives
operator processes (``oboat.launcher.WORKER_ZENOH_RUNTIME``).

    python3 bench/receive_cpu.py [--n 4000] [--rate 800] [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

KEY = "oboat/b1/sensor/gps"


def receiver(endpoint: str, mode: str, n: int) -> None:
    import zenoh

    from oboat.session import base_config

    conf = base_config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    session = zenoh.open(conf)
    got = [0]
    if mode == "raw":
        def on_sample(sample):
            sample.payload.to_bytes()
            got[0] += 1

        session.declare_subscriber(KEY, on_sample)
    else:
        from oboat.messages import GpsFix
        from oboat.operator import Input, Operator
        from oboat.runtime import Node

        class Sink(Operator):
            inputs = {"gps": Input("sensor/gps", GpsFix)}

            def on_gps(self, msg):
                got[0] += 1

        Node(session, Sink, name="sink", boat="b1", host="shore").start()
    r = resource.getrusage(resource.RUSAGE_SELF)
    cpu0 = r.ru_utime + r.ru_stime
    print("ready", flush=True)
    deadline = time.monotonic() + 120
    while got[0] < n and time.monotonic() < deadline:
        time.sleep(0.02)
    r = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"got": got[0], "cpu_s": r.ru_utime + r.ru_stime - cpu0}), flush=True)
    os._exit(0)  # no teardown: the figure is taken


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--rate", type=float, default=800.0, help="messages per second")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--receiver", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.receiver:
        receiver(args.receiver[0], args.receiver[1], args.n)
        return

    import zenoh
    from rich.console import Console
    from rich.table import Table

    from oboat import codec
    from oboat.launcher import WORKER_ZENOH_RUNTIME
    from oboat.messages import GpsFix
    from oboat.session import base_config

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    conf = base_config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    router = zenoh.open(conf)
    payload = codec.encode(GpsFix(boat="b1", t=1.0, lat_deg=59.91, lon_deg=10.75, fix_quality=1))
    pools = {"default": "()", "worker": WORKER_ZENOH_RUNTIME}
    results: dict[tuple[str, str], list[float]] = {}
    for _ in range(args.rounds):
        for mode in ("raw", "runtime"):
            for pool, spec in pools.items():
                env = dict(os.environ, ZENOH_RUNTIME=spec)
                p = subprocess.Popen([sys.executable, __file__, "--n", str(args.n),
                                      "--receiver", endpoint, mode],
                                     stdout=subprocess.PIPE, text=True, env=env)
                assert p.stdout.readline().strip() == "ready"
                time.sleep(1.0)  # the subscription reaches the router
                pub = router.declare_publisher(KEY)
                t0 = time.monotonic()
                for i in range(args.n):
                    pub.put(payload)
                    wait = t0 + (i + 1) / args.rate - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                out = json.loads(p.stdout.readline())
                p.wait()
                pub.undeclare()
                if out["got"] != args.n:
                    sys.exit(f"{mode}/{pool}: received {out['got']} of {args.n}")
                results.setdefault((mode, pool), []).append(out["cpu_s"] / args.n * 1e6)

    table = Table(title=f"Receiver CPU per message ({args.n} GpsFix at {args.rate:.0f}/s, "
                        f"{args.rounds} rounds, alternating)")
    for col in ("path", "Zenoh pools", "us per message (each round)", "mean", "worker / default"):
        table.add_column(col, justify="right")
    for mode in ("raw", "runtime"):
        base = sum(results[(mode, "default")]) / args.rounds
        for pool in pools:
            vals = results[(mode, pool)]
            mean = sum(vals) / len(vals)
            table.add_row(mode, pool, " ".join(f"{v:.0f}" for v in vals), f"{mean:.0f}",
                          f"{mean / base:.2f}")
    Console(width=150).print(table)
    print(f"worker pools: ZENOH_RUNTIME={WORKER_ZENOH_RUNTIME}")


if __name__ == "__main__":
    main()
