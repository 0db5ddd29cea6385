"""Lowrance SL2 logs through sllib: small files written in the documented frame layout,
read by ``oboat decode`` with fish detection over their pings; and a Ping1D capture."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from oboat.cli import main
from operators.sensors import ping1d
from operators.sensors.sl2 import Sl2Log
from operators.sim.devices import Ping2Emulator

#: SL2 frame header, 144 bytes little-endian (the layout sllib documents and reads):
#: (name, struct type); "-" is padding.
SL2_FRAME = [
    ("offset", "I"), ("prev_primary", "I"), ("prev_secondary", "I"), ("prev_downscan", "I"),
    ("prev_left", "I"), ("prev_right", "I"), ("prev_composite", "I"), ("framesize", "H"),
    ("prev_framesize", "H"), ("channel", "H"), ("packetsize", "H"), ("frame_index", "I"),
    ("upper_limit", "f"), ("lower_limit", "f"), ("-", "2s"), ("frequency", "B"), ("-", "13s"),
    ("water_depth", "f"), ("keel_depth", "f"), ("-", "28s"), ("gps_speed", "f"),
    ("temperature", "f"), ("lon_enc", "i"), ("lat_enc", "i"), ("water_speed", "f"),
    ("course", "f"), ("altitude", "f"), ("heading", "f"), ("flags", "H"), ("-", "6s"),
    ("time1", "I"),
]
FMT = "<" + "".join(t for _, t in SL2_FRAME)
HAS_POSITION, HAS_PACKET, HAS_TEMPERATURE, HAS_GPS_SPEED, HAS_TRACK = 0x10, 0x08, 0x04, 0x02, 0x80
EARTH_RADIUS = 6356752.3142  # Lowrance's spherical Mercator


def mercator(lat_deg, lon_deg):
    lat = math.radians(lat_deg)
    return (int(round(EARTH_RADIUS * math.radians(lon_deg))),
            int(round(EARTH_RADIUS * math.log(math.tan(math.pi / 4 + lat / 2)))))


def write_sl2(path, pings, channel_of=lambda k: 0):
    """pings: (t_ms, lat, lon, depth_ft, range_ft, samples bytes) per frame."""
    out = bytearray(struct.pack("<HHHH", 2, 0, 3200, 0))
    assert struct.calcsize(FMT) == 144
    for k, (t_ms, lat, lon, depth_ft, range_ft, samples) in enumerate(pings):
        lon_enc, lat_enc = mercator(lat, lon)
        v = {"offset": len(out), "framesize": 144 + len(samples), "channel": channel_of(k),
             "packetsize": len(samples), "frame_index": k, "upper_limit": 0.0,
             "lower_limit": range_ft, "frequency": 0, "water_depth": depth_ft, "keel_depth": 0.0,
             "gps_speed": 2.0, "temperature": 18.5, "lon_enc": lon_enc, "lat_enc": lat_enc,
             "course": math.radians(90.0),
             "flags": HAS_POSITION | HAS_PACKET | HAS_TEMPERATURE | HAS_GPS_SPEED | HAS_TRACK,
             "time1": t_ms}
        vals = [b"" if n == "-" else v.get(n, 0) for n, _ in SL2_FRAME]
        out += struct.pack(FMT, *vals) + samples
    path.write_bytes(bytes(out))


def echo_samples(n, depth_ft, range_ft, fish_ft=None, rng=None):
    """An echogram column of ``n`` samples: noise, a fish echo, the bottom."""
    z = (np.arange(n) + 0.5) * range_ft / n
    a = 90 + rng.normal(0, 2, n)
    if fish_ft is not None:
        a += 90 * np.exp(-0.5 * ((z - fish_ft) / 0.3) ** 2)
    a = np.where(z >= depth_ft, 240, a)
    return np.clip(a, 0, 255).astype(np.uint8).tobytes()


def test_sl2_frames_become_fix_depth_and_ping(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "one.sl2"
    write_sl2(path, [(1000 * k, 59.91 + 1e-5 * k, 10.75, 16.4, 32.8,
                      echo_samples(400, 16.4, 32.8, rng=rng)) for k in range(3)])
    log = Sl2Log(path, bin_m=0.1)
    msgs = list(log.messages())
    assert [type(m).__name__ for m in msgs] == ["GpsFix", "Depth", "EchoPing"] * 3
    fix, depth, ping = msgs[3:6]
    assert fix.lat_deg == pytest.approx(59.91001, abs=1e-6) and fix.lon_deg == pytest.approx(10.75)
    assert fix.speed_mps == pytest.approx(2.0 * 1852 / 3600) and fix.course_deg == pytest.approx(90)
    assert fix.t == depth.t == ping.t == 1.0
    assert depth.depth_m == pytest.approx(16.4 * 0.3048) and depth.water_temp_c == 18.5
    assert ping.bin_m == 0.1 and len(ping.amplitude_db) == 100  # 10 m in 0.1 m bins
    k = int(np.argmax(np.array(ping.amplitude_db) > -10))  # bottom: 240 -> -7.5 dB
    assert (k + 0.5) * 0.1 == pytest.approx(5.0, abs=0.1)
    assert log.counts == {"frames": 3, "other_channel": 0, "no_samples": 0, "truncated": 0}


def test_decode_detects_fish_in_an_sl2_log(tmp_path, capsys):
    rng = np.random.default_rng(2)
    path = tmp_path / "fish.sl2"
    pings = []
    for k in range(40):
        fish = 8.0 if 15 <= k < 20 else None  # a fish at 8 ft (2.44 m) for 5 pings
        pings.append((200 * k, 59.91, 10.75, 20.0, 32.8,
                      echo_samples(500, 20.0, 32.8, fish, rng)))
    # the downscan channel of every ping is in the file too, and skipped
    write_sl2(path, [p for p in pings for _ in (0, 1)], channel_of=lambda k: 2 * (k % 2))
    assert main(["decode", str(path), "--json", "--summary"]) == 0
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    fish = [m for m in lines if m["class"] == "FishEvent"]
    assert len(fish) == 1 and fish[0]["source"] == "echogram"
    assert fish[0]["depth_m"] == pytest.approx(8.0 * 0.3048, abs=0.15)
    assert 15 * 0.2 <= fish[0]["t"] < 20 * 0.2
    summary = lines[-1]
    assert summary["frames"]["frames"] == 80 and summary["frames"]["other_channel"] == 40
    assert summary["published"] == {"GpsFix": 40, "Depth": 40, "EchoPing": 40, "FishEvent": 1}


def test_truncated_and_foreign_logs(tmp_path, capsys):
    rng = np.random.default_rng(3)
    path = tmp_path / "cut.sl2"
    write_sl2(path, [(0, 59.9, 10.7, 10.0, 20.0, echo_samples(100, 10.0, 20.0, rng=rng))] * 2)
    path.write_bytes(path.read_bytes()[:-150])  # the second frame cut
    log = Sl2Log(path)
    assert len(list(log.messages())) == 3 and log.counts["truncated"] == 1
    assert capsys.readouterr().out == ""  # sllib's complaint is not on our stdout
    bad = tmp_path / "x.sl2"
    bad.write_bytes(b"\x07\x00")
    assert main(["decode", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a Lowrance log" in err


def test_decode_reads_a_ping1d_capture_and_detects_fish(tmp_path, capsys):
    e = Ping2Emulator()
    e.handle(ping1d.build_continuous_start())
    rng = np.random.default_rng(4)
    data = b""
    for k in range(30):
        amp = -85.0 + rng.normal(0, 2, 150)
        if 10 <= k < 14:
            amp[30:32] = -40.0  # a fish at 3.0-3.2 m
        amp[60:] = -12.0  # the bottom at 6 m
        data += e.sentences(6.0, ping=(0.1, amp.tolist()))
    cap = tmp_path / "ping2.bin"
    cap.write_bytes(data[:50] + b"\x00garbage" + data[50:])
    assert main(["decode", str(cap), "--json", "--summary"]) == 0
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    kinds = [m["class"] for m in lines]
    assert kinds.count("EchoPing") == 29 and kinds.count("Depth") == 29  # the first frame was cut
    fish = [m for m in lines if m["class"] == "FishEvent"]
    assert len(fish) == 1 and fish[0]["depth_m"] == pytest.approx(3.1, abs=0.2)
    assert lines[-1]["dropped"] == {"bad_checksum": 1}
