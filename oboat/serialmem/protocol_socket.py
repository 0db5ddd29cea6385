"""``socket://HOST:PORT`` as an in-memory link to an emulated device (lockstep only).

A pyserial port class, so that drivers opened with ``serial_for_url`` run
unchanged. Timeouts are mission seconds; see :mod:`oboat.memports`.
"""

from __future__ import annotations

import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from .. import memports


class Serial(SerialBase):
    """A pyserial port on a :class:`oboat.memports.Link`."""

    def open(self) -> None:
        if self._port is None:
            raise SerialException("port must be configured before it can be used")
        if self.is_open:
            raise SerialException("port already open")
        net = memports.active()
        if net is None:
            raise SerialException(f"{self._port}: no lockstep run in this process")
        parts = urllib.parse.urlsplit(self._port)
        if parts.scheme != "socket" or parts.port is None:
            raise SerialException(f"{self._port}: expected socket://HOST:PORT")
        try:
            self._link = net.connect(parts.hostname or "", parts.port)
        except OSError as exc:
            raise SerialException(str(exc)) from None
        self._net = net
        self.is_open = True

    def _reconfigure_port(self, force_update: bool = False) -> None:
        """Nothing to configure on a memory link (baud rate and framing are the device's)."""

    def close(self) -> None:
        if self.is_open:
            self._link.close()
            self.is_open = False

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        return len(self._link.buf)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        link, waiter = self._link, self._net.waiter
        timeout = self._timeout
        deadline = None if timeout is None else waiter.now() + timeout
        while len(link.buf) < size and not link.closed and timeout != 0 and waiter.can_block():
            left = None if deadline is None else deadline - waiter.now()
            if left is not None and left <= 0:
                break
            if not waiter.wait_readable(link, left):
                break
        if link.closed and not link.buf:
            raise SerialException(f"{self._port}: the device closed the link")
        return link.take(size)

    def write(self, data) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        if self._link.closed:
            raise SerialException(f"{self._port}: the device closed the link")
        data = bytes(data)
        self._link.send(data)
        return len(data)

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        self._link.buf.clear()

    def reset_output_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
