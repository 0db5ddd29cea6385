"""Shared plumbing of the NMEA-speaking driver operators (gps, heading, sonar, thrusters).

:func:`replay_schedule` (pure) paces a capture file; :class:`NmeaPortOperator`
reads a serial URL or a replay file, frames and decodes NMEA, and hands each
record to ``handle(record)`` under ``self.lock``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Optional

import msgspec

from oboat.operator import MissionContext, Operator

from .nmea import NmeaDecoder, NmeaError, NmeaFramer, Sentence, parse_tod
from .proprietary import decode_proprietary
from .serialport import check_sources, open_serial, read_available

#: Where the time of day sits in sentences that carry one (field index).
_TOD_FIELD = {"GGA": 0, "RMC": 0, "GLL": 4, "ZDA": 0, "GST": 0, "GNS": 0}
_PROPRIETARY_TOD_FIELD = {"OFSH": 0, "OECH": 0, "ASHR": 0}


def _tod(s: Sentence) -> Optional[float]:
    if s.talker == "P":
        i = _PROPRIETARY_TOD_FIELD.get(s.kind)
    else:
        i = _TOD_FIELD.get(s.kind)
    if i is None or i >= len(s.fields):
        return None
    try:
        return parse_tod(s.fields[i])
    except NmeaError:
        return None


def replay_schedule(data: bytes, period_s: float = 0.1) -> Iterator[tuple[float, bytes]]:
    """Yield ``(delay_s, line)`` to replay a capture at the pace it was recorded.

    Lines starting with ``#`` are comments. When the capture has sentence
    times, the delay before a line is the step of time of day since the
    previous timed line (jumps backwards or over an hour take ``period_s``);
    untimed lines follow without delay. A capture without any time plays one
    line every ``period_s``.
    """
    lines = [ln for ln in data.splitlines(keepends=True)
             if ln.strip() and not ln.startswith(b"#")]
    framer = NmeaFramer()
    tods = []
    for ln in lines:
        got = framer.feed(ln if ln.endswith((b"\n", b"\r")) else ln + b"\n")
        tods.append(_tod(got[0]) if got else None)
    timed = any(t is not None for t in tods)
    last: Optional[float] = None
    for ln, tod in zip(lines, tods):
        if not timed:
            yield period_s, ln
            continue
        delay = 0.0
        if tod is not None:
            if last is not None and tod != last:
                step = (tod - last) % 86400.0
                delay = step if step < 3600.0 else period_s
            last = tod
        yield delay, ln


class NmeaPortParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Common parameters: a serial URL, or a capture file to replay."""

    port: str = ""
    baud: int = 4800
    replay: str = ""  # a capture file; replaces the port
    speed: float = 1.0  # replay speed factor
    read_timeout_s: float = 0.1
    reconnect_s: float = 1.0  # mission time between reconnect attempts

    def __post_init__(self):
        if not self.port and not self.replay:
            raise ValueError("set `port` (a serial URL) or `replay` (a capture file)")
        if self.baud <= 0:
            raise ValueError(f"baud must be > 0, got {self.baud}")
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, got {self.speed}")
        if not 0 < self.read_timeout_s <= 0.2:
            raise ValueError("read_timeout_s must be in (0, 0.2] so that stop is noticed")
        if not self.reconnect_s > 0:
            raise ValueError("reconnect_s must be > 0")


class PortOwner:
    """Mixin of the drivers that own ``self.port`` (an open serial port or None),
    guarded by ``self.lock``, and count ``self.counts["reconnects"]``."""

    def _read(self) -> Optional[bytes]:
        """What has arrived (b"" after a quiet read timeout), or None when the link
        was lost (the port is closed, to be reopened)."""
        try:
            return read_available(self.port)
        except Exception as exc:  # noqa: BLE001 - link lost: reopen
            if self.stopping:
                return None  # stop() closed the port under this read: not a lost link
            self.log.warning("%s: %s; reconnecting", self.params.port, exc)
            self.counts["reconnects"] += 1
            self._close_port()
            return None

    def _close_port(self) -> None:
        with self.lock:
            port, self.port = self.port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001
                pass

    def stop(self) -> None:
        self._close_port()


class NmeaPortOperator(PortOwner, Operator):
    """Base of the NMEA driver operators. Subclasses define ``handle(record)``
    (called under ``self.lock`` for decoded standard records, and for Oboat's
    proprietary records) and may override ``end_of_replay()``."""

    Params = NmeaPortParams

    @classmethod
    def check(cls, params: NmeaPortParams, mission: MissionContext) -> None:
        check_sources(params, ("port",))

    def start(self) -> None:
        self.decoder = NmeaDecoder()
        self.counts = {"reconnects": 0, "proprietary_malformed": 0}
        self.port = None
        self.background(self.read_loop)

    # ------------------------------------------------------------ reading
    def read_loop(self) -> None:
        if self.params.replay:
            self._replay()
        else:
            self._serial()

    def _feed(self, data: bytes) -> None:
        recs = self.decoder.feed(data)
        with self.lock:
            for rec in recs:
                if isinstance(rec, Sentence):
                    try:
                        rec = decode_proprietary(rec)
                    except (NmeaError, ValueError):
                        self.counts["proprietary_malformed"] += 1
                        continue
                    if rec is None:
                        continue
                self.handle(rec)
            self.end_of_chunk()

    def _replay(self) -> None:
        data = Path(self.params.replay).read_bytes()
        for delay_s, line in replay_schedule(data):
            if delay_s > 0:
                # A pause in the capture is the line going quiet between two cycles.
                with self.lock:
                    self.line_idle()
                if not self.sleep(delay_s / self.params.speed):
                    return
            if self.stopping:
                return
            self._feed(line if line.endswith((b"\n", b"\r")) else line + b"\n")
        with self.lock:
            self.end_of_replay()

    def _serial(self) -> None:
        p = self.params
        while not self.stopping:
            if self.port is None:
                try:
                    port = open_serial(p.port, p.baud, p.read_timeout_s)
                except Exception as exc:  # noqa: BLE001 - serial raises many types
                    self.counts["reconnects"] += 1
                    self.log.warning("cannot open %s: %s", p.port, exc)
                    if not self.sleep(p.reconnect_s):
                        return
                    continue
                with self.lock:
                    self.port = port
            data = self._read()
            if data is None:
                continue
            if data:
                self._feed(data)
            else:
                # A whole read timeout without a byte: the receiver's cycle has ended.
                with self.lock:
                    self.line_idle()

    # -------------------------------------------------------- subclass API
    def end_of_chunk(self) -> None:
        """Called after the records of one read chunk (hook; default nothing)."""

    def handle(self, record) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def end_of_replay(self) -> None:
        """Called once when a replay file is exhausted."""

    def line_idle(self) -> None:
        """Called (under ``self.lock``) when the line has been quiet for a read
        timeout, or a replay pauses: the device's cycle is over (hook; default nothing)."""
