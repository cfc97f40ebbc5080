"""I2C buses for the bare MLX90640: Linux i2c-dev, and the emulated sensor's socket.

The MLX90640 is read with combined transactions: write a 16-bit register
address, then, after a repeated start, read 16-bit big-endian words. Two buses
do that here behind one interface (:class:`I2CBus`):

* :class:`LinuxI2C`: ``/dev/i2c-N`` through `smbus2 <https://pypi.org/project/smbus2/>`_'s
  ``i2c_rdwr`` (the kernel's I2C_RDWR ioctl: both messages in one transfer, so
  no other master can come between them). smbus2 is pure Python, MIT-licensed
  and has no dependencies; it is the ``i2c`` extra, imported only when a real
  bus is opened.
* :class:`SocketI2C`: a Unix socket served by the emulated sensor
  (``todo rig sim --camera-kind i2c``), carrying the same transactions, so the
  driver above cannot tell it from a real bus.

A camera is named ``i2c:BUS[:ADDRESS]``: BUS is a bus number (``1`` for
``/dev/i2c-1``, the Raspberry Pi's header), a device path, or the emulated
sensor's socket; ADDRESS defaults to the MLX90640's 0x33.
"""

from __future__ import annotations

import errno
import socket
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from thermal_odometry_cli.errors import ThermalOdometryError

DEFAULT_ADDRESS = 0x33
SCHEME = "i2c:"


class I2CError(ThermalOdometryError):
    """The bus failed: the device is gone, the adapter is unplugged, or the bus hangs."""


class I2CNack(I2CError):
    """The device did not acknowledge (it is busy, absent, or the address is wrong)."""


class I2CBus(Protocol):
    """What the MLX90640 driver needs of a bus."""

    def read_words(self, address: int, register: int, count: int) -> np.ndarray:
        """``count`` big-endian 16-bit words from ``register`` on, as uint16."""
        ...

    def write_word(self, address: int, register: int, value: int) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class I2CSpec:
    """A parsed ``i2c:BUS[:ADDRESS]``."""

    bus: str
    address: int = DEFAULT_ADDRESS

    @property
    def is_socket(self) -> bool:
        p = Path(self.bus)
        return not self.bus.isdigit() and p.exists() and p.is_socket()


def is_i2c(spec: str) -> bool:
    return spec.startswith(SCHEME)


def parse_spec(spec: str) -> I2CSpec:
    """Parse ``i2c:BUS[:ADDRESS]`` (ADDRESS decimal or 0x-hex, 0x08..0x77).

    Example:
        >>> parse_spec("i2c:1:0x33")
        I2CSpec(bus='1', address=51)

    Raises:
        I2CError: not an ``i2c:`` name, or an address outside 7-bit I2C's range.
    """
    if not is_i2c(spec):
        raise I2CError(f"{spec!r} is not an I2C camera (expected i2c:BUS[:ADDRESS])")
    rest = spec[len(SCHEME) :]
    bus, _, addr = rest.rpartition(":")
    if not bus or not _looks_like_address(addr):
        bus, addr = rest, ""
    if not bus:
        raise I2CError(f"{spec!r} names no bus: use i2c:1 for /dev/i2c-1")
    address = int(addr, 0) if addr else DEFAULT_ADDRESS
    if not 0x08 <= address <= 0x77:
        raise I2CError(f"I2C address {address:#x} is outside 0x08..0x77")
    return I2CSpec(bus, address)


def _looks_like_address(s: str) -> bool:
    try:
        int(s, 0)
    except ValueError:
        return False
    return True


def open_bus(spec: I2CSpec) -> I2CBus:
    """The bus ``spec`` names: the emulated sensor's socket, or a Linux i2c-dev device.

    Raises:
        I2CError: it cannot be opened (with what to check).
    """
    if spec.is_socket:
        return SocketI2C(spec.bus)
    return LinuxI2C(spec.bus)


