"""Latency of the GPS driver: from the last byte of a receiver's cycle to the GpsFix.

Runs the real ``operators.sensors.gps`` operator (in-process harness) on a
``socket://`` port fed by a local serial server, three receiver behaviours:

- steady: RMC VTG GGA every cycle (GGA is learned as the cycle ender);
- rotating: one position sentence per cycle, RMC / GLL+VTG / GGA+ZDA (no
  stable ender: published when the line goes quiet for one read timeout);
- 10 Hz GGA + 1 Hz RMC after the GGA of the same second: the latency of the
  whole-second fix that carries speed (the amended epoch).

Wall-clock milliseconds (median and max of N cycles). Run: python3 bench/gps_latency.py
"""

from __future__ import annotations

import calendar
import statistics
import threading
import time

from rich.console import Console
from rich.table import Table

from oboat.harness import Harness
from operators.sensors import gps
from operators.sensors.nmea import nmea_checksum
from operators.sim.serial_server import SerialServer

N_CYCLES = 15
GAP_S = 0.3  # quiet time between two cycles (wall)
POS = "5213.1439,N,02100.6511,E"


def s(body: str) -> bytes:
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


def steady(k: int) -> list[bytes]:
    t = f"1200{k:02d}.00"
    return [s(f"GPRMC,{t},A,{POS},5.0,90.0,160305,,,A") + s("GPVTG,90.0,T,,M,5.0,N,9.3,K,A")
            + s(f"GPGGA,{t},{POS},1,08,1.0,10.0,M,,M,,")]


def rotating(k: int) -> list[bytes]:
    t = f"1200{k:02d}"
    return [[s(f"INRMC,{t},A,{POS},5.0,90.0,160305,,"),
             s(f"INGLL,{POS},{t},A") + s("INVTG,90.0,T,,M,5.0,N,9.3,K"),
             s(f"INGGA,{t},{POS},2,10,0.9,268.0,M,,,,") + s(f"INZDA,{t},16,03,2005,-05,00")][k % 3]]


def ten_hz(k: int) -> list[bytes]:
    # one second: GGA .0 + RMC .0, then GGA .1 ... .9, sent 10 ms apart
    out = []
    for d in range(10):
        t = f"1200{k:02d}.{d}0"
        out.append(s(f"GPGGA,{t},{POS},1,08,1.0,10.0,M,,M,,")
                   + (s(f"GPRMC,{t},A,{POS},5.0,90.0,160305,,,A") if d == 0 else b""))
    return out


def write_paced(srv, pieces: list[bytes]) -> None:
    for i, p in enumerate(pieces):
        if i:
            time.sleep(0.01)
        srv.write(p)


def measure(cycle, want) -> list[float]:
    """Latency (ms) per cycle, from the write of its first piece to the fix ``want`` accepts."""
    lat = []
    with SerialServer() as srv:
        h = Harness(gps.Gps, {"port": srv.url, "read_timeout_s": 0.1}).start()
        try:
            deadline = time.monotonic() + 10
            while srv.connections < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
            for k in range(N_CYCLES):
                n0 = len(h.published["fix"])
                pieces = cycle(k)
                t_last = time.monotonic()
                writer = threading.Thread(target=write_paced, args=(srv, pieces))
                writer.start()
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline:
                    got = [f for f in h.published["fix"][n0:] if want(f, k)]
                    if got:
                        lat.append((time.monotonic() - t_last) * 1000.0)
                        break
                    time.sleep(0.001)
                writer.join()
                time.sleep(GAP_S)
        finally:
            h.stop()
    return lat[2:]  # the first cycles teach the ender


def main() -> None:
    t0 = calendar.timegm((2005, 3, 16, 12, 0, 0))
    rows = [
        ("steady RMC VTG GGA (learned ender)", steady, lambda f, k: True),
        ("rotating RMC / GLL+VTG / GGA+ZDA (line idle)", rotating, lambda f, k: True),
        ("10 Hz GGA + 1 Hz RMC: fix with speed", ten_hz,
         lambda f, k: f.speed_mps is not None and f.utc_s == t0 + k),
    ]
    table = Table(title=f"GPS driver latency, wall ms, {N_CYCLES - 2} cycles, read timeout 100 ms")
    for col in ("receiver", "median", "max", "cycles"):
        table.add_column(col)
    for name, cycle, want in rows:
        lat = measure(cycle, want)
        table.add_row(name, f"{statistics.median(lat):.1f}", f"{max(lat):.1f}", str(len(lat)))
    Console().print(table)


if __name__ == "__main__":
    main()
