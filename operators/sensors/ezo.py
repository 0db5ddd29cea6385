"""Atlas Scientific EZO circuits (pH, DO, EC, RTD) in UART mode.

Pure part: :func:`parse_reply`, :class:`EzoFramer` (bytes -> replies),
command builders (``cmd_*``) and :func:`reading_from_values`. Driver part:
:class:`EzoProbe`, which opens its port with ``serial.serial_for_url`` and
polls one reading at a time (``R`` or ``RT,<temp_c>``), counting errors,
timeouts and reconnects.

Protocol (docs/sensors.md): ASCII commands end in CR, replies end in CR;
9600 baud 8N1. A reading is a line of comma-separated numbers, followed by
``*OK`` when response codes are on. ``*ER`` unknown command or bad argument,
``*OV``/``*UV`` over/under-voltage, ``*RS`` reset, ``*RE`` ready after boot,
``*SL`` sleeping, ``*WA`` woken, ``*DONE`` end of an export.
"""

from __future__ import annotations

import time
from typing import Callable, Literal, Optional

import msgspec

from .serialport import PolledPort, read_available

ProbeKind = Literal["ph", "do", "ec", "rtd"]
PROBE_KINDS = ("ph", "do", "ec", "rtd")

#: Longest reply line kept, bytes (the longest real reply, an EC reading with four values, is ~30).
MAX_REPLY_BYTES = 64

CODES = {
    "*OK": "ok", "*ER": "error", "*OV": "overvolt", "*UV": "undervolt", "*RS": "reset",
    "*RE": "ready", "*SL": "sleep", "*WA": "wake", "*DONE": "done",
}


class EzoReply(msgspec.Struct, frozen=True):
    """One reply line.

    ``kind`` is ``"value"`` (``values`` holds the numbers), one of the
    response codes (``"ok"``, ``"error"``, ``"overvolt"``, ``"undervolt"``,
    ``"reset"``, ``"ready"``, ``"sleep"``, ``"wake"``, ``"done"``), ``"info"``
    (a ``?X,...`` query answer, in ``text``) or ``"invalid"``.
    """

    kind: str
    values: tuple[float, ...] = ()
    text: str = ""


def parse_reply(line: str) -> EzoReply:
    """Classify one reply line (without its CR); never raises."""
    line = line.strip()
    if not line:
        return EzoReply("invalid", text=line)
    code = CODES.get(line.upper())
    if code is not None:
        return EzoReply(code, text=line)
    if line.startswith("?"):
        return EzoReply("info", text=line)
    values = []
    for part in line.split(","):
        try:
            v = float(part)
        except ValueError:
            return EzoReply("invalid", text=line)
        if v != v or v in (float("inf"), float("-inf")):
            return EzoReply("invalid", text=line)
        values.append(v)
    return EzoReply("value", values=tuple(values), text=line)


class EzoFramer:
    """Cut the byte stream of an EZO circuit into replies (CR or LF ends a line).

    ``dropped`` counts lines that are too long or not printable ASCII.
    """

    def __init__(self, max_line_bytes: int = MAX_REPLY_BYTES):
        self.max_line_bytes = max_line_bytes
        self.dropped = {"too_long": 0, "binary": 0}
        self._buf = bytearray()
        self._overflow = False

    def feed(self, data: bytes) -> list[EzoReply]:
        out = []
        for b in data:
            if b in (13, 10):
                if not self._overflow and self._buf:
                    line = bytes(self._buf)
                    if all(32 <= c < 127 for c in line):
                        out.append(parse_reply(line.decode("ascii")))
                    else:
                        self.dropped["binary"] += 1
                self._buf.clear()
                self._overflow = False
            elif not self._overflow:
                self._buf.append(b)
                if len(self._buf) > self.max_line_bytes:
                    self.dropped["too_long"] += 1
                    self._buf.clear()
                    self._overflow = True
        return out


# ---------------------------------------------------------------- commands


def cmd_read() -> bytes:
    return b"R\r"


def cmd_read_compensated(temp_c: float) -> bytes:
    """``RT,<temp_c>``: a reading compensated for the water temperature."""
    if not -20.0 <= temp_c <= 120.0:
        raise ValueError(f"compensation temperature out of range: {temp_c} C")
    return f"RT,{temp_c:.2f}\r".encode()


def cmd_continuous(on: bool) -> bytes:
    return b"C,1\r" if on else b"C,0\r"


def cmd_response_codes(on: bool) -> bytes:
    return b"*OK,1\r" if on else b"*OK,0\r"


def cmd_output(parameter: str, on: bool) -> bytes:
    """``O,<parameter>,<0|1>``: enable/disable an output (EC: EC/TDS/S/SG, DO: mg/%)."""
    if not (parameter == "%" or parameter.isalnum()):
        raise ValueError(f"bad output parameter {parameter!r}")
    return f"O,{parameter},{1 if on else 0}\r".encode()


#: Commands sent once after (re)connecting, per probe: stop continuous mode,
#: turn *OK on, and fix the output set so a reading's layout is known.
SETUP = {
    "ph": [cmd_continuous(False), cmd_response_codes(True)],
    "rtd": [cmd_continuous(False), cmd_response_codes(True)],
    "do": [cmd_continuous(False), cmd_response_codes(True), cmd_output("mg", True),
           cmd_output("%", False)],
    "ec": [cmd_continuous(False), cmd_response_codes(True)]
          + [cmd_output(p, True) for p in ("EC", "TDS", "S", "SG")],
}


