"""Modbus RTU: CRC-16/MODBUS, read requests/responses, and the turbidity probe driver.

Pure part: :func:`crc16_modbus`, :func:`build_read_request`,
:func:`parse_read_response` (function 0x03 read holding registers, 0x04 read
input registers; exception replies have the function's high bit set). Driver
part: :class:`TurbidityProbe` (DFRobot SEN0710-like map: register 0 = NTU x 10
uint16, register 1 = deg C x 10 int16; 4800 baud 8N1, address 1).

Frame: address, function, data, CRC-16 low byte first.
"""

from __future__ import annotations

from typing import Callable, Optional

import msgspec

from .serialport import PolledPort

READ_HOLDING = 0x03
READ_INPUT = 0x04
READ_FUNCTIONS = (READ_HOLDING, READ_INPUT)

EXCEPTION_NAMES = {
    1: "illegal function", 2: "illegal data address", 3: "illegal data value",
    4: "slave device failure", 5: "acknowledge", 6: "slave device busy",
    8: "memory parity error", 10: "gateway path unavailable", 11: "gateway target failed",
}


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0xA001 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc_table()


def crc16_modbus(data: bytes) -> int:
    """CRC-16/MODBUS (init 0xFFFF, reflected polynomial 0xA001).

    On the wire the low byte goes first: ``crc.to_bytes(2, "little")``.
    """
    crc = 0xFFFF
    for b in data:
        crc = (crc >> 8) ^ _TABLE[(crc ^ b) & 0xFF]
    return crc


def with_crc(frame: bytes) -> bytes:
    return frame + crc16_modbus(frame).to_bytes(2, "little")


def check_crc(frame: bytes) -> bool:
    return len(frame) >= 4 and crc16_modbus(frame[:-2]) == int.from_bytes(frame[-2:], "little")


class ModbusError(ValueError):
    """A frame that is not a valid reply to our request (CRC, address, length)."""


class ModbusException(Exception):
    """The slave answered with an exception reply."""

    def __init__(self, function: int, code: int):
        self.function, self.code = function, code
        super().__init__(f"modbus exception {code} ({EXCEPTION_NAMES.get(code, 'unknown')}) "
                         f"for function 0x{function:02X}")


def build_read_request(address: int, function: int, start: int, count: int) -> bytes:
    """A read request (0x03 or 0x04) for ``count`` registers from ``start``."""
    if not 1 <= address <= 247:
        raise ValueError(f"modbus address must be 1..247, got {address}")
    if function not in READ_FUNCTIONS:
        raise ValueError(f"only read functions 0x03/0x04 are supported, got {function:#x}")
    if not 0 <= start <= 0xFFFF or not 1 <= count <= 125 or start + count > 0x10000:
        raise ValueError(f"bad register range start={start} count={count}")
    return with_crc(bytes([address, function]) + start.to_bytes(2, "big") + count.to_bytes(2, "big"))


def response_length(count: int) -> int:
    """Bytes in a normal read reply for ``count`` registers."""
    return 5 + 2 * count


def parse_read_response(frame: bytes, address: int, function: int, count: int) -> list[int]:
    """The register values (uint16) of a read reply.

    Raises
    ------
    ModbusException
        When the reply is a valid exception reply (function | 0x80).
    ModbusError
        For a bad CRC, another address or function, or a wrong length.
    """
    if len(frame) < 5:
        raise ModbusError(f"frame too short ({len(frame)} bytes)")
    if not check_crc(frame):
        raise ModbusError("bad CRC")
    if frame[0] != address:
        raise ModbusError(f"reply from address {frame[0]}, expected {address}")
    if frame[1] == function | 0x80:
        if len(frame) != 5:
            raise ModbusError("exception reply of wrong length")
        raise ModbusException(function, frame[2])
    if frame[1] != function:
        raise ModbusError(f"reply function 0x{frame[1]:02X}, expected 0x{function:02X}")
    if frame[2] != 2 * count or len(frame) != response_length(count):
        raise ModbusError(f"byte count {frame[2]} / length {len(frame)} for {count} registers")
    return [int.from_bytes(frame[3 + 2 * i:5 + 2 * i], "big") for i in range(count)]


def to_int16(v: int) -> int:
    return v - 0x10000 if v >= 0x8000 else v


class TurbidityReading(msgspec.Struct, frozen=True):
    turbidity_ntu: float
    temp_c: float


def decode_turbidity(registers: list[int]) -> TurbidityReading:
    """Registers 0..1 of the SEN0710-like map -> NTU and deg C."""
    if len(registers) != 2:
        raise ValueError(f"expected 2 registers, got {len(registers)}")
    return TurbidityReading(registers[0] / 10.0, to_int16(registers[1]) / 10.0)


class TurbidityProbe(PolledPort):
    """Read an RS-485 turbidity probe over Modbus RTU.

    Parameters
    ----------
    url : str
    address : int
        Modbus slave address (1..247).
    function : int
        0x03 (holding) or 0x04 (input registers).
    baudrate : int
    timeout_s : float
        Reply timeout per attempt (s).
    retries : int
        Extra attempts after a timeout or a bad frame.
    open_port : callable, optional
        ``open_port(url, baudrate, timeout_s)`` -> pyserial-like port (tests).

    Attributes
    ----------
    counts : dict[str, int]
        ``readings``, ``timeouts``, ``bad_frames``, ``exceptions``, ``reconnects``.
    """

    def __init__(self, url: str, *, address: int = 1, function: int = READ_HOLDING,
                 baudrate: int = 4800, timeout_s: float = 0.3, retries: int = 2,
                 open_port: Optional[Callable] = None):
        self._request = build_read_request(address, function, 0, 2)
        self._init_port(url, baudrate, timeout_s, open_port)
        self.address, self.function, self.retries = address, function, retries
        self.counts = {k: 0 for k in ("readings", "timeouts", "bad_frames", "exceptions",
                                      "reconnects")}

    def read(self) -> Optional[TurbidityReading]:
        """One reading, or None after ``retries + 1`` failed attempts."""
        for _ in range(self.retries + 1):
            if not self._ensure_open():
                return None
            try:
                self._port.reset_input_buffer()
                self._port.write(self._request)
                frame = self._read_frame()
            except Exception as exc:  # noqa: BLE001 - a dead port: reopen
                self._drop_port(exc)
                continue
            if frame is None:
                self.counts["timeouts"] += 1
                continue
            try:
                regs = parse_read_response(frame, self.address, self.function, 2)
            except ModbusException as exc:
                self.counts["exceptions"] += 1
                self.last_fault = str(exc)
                return None  # the slave answered: retrying will not change its mind
            except ModbusError as exc:
                self.counts["bad_frames"] += 1
                self.last_fault = str(exc)
                continue
            self.counts["readings"] += 1
            return decode_turbidity(regs)
        return None

    def _read_frame(self) -> Optional[bytes]:
        head = self._port.read(3)
        if len(head) < 3:
            return None
        rest = 2 if head[1] & 0x80 else head[2] + 2
        tail = self._port.read(rest)
        if len(tail) < rest:
            return None
        return head + tail
