"""In-memory serial links for the lockstep simulation.

In lockstep (:mod:`oboat.lockstep`) every operator runs in one process and
mission time is the scheduler's, so the emulated devices cannot live behind
TCP sockets read by free-running threads: a byte would arrive whenever the OS
delivers it. Instead the simulator's :class:`~operators.sim.serial_server.SerialServer`
registers its device in the process's :class:`MemoryNet`, and the drivers'
unchanged ``serial.serial_for_url("socket://127.0.0.1:PORT")`` opens an
in-memory port on it (the ``socket`` URL handler of :mod:`oboat.serialmem`,
installed for the lockstep run only).

A read on an empty port waits in *mission* time: the reading task is parked
by the scheduler until the device writes or the port's timeout (mission
seconds) has passed. A request to a device (``write``) is answered at once,
in the same mission instant, by the device's handler.
"""

from __future__ import annotations

from typing import Callable, Optional, Protocol


class Waiter(Protocol):
    """What a blocking read needs from the scheduler (:class:`oboat.lockstep.Scheduler`)."""

    def can_block(self) -> bool: ...

    def wait_readable(self, link: "Link", timeout_s: Optional[float]) -> bool: ...

    def wake(self, link: "Link") -> None: ...

    def now(self) -> float: ...


class Link:
    """One client's end of a connection: the bytes the device sent it, not yet read."""

    def __init__(self, device: "MemoryDevice"):
        self.device = device
        self.buf = bytearray()
        self.closed = False
        #: The task parked on this link (set and cleared by the scheduler).
        self.waiter = None

    def push(self, data: bytes) -> None:
        if self.closed or not data:
            return
        self.buf += data
        if self.waiter is not None:
            self.device.net.waiter.wake(self)

    def take(self, n: int) -> bytes:
        out = bytes(self.buf[:n])
        del self.buf[:n]
        return out

    def send(self, data: bytes) -> None:
        """Bytes from the client to the device; its reply comes back on this link."""
        handler = self.device.handler
        if handler is None or self.closed or self.device.closed:
            return
        self.push(handler(bytes(data)))

    def close(self) -> None:
        self.closed = True
        self.device.detach(self)
        if self.waiter is not None:
            self.device.net.waiter.wake(self)


class MemoryDevice:
    """An emulated device at an address: a request handler and the connected links."""

    def __init__(self, net: "MemoryNet", host: str, port: int,
                 handler: Optional[Callable[[bytes], bytes]]):
        self.net, self.host, self.port, self.handler = net, host, port, handler
        self.links: list[Link] = []
        self.closed = False
        self.connections = 0

    def write(self, data: bytes) -> None:
        """Unsolicited bytes (a GPS stream) to every connected client."""
        for link in self.links:
            link.push(data)

    def detach(self, link: Link) -> None:
        if link in self.links:
            self.links.remove(link)

    def disconnect_clients(self) -> None:
        for link in list(self.links):
            link.close()

    def close(self) -> None:
        self.closed = True
        self.disconnect_clients()
        self.net.devices.pop((self.host, self.port), None)


class MemoryNet:
    """The in-memory devices of one lockstep run, by (host, port).

    Port 0 asks for a free port: numbers are handed out in order from
    ``first_free_port``, so the same dataflow gets the same addresses.
    """

    def __init__(self, waiter: Waiter, first_free_port: int = 40000):
        self.waiter = waiter
        self.devices: dict[tuple[str, int], MemoryDevice] = {}
        self._next_port = first_free_port

    def serve(self, handler: Optional[Callable[[bytes], bytes]], host: str,
              port: int) -> MemoryDevice:
        if port == 0:
            while (host, self._next_port) in self.devices:
                self._next_port += 1
            port = self._next_port
            self._next_port += 1
        if (host, port) in self.devices:
            raise OSError(f"address {host}:{port} already served in this lockstep run")
        dev = MemoryDevice(self, host, port, handler)
        self.devices[(host, port)] = dev
        return dev

    def connect(self, host: str, port: int) -> Link:
        dev = self.devices.get((_canonical(host), port))
        if dev is None:
            served = ", ".join(f"{h}:{p}" for h, p in sorted(self.devices)) or "none"
            raise OSError(f"no emulated device at {host}:{port} in this lockstep run "
                          f"(served: {served})")
        link = Link(dev)
        dev.links.append(link)
        dev.connections += 1
        return link


def _canonical(host: str) -> str:
    return "127.0.0.1" if host in ("localhost", "127.0.0.1") else host


_ACTIVE: Optional[MemoryNet] = None


def active() -> Optional[MemoryNet]:
    """The net of the lockstep run in this process, or None (process mode)."""
    return _ACTIVE


def install(net: Optional[MemoryNet]) -> None:
    """Make ``net`` the process's device net (None: back to real sockets).

    Also puts :mod:`oboat.serialmem` first among pyserial's URL handlers while
    a net is installed, so that ``socket://`` URLs open in-memory links.
    """
    global _ACTIVE
    import serial

    _ACTIVE = net
    pkgs = serial.protocol_handler_packages
    if net is not None and "oboat.serialmem" not in pkgs:
        pkgs.insert(0, "oboat.serialmem")
    elif net is None and "oboat.serialmem" in pkgs:
        pkgs.remove("oboat.serialmem")
