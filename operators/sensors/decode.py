"""``oboat decode FILE|PORT-URL``: what the drivers would publish, one message a line.

For checking a new receiver: every NMEA sentence goes through the same code
as the gps, heading and sonar drivers (framer, decoder, fix merger, heading
and sonar readers), and each message they would publish is printed, as one
JSON object a line with ``--json`` (``{"class": "GpsFix", ...}``, like
``gpspipe -w``). ``--summary`` prints the sentence counts and the drops by
reason at the end.

Three inputs: NMEA 0183 (text), Ping2 / Ping1D binary (a capture starting
with ``BR``, or a port with ``--device ping2``: the Ping2 driver's reader),
and Lowrance logs (``.sl2``, ``.sl3``, ``.slg``: operators.sensors.sl2). For
the two echosounders the fish detector (operators.habitat.detect) runs over
their pings and its fish are printed as ``FishEvent(source="echogram")``.

``t`` of an NMEA message is the receiver's latest UTC (s) — 0 until a dated
fix — since a capture has no mission clock; a Lowrance ping's is its log time.

:class:`NmeaSession` and :class:`Ping1dSession` are pure (bytes in, messages
out); :func:`run` does the file/port I/O for the CLI.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Callable, Iterable, Optional

import msgspec

from oboat.messages import EchoPing, FishEvent
from operators.habitat.detect import FishDetector

from . import ping1d
from .heading import HeadingReader
from .nmea import FixMerger, NmeaDecoder, NmeaError, Sentence, epoch_to_fix
from .ping2 import Ping2Reader
from .proprietary import decode_proprietary
from .sl2 import SUFFIXES as SL2_SUFFIXES
from .sl2 import Sl2Error, Sl2Log
from .sonar import SonarReader


class DecodeError(Exception):
    """Input that cannot be decoded at all (the CLI prints it on one line)."""


class NmeaSession:
    """NMEA bytes -> the messages the gps, heading and sonar drivers would publish.

    Parameters
    ----------
    boat : str
        Boat name written into the messages.
    variation_deg : float, optional
        Magnetic variation (+ east) for HDM/HDG without one, as the heading driver's.
    """

    def __init__(self, boat: str = "decode", variation_deg: Optional[float] = None):
        self.boat = boat
        self.decoder = NmeaDecoder()
        self.merger = FixMerger()
        self.heading = HeadingReader(variation_deg)
        self.sonar = SonarReader()
        self.utc_s = 0.0
        self.no_fix = 0
        self.proprietary_malformed = 0
        self.published: dict[str, int] = {}

    def feed(self, data: bytes) -> list:
        out: list = []
        for rec in self.decoder.feed(data):
            if isinstance(rec, Sentence):
                try:
                    rec = decode_proprietary(rec)
                except (NmeaError, ValueError):
                    self.proprietary_malformed += 1
                    continue
                if rec is None:
                    continue
            self._epochs(self.merger.add(rec), out)
            for reader in (self.heading, self.sonar):
                msg = reader.feed(rec, self.boat, self.utc_s)
                if msg is not None:
                    out.append(msg)
        return self._count(out)

    def flush(self) -> list:
        """End of input (or the line went quiet): the open epoch."""
        out: list = []
        self._epochs(self.merger.flush(), out)
        return self._count(out)

    def _epochs(self, epochs, out: list) -> None:
        for e in epochs:
            if e.utc_s is not None:
                self.utc_s = e.utc_s
            fix = epoch_to_fix(e, self.boat, self.utc_s)
            if fix is None:
                self.no_fix += 1
            else:
                out.append(fix)

    def _count(self, msgs: list) -> list:
        for m in msgs:
            name = type(m).__name__
            self.published[name] = self.published.get(name, 0) + 1
        return msgs

    def summary(self) -> dict:
        """Sentence counts by address, drops by reason, and what was published."""
        d = self.decoder
        drops = {k: v for k, v in d.dropped.items() if v}
        for name, n in (("proprietary_malformed", self.proprietary_malformed),
                        ("heading_invalid", self.heading.invalid)):
            if n:
                drops[name] = n
        return {"class": "SUMMARY", "sentences": dict(sorted(d.sentences.items())),
                "dropped": drops, "unknown": d.unknown, "ais": d.ais,
                "epochs_without_fix": self.no_fix, "amended_epochs": self.merger.amended,
                "position_conflicts": self.merger.conflicts, "published": self.published}


class Ping1dSession:
    """Ping1D bytes -> what the Ping2 driver would publish (Depth, EchoPing)."""

    def __init__(self, boat: str = "decode"):
        self.boat = boat
        self.framer = ping1d.Ping1dFramer()
        self.reader = Ping2Reader()
        self.messages: dict[str, int] = {}

    def feed(self, data: bytes) -> list:
        out: list = []
        for m in self.framer.feed(data):
            self.messages[m.name] = self.messages.get(m.name, 0) + 1
            out += self.reader.feed(m, self.boat, 0.0)
        return out

    def flush(self) -> list:
        return []

    def summary(self) -> dict:
        drops = {k: v for k, v in self.framer.dropped.items() if v}
        drops.update({k: v for k, v in self.reader.counts.items() if v})
        return {"class": "SUMMARY", "messages": dict(sorted(self.messages.items())),
                "dropped": drops}


class FishFinder:
    """Runs the fish detector over the EchoPings passing through; adds its FishEvents.

    ``by_index``: time the pings by their index (a Ping1D capture has no clock).
    """

    def __init__(self, boat: str = "decode", by_index: bool = False):
        self.boat, self.by_index = boat, by_index
        self.detector = FishDetector()
        self.pings = 0

    def __call__(self, msgs: list) -> list:
        out = []
        for m in msgs:
            out.append(m)
            if isinstance(m, EchoPing):
                t = float(self.pings) if self.by_index else m.t
                self.pings += 1
                out += self._events(self.detector.process(t, m.amplitude_db, m.bin_m))
        return out

    def flush(self) -> list:
        return self._events(self.detector.flush())

    def _events(self, found) -> list:
        return [FishEvent(boat=self.boat, t=d.t_s, depth_m=d.depth_m, strength_db=d.strength_db,
                          source="echogram") for d in found]


# ---------------------------------------------------------------------- CLI


def _fields(msg) -> dict:
    fields = msgspec.to_builtins(msg)
    fields.pop("type", None)  # the message tag: the class says it
    return fields


def to_json(msg) -> bytes:
    """One message as a JSON object with its class first."""
    return msgspec.json.encode({"class": type(msg).__name__, **_fields(msg)})


def to_text(msg) -> str:
    fields = _fields(msg)
    fields.pop("boat", None)
    parts = []
    for k, v in fields.items():
        if v is None or v == [] or v == "":
            continue
        if isinstance(v, list) and len(v) > 6:
            v = f"[{len(v)} values]"
        elif isinstance(v, float):
            v = repr(round(v, 7))
        parts.append(f"{k}={v}")
    return f"{type(msg).__name__} " + " ".join(parts)


def is_port_url(source: str) -> bool:
    return "://" in source or source.startswith("/dev/")


def file_chunks(path: Path) -> Iterable[bytes]:
    """A capture's bytes without ``#`` comment lines (gpsd's headers)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DecodeError(f"cannot read {path}: {exc.strerror or exc}") from None
    yield b"".join(ln for ln in data.splitlines(keepends=True) if not ln.startswith(b"#"))


