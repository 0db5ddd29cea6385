"""Emulated serial devices: what the real GPS, compass, sonar, EZO probes,
turbidity probe and motor controller would send (pure classes, no sockets).

The simulator owns the truth and passes values in; the emulators only format
bytes (and answer requests). Connect one to a ``socket://`` client with
:class:`operators.sim.serial_server.SerialServer`. Formats: docs/sensors.md.

Stream devices (the simulator pushes their output at its own pace)::

    NmeaGpsEmulator().sentences(t_s, lat_deg, lon_deg, speed_mps, course_deg,
                                fix_quality, hdop, utc_s) -> bytes
    HeadingEmulator().sentences(heading_deg, rate_dps, variation_deg) -> bytes
    SonarEmulator().sentences(depth_m, water_temp_c, utc_s, fish=[(depth_m, strength_db)],
                              ping=(bin_m, [amplitude_db, ...])) -> bytes

Request/response devices (``handle(bytes) -> bytes``)::

    EzoEmulator(kind, read_value)                    # Atlas EZO, CR-terminated ASCII
    ModbusTurbidityEmulator(read_ntu, read_temp_c)   # Modbus RTU slave
    MotorControllerEmulator(n, on_thrust, read_esc, read_battery)  # $POTHR -> $POESC/$POBAT
"""

from __future__ import annotations

import base64
import math
from typing import Callable, Optional, Sequence, Union

from operators.sensors.modbus import (
    READ_FUNCTIONS, check_crc, with_crc,
)
from operators.sensors.nmea import NmeaFramer, format_latlon, nmea_checksum

KNOT_MPS = 1852.0 / 3600.0

#: At most this many bins in one $POECH ping, so a sentence stays under 256 bytes.
MAX_PING_BINS = 150


# --------------------------------------------------------------- NMEA builders


def nmea_sentence(body: str) -> bytes:
    """``$<body>*hh\\r\\n`` with the XOR checksum of ``body``."""
    return f"${body}*{nmea_checksum(body.encode('ascii')):02X}\r\n".encode("ascii")


def _num(v: Optional[float], fmt: str) -> str:
    return "" if v is None else format(v, fmt)


def format_tod(utc_s: Optional[float]) -> str:
    """UTC epoch seconds -> ``hhmmss.ss`` (empty when unknown)."""
    if utc_s is None:
        return ""
    tod = round(utc_s % 86400.0, 2)
    if tod >= 86400.0:
        tod -= 86400.0
    hh, rem = divmod(tod, 3600.0)
    mm, ss = divmod(rem, 60.0)
    return f"{int(hh):02d}{int(mm):02d}{ss:05.2f}"


def format_date(utc_s: Optional[float]) -> str:
    if utc_s is None:
        return ""
    import datetime as dt

    d = dt.datetime.fromtimestamp(round(utc_s, 2), dt.timezone.utc)
    return f"{d.day:02d}{d.month:02d}{d.year % 100:02d}"


def gga(utc_s, lat_deg, lon_deg, fix_quality=1, sats=10, hdop=0.9, alt_m=0.0, talker="GP") -> bytes:
    lat, ns = format_latlon(lat_deg if fix_quality else None, True)
    lon, ew = format_latlon(lon_deg if fix_quality else None, False)
    return nmea_sentence(
        f"{talker}GGA,{format_tod(utc_s)},{lat},{ns},{lon},{ew},{int(fix_quality)},"
        f"{int(sats):02d},{_num(hdop, '.2f')},{_num(alt_m if fix_quality else None, '.2f')},M,,M,,")


def rmc(utc_s, lat_deg, lon_deg, speed_mps, course_deg, valid=True, talker="GP") -> bytes:
    lat, ns = format_latlon(lat_deg if valid else None, True)
    lon, ew = format_latlon(lon_deg if valid else None, False)
    kn = None if speed_mps is None or not valid else speed_mps / KNOT_MPS
    crs = None if course_deg is None or not valid else course_deg % 360.0
    mode = "A" if valid else "N"
    return nmea_sentence(
        f"{talker}RMC,{format_tod(utc_s)},{'A' if valid else 'V'},{lat},{ns},{lon},{ew},"
        f"{_num(kn, '.4f')},{_num(crs, '.2f')},{format_date(utc_s)},,,{mode}")


