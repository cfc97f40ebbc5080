"""An emulated bare MLX90640: its register map on an I2C bus, fed by the simulator.

:class:`EmulatedMLX90640` answers the sensor's registers (status 0x8000,
control 0x800D, RAM 0x0400..0x073F, EEPROM 0x2400..0x273F) as the datasheet
describes them. It measures one subpage every 1 / refresh seconds: when a
subpage ends, it turns the simulator's temperatures for that subpage into the
raw words a sensor with its EEPROM would report
(:func:`~thermal_odometry_cli.rig.melexis.encode_frame`), writes that
subpage's pixels and the auxiliary words into RAM, and sets the data-ready bit
and the subpage number. The host's driver turns the words back into degC with
the same pipeline that reads a real sensor.

The EEPROM is Melexis' own example sensor's (the vendor's test vector, Apache
License 2.0; ``data/NOTICE``), so the emulated sensor has real calibration
constants, chess-calibrated, with an 18-bit ADC.

:class:`I2CSocketServer` puts it on a Unix socket that
:class:`~thermal_odometry_cli.rig.i2c.SocketI2C` speaks, so ``todo rig sim
--camera-kind i2c`` serves it as a camera at ``i2c:PATH``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thermal_odometry_cli.mlx90640 import PIXELS
from thermal_odometry_cli.rig import melexis
from thermal_odometry_cli.rig.i2c import DEFAULT_ADDRESS, REQUEST, STATUS_NACK, STATUS_OK
from thermal_odometry_cli.rig.mlx_i2c import CTRL_REG, EEPROM_START, RAM_START, STATUS_REG

log = logging.getLogger(__name__)

EEPROM_FILE = Path(__file__).parent / "data" / "mlx90640_eeprom.txt"
I2C_CONFIG_REG = 0x800F


def vendor_eeprom() -> np.ndarray:
    """The 832 EEPROM words of Melexis' example sensor."""
    return melexis.read_words(EEPROM_FILE.read_text(), "the emulated sensor's EEPROM")


@dataclass
class I2CFaults:
    """Faults of the emulated sensor, for tests (times in the sensor's seconds).

    Attributes:
        nack_at: From here, every transaction is not acknowledged ...
        nack_s: ... for this long.
        stuck_ready_at: From here the data-ready bit stays set and RAM stops changing.
        corrupt_eeprom_reads: The first N EEPROM reads come back with one word garbled.
        eeprom_word: Replace EEPROM word (index, value) for good (a corrupt EEPROM).
    """

    nack_at: float | None = None
    nack_s: float = 0.0
    stuck_ready_at: float | None = None
    corrupt_eeprom_reads: int = 0
    eeprom_word: tuple[int, int] | None = None


SceneFn = Callable[[int, float], tuple[np.ndarray, float]]
"""(frame number, time of its first subpage's start) -> ((24, 32) degC in the datasets'
orientation, Ta degC)."""