def port_chunks(url: str, baud: int, duration_s: float, on_idle: Callable[[], None],
                hello: bytes = b""):
    """Bytes from a serial URL until ``duration_s`` (wall) passes (0: until interrupted);
    ``hello`` is written once the port is open (a Ping2's ``continuous_start``)."""
    from .serialport import open_serial, read_available

    try:
        port = open_serial(url, baud, 0.1)
        if hello:
            port.write(hello)
    except Exception as exc:  # noqa: BLE001 - serial raises many types
        raise DecodeError(f"cannot open {url}: {exc}") from None
    end = time.monotonic() + duration_s if duration_s > 0 else float("inf")
    try:
        while time.monotonic() < end:
            try:
                data = read_available(port)
            except Exception as exc:  # noqa: BLE001 - link lost
                raise DecodeError(f"{url}: {exc}") from None
            if data:
                yield data
            else:
                on_idle()  # the line went quiet: the receiver's cycle is over
    finally:
        port.close()


def _kind(args: argparse.Namespace) -> str:
    if is_port_url(args.source):
        return args.device
    path = Path(args.source)
    if path.suffix.lower() in SL2_SUFFIXES:
        return "sl2"
    try:
        with open(path, "rb") as f:
            head = f.read(2)
    except OSError as exc:
        raise DecodeError(f"cannot read {path}: {exc.strerror or exc}") from None
    return "ping2" if head == b"BR" else "nmea"