def vtg(speed_mps, course_deg, talker="GP") -> bytes:
    kn = None if speed_mps is None else speed_mps / KNOT_MPS
    kmh = None if speed_mps is None else speed_mps * 3.6
    crs = None if course_deg is None else course_deg % 360.0
    return nmea_sentence(f"{talker}VTG,{_num(crs, '.2f')},T,,M,{_num(kn, '.3f')},N,"
                         f"{_num(kmh, '.3f')},K,A")


def hdt(heading_deg, talker="HC") -> bytes:
    return nmea_sentence(f"{talker}HDT,{_num(None if heading_deg is None else heading_deg % 360.0, '.1f')},T")


def hdg(heading_mag_deg, deviation_deg=None, variation_deg=None, talker="HC") -> bytes:
    def signed(v):
        return ("", "") if v is None else (f"{abs(v):.1f}", "E" if v >= 0 else "W")

    dev, dev_ew = signed(deviation_deg)
    var, var_ew = signed(variation_deg)
    h = None if heading_mag_deg is None else heading_mag_deg % 360.0
    return nmea_sentence(f"{talker}HDG,{_num(h, '.1f')},{dev},{dev_ew},{var},{var_ew}")


def rot(rate_dpm, valid=True, talker="HC") -> bytes:
    return nmea_sentence(f"{talker}ROT,{_num(rate_dpm, '.2f')},{'A' if valid else 'V'}")


def dbt(depth_m, talker="SD") -> bytes:
    ft = None if depth_m is None else depth_m / 0.3048
    fa = None if depth_m is None else depth_m / 1.8288
    return nmea_sentence(f"{talker}DBT,{_num(ft, '.1f')},f,{_num(depth_m, '.2f')},M,"
                         f"{_num(fa, '.1f')},F")


def dpt(depth_m, offset_m=0.0, max_range_m=None, talker="SD") -> bytes:
    return nmea_sentence(f"{talker}DPT,{_num(depth_m, '.2f')},{_num(offset_m, '.2f')},"
                         f"{_num(max_range_m, '.0f')}")


def mtw(temp_c, talker="SD") -> bytes:
    return nmea_sentence(f"{talker}MTW,{_num(temp_c, '.2f')},C")


def pofsh(utc_s, depth_m, strength_db) -> bytes:
    """Oboat fish detection: ``$POFSH,<hhmmss.ss>,<depth_m>,<strength_db>``."""
    return nmea_sentence(f"POFSH,{format_tod(utc_s)},{_num(depth_m, '.2f')},{_num(strength_db, '.1f')}")


def encode_amplitudes(amplitude_db: Sequence[float]) -> str:
    """Amplitudes (dB re full scale, <= 0) -> base64 of one byte per bin, 0.5 dB steps.

    Byte ``b`` means ``-b / 2`` dB: 0 = 0 dB, 255 = -127.5 dB (clipped).
    """
    q = bytes(min(255, max(0, int(round(-2.0 * a)))) if math.isfinite(a) else 255
              for a in amplitude_db)
    return base64.b64encode(q).decode("ascii")


def poech(utc_s, bin_m, amplitude_db: Sequence[float]) -> bytes:
    """Oboat echogram ping: ``$POECH,<hhmmss.ss>,<bin_m>,<n>,<base64 amplitudes>``."""
    if not 1 <= len(amplitude_db) <= MAX_PING_BINS:
        raise ValueError(f"a ping has 1..{MAX_PING_BINS} bins, got {len(amplitude_db)}")
    if not bin_m > 0:
        raise ValueError(f"bin size must be > 0 m, got {bin_m}")
    return nmea_sentence(f"POECH,{format_tod(utc_s)},{bin_m:.3f},{len(amplitude_db)},"
                         f"{encode_amplitudes(amplitude_db)}")


# ------------------------------------------------------------ stream devices


