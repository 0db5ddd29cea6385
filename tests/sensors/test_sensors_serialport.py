"""Reading a port in chunks: the whole of what has arrived, on socket:// and loop://."""

import socket
import time

import serial

from operators.sensors.serialport import open_serial, read_available
from operators.sim.devices import NmeaGpsEmulator

EPOCH = NmeaGpsEmulator().sentences(12.0, 59.91, 10.75, 1.4, 87.0, 1, 0.9)


def read_all(port, n_bytes, deadline_s=5.0):
    """Call read_available until ``n_bytes`` came; return (data, number of calls)."""
    data, calls = b"", 0
    end = time.monotonic() + deadline_s
    while len(data) < n_bytes and time.monotonic() < end:
        data += read_available(port)
        calls += 1
    return data, calls


def test_a_socket_port_gives_an_epoch_in_a_read_or_two():
    with socket.create_server(("127.0.0.1", 0)) as srv:
        port = open_serial(f"socket://127.0.0.1:{srv.getsockname()[1]}", 4800, 0.2)
        conn, _ = srv.accept()
        with conn:
            conn.sendall(EPOCH)
            data, calls = read_all(port, len(EPOCH))
            port.close()
    assert data == EPOCH
    # read(in_waiting) took 2 bytes per call here (in_waiting is 0 or 1 on socket://).
    assert len(EPOCH) > 150 and calls <= 3
    assert port.timeout == 0.2


def test_a_loop_port_gives_what_was_written_and_waits_only_for_the_first_byte():
    port = serial.serial_for_url("loop://", timeout=0.05)
    port.write(EPOCH)
    assert read_available(port) == EPOCH
    assert port.timeout == 0.05
    t0 = time.monotonic()
    assert read_available(port) == b""
    assert time.monotonic() - t0 >= 0.04  # nothing waiting: the port's timeout applies
