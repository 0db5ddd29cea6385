"""Throughput of the device parsers: NMEA (gpsd's real captures), EZO replies, Modbus frames,
Ping1D profiles.

Run: python3 bench/parsers.py
"""

from __future__ import annotations

import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from operators.sensors.ezo import EzoFramer
from operators.sensors.modbus import parse_read_response, with_crc
from operators.sensors import ping1d
from operators.sensors.nmea import FixMerger, NmeaDecoder, NmeaFramer
from operators.sensors.ping2 import Ping2Reader

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "nmea"


def rate(fn, data, n_lines: int, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(data)
        best = min(best, time.perf_counter() - t0)
    return n_lines / best


def main() -> None:
    caps = sorted(DATA.glob("*.log"))
    raw = b"".join(b"".join(ln for ln in p.read_bytes().splitlines(keepends=True)
                            if not ln.startswith(b"#")) for p in caps)
    nmea = raw * 20
    n_nmea = sum(1 for ln in nmea.splitlines() if ln.startswith(b"$"))

    def frame(d):
        NmeaFramer().feed(d)

    def decode(d):
        NmeaDecoder().feed(d)

    def merge(d):
        m = FixMerger()
        for r in NmeaDecoder().feed(d):
            m.add(r)

    ezo = b"".join([b"7.825\r*OK\r", b"1413.00,763.02,0.90,1.001\r*OK\r", b"*ER\r", b"8.41\r*OK\r"]) * 5000
    n_ezo = ezo.count(b"\r")

    def ezo_parse(d):
        EzoFramer().feed(d)

    frames = [with_crc(bytes([1, 3, 4, i & 0xFF, 7, 0, 200])) for i in range(20000)]

    def modbus(fs):
        for f in fs:
            parse_read_response(f, 1, 3, 2)

    profile = ping1d.build_message(ping1d.PROFILE, distance=4200, confidence=100, scan_length=6000,
                                   gain_setting=2, profile_data=bytes(range(200)))
    pings = profile * 2000

    def ping1d_parse(d):
        p = Ping2Reader()
        for m in ping1d.Ping1dFramer().feed(d):
            p.feed(m, "b1", 0.0)

    rows = [
        ("NMEA framing + checksum", f"{len(caps)} captures x20", n_nmea, rate(frame, nmea, n_nmea)),
        ("NMEA framing + decoding", f"{len(caps)} captures x20", n_nmea, rate(decode, nmea, n_nmea)),
        ("NMEA decode + fix merger", f"{len(caps)} captures x20", n_nmea, rate(merge, nmea, n_nmea)),
        ("EZO reply framing + parsing", "4 reply kinds", n_ezo, rate(ezo_parse, ezo, n_ezo)),
        ("Modbus read reply (CRC + parse)", "2-register replies", len(frames),
         rate(modbus, frames, len(frames))),
        ("Ping1D framing + profile -> Depth/EchoPing", "236-byte profiles", 2000,
         rate(ping1d_parse, pings, 2000)),
    ]
    t = Table(title="bench/parsers.py — lines (frames) per second, best of 3")
    for col in ("parser", "input", "lines", "lines/s"):
        t.add_column(col, justify="right" if col in ("lines", "lines/s") else "left")
    for name, what, n, r in rows:
        t.add_row(name, what, str(n), f"{r:,.0f}")
    Console().print(t)
    base = rows[0][3]
    print("ratios to NMEA framing: " + ", ".join(f"{n}: {r / base:.2f}" for n, _, _, r in rows[1:]))


if __name__ == "__main__":
    main()