class NmeaGpsEmulator:
    """A GPS receiver: RMC, VTG, GGA per epoch (GGA last, the cycle ender)."""

    def __init__(self, talker: str = "GP", sats: int = 10, alt_m: float = 0.0):
        self.talker, self.sats, self.alt_m = talker, sats, alt_m

    def sentences(self, t_s: float, lat_deg: float, lon_deg: float, speed_mps: float,
                  course_deg: float, fix_quality: int = 1, hdop: float = 0.9,
                  utc_s: Optional[float] = None) -> bytes:
        """One epoch. ``utc_s`` defaults to ``t_s`` (mission time as UTC)."""
        utc = t_s if utc_s is None else utc_s
        valid = fix_quality > 0
        return (rmc(utc, lat_deg, lon_deg, speed_mps, course_deg, valid, self.talker)
                + vtg(speed_mps if valid else None, course_deg if valid else None, self.talker)
                + gga(utc, lat_deg, lon_deg, fix_quality, self.sats if valid else 0, hdop,
                      self.alt_m, self.talker))


class HeadingEmulator:
    """A compass: HDT (true) or HDG (magnetic + variation), and ROT."""

    def __init__(self, talker: str = "HC", magnetic: bool = False):
        self.talker, self.magnetic = talker, magnetic

    def sentences(self, heading_deg: float, rate_dps: Optional[float] = None,
                  variation_deg: float = 0.0) -> bytes:
        """``heading_deg`` is true heading; ``rate_dps`` + to starboard."""
        if self.magnetic:
            out = hdg(heading_deg - variation_deg, 0.0, variation_deg, self.talker)
        else:
            out = hdt(heading_deg, self.talker)
        if rate_dps is not None:
            out += rot(rate_dps * 60.0, True, self.talker)
        return out


class SonarEmulator:
    """A sounder with Oboat's fish processing: DBT, DPT, MTW, $POFSH, $POECH."""

    #: It reports the water temperature (MTW).
    has_thermometer = True

    def __init__(self, talker: str = "SD", offset_m: float = 0.0):
        self.talker, self.offset_m = talker, offset_m

    def sentences(self, depth_m: Optional[float], water_temp_c: Optional[float] = None,
                  utc_s: Optional[float] = None,
                  fish: Sequence[tuple[float, float]] = (),
                  ping: Optional[tuple[float, Sequence[float]]] = None) -> bytes:
        # DPT first: a reader that prefers DPT then never reports this ping twice
        out = dpt(depth_m, self.offset_m, None, self.talker) + dbt(depth_m, self.talker)
        if water_temp_c is not None:
            out += mtw(water_temp_c, self.talker)
        for depth, strength in fish:
            out += pofsh(utc_s, depth, strength)
        if ping is not None:
            out += poech(utc_s, ping[0], ping[1][:MAX_PING_BINS])
        return out


# ---------------------------------------------------------------- Ping2