class EzoReading(msgspec.Struct, frozen=True, kw_only=True):
    """One probe reading; only the fields of its kind are set."""

    kind: str
    ph: Optional[float] = None
    do_mgl: Optional[float] = None
    ec_us_cm: Optional[float] = None
    tds_ppm: Optional[float] = None
    salinity_psu: Optional[float] = None
    specific_gravity: Optional[float] = None
    temp_c: Optional[float] = None


def reading_from_values(kind: str, values: tuple[float, ...]) -> EzoReading:
    """Map a value line onto a reading (EC order: EC, TDS, salinity, SG).

    Raises
    ------
    ValueError
        When the number of values does not fit the probe.
    """
    if kind not in PROBE_KINDS:
        raise ValueError(f"unknown probe kind {kind!r}")
    if kind == "ec":
        if not 1 <= len(values) <= 4:
            raise ValueError(f"EC reading has {len(values)} values")
        ec, tds, sal, sg = (tuple(values) + (None, None, None))[:4]
        return EzoReading(kind=kind, ec_us_cm=ec, tds_ppm=tds, salinity_psu=sal,
                          specific_gravity=sg)
    if len(values) != 1:
        raise ValueError(f"{kind} reading has {len(values)} values")
    v = values[0]
    if kind == "ph":
        if not 0.0 <= v <= 14.0:
            raise ValueError(f"pH {v} outside 0..14")
        return EzoReading(kind=kind, ph=v)
    if kind == "do":
        return EzoReading(kind=kind, do_mgl=v)
    if v <= -1000.0:  # the RTD circuit reports -1023 with no probe attached
        raise ValueError("no RTD probe attached")
    return EzoReading(kind=kind, temp_c=v)


# ------------------------------------------------------------------ driver


class EzoProbe(PolledPort):
    """Poll one EZO circuit on a serial URL.

    Parameters
    ----------
    url : str
        ``/dev/ttyUSB0``, ``socket://127.0.0.1:5610``, ``loop://`` ...
    kind : {"ph", "do", "ec", "rtd"}
    baudrate : int
    timeout_s : float
        Per-read serial timeout (s); bounds how long :meth:`read` blocks.
    reply_timeout_s : float
        How long to wait for a reading (a reading takes 0.6-0.9 s).
    open_port : callable, optional
        ``open_port(url, baudrate, timeout_s)`` -> a pyserial-like port (tests).

    Attributes
    ----------
    counts : dict[str, int]
        ``readings``, ``errors`` (``*ER``), ``faults`` (other codes instead
        of a value), ``timeouts``, ``invalid`` (unusable lines), ``reconnects``.
    """

    def __init__(self, url: str, kind: str, *, baudrate: int = 9600, timeout_s: float = 0.1,
                 reply_timeout_s: float = 1.5,
                 open_port: Optional[Callable] = None):
        if kind not in PROBE_KINDS:
            raise ValueError(f"unknown EZO probe kind {kind!r}; expected one of {PROBE_KINDS}")
        self._init_port(url, baudrate, timeout_s, open_port)
        self.kind, self.reply_timeout_s = kind, reply_timeout_s
        self._framer = EzoFramer()
        self.counts = {k: 0 for k in ("readings", "errors", "faults", "timeouts", "invalid",
                                      "reconnects")}

    def _on_open(self) -> None:
        self._framer = EzoFramer()
        for cmd in SETUP[self.kind]:
            self._port.write(cmd)
            self._collect(lambda r: r.kind in ("ok", "error"), 0.5)

    def _collect(self, done: Callable[[EzoReply], bool], budget_s: float) -> list[EzoReply]:
        """Read replies until ``done(reply)`` or the budget (wall time: serial I/O) runs out."""
        got: list[EzoReply] = []
        deadline = time.monotonic() + budget_s
        while time.monotonic() < deadline:
            data = read_available(self._port)  # blocks up to timeout_s for the first byte
            if not data:
                continue
            for r in self._framer.feed(data):
                got.append(r)
                if done(r):
                    return got
        return got

    def read(self, temp_c: Optional[float] = None) -> Optional[EzoReading]:
        """One reading, temperature-compensated when ``temp_c`` is given; None on failure."""
        if not self._ensure_open():
            return None
        cmd = cmd_read() if temp_c is None or self.kind == "rtd" else cmd_read_compensated(temp_c)
        try:
            self._port.reset_input_buffer()
            self._port.write(cmd)
            replies = self._collect(lambda r: r.kind in ("ok", "error") or r.kind in _FAULTS,
                                    self.reply_timeout_s)
        except Exception as exc:  # noqa: BLE001 - a dead port: reconnect next time
            self._drop_port(exc)
            return None
        return self._interpret(replies)

    def _interpret(self, replies: list[EzoReply]) -> Optional[EzoReading]:
        reading = None
        for r in replies:
            if r.kind == "value":
                try:
                    reading = reading_from_values(self.kind, r.values)
                except ValueError as exc:
                    self.counts["invalid"] += 1
                    self.last_fault = str(exc)
            elif r.kind == "error":
                self.counts["errors"] += 1
                self.last_fault = "*ER"
                return None
            elif r.kind in _FAULTS:
                self.counts["faults"] += 1
                self.last_fault = r.text
                if r.kind in ("reset", "ready"):
                    self.close()  # it rebooted into factory mode: redo the setup
                return None
            elif r.kind == "invalid":
                self.counts["invalid"] += 1
        if reading is None:
            if not any(r.kind == "value" for r in replies):
                self.counts["timeouts"] += 1
            return None
        self.counts["readings"] += 1
        return reading


_FAULTS = ("overvolt", "undervolt", "reset", "ready", "sleep", "wake")