class EmulatedMLX90640:
    """The sensor's register map and its measurement cycle, on a virtual clock.

    Args:
        scene: What the sensor sees: the temperatures of frame k (both subpages,
            as the simulator renders a frame) and Ta.
        clock: The sensor's time in seconds (virtual time of the rig).
        eeprom: Its EEPROM (default: the vendor's example sensor).
        faults: Faults to inject.
    """

    def __init__(
        self,
        scene: SceneFn,
        clock: Callable[[], float],
        eeprom: np.ndarray | None = None,
        faults: I2CFaults | None = None,
        address: int = DEFAULT_ADDRESS,
    ) -> None:
        self.scene = scene
        self.clock = clock
        clean = np.array(vendor_eeprom() if eeprom is None else eeprom, dtype=np.uint16)
        self.eeprom = clean.copy()  # what the bus reads: faults may corrupt it
        self.faults = faults or I2CFaults()
        if self.faults.eeprom_word is not None:
            i, v = self.faults.eeprom_word
            self.eeprom[i] = v
        self.cal = melexis.extract_parameters(clean)  # the sensor's own calibration
        self.address = address
        self.control = melexis.CTRL_DEFAULT
        self.status = 0x0010  # overwrite enabled, nothing measured yet
        self.ram = np.zeros(melexis.RAM_WORDS, np.uint16)
        self.subpages_measured = 0
        self._lock = threading.Lock()
        # The measurement cycle's origin on the clock (a new refresh rate restarts it).
        self._origin = 0.0
        self._next = 0  # the next subpage to complete, counted from the origin
        self._frame: tuple[int, np.ndarray, float] | None = None
        self.eeprom_reads = 0

    def power_on(self) -> None:
        """Start measuring now (the first subpage ends one period from now)."""
        with self._lock:
            self._origin, self._next, self._frame = self.clock(), 0, None

    @property
    def refresh_hz(self) -> float:
        code = (self.control >> melexis.CTRL_REFRESH_SHIFT) & 7
        return {v: k for k, v in melexis.REFRESH_CODES.items()}[code]

    @property
    def chess(self) -> bool:
        return bool(self.control & melexis.CTRL_CHESS)

    def _advance(self) -> None:
        """Measure every subpage that has ended by now (the last one is in RAM)."""
        now = self.clock()
        ts = 1.0 / self.refresh_hz
        f = self.faults
        if f.stuck_ready_at is not None and now >= f.stuck_ready_at:
            self.status |= 0x0008  # data ready for ever, RAM frozen
            return
        done = int((now - self._origin) / ts)  # subpages ended since the origin
        if done <= self._next:
            return
        # Only the last ended subpage matters: earlier ones were overwritten in RAM.
        k = max(self._next, done - 2)
        while k < done:
            self._measure(k, ts)
            k += 1
        self._next = done

    def _measure(self, k: int, ts: float) -> None:
        frame_no, sub = divmod(k, 2)
        if self._frame is None or self._frame[0] != frame_no:
            to, ta = self.scene(frame_no, self._origin + frame_no * 2 * ts)
            # The datasets' orientation back to the sensor's pixel order.
            self._frame = (frame_no, np.asarray(to, np.float64)[:, ::-1].reshape(PIXELS), ta)
        _, to, ta = self._frame
        words = melexis.encode_frame(self.cal, to, sub, ta, self.control & 0x1FFF)
        mine = melexis.pixel_subpages(self.chess) == sub
        self.ram[:PIXELS][mine] = words[:PIXELS][mine]
        self.ram[PIXELS:] = words[PIXELS : melexis.RAM_WORDS]
        self.status = (self.status & ~0x0007) | 0x0008 | sub
        self.subpages_measured += 1

    # -- the bus ------------------------------------------------------------------

    def _nacking(self) -> bool:
        f = self.faults
        return f.nack_at is not None and f.nack_at <= self.clock() < f.nack_at + f.nack_s

    def read(self, address: int, register: int, count: int) -> np.ndarray | None:
        """Words from ``register`` on; None: not acknowledged."""
        if address != self.address or self._nacking():
            return None
        with self._lock:
            self._advance()
            if register == STATUS_REG and count == 1:
                return np.array([self.status], np.uint16)
            if register == CTRL_REG and count == 1:
                return np.array([self.control], np.uint16)
            if register == I2C_CONFIG_REG and count == 1:
                return np.array([0x0000], np.uint16)
            if register >= RAM_START and register + count <= RAM_START + melexis.RAM_WORDS:
                return self.ram[register - RAM_START : register - RAM_START + count].copy()
            if register >= EEPROM_START and register + count <= EEPROM_START + melexis.EEPROM_WORDS:
                out = self.eeprom[register - EEPROM_START : register - EEPROM_START + count].copy()
                self.eeprom_reads += 1
                if self.eeprom_reads <= self.faults.corrupt_eeprom_reads and count > 100:
                    out[100] ^= 0x0404  # a garbled word on the bus
                return out
        return None

    def write(self, address: int, register: int, value: int) -> bool:
        """Write a register; False: not acknowledged."""
        if address != self.address or self._nacking():
            return False
        with self._lock:
            self._advance()
            if register == STATUS_REG:
                stuck = self.faults.stuck_ready_at is not None and (
                    self.clock() >= self.faults.stuck_ready_at
                )
                if not stuck:
                    self.status = (self.status & 0x0007) | (value & 0x0030)
                    self.status &= ~0x0020  # "start" is self-clearing
                return True
            if register == CTRL_REG:
                rate_changed = (value ^ self.control) & (7 << melexis.CTRL_REFRESH_SHIFT)
                self.control = value & 0x1FFF
                if rate_changed:  # a new rate starts a new measurement cycle
                    self._origin = self.clock()
                    self._next = 0
                    self._frame = None
                return True
            if register == I2C_CONFIG_REG:
                return True
        return False


class I2CSocketServer:
    """Serve an :class:`EmulatedMLX90640` on a Unix socket at ``path``.

    One host at a time, as an I2C bus with one master. :meth:`unplug` removes the
    socket and drops the host (the sensor vanished); :meth:`plug` brings it back.
    """

    def __init__(self, sensor: EmulatedMLX90640, path: Path) -> None:
        self.sensor = sensor
        self.path = Path(path)
        self._server: socket.socket | None = None
        self._conns: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.transactions = 0

    def plug(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.bind(os.fspath(self.path))
        s.listen(4)
        s.settimeout(0.1)
        self._server = s
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, args=(s,), daemon=True, name="i2c")
        self._thread.start()

    def unplug(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        for c in self._conns:
            with contextlib.suppress(OSError):
                c.close()
        self._conns.clear()
        if self._server is not None:
            self._server.close()
            self._server = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def _serve(self, server: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(0.1)
            self._conns.append(conn)
            threading.Thread(target=self._talk, args=(conn,), daemon=True).start()

    def _talk(self, conn: socket.socket) -> None:
        buf = b""
        while not self._stop.is_set():
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while len(buf) >= REQUEST.size:
                kind, address, register, arg = REQUEST.unpack(buf[: REQUEST.size])
                buf = buf[REQUEST.size :]
                self.transactions += 1
                if kind == b"R":
                    words = self.sensor.read(address, register, arg)
                    reply = (
                        bytes([STATUS_NACK])
                        if words is None
                        else bytes([STATUS_OK]) + words.astype(">u2").tobytes()
                    )
                else:
                    ok = self.sensor.write(address, register, arg)
                    reply = bytes([STATUS_OK if ok else STATUS_NACK])
                try:
                    conn.sendall(reply)
                except OSError:
                    return