def run(args: argparse.Namespace, out=None) -> int:
    out = out or sys.stdout

    def emit(msgs) -> None:
        for m in msgs:
            out.write((to_json(m).decode() if args.json else to_text(m)) + "\n")
        out.flush()

    source, kind = args.source, _kind(args)
    if kind == "sl2":
        return _run_sl2(args, emit, out)
    session = NmeaSession(variation_deg=args.variation_deg) if kind == "nmea" else Ping1dSession()
    fish = FishFinder(by_index=True) if kind == "ping2" else (lambda msgs: msgs)
    if is_port_url(source):
        hello = ping1d.build_continuous_start(ping1d.PROFILE) if kind == "ping2" else b""
        chunks = port_chunks(source, args.baud, args.duration,
                             lambda: emit(fish(session.flush())), hello)
    else:
        chunks = file_chunks(Path(source)) if kind == "nmea" else iter([Path(source).read_bytes()])
    for chunk in chunks:
        emit(fish(session.feed(chunk)))
    emit(fish(session.flush()))
    if kind == "ping2":
        emit(fish.flush())
    summary = session.summary()
    if args.summary:
        out.write(msgspec.json.encode(summary).decode() + "\n")
    found = summary["sentences"] if kind == "nmea" else summary["messages"]
    if not is_port_url(source) and not found:
        what = "NMEA sentence" if kind == "nmea" else "Ping1D message"
        raise DecodeError(f"{source}: no {what} found (dropped: {summary['dropped'] or 'nothing'})")
    return 0


def _run_sl2(args: argparse.Namespace, emit, out) -> int:
    log = Sl2Log(Path(args.source), channel=args.channel)
    fish = FishFinder()
    published: dict[str, int] = {}
    try:
        for msg in log.messages():
            msgs = fish([msg])
            for m in msgs:
                published[type(m).__name__] = published.get(type(m).__name__, 0) + 1
            emit(msgs)
    except Sl2Error as exc:
        raise DecodeError(str(exc)) from None
    tail = fish.flush()
    if tail:
        published["FishEvent"] = published.get("FishEvent", 0) + len(tail)
    emit(tail)
    if args.summary:
        summary = {"class": "SUMMARY", "frames": log.counts, "published": published}
        out.write(msgspec.json.encode(summary).decode() + "\n")
    if not log.counts["frames"]:
        raise DecodeError(f"{args.source}: no frame in this Lowrance log")
    return 0


def cmd_decode(args: argparse.Namespace) -> int:
    try:
        return run(args)
    except DecodeError as exc:
        print(f"oboat decode: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # the reader (| head) went away: stop quietly, as gpspipe does
        sys.stdout = open(os.devnull, "w")
        return 0


def add_parser(sub) -> None:
    """Register ``oboat decode`` on the CLI's subparsers."""
    p = sub.add_parser("decode", help="print what the drivers would publish from a capture "
                                      "file or a port URL")
    p.add_argument("source", help="capture file, or a serial URL (/dev/ttyUSB0, socket://h:p)")
    p.add_argument("--json", action="store_true", help="one JSON object a line")
    p.add_argument("--summary", action="store_true",
                   help="then sentence counts and drops by reason (JSON)")
    p.add_argument("--baud", type=int, default=4800, help="serial speed of a port")
    p.add_argument("--duration", type=float, default=0.0,
                   help="stop reading a port after this many s (0: until Ctrl-C)")
    p.add_argument("--variation-deg", type=float, default=None,
                   help="magnetic variation, + east, for HDM/HDG that lack it")
    p.add_argument("--device", choices=("nmea", "ping2"), default="nmea",
                   help="what speaks on a port (a file's kind is told by its content)")
    p.add_argument("--channel", type=int, default=0,
                   help="Lowrance log channel (0 primary, 1 secondary, 2 downscan)")
    p.set_defaults(fn=cmd_decode)
