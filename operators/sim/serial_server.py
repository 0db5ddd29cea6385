"""Serve one emulated device to ``socket://`` clients on 127.0.0.1.

A driver opened with ``serial.serial_for_url("socket://127.0.0.1:PORT")``
talks to the device exactly as to a serial port. Bytes from a client go to
``handler(bytes) -> bytes`` (request/response devices: EZO, Modbus, motor
controller) and the reply goes back to that client; :meth:`SerialServer.write`
pushes unsolicited bytes (a GPS stream) to every connected client.

In a lockstep run (``oboat.memports.active()``) the device is served on the
run's in-memory net at the same address instead of a TCP socket, and the
drivers' ``socket://`` URLs open in-memory links to it.

Usage::

    with SerialServer(EzoEmulator("ph", lambda: 7.1).handle) as srv:
        url = srv.url            # "socket://127.0.0.1:<port>"
"""

from __future__ import annotations

import socket
import threading
from typing import Callable, Optional

from oboat import memports


class SerialServer:
    """A threaded TCP server for one emulated device.

    Parameters
    ----------
    handler : callable, optional
        ``handler(data: bytes) -> bytes``; called under one lock, so the
        device sees one client's bytes at a time.
    host : str
    port : int
        0 picks a free port; read it back from :attr:`port`.
    """

    def __init__(self, handler: Optional[Callable[[bytes], bytes]] = None,
                 host: str = "127.0.0.1", port: int = 0):
        self.handler = handler
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        net = memports.active()
        self._mem = net.serve(handler, host, port) if net is not None else None
        if self._mem is not None:
            self.host, self.port = host, self._mem.port
            return
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.listen(4)
        self._sock.settimeout(0.1)
        self.host, self.port = self._sock.getsockname()[:2]
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._device_lock = threading.Lock()
        self._connections = 0

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    @property
    def connections(self) -> int:
        return self._mem.connections if self._mem is not None else self._connections

    def start(self) -> "SerialServer":
        if self._mem is not None:
            return self
        th = threading.Thread(target=self._accept_loop, name=f"serial-server-{self.port}",
                              daemon=True)
        th.start()
        self._threads.append(th)
        return self

    def __enter__(self) -> "SerialServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def write(self, data: bytes) -> None:
        """Send ``data`` to every connected client (clients that fail are dropped)."""
        if self._mem is not None:
            self._mem.write(data)
            return
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            try:
                c.sendall(data)
            except OSError:
                self._drop(c)

    def disconnect_clients(self) -> None:
        """Close every client connection (tests of a driver's reconnect)."""
        if self._mem is not None:
            self._mem.disconnect_clients()
            return
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def close(self) -> None:
        if self._mem is not None:
            self._mem.close()
            return
        self._stop.set()
        self.disconnect_clients()
        for th in self._threads:
            th.join(timeout=1.0)
        self._sock.close()

    # ----------------------------------------------------------- internals
    def _drop(self, c: socket.socket) -> None:
        with self._lock:
            if c in self._clients:
                self._clients.remove(c)
        try:
            c.close()
        except OSError:
            pass

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                c, _ = self._sock.accept()
            except (socket.timeout, OSError):
                continue
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            c.settimeout(0.1)
            with self._lock:
                self._clients.append(c)
                self._connections += 1
            th = threading.Thread(target=self._client_loop, args=(c,), daemon=True)
            th.start()
            self._threads.append(th)

    def _client_loop(self, c: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                data = c.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                break
            if not data:
                break
            if self.handler is None:
                continue
            with self._device_lock:
                reply = self.handler(data)
            if reply:
                try:
                    c.sendall(reply)
                except OSError:
                    break
        self._drop(c)
