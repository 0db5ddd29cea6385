"""Serial ports by URL, and reading what has arrived in one go.

``serial_for_url`` gives the same object for a device (``/dev/ttyUSB0``),
a TCP bridge (``socket://host:port``, the simulator's devices) and
``loop://`` (tests).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional
from urllib.parse import urlsplit

#: Largest chunk taken from a port in one read, bytes.
MAX_CHUNK_BYTES = 4096


def open_serial(url: str, baud: int, timeout_s: float):
    """Open a serial URL with a read timeout (s)."""
    import serial  # drivers may import serial; the pure parsers do not

    return serial.serial_for_url(url, baudrate=baud, timeout=timeout_s)


def check_url(url: str) -> None:
    """Raise ValueError when ``url`` cannot name a port: an unknown scheme, or a
    ``socket://`` / ``rfc2217://`` URL without ``host:port`` (nothing is opened)."""
    import serial

    if not url:
        raise ValueError("empty port URL")
    try:
        serial.serial_for_url(url, do_not_open=True)
    except ValueError as exc:
        schemes = "socket, rfc2217, loop, spy, alt, hwgrep, cp2110"
        raise ValueError(f"{url!r}: {exc} (a device path or a URL of {schemes})") from None
    if url.startswith(("socket://", "rfc2217://")):
        try:
            parts = urlsplit(url)
            port = parts.port
        except ValueError:
            port = None
        if not parts.hostname or port is None or not 0 < port < 65536:
            raise ValueError(f"{url!r}: expected {url.split('://')[0]}://HOST:PORT with PORT 1..65535")


def check_sources(params, url_fields: tuple[str, ...]) -> None:
    """The ``Operator.check`` of a driver: its ``replay`` file exists, or each
    non-empty URL field names a port (:func:`check_url`); raises ParamError."""
    from oboat.operator import ParamError

    if params.replay:
        if not Path(params.replay).is_file():
            raise ParamError("replay", f"no replay file {params.replay!r}")
        return
    for field in url_fields:
        url = getattr(params, field)
        if url:  # "" = that probe is not fitted
            try:
                check_url(url)
            except ValueError as exc:
                raise ParamError(field, str(exc)) from None


def read_available(port, max_bytes: int = MAX_CHUNK_BYTES) -> bytes:
    """Wait (up to the port's timeout) for a byte, then take what has arrived, without waiting.

    ``in_waiting`` is no byte count on every backend: a ``socket://`` port
    reports 1 when anything is waiting, so ``read(in_waiting)`` took the
    simulator's NMEA one byte per call (an epoch of three sentences cost the
    GPS driver about a hundred reads). The second read is non-blocking
    instead: timeout 0 returns what the OS holds, up to ``max_bytes``.
    """
    data = port.read(1)
    if not data or not port.in_waiting:
        return data
    timeout = port.timeout
    port.timeout = 0
    try:
        return data + port.read(max_bytes)
    finally:
        port.timeout = timeout


class PolledPort:
    """The life cycle of a polled (request/response) probe's port.

    Opened by URL on first use, closed after a failed exchange so that the
    next poll reopens it; every failed open or exchange counts in
    ``counts["reconnects"]`` and says why in ``last_fault``. A driver
    subclasses it, calls :meth:`_init_port` and sets ``counts``.
    """

    def _init_port(self, url: str, baudrate: int, timeout_s: float,
                   open_port: Optional[Callable]) -> None:
        self.url, self.baudrate, self.timeout_s = url, baudrate, timeout_s
        self._open_port = open_port or open_serial
        self._port = None
        self.last_fault = ""

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:  # noqa: BLE001 - closing a dead port must not fail
                pass
            self._port = None

    def _ensure_open(self) -> bool:
        """True when the port is open (opened now if need be; then :meth:`_on_open`)."""
        if self._port is not None:
            return True
        try:
            self._port = self._open_port(self.url, self.baudrate, self.timeout_s)
        except Exception as exc:  # noqa: BLE001 - serial raises many types
            self.counts["reconnects"] += 1
            self.last_fault = f"open {self.url}: {exc}"
            return False
        self._on_open()
        return True

    def _on_open(self) -> None:
        """Set up a freshly opened port (nothing by default)."""

    def _drop_port(self, exc: Exception) -> None:
        """An exchange failed: the port is closed and reopened at the next poll."""
        self.counts["reconnects"] += 1
        self.last_fault = f"{self.url}: {exc}"
        self.close()