class LinuxI2C:
    """A Linux i2c-dev bus (``/dev/i2c-N``) through smbus2's combined transfers.

    Args:
        bus: A bus number or a device path.
        max_words: Longest read in one transfer (some adapters limit a message's
            length; the driver asks for at most this many words at a time).
    """

    def __init__(self, bus: str, max_words: int = 832) -> None:
        try:
            import smbus2
        except ImportError:
            raise I2CError(
                "reading an MLX90640 over I2C needs smbus2: pip install 'thermal-odometry-cli[i2c]'"
            ) from None
        self._smbus2 = smbus2
        self.path = f"/dev/i2c-{bus}" if bus.isdigit() else bus
        self.max_words = max_words
        try:
            self._bus: Any = smbus2.SMBus(self.path)
        except OSError as e:
            raise I2CError(
                f"cannot open {self.path}: {e.strerror} (enable I2C, e.g. `raspi-config` on a "
                "Raspberry Pi, and check that your user is in the i2c group)"
            ) from None

    def read_words(self, address: int, register: int, count: int) -> np.ndarray:
        out = []
        done = 0
        while done < count:
            n = min(self.max_words, count - done)
            reg = register + done
            w = self._smbus2.i2c_msg.write(address, [reg >> 8, reg & 0xFF])
            r = self._smbus2.i2c_msg.read(address, 2 * n)
            self._transfer(w, r)
            out.append(np.frombuffer(bytes(r), dtype=">u2"))
            done += n
        return np.concatenate(out).astype(np.uint16)

    def write_word(self, address: int, register: int, value: int) -> None:
        data = [register >> 8, register & 0xFF, (value >> 8) & 0xFF, value & 0xFF]
        self._transfer(self._smbus2.i2c_msg.write(address, data))

    def _transfer(self, *msgs: Any) -> None:
        try:
            self._bus.i2c_rdwr(*msgs)
        except OSError as e:
            if e.errno in (errno.EREMOTEIO, errno.ENXIO):
                raise I2CNack(f"{self.path}: no acknowledge ({e.strerror})") from None
            raise I2CError(f"{self.path}: {e.strerror}") from None

    def close(self) -> None:
        self._bus.close()


# --- the emulated sensor's socket -------------------------------------------------

# Requests: b"R" address(u8) register(u16) count(u16), or b"W" address register value(u16).
# Replies: a status byte (STATUS_OK, STATUS_NACK), then for a read 2 * count bytes.
REQUEST = struct.Struct(">cBHH")
STATUS_OK = 0
STATUS_NACK = 1


class SocketI2C:
    """The emulated sensor's bus: I2C transactions over a Unix socket."""

    def __init__(self, path: str, timeout: float = 2.0) -> None:
        self.path = path
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout)
        try:
            self._sock.connect(path)
        except OSError as e:
            self._sock.close()
            raise I2CError(f"cannot open the emulated I2C bus {path}: {e.strerror}") from None

    def _ask(self, request: bytes, reply_bytes: int) -> bytes:
        try:
            self._sock.sendall(request)
            status = self._recv(1)
            if status[0] == STATUS_NACK:
                raise I2CNack(f"{self.path}: no acknowledge")
            return self._recv(reply_bytes) if reply_bytes else b""
        except OSError as e:
            raise I2CError(f"{self.path}: {e.strerror or e}") from None

    def _recv(self, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = self._sock.recv(n - len(buf))
            if not chunk:
                raise I2CError(f"{self.path}: the bus went away")
            buf += chunk
        return bytes(buf)

    def read_words(self, address: int, register: int, count: int) -> np.ndarray:
        data = self._ask(REQUEST.pack(b"R", address, register, count), 2 * count)
        return np.frombuffer(data, dtype=">u2").astype(np.uint16)

    def write_word(self, address: int, register: int, value: int) -> None:
        self._ask(REQUEST.pack(b"W", address, register, value & 0xFFFF), 0)

    def close(self) -> None:
        self._sock.close()
