"""``oboat decode``: every capture prints gpsd's fixes; summary, ports and bad input."""

from __future__ import annotations

import json
import threading

import pytest

from oboat.cli import main
from oboat.testing import wait_until
from operators.sensors.nmea import nmea_checksum
from operators.sim.devices import NmeaGpsEmulator
from operators.sim.serial_server import SerialServer
from tests.sensors.gpsd_chk import DATA_DIR, read_reference, require_shared
from tests.sensors.test_sensors_nmea import CAPTURES, DERIVED_SPEED, EXTRA_EPOCHS


def decode(argv, capsys):
    rc = main(["decode", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def s(body: str) -> bytes:
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


def same_fix(f, r) -> bool:
    """A printed fix is gpsd's epoch ``r``: same position, and same time when gpsd has one."""
    if r.utc_s is not None and (f["utc_s"] is None or abs(f["utc_s"] - r.utc_s) > 1e-3):
        return False
    return abs(f["lat_deg"] - r.lat_deg) <= 1e-6 and abs(f["lon_deg"] - r.lon_deg) <= 1e-6


@pytest.mark.parametrize("folder,name", CAPTURES)
def test_decode_prints_gpsd_fixes_for_every_capture(folder, name, capsys):
    log = require_shared(DATA_DIR.parent / folder / name)
    rc, out, err = decode([str(log), "--json"], capsys)
    assert rc == 0 and err == ""
    msgs = [json.loads(ln) for ln in out.splitlines()]
    assert all("class" in m for m in msgs)
    fixes = []
    for f in (m for m in msgs if m["class"] == "GpsFix"):
        # an amended epoch is printed again: keep its last version
        if fixes and fixes[-1]["utc_s"] == f["utc_s"] and f["utc_s"] is not None:
            fixes[-1] = f
        else:
            fixes.append(f)
    refs = [r for r in read_reference(log.with_name(name + ".chk")) if r.lat_deg is not None]
    extra, j = 0, 0
    for r in refs:
        while j < len(fixes) and not same_fix(fixes[j], r):
            extra += 1
            j += 1
        assert j < len(fixes), f"{name}: gpsd fix {r.key} not printed"
        f = fixes[j]
        j += 1
        assert f["mode"] == r.mode, r.key
        if r.speed_mps is not None and r.key not in DERIVED_SPEED.get(name, []):
            assert f["speed_mps"] == pytest.approx(r.speed_mps, abs=1e-3), r.key
        if r.course_deg is not None:
            assert f["course_deg"] == pytest.approx(r.course_deg, abs=1e-3), r.key
    assert extra + len(fixes) - j == len(EXTRA_EPOCHS.get(name, []))
    if name == "garmin-geko201.log":
        assert fixes == []  # simulator mode: no fix at all
    if name == "sounder.log":
        assert sum(m["class"] == "Depth" for m in msgs) == 122


def test_summary_counts_sentences_and_drops(tmp_path, capsys):
    cap = tmp_path / "mixed.log"
    cap.write_bytes(b"# a comment\n" + s("GPGGA,120000.00,5213.1,N,02100.6,E,1,08,1.0,10,M,,M,,")
                    + b"$GPHDT,1.0,T*00\r\n" + s("GPGSV,1,1,00")
                    + b"!AIVDM,1,1,,B,13aDp<PP000IwSlN?Wm@0?wN2<1T,0*29\r\n" + b"noise\r\n"
                    + s("HCHDT,45.0,T") + s("GPTHS,10.0,V"))
    rc, out, _ = decode([str(cap), "--summary"], capsys)
    lines = out.splitlines()
    assert rc == 0 and lines[0].startswith("Heading heading_deg=45.0")
    assert lines[1].startswith("GpsFix lat_deg=52.2183333 lon_deg=21.01 fix_quality=1 mode=3")
    summary = json.loads(lines[-1])
    assert summary["class"] == "SUMMARY"
    assert summary["sentences"] == {"!AIVDM": 1, "GPGGA": 1, "GPGSV": 1, "GPTHS": 1, "HCHDT": 1}
    assert summary["dropped"] == {"bad_checksum": 1, "junk": 1, "heading_invalid": 1}
    assert summary["ais"] == 1 and summary["unknown"] == 1
    assert summary["published"] == {"GpsFix": 1, "Heading": 1}


def test_decode_reads_a_port_url(capsys):
    emu = NmeaGpsEmulator()
    with SerialServer() as srv:
        def feed():
            wait_until(lambda: srv.connections >= 1, what="decode connected")
            for k in range(3):
                srv.write(emu.sentences(1.7e9 + k, 10.0, 20.0, 1.0, 45.0))
        th = threading.Thread(target=feed)
        th.start()
        rc, out, err = decode([srv.url, "--json", "--duration", "1.5"], capsys)
        th.join()
    fixes = [json.loads(ln) for ln in out.splitlines()]
    assert rc == 0 and err == ""
    assert [f["utc_s"] for f in fixes] == [1.7e9, 1.7e9 + 1, 1.7e9 + 2]


@pytest.mark.parametrize("make,needle", [
    (lambda p: p / "missing.log", "cannot read"),
    (lambda p: (p / "bin.dat").write_bytes(bytes(range(256)) * 8) and p / "bin.dat",
     "no NMEA sentence found"),
    (lambda p: "socket://127.0.0.1:1", "cannot open socket://127.0.0.1:1"),
])
def test_bad_input_is_one_line_and_an_exit_code(tmp_path, capsys, make, needle):
    rc, out, err = decode([str(make(tmp_path))], capsys)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_decode_reads_a_ping2_port(capsys):
    from operators.sim.devices import Ping2Emulator

    emu = Ping2Emulator()
    amp = [-80.0] * 40 + [-10.0] * 2 + [-80.0] * 108
    with SerialServer(emu.handle) as srv:
        def feed():
            # Until decode's continuous_start arrives the sounder sends nothing.
            wait_until(lambda: emu.streaming, what="the sounder streaming")
            for _ in range(3):
                srv.write(emu.sentences(4.05, ping=(0.1, amp)))
        th = threading.Thread(target=feed)
        th.start()
        rc, out, err = decode([srv.url, "--device", "ping2", "--json", "--duration", "1.5"],
                              capsys)
        th.join()
    msgs = [json.loads(ln) for ln in out.splitlines()]
    assert rc == 0 and err == ""
    assert [m["class"] for m in msgs] == ["Depth", "EchoPing"] * 3
    assert msgs[0]["depth_m"] == pytest.approx(4.05) and msgs[1]["bin_m"] == 0.1