class Ping2Emulator:
    """A Blue Robotics Ping2 echosounder speaking the Ping1D binary protocol.

    Request/response on its port (``handle``): ``general_request`` for
    ``profile``, ``distance``, ``distance_simple``, ``gain_setting``,
    ``range``, ``mode_auto``, ``device_information``, ``protocol_version``
    (else NACK); ``continuous_start``/``continuous_stop`` of ``profile`` or
    ``distance``; ``set_range``, ``set_gain_setting``, ``set_mode_auto``,
    ``set_ping_interval`` (ACK). Frames with a bad checksum are ignored, as the
    device does. After ``continuous_start``, :meth:`sentences` (same call as
    :class:`SonarEmulator`'s, once per ping) returns the streamed messages.

    Auto mode picks the range (1.3 x the deepest depth yet + 0.5 m, 2 m .. the
    echogram's length) and the highest gain that does not clip the strongest echo. A
    sample is ``255 + (dB - full_scale_db + gain_db) / db_per_count``, clipped
    to 0..255 (the driver's scale, operators.sensors.ping1d).
    """

    N_BINS = 200
    #: No thermometer: the water temperature passed to :meth:`sentences` is ignored.
    has_thermometer = False

    def __init__(self, offset_m: float = 0.0, full_scale_db: float = -10.0,
                 device_id: int = 1):
        from operators.sensors import ping1d

        self._p = ping1d
        self.offset_m, self.full_scale_db, self.device_id = offset_m, full_scale_db, device_id
        self.framer = ping1d.Ping1dFramer()
        self.auto = True
        self.gain_setting = 0
        self.scan_start_mm, self.scan_length_mm = 0, 10_000
        self._auto_range_mm = 0
        self.streaming: set[int] = set()
        self.ping_number = 0
        #: The latest of each streamed message: its frame, or its fields until
        #: someone reads it (a ping makes three; most are never asked for).
        self._latest: dict[int, Union[bytes, dict]] = {}

    # ----------------------------------------------------------- the port
    def handle(self, data: bytes) -> bytes:
        from brping import definitions as d

        out = b""
        for m in self.framer.feed(data):
            mid, f = m.message_id, m.fields
            if mid == d.COMMON_GENERAL_REQUEST:
                out += self._answer(f["requested_id"])
            elif mid in (d.PING1D_CONTINUOUS_START, d.PING1D_CONTINUOUS_STOP):
                if f["id"] not in (self._p.PROFILE, self._p.DISTANCE):
                    out += self._nack(mid, "continuous mode only for profile and distance")
                    continue
                if mid == d.PING1D_CONTINUOUS_START:
                    self.streaming.add(f["id"])
                else:
                    self.streaming.discard(f["id"])
                out += self._ack(mid)
            elif mid == d.PING1D_SET_RANGE:
                if f["scan_length"] <= 0:
                    out += self._nack(mid, "scan_length must be > 0")
                    continue
                self.auto = False
                self.scan_start_mm, self.scan_length_mm = f["scan_start"], f["scan_length"]
                out += self._ack(mid)
            elif mid == d.PING1D_SET_GAIN_SETTING:
                if not 0 <= f["gain_setting"] < len(self._p.GAIN_FACTORS):
                    out += self._nack(mid, "gain_setting must be 0..6")
                    continue
                self.auto = False
                self.gain_setting = f["gain_setting"]
                out += self._ack(mid)
            elif mid == d.PING1D_SET_MODE_AUTO:
                self.auto = bool(f["mode_auto"])
                out += self._ack(mid)
            elif mid == d.PING1D_SET_PING_INTERVAL:
                out += self._ack(mid)
            else:
                out += self._nack(mid, "not supported")
        return out

    def _msg(self, mid: int, **fields) -> bytes:
        return self._p.build_message(mid, src_device_id=self.device_id, **fields)

    def _frame(self, mid: int) -> bytes:
        m = self._latest[mid]
        if isinstance(m, dict):
            m = self._latest[mid] = self._msg(mid, **m)
        return m

    def _ack(self, mid: int) -> bytes:
        from brping import definitions as d

        return self._msg(d.COMMON_ACK, acked_id=mid)

    def _nack(self, mid: int, text: str) -> bytes:
        from brping import definitions as d

        return self._msg(d.COMMON_NACK, nacked_id=mid, nack_message=text.encode())

    def _answer(self, rid: int) -> bytes:
        from brping import definitions as d

        if rid in self._latest:
            return self._frame(rid)
        if rid == d.PING1D_GAIN_SETTING:
            return self._msg(rid, gain_setting=self.gain_setting)
        if rid == d.PING1D_RANGE:
            return self._msg(rid, scan_start=self.scan_start_mm, scan_length=self.scan_length_mm)
        if rid == d.PING1D_MODE_AUTO:
            return self._msg(rid, mode_auto=int(self.auto))
        if rid == d.COMMON_DEVICE_INFORMATION:
            return self._msg(rid, device_type=1, device_revision=2, firmware_version_major=3,
                             firmware_version_minor=29, firmware_version_patch=0)
        if rid == d.COMMON_PROTOCOL_VERSION:
            return self._msg(rid, version_major=1, version_minor=0, version_patch=0)
        return self._nack(d.COMMON_GENERAL_REQUEST, f"cannot send {rid}")

    # ------------------------------------------------------------ a ping
    def sentences(self, depth_m: Optional[float], water_temp_c: Optional[float] = None,
                  utc_s: Optional[float] = None, fish: Sequence[tuple[float, float]] = (),
                  ping: Optional[tuple[float, Sequence[float]]] = None) -> bytes:
        """One ping: the world's depth below the transducer and its echogram column
        (bin size, dB per bin from the surface); returns what the device streams.
        The device has no thermometer and no fish processing: those arguments
        are ignored."""
        import numpy as np

        self.ping_number += 1
        p = self._p
        conf = 100 if depth_m else 0  # no bottom lock (or no water)
        dist_mm = int(round((depth_m or 0.0) * 1000))
        if self.auto:
            # The range grows to cover the deepest bottom yet (it never shrinks: a
            # range that follows every ping would cut the bottom off on a slope).
            reach_m = (len(ping[1]) * ping[0] - self.offset_m) if ping else 30.0
            want_mm = int(1000 * min(max(1.3 * (depth_m or 0.0) + 0.5, 2.0), reach_m))
            self.scan_start_mm = 0
            self._auto_range_mm = max(self._auto_range_mm, want_mm)
            self.scan_length_mm = self._auto_range_mm
        common = dict(distance=dist_mm, confidence=conf, transmit_duration=50,
                      ping_number=self.ping_number % 2**32, scan_start=self.scan_start_mm,
                      scan_length=self.scan_length_mm, gain_setting=self.gain_setting)
        self._latest[p.DISTANCE] = dict(common)
        self._latest[p.DISTANCE_SIMPLE] = dict(distance=dist_mm, confidence=conf)
        if ping is not None:
            bin_m, amp = ping
            z = (self.scan_start_mm / 1000.0 + self.offset_m
                 + (np.arange(self.N_BINS) + 0.5) * self.scan_length_mm / 1000.0 / self.N_BINS)
            zw = (np.arange(len(amp)) + 0.5) * bin_m
            a = np.interp(z, zw, np.asarray(amp, float))
            if self.auto:
                peak_db = a.max()
                fits = [k for k in range(len(p.GAIN_FACTORS))
                        if peak_db - self.full_scale_db + p.gain_db(k) <= 0.0]
                self.gain_setting = fits[-1] if fits else 0
                common["gain_setting"] = self.gain_setting
            counts = 255 + (a - self.full_scale_db + p.gain_db(self.gain_setting)) / p.DB_PER_COUNT
            data = np.clip(np.round(counts), 0, 255).astype(np.uint8).tobytes()
            self._latest[p.PROFILE] = dict(common, profile_data=data)
        return b"".join(self._frame(i) for i in sorted(self.streaming) if i in self._latest)


