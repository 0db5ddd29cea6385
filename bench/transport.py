"""Operator -> operator latency and throughput: the Oboat runtime vs raw zenoh-python.

Both paths run in the same conditions, side by side in one run: a Zenoh
router in this process on a loopback port, a sender process and a receiver
process, 200-byte ``Ping`` messages encoded with msgspec (the raw path
encodes and decodes the same way, so the difference is the runtime itself).
Latency is one-way: the sender stamps ``time.monotonic_ns()`` (a clock shared
by all processes of the machine), the receiver subtracts it on arrival.

A third pair, plain TCP (one loopback socket, Nagle off, no router, no
Zenoh), sends the same 200-byte messages with the same send loop: the
machine's own floor for one process waking another. Its p99 shows how much
of a tail is the scheduler's, not Zenoh's or the runtime's.

    python3 bench/transport.py [--rate-msgs 1000] [--burst-msgs 5000] [--tput-msgs 50000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from oboat import codec  # noqa: E402
from oboat.messages import Ping  # noqa: E402
from oboat.operator import Input, Operator, Output  # noqa: E402

KEY = "oboat/b1/bench/ping"
PAYLOAD = 200  # bytes on the wire per message, filler included


def _filler() -> bytes:
    base = len(codec.encode(Ping(boat="b1", t=0.0, seq=0, sent_ns=time.monotonic_ns())))
    return b"x" * max(0, PAYLOAD - base - 2)


class BenchSink(Operator):
    inputs = {"ping": Input("bench/ping", Ping)}

    def start(self):
        self.lat_ns = []
        self.seqs = []

    def on_ping(self, msg: Ping):
        now = time.monotonic_ns()
        if not self.seqs:
            self.first_ns = now
        self.last_ns = now
        self.lat_ns.append(now - msg.sent_ns)
        self.seqs.append(msg.seq)


class BenchSource(Operator):
    outputs = {"ping": Output("bench/ping", Ping)}


def _send_loop(send, n: int, rate_hz: float) -> None:
    filler = _filler()
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    t_next = time.perf_counter()
    for seq in range(1, n + 1):
        if period:
            t_next += period
            # Sleep most of the period, spin the last millisecond: sleep()
            # alone would blur the 10 ms period, spinning alone steals a core.
            lead = t_next - time.perf_counter() - 0.001
            if lead > 0:
                time.sleep(lead)
            while time.perf_counter() < t_next:
                pass
        send(seq, filler)


def role_main(args) -> None:
    """A child process: runtime or raw, sender or receiver."""
    import zenoh

    from oboat.runtime import Node
    from oboat.session import open_client

    session = None if args.role.endswith("-tcp") else open_client([args.endpoint])
    out = Path(args.out)
    if args.role == "recv-runtime":
        node = Node(session, BenchSink, name="sink", boat="b1", host="bench").start()
        op = node.operator
        out.with_suffix(".ready").write_text("1")
        _wait_count(lambda: len(op.seqs), args.n, args.timeout)
        with op.lock:
            res = {"lat_ns": list(op.lat_ns), "seqs": list(op.seqs), "arr_ns": [op.first_ns, op.last_ns]}
        node.close()
    elif args.role == "recv-raw":
        lat, seqs, arr = [], [], [0, 0]
        dec = codec.decoder(Ping)

        def cb(sample):
            msg = dec.decode(sample.payload.to_bytes())
            now = time.monotonic_ns()
            if not seqs:
                arr[0] = now
            arr[1] = now
            lat.append(now - msg.sent_ns)
            seqs.append(msg.seq)

        sub = session.declare_subscriber(KEY, cb)
        out.with_suffix(".ready").write_text("1")
        _wait_count(lambda: len(seqs), args.n, args.timeout)
        res = {"lat_ns": list(lat), "seqs": list(seqs), "arr_ns": arr}
        sub.undeclare()
    elif args.role == "send-runtime":
        node = Node(session, BenchSource, name="source", boat="b1", host="bench").start()
        op = node.operator
        time.sleep(0.5)  # let the route to the receiver settle
        _send_loop(lambda seq, f: op.publish("ping", Ping(boat="b1", t=0.0, seq=seq,
                                                          sent_ns=time.monotonic_ns(), data=f)),
                   args.n, args.rate)
        res = {}
        time.sleep(0.5)
        node.close()
    elif args.role == "recv-tcp":
        import socket
        import struct

        srv = socket.create_server(("127.0.0.1", 0))
        out.with_suffix(".port").write_text(str(srv.getsockname()[1]))
        out.with_suffix(".ready").write_text("1")
        srv.settimeout(args.timeout)
        conn, _ = srv.accept()
        lat, seqs, arr, buf = [], [], [0, 0], b""
        deadline = time.monotonic() + args.timeout
        while len(seqs) < args.n and time.monotonic() < deadline:
            data = conn.recv(65536)
            if not data:
                break
            now = time.monotonic_ns()
            buf += data
            while len(buf) >= PAYLOAD:
                sent_ns, seq = struct.unpack_from("<qq", buf)
                buf = buf[PAYLOAD:]
                if not seqs:
                    arr[0] = now
                arr[1] = now
                lat.append(now - sent_ns)
                seqs.append(seq)
        res = {"lat_ns": lat, "seqs": seqs, "arr_ns": arr}
        conn.close()
        srv.close()
    elif args.role == "send-tcp":
        import socket
        import struct

        port = int(Path(args.out.replace("send-", "recv-")).with_suffix(".port").read_text())
        conn = socket.create_connection(("127.0.0.1", port))
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        pad = b"x" * (PAYLOAD - 16)
        _send_loop(lambda seq, f: conn.sendall(struct.pack("<qq", time.monotonic_ns(), seq) + pad),
                   args.n, args.rate)
        res = {}
        conn.close()
    elif args.role == "send-raw":
        pub = session.declare_publisher(
            KEY, encoding=zenoh.Encoding(codec.encoding_name(Ping)),
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        time.sleep(0.5)
        _send_loop(lambda seq, f: pub.put(codec.encode(Ping(boat="b1", t=0.0, seq=seq,
                                                            sent_ns=time.monotonic_ns(), data=f))),
                   args.n, args.rate)
        res = {}
        time.sleep(0.5)
        pub.undeclare()
    else:
        raise SystemExit(f"unknown role {args.role}")
    if session is not None:
        session.close()
    out.write_text(json.dumps(res))


def _wait_count(count, n, timeout_s):
    deadline = time.monotonic() + timeout_s
    while count() < n and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)  # stragglers


def run_pair(endpoint: str, kind: str, n: int, rate: float, timeout: float, tmp: Path) -> dict:
    out_r = tmp / f"recv-{kind}-{rate}.json"
    out_s = tmp / f"send-{kind}-{rate}.json"
    ready = out_r.with_suffix(".ready")
    base = [sys.executable, __file__, "--endpoint", endpoint, "--n", str(n), "--rate", str(rate),
            "--timeout", str(timeout)]
    recv = subprocess.Popen(base + ["--role", f"recv-{kind}", "--out", str(out_r)])
    deadline = time.monotonic() + 20
    while not ready.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    t0 = time.perf_counter()
    send = subprocess.Popen(base + ["--role", f"send-{kind}", "--out", str(out_s)])
    send.wait()
    recv.wait()
    wall = time.perf_counter() - t0
    res = json.loads(out_r.read_text())
    lat = np.array(res["lat_ns"], dtype=float) / 1e6
    seqs = np.array(res["seqs"])
    lost = n - len(set(seqs.tolist()))
    return {"n": n, "received": len(seqs), "lost": lost,
            "in_order": bool(np.all(np.diff(seqs) > 0)) if len(seqs) > 1 else True,
            "p50_ms": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
            "p99_ms": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
            "wall_s": wall,
            "msg_s": (len(seqs) - 1) / max(1e-9, (res["arr_ns"][1] - res["arr_ns"][0]) / 1e9)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--role")
    ap.add_argument("--endpoint")
    ap.add_argument("--out")
    ap.add_argument("--n", type=int, default=0)
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--rate-msgs", type=int, default=1000)
    ap.add_argument("--burst-msgs", type=int, default=5000)
    ap.add_argument("--tput-msgs", type=int, default=50000)
    args = ap.parse_args()
    if args.role:
        role_main(args)
        return

    from rich.console import Console
    from rich.table import Table

    from oboat.testing import Router

    router = Router()
    con = Console(width=150)
    con.print(f"router in this process on {router.endpoint}; {os.cpu_count()} cores; "
              f"{PAYLOAD}-byte messages")
    rows = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for label, n, rate in (("100 Hz", args.rate_msgs, 100.0),
                               ("flat out", args.burst_msgs, 0.0),
                               ("throughput", args.tput_msgs, 0.0)):
            for kind in ("raw", "runtime") + (("tcp",) if label != "throughput" else ()):
                rows[(label, kind)] = run_pair(router.endpoint, kind, n, rate, 120.0, tmp)
                r = rows[(label, kind)]
                con.print(f"  {label:<10} {kind:<8} received {r['received']}/{r['n']}")
    router.close()

    t = Table(title="operator -> operator, one way (ms)")
    for c in ("case", "raw p50", "runtime p50", "p50 ratio", "raw p99", "runtime p99", "p99 ratio",
              "lost (raw/runtime)", "plain TCP p50", "plain TCP p99"):
        t.add_column(c)
    for label in ("100 Hz", "flat out"):
        r, o, f = rows[(label, "raw")], rows[(label, "runtime")], rows[(label, "tcp")]
        t.add_row(label, f"{r['p50_ms']:.3f}", f"{o['p50_ms']:.3f}", f"{o['p50_ms'] / r['p50_ms']:.2f}",
                  f"{r['p99_ms']:.3f}", f"{o['p99_ms']:.3f}", f"{o['p99_ms'] / r['p99_ms']:.2f}",
                  f"{r['lost']}/{o['lost']}", f"{f['p50_ms']:.3f}", f"{f['p99_ms']:.3f}")
    con.print(t)
    t2 = Table(title="sustained reliable throughput")
    for c in ("path", "messages", "received", "lost", "in order", "msg/s"):
        t2.add_column(c)
    for kind in ("raw", "runtime"):
        r = rows[("throughput", kind)]
        rate = r["msg_s"]  # first to last arrival at the receiver
        t2.add_row(kind, str(r["n"]), str(r["received"]), str(r["lost"]), str(r["in_order"]),
                   f"{rate:,.0f}")
    con.print(t2)
    o100 = rows[("100 Hz", "runtime")]
    r100 = rows[("100 Hz", "raw")]
    tput = rows[("throughput", "runtime")]
    checks = [
        ("runtime p50 <= 1.2x raw (100 Hz)", o100["p50_ms"] <= 1.2 * r100["p50_ms"]),
        ("runtime p99 < 2 ms (100 Hz)", o100["p99_ms"] < 2.0),
        (">= 20,000 msg/s with 0 lost", tput["msg_s"] >= 20000 and tput["lost"] == 0),
    ]
    for name, ok in checks:
        con.print(f"target {name}: {'MET' if ok else 'NOT MET'}")


if __name__ == "__main__":
    main()
