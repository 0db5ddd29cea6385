"""Survey files in each supported layout, written by the tests (no real files).

Every writer returns the path it wrote under ``tmp`` and keeps the values
small and known, so a test can check them after the import.
"""

from __future__ import annotations

from pathlib import Path

from operators.sensors.nmea import nmea_checksum

KOREXO_HEADER = ("Date (MM/DD/YYYY),Time (HH:mm:ss),Time (Fract. Sec),Site Name,Cond µS/cm,"
                 "ODO % sat,Turbidity FNU,Temp °C,pH,Chlorophyll RFU,GPS Latitude °,"
                 "GPS Longitude °")


def korexo(tmp: Path, encoding: str = "utf-8") -> Path:
    """A KorEXO export: preamble, a repeated row, a bad time, a short row, NA and blank cells.

    Local times (Europe/Oslo in June: UTC+2). Lines: header on 5, data from 6.
    """
    lines = [
        "KOR Export File,,,",
        "Sonde ID,21A100000,,",
        "Logging interval,0.5 s,,",
        "",
        KOREXO_HEADER,
        "06/01/2021,10:00:00,0.0,Lake,120.0,103.4,-0.5,20.0,7.20,1.1,59.90000,10.70000",  # 6
        "06/01/2021,10:00:00,0.5,Lake,121.0,NA,1.5,20.0,7.30,1.2,59.90001,10.70001",  # 7
        "06/01/2021,10:00:01,0.0,Lake,122.0,100.0,2.0,20.0,15.2,,59.90002,10.70002",  # 8
        "06/01/2021,10:00:01,0.0,Lake,122.0,100.0,2.0,20.0,15.2,,59.90002,10.70002",  # 9 repeat
        "06/01/2021,xx:00:01,0.0,Lake,1,1,1,1,1,1,1,1",  # 10 bad time
        "06/01/2021,10:00:02,0.0,Lake,1,1",  # 11 short
        "06/01/2021,10:00:03,0.0,Lake,abc,101.0,3.0,20.0,7.25,1.3,59.90003,10.70003",  # 12
    ]
    p = tmp / "korexo.csv"
    p.write_bytes(("\r\n".join(lines) + "\r\n").encode(encoding))
    return p


def generic_csv(tmp: Path) -> Path:
    """A hand-made CSV: aliases, a column to --map, a unit to --units, ISO times with
    offsets and fractions, a repeated second, extra lat/lon columns."""
    p = tmp / "sonde.csv"
    p.write_text(
        "timestamp,lat,lon,temperature (F),do (mg/L),turb NTU,chl_a_ugl,depth (ft),notes,sensor\n"
        "2021-06-01T10:00:00+02:00,59.9,10.7,68.0,9.1,1.0,2.5,10.0,a,x\n"
        "2021-06-01T08:00:00.250Z,59.9001,10.7001,68.0,9.0,N/A,2.6,10.0,b,x\n"
        "2021-06-01T08:00:01Z,59.9002,10.7002,69.8,8.9,1.2,,11.0,,x\n"
        "2021-06-01T08:00:01Z,59.9003,10.7003,69.8,8.8,1.3,2.8,11.0,,x\n"
        "2021-06-01T08:00:02Z,,,70.0,30.0,-2.0,2.9,12.0,,x\n", encoding="utf-8")
    return p


def semicolon_tsv(tmp: Path) -> tuple[Path, Path]:
    """The same two rows as ``;`` with decimal commas and as tab-separated."""
    a = tmp / "comma.csv"
    a.write_text("time;temp_c;ph\n2021-06-01 08:00:00;12,5;7,1\n2021-06-01 08:00:05;12,6;7,2\n",
                 encoding="utf-8")
    b = tmp / "tabs.tsv"
    b.write_text("time\ttemp_c\tph\n2021-06-01 08:00:00\t12.5\t7.1\n"
                 "2021-06-01 08:00:05\t12.6\t7.2\n", encoding="utf-8")
    return a, b


def gpx(tmp: Path, points, name: str = "track.gpx") -> Path:
    """A GPX 1.1 track from ``(iso_time, lat, lon)``; ``None`` time: a point without one."""
    rows = ['<?xml version="1.0" encoding="UTF-8"?>',
            '<gpx version="1.1" creator="oboat-tests" xmlns="http://www.topografix.com/GPX/1/1">',
            '<wpt lat="59.9" lon="10.7"><name>spot</name></wpt>', "<trk><trkseg>"]
    for t, lat, lon in points:
        inner = f"<time>{t}</time>" if t else ""
        rows.append(f'<trkpt lat="{lat}" lon="{lon}"><ele>101.5</ele>{inner}</trkpt>')
    rows += ["</trkseg></trk>", "</gpx>"]
    p = tmp / name
    p.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return p


def nmea_line(body: str) -> str:
    return f"${body}*{nmea_checksum(body.encode()):02X}"


def nmea_log(tmp: Path) -> Path:
    """RMC/GGA fixes a second apart with depth and water temperature, and a corrupt line."""
    lines = []
    for k in range(3):
        hhmmss = f"0800{k:02d}.00"
        lines += [nmea_line(f"GPRMC,{hhmmss},A,5954.000{k},N,01042.000{k},E,1.0,90.0,010621,,,A"),
                  nmea_line(f"GPGGA,{hhmmss},5954.000{k},N,01042.000{k},E,1,08,0.9,10.0,M,"
                            "40.0,M,,"),
                  nmea_line(f"SDDBT,10.0,f,{3.0 + k:.1f},M,1.6,F"),
                  nmea_line("YXMTW,14.5,C")]
    lines.insert(5, "$GPRMC,080001.00,A,59XX.0,N*00")  # line 6: bad checksum
    p = tmp / "log.nmea"
    p.write_text("\r\n".join(lines) + "\r\n", encoding="ascii")
    return p