# ------------------------------------------------------------------ EZO


class EzoEmulator:
    """An Atlas Scientific EZO circuit in UART mode.

    Parameters
    ----------
    kind : {"ph", "do", "ec", "rtd"}
    read_value : callable
        ``read_value() -> float`` the true value (EC: µS/cm; TDS, salinity
        and specific gravity are derived from it, see docs/sensors.md).

    Answers ``R``, ``RT,<t>`` (stores ``compensation_c``), ``T,?``, ``C,0/1``,
    ``C,?``, ``*OK,0/1``, ``O,<p>,0/1``, ``O,?``, ``I``, ``Sleep``; anything
    else gets ``*ER``. Set ``fault`` (e.g. ``"*OV"``) to answer it instead of
    readings, ``silent`` to answer nothing. In continuous mode
    :meth:`continuous` returns the line the circuit would send each second.
    """

    def __init__(self, kind: str, read_value: Callable[[], float]):
        if kind not in ("ph", "do", "ec", "rtd"):
            raise ValueError(f"unknown EZO kind {kind!r}")
        self.kind, self.read_value = kind, read_value
        self.response_codes = True
        self.continuous_on = True  # the factory default
        self.compensation_c = 25.0
        self.outputs = {"ec": ["EC"], "do": ["MG"]}.get(kind, [])
        self.fault: Optional[str] = None
        self.silent = False
        self.commands: list[str] = []
        self._buf = bytearray()

    def _value_line(self) -> str:
        v = float(self.read_value())
        if self.kind == "ec":
            derived = {"EC": f"{v:.2f}", "TDS": f"{0.54 * v:.2f}", "S": f"{0.00064 * v:.2f}",
                       "SG": f"{1.0 + 0.00000064 * v:.3f}"}
            return ",".join(derived[o] for o in ("EC", "TDS", "S", "SG") if o in self.outputs)
        if self.kind == "do" and "%" in self.outputs and "MG" not in self.outputs:
            return f"{v / 9.09 * 100.0:.1f}"
        if self.kind == "do" and "%" in self.outputs:
            return f"{v:.2f},{v / 9.09 * 100.0:.1f}"
        return f"{v:.3f}" if self.kind == "ph" else f"{v:.2f}"

    def _ok(self) -> str:
        return "*OK\r" if self.response_codes else ""

    def continuous(self) -> bytes:
        """The unsolicited reading of continuous mode (empty when off)."""
        if not self.continuous_on or self.silent:
            return b""
        return (self._value_line() + "\r").encode()

    def handle(self, data: bytes) -> bytes:
        out = []
        for b in data:
            if b == 13:
                line = bytes(self._buf).decode("ascii", "replace").strip()
                self._buf.clear()
                if line:
                    self.commands.append(line)
                    out.append(self._command(line))
            elif b != 10:
                self._buf.append(b)
                if len(self._buf) > 64:
                    self._buf.clear()
                    out.append("*ER\r")
        return b"" if self.silent else "".join(out).encode()

    def _command(self, line: str) -> str:
        up = line.upper()
        parts = up.split(",")
        if up in ("R",) or parts[0] == "RT":
            if parts[0] == "RT":
                try:
                    self.compensation_c = float(parts[1])
                except (IndexError, ValueError):
                    return "*ER\r"
            if self.fault:
                return self.fault + "\r"
            return self._value_line() + "\r" + self._ok()
        if parts[0] == "T" and parts[1:] == ["?"]:
            return f"?T,{self.compensation_c:.2f}\r" + self._ok()
        if parts[0] == "C" and len(parts) == 2 and parts[1] in ("0", "1", "?"):
            if parts[1] == "?":
                return f"?C,{int(self.continuous_on)}\r" + self._ok()
            self.continuous_on = parts[1] == "1"
            return self._ok()
        if parts[0] == "*OK" and len(parts) == 2 and parts[1] in ("0", "1", "?"):
            if parts[1] == "?":
                return f"?*OK,{int(self.response_codes)}\r"
            self.response_codes = parts[1] == "1"
            return self._ok()
        if parts[0] == "O" and len(parts) == 2 and parts[1] == "?":
            return "?O," + ",".join(self.outputs) + "\r" + self._ok()
        if parts[0] == "O" and len(parts) == 3 and parts[2] in ("0", "1"):
            allowed = {"ec": ("EC", "TDS", "S", "SG"), "do": ("MG", "%")}.get(self.kind, ())
            if parts[1] not in allowed:
                return "*ER\r"
            if parts[2] == "1" and parts[1] not in self.outputs:
                self.outputs.append(parts[1])
            elif parts[2] == "0" and parts[1] in self.outputs:
                self.outputs.remove(parts[1])
            return self._ok()
        if up == "I":
            return f"?I,{ {'ph': 'pH', 'do': 'DO', 'ec': 'EC', 'rtd': 'RTD'}[self.kind]},2.16\r" + self._ok()
        if up == "SLEEP":
            return "*SL\r"
        return "*ER\r"


# ------------------------------------------------------------------ Modbus


class ModbusTurbidityEmulator:
    """A Modbus RTU turbidity probe (SEN0710-like: reg 0 NTU x 10, reg 1 deg C x 10).

    Reads of registers 0..1 with function 0x03 or 0x04 are answered; other
    functions get exception 1, registers beyond 1 exception 2; frames with a
    bad CRC or for another address get no reply (as a real slave).
    """

    def __init__(self, read_ntu: Callable[[], float], read_temp_c: Callable[[], float],
                 address: int = 1):
        self.read_ntu, self.read_temp_c, self.address = read_ntu, read_temp_c, address
        self.silent = False
        self.requests = 0
        self._buf = bytearray()

    def _registers(self) -> list[int]:
        ntu = min(65535, max(0, int(round(self.read_ntu() * 10.0))))
        temp = min(32767, max(-32768, int(round(self.read_temp_c() * 10.0))))
        return [ntu, temp & 0xFFFF]

    def handle(self, data: bytes) -> bytes:
        """Bytes in (any chunking), replies out. Requests are 8 bytes."""
        self._buf += data
        out = b""
        while len(self._buf) >= 8:
            frame = bytes(self._buf[:8])
            if not check_crc(frame):
                # resynchronise: a real slave waits for line silence; drop a byte
                del self._buf[0]
                continue
            del self._buf[:8]
            out += self._answer(frame)
        return b"" if self.silent else out

    def _answer(self, frame: bytes) -> bytes:
        addr, func = frame[0], frame[1]
        if addr != self.address:
            return b""
        self.requests += 1
        if func not in READ_FUNCTIONS:
            return with_crc(bytes([addr, func | 0x80, 1]))
        start = int.from_bytes(frame[2:4], "big")
        count = int.from_bytes(frame[4:6], "big")
        if count < 1 or count > 125:
            return with_crc(bytes([addr, func | 0x80, 3]))
        if start + count > 2:
            return with_crc(bytes([addr, func | 0x80, 2]))
        regs = self._registers()[start:start + count]
        payload = b"".join(r.to_bytes(2, "big") for r in regs)
        return with_crc(bytes([addr, func, len(payload)]) + payload)