def marks(tmp: Path) -> Path:
    p = tmp / "marks.csv"
    p.write_text("time,note\n2021-06-01T08:00:01Z,big arch\n2021-06-01T08:00:09Z,\n"
                 "yesterday,bad\n", encoding="utf-8")
    return p


def stations(tmp: Path) -> Path:
    """Seine hauls: presence/absence and counts with positions, one date for all."""
    p = tmp / "hauls.csv"
    p.write_text(
        "Station,Date,Latitude,Longitude,Temp (°C),Sal (psu),Fish count\n"
        "S1,2021-06-01,59.90,10.70,15.0,0.2,3\n"
        "S2,2021-06-01,59.91,10.71,15.5,0.2,0\n"
        "S3,2021-06-01,59.92,10.72,16.0,0.3,\n"
        "S4,2021-06-01,91.00,10.73,16.5,0.3,1\n", encoding="utf-8")
    return p


def walkthrough(tmp: Path, seed: int = 0, n_legs: int = 9):
    """A kayak survey as three files: a sonde CSV (no positions), a GPX track, fish marks.

    A 400 x 300 m zig-zag at 1.5 m/s sampled every 2 s; smooth water fields
    (temperature, DO % saturation, turbidity FNU with some negative readings,
    pH, conductivity); fish marked where a logistic truth of temperature and
    turbidity says so, 0.4 s after the sample (label with a 1 s tolerance).
    Times: local (Europe/Oslo) in the sonde file, UTC in the GPX and the
    marks. Returns the three paths and what the truth was.
    """
    import numpy as np
    from scipy.special import expit

    from operators.geodesy import LocalFrame

    rng = np.random.default_rng(seed)
    frame = LocalFrame(59.90, 10.70)
    legs = []
    for k in range(n_legs):
        y = 300.0 * k / (n_legs - 1)
        xs = (0.0, 400.0) if k % 2 == 0 else (400.0, 0.0)
        legs += [(xs[0], y), (xs[1], y)]
    pts = np.asarray(legs)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0], np.cumsum(seg)])
    t_rel = np.arange(0.0, s[-1] / 1.5, 2.0)
    e = np.interp(t_rel * 1.5, s, pts[:, 0])
    n = np.interp(t_rel * 1.5, s, pts[:, 1])
    temp = 14 + 4 * np.sin(e / 120.0) + 0.05 * rng.normal(size=e.size)
    turb = 3 * np.cos(n / 90.0) + 3.2 + 0.2 * rng.normal(size=e.size)
    ph = 7.4 + 0.2 * np.sin((e + n) / 200.0)
    do_pct = 95 + 8 * np.cos(e / 150.0)
    cond = 150 + 20 * np.sin(n / 100.0)
    p = expit(-2.6 + 1.5 * (temp - 14) / 2.8 - 1.2 * (turb - 3.2) / 2.1)
    fish = rng.random(e.size) < p
    t0 = 1622534400.0  # 2021-06-01T08:00:00Z = 10:00 in Oslo
    from datetime import datetime, timedelta, timezone

    def utc(t):
        return (datetime(2021, 6, 1, 8, tzinfo=timezone.utc) + timedelta(seconds=t)) \
            .isoformat(timespec="milliseconds").replace("+00:00", "Z")

    def oslo(t):
        return (datetime(2021, 6, 1, 10) + timedelta(seconds=t)).strftime("%m/%d/%Y,%H:%M:%S")

    sonde = tmp / "sonde.csv"
    with open(sonde, "w", encoding="utf-8") as f:
        f.write("KOR Export File\n\nDate (MM/DD/YYYY),Time (HH:mm:ss),Temp °C,ODO % sat,"
                "Turbidity FNU,pH,Cond µS/cm\n")
        for i in range(e.size):
            f.write(f"{oslo(t_rel[i])},{temp[i]:.3f},{do_pct[i]:.2f},{turb[i]:.3f},{ph[i]:.3f},"
                    f"{cond[i]:.1f}\n")
    # The GPX logs every 5 s a little before and after the sonde.
    tt = np.arange(-10.0, t_rel[-1] + 10.0, 5.0)
    te = np.interp(np.clip(tt, 0, t_rel[-1]) * 1.5, s, pts[:, 0])
    tn = np.interp(np.clip(tt, 0, t_rel[-1]) * 1.5, s, pts[:, 1])
    lat, lon = frame.to_geodetic(te, tn)
    track = gpx(tmp, [(utc(a), f"{b:.7f}", f"{c:.7f}") for a, b, c in zip(tt, lat, lon)])
    marks_path = tmp / "marks.csv"
    with open(marks_path, "w", encoding="utf-8") as f:
        f.write("time,note\n")
        for i in np.flatnonzero(fish):
            f.write(f"{utc(t_rel[i] + 0.4)},mark\n")
    return sonde, track, marks_path, {"t0": t0, "n_samples": int(e.size),
                                      "n_fish": int(fish.sum()), "frame": frame,
                                      "n_negative_turbidity": int((turb < 0).sum())}