# ------------------------------------------------------------ motor controller


class MotorControllerEmulator:
    """Oboat's motor controller (docs/sensors.md, "Motor controller protocol").

    ``$POTHR,<seq>,<n>,<thrust_n>...`` sets the thrust of ``n`` thrusters and
    is answered with one ``$POESC,<i>,<rpm>,<current_a>,<voltage_v>`` per
    thruster and one ``$POBAT,<voltage_v>,<energy_wh>,<capacity_wh>,<seq>``.

    Parameters
    ----------
    n_thrusters : int
    on_thrust : callable
        ``on_thrust(list[float])`` newtons, called for every valid command.
    read_esc : callable
        ``read_esc() -> list[(rpm, current_a, voltage_v)]``, one per thruster.
    read_battery : callable
        ``read_battery() -> (voltage_v, energy_wh, capacity_wh)``.
    """

    def __init__(self, n_thrusters: int, on_thrust: Callable[[list[float]], None],
                 read_esc: Callable[[], Sequence[tuple[float, float, float]]],
                 read_battery: Callable[[], tuple[float, float, float]]):
        self.n = n_thrusters
        self.on_thrust, self.read_esc, self.read_battery = on_thrust, read_esc, read_battery
        self.framer = NmeaFramer()
        self.rejected = 0
        self.last_seq = -1

    def telemetry(self) -> bytes:
        out = b""
        for i, (rpm, cur, volt) in enumerate(self.read_esc()):
            out += nmea_sentence(f"POESC,{i},{rpm:.0f},{cur:.2f},{volt:.2f}")
        v, e, cap = self.read_battery()
        seq = f",{self.last_seq}" if self.last_seq >= 0 else ""
        return out + nmea_sentence(f"POBAT,{v:.2f},{e:.2f},{cap:.1f}{seq}")

    def handle(self, data: bytes) -> bytes:
        answered = False
        for s in self.framer.feed(data):
            if s.talker != "P" or s.kind != "OTHR":
                self.rejected += 1
                continue
            try:
                seq, n = int(s.fields[0]), int(s.fields[1])
                thrust = [float(x) for x in s.fields[2:]]
            except (IndexError, ValueError):
                self.rejected += 1
                continue
            if n != self.n or len(thrust) != n or not all(math.isfinite(x) for x in thrust):
                self.rejected += 1
                continue
            self.last_seq = seq
            self.on_thrust(thrust)
            answered = True
        # Commands that arrive together are applied in order and answered
        # once, for the newest: a backlog is not replayed as stale telemetry.
        return self.telemetry() if answered else b""
