"""Driver of a bare MLX90640 on an I2C bus: raw subpages to frames in centi-degC.

It speaks the sensor's register map (datasheet section 10):

======== ==============================================================
0x8000   status: bit 3 new data, bits 2:0 the last measured subpage;
         the host writes 0x0030 to clear bit 3 (and keep overwrite on)
0x800D   control: bit 0 subpage mode, bits 9:7 refresh rate,
         bits 11:10 ADC resolution, bit 12 chess (1) or interleaved (0)
0x0400   RAM: 768 pixel words, then (0x0700) 64 auxiliary words
0x2400   EEPROM: 832 words of calibration
======== ==============================================================

:meth:`MLX90640Camera.open` reads the EEPROM twice (a bus that garbles a word
shows as two reads that differ), checks it against the checksum a dataset
recorded if one is given, extracts the calibration
(:mod:`~thermal_odometry_cli.rig.melexis`) and sets the refresh rate and
pattern. Each subpage is read when the data-ready bit says it is there, and
two consecutive subpages make a frame, in the same units, orientation and
:class:`~thermal_odometry_cli.rig.camera.Frame` type as the GY-MCU90640's, so
``record``, ``rig capture`` and ``live`` take either camera.

A frame is never built from a failed or suspicious read: a transaction that is
not acknowledged is retried, then the subpage is dropped; a subpage whose
words carry the sensor's 0x7FFF "not measured" marker, or whose RAM has not
changed since the last one (a stuck data-ready bit), is rejected; a bus that
fails raises :class:`CameraError`, as a serial port that vanished does, and
``record`` reconnects.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from thermal_odometry_cli.mlx90640 import COLS, PIXELS, ROWS
from thermal_odometry_cli.rig import melexis
from thermal_odometry_cli.rig.camera import CameraError, Frame, ParserStats
from thermal_odometry_cli.rig.i2c import I2CBus, I2CError, I2CNack, open_bus, parse_spec
from thermal_odometry_cli.rig.melexis import Calibration, CalibrationError

STATUS_REG = 0x8000
CTRL_REG = 0x800D
RAM_START = 0x0400
EEPROM_START = 0x2400
STATUS_READY = 0x0008
STATUS_CLEAR = 0x0030
NOT_MEASURED = 0x7FFF
RETRIES = 3
BARE_BOARD = "none (bare sensor on I2C)"
"""The manifest's ``sensor.board`` for a recording from a bare MLX90640."""
STUCK_LIMIT = 3
"""Subpages in a row whose RAM has not changed before the data-ready bit counts as stuck."""


@dataclass
class I2CStats(ParserStats):
    """What the driver has seen (``bad_checksums``: subpages rejected as invalid).

    Attributes:
        subpages: Subpages read.
        nacks: Transactions not acknowledged (each retried).
        missed_subpages: Subpages the sensor measured that were not read in time
            (the same subpage number twice in a row).
    """

    subpages: int = 0
    nacks: int = 0
    missed_subpages: int = 0


@dataclass
class RawSubpage:
    """One subpage as read: the 834 words and the host time of the read."""

    words: np.ndarray
    host_ns: int


@dataclass
class _Pairing:
    first: RawSubpage | None = None
    lost: int = 0
    last_pixels: dict[int, bytes] = field(default_factory=dict)
    unchanged: int = 0


class MLX90640Camera:
    """A bare MLX90640 on I2C. Use as a context manager.

    Args:
        url: ``i2c:BUS[:ADDRESS]``.
        refresh_hz: The sensor's refresh setting (subpages/s; full frames at half it).
        chess: Chess pattern (the factory calibration's); False: interleaved (TV).
        emissivity: Of the scene, for To.
        eeprom_sha256: Refuse a sensor whose EEPROM is not this one (a dataset's record).
    """

    baud = None

    def __init__(
        self,
        url: str,
        refresh_hz: float = 16.0,
        chess: bool = True,
        emissivity: float = 1.0,
        eeprom_sha256: str | None = None,
    ) -> None:
        self.url = url
        self.spec = parse_spec(url)
        melexis.control_word(refresh_hz, chess)  # a setting the sensor has, or a clear error
        self.refresh_hz = refresh_hz
        self.chess = chess
        self.emissivity = emissivity
        self.expected_sha256 = eeprom_sha256
        self.stats = I2CStats()
        self.calibration: Calibration | None = None
        self.eeprom: np.ndarray | None = None
        self._bus: I2CBus | None = None
        self._pair = _Pairing()

    @property
    def _poll_s(self) -> float:
        return min(0.002, 0.1 / self.refresh_hz)

    @property
    def transfer_s(self) -> float:
        """From the end of a subpage's measurement to the time a frame is stamped with:
        the moment the data-ready bit is seen, half a poll interval late on average (the
        words are read after it, so the bus's speed does not move the stamp)."""
        return self._poll_s / 2

    def __enter__(self) -> MLX90640Camera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- bus ----------------------------------------------------------------

    def _retry(self, op: Callable[..., Any], *args: int) -> Any:
        if self._bus is None:
            raise CameraError(f"the camera {self.url} is not open")
        for attempt in range(RETRIES):
            try:
                return op(self.spec.address, *args)
            except I2CNack as e:
                self.stats.nacks += 1
                if attempt == RETRIES - 1:
                    raise CameraError(
                        f"the MLX90640 at {self.spec.address:#x} on {self.spec.bus} does not "
                        f"acknowledge ({e}): check its wiring, power and address"
                    ) from None
                time.sleep(0.002)
            except I2CError as e:
                raise CameraError(f"the I2C bus of {self.url} failed: {e}") from None
        raise AssertionError("unreachable")

    def _read(self, register: int, count: int) -> np.ndarray:
        assert self._bus is not None
        return np.asarray(self._retry(self._bus.read_words, register, count))

    def _write(self, register: int, value: int) -> None:
        assert self._bus is not None
        self._retry(self._bus.write_word, register, value)

    # -- life cycle -----------------------------------------------------------

    def open(self) -> None:
        """Open the bus, read and check the EEPROM, and set the refresh rate and pattern.

        Raises:
            CameraError: the bus cannot be opened, the sensor does not answer, its
                EEPROM reads differently twice, is not a sensor's, or is not the one
                ``eeprom_sha256`` names.
        """
        try:
            self._bus = open_bus(self.spec)
        except I2CError as e:
            raise CameraError(str(e)) from None
        try:
            first = self._read(EEPROM_START, melexis.EEPROM_WORDS)
            second = self._read(EEPROM_START, melexis.EEPROM_WORDS)
            if not np.array_equal(first, second):
                n = int((first != second).sum())
                raise CameraError(
                    f"the EEPROM of {self.url} read differently twice ({n} words): the bus "
                    "is corrupting data (check pull-ups, wire length and the bus speed)"
                )
            sha = melexis.eeprom_sha256(first)
            if self.expected_sha256 and sha != self.expected_sha256:
                raise CameraError(
                    f"the sensor on {self.url} has EEPROM {sha[:12]}, not the "
                    f"{self.expected_sha256[:12]} this recording was made with: it is another "
                    "sensor, or its EEPROM is corrupt"
                )
            try:
                self.calibration = melexis.extract_parameters(first)
            except CalibrationError as e:
                raise CameraError(f"the sensor on {self.url}: {e}") from None
            self.eeprom = first
            self.expected_sha256 = sha  # a reconnect must find the same sensor
            ctrl = melexis.control_word(self.refresh_hz, self.chess, self.calibration.resolution_ee)
            self._write(CTRL_REG, ctrl)
            if int(self._read(CTRL_REG, 1)[0]) & 0x1FFF != ctrl:
                raise CameraError(f"the MLX90640 on {self.url} did not take its settings")
            self._write(STATUS_REG, STATUS_CLEAR)
            self._pair = _Pairing()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self._bus is not None:
            self._bus.close()
            self._bus = None

    def configure(self, fps: float) -> None:
        """Full frames per second (the refresh setting is twice it)."""
        self.refresh_hz = 2 * fps
        if self._bus is not None and self.calibration is not None:
            self._write(
                CTRL_REG,
                melexis.control_word(self.refresh_hz, self.chess, self.calibration.resolution_ee),
            )

    # -- reading ----------------------------------------------------------------

    def read_subpage(self, timeout: float = 1.0) -> RawSubpage | None:
        """The next subpage's 834 words, or None if none is ready within ``timeout`` s.

        Raises:
            CameraError: the bus failed, or the data-ready bit is stuck.
        """
        deadline = time.monotonic() + timeout
        while True:
            status = int(self._read(STATUS_REG, 1)[0])
            if status & STATUS_READY:
                seen_ns = time.time_ns()
                break
            if time.monotonic() >= deadline:
                return None
            time.sleep(self._poll_s)
        self._write(STATUS_REG, STATUS_CLEAR)
        ram = self._read(RAM_START, melexis.RAM_WORDS)
        ctrl = int(self._read(CTRL_REG, 1)[0])
        words = np.empty(melexis.FRAME_WORDS, np.uint16)
        words[: melexis.RAM_WORDS] = ram
        words[melexis.CTRL_INDEX] = ctrl
        words[melexis.SUBPAGE_INDEX] = status & 0x1
        self.stats.subpages += 1
        return RawSubpage(words, seen_ns)

    def _valid(self, sub: RawSubpage) -> bool:
        """The vendor's checks (no 0x7FFF where this subpage measured), and RAM that changed."""
        w = sub.words
        s = int(w[melexis.SUBPAGE_INDEX])
        aux = w[PIXELS : melexis.RAM_WORDS]
        aux_measured = np.r_[0, 8:19, 20:23, 24:33, 40:51, 52:55, 56:64]
        mine = melexis.pixel_subpages(bool(int(w[melexis.CTRL_INDEX]) & melexis.CTRL_CHESS)) == s
        if (w[:PIXELS][mine] == NOT_MEASURED).any() or (aux[aux_measured] == NOT_MEASURED).any():
            return False
        key = w[: melexis.RAM_WORDS].tobytes()
        if self._pair.last_pixels.get(s) == key:
            self._pair.unchanged += 1
            if self._pair.unchanged >= STUCK_LIMIT:
                raise CameraError(
                    f"the MLX90640 on {self.url} keeps reporting new data that never changes: "
                    "its data-ready bit is stuck (power-cycle the sensor)"
                )
            return False
        self._pair.unchanged = 0
        self._pair.last_pixels[s] = key
        return True

    def read(self, timeout: float = 1.0) -> list[Frame]:
        """The frames completed within ``timeout`` s (returns as soon as there is one).

        Raises:
            CameraError: the bus failed or the sensor stopped answering.
        """
        deadline = time.monotonic() + timeout
        cal = self.calibration
        if cal is None:
            raise CameraError(f"the camera {self.url} is not open")
        while True:
            sub = self.read_subpage(max(0.0, deadline - time.monotonic()))
            if sub is None:
                return []
            if not self._valid(sub):
                self.stats.bad_checksums += 1
                self._pair.first = None
                continue
            s = int(sub.words[melexis.SUBPAGE_INDEX])
            p = self._pair
            if s == 0:
                if p.first is not None:
                    self.stats.missed_subpages += 1
                    p.lost += 1  # the subpage 1 between was never read: a frame is lost
                p.first = sub
                continue
            if p.first is None:
                self.stats.missed_subpages += 1
                continue  # a subpage 1 without its subpage 0
            raw = np.stack([p.first.words, sub.words])
            pixels, ta = frame_pixels(raw, cal, self.emissivity)
            frame = Frame(pixels, ta, sub.host_ns, lost_before=p.lost, raw_words=raw)
            p.first, p.lost = None, 0
            self.stats.frames += 1
            return [frame]

    def frames(self, count: int, timeout: float = 3.0) -> list[Frame]:
        """Exactly ``count`` frames.

        Raises:
            CameraError: the sensor sends none for ``timeout`` s.
        """
        out: list[Frame] = []
        while len(out) < count:
            got = self.read(timeout)
            if not got:
                raise CameraError(
                    f"no frame from the MLX90640 on {self.url} in {timeout:g} s "
                    f"({self.stats.subpages} subpages read, {self.stats.bad_checksums} "
                    "rejected): is it powered and in subpage mode?"
                )
            out += got
        return out[:count]


def frame_pixels(
    raw_words: np.ndarray, cal: Calibration, emissivity: float = 1.0
) -> tuple[np.ndarray, int]:
    """A frame's pixels and Ta as the datasets store them, from its two raw subpages.

    Args:
        raw_words: (2, 834): subpage 0's words, then subpage 1's.

    Returns:
        (24, 32) int16 centi-degC in the GY-MCU90640's orientation (the board forwards
        the sensor's pixel order, which its decoder mirrors left-right), and Ta in
        centi-degC (the mean of the two subpages').
    """
    first = melexis.object_temperature(raw_words[0], cal, emissivity)
    second = melexis.object_temperature(raw_words[1], cal, emissivity)
    to = np.where(np.isnan(second.to), first.to, second.to)
    t = np.clip(np.nan_to_num(to, nan=0.0), -327.68, 327.67)
    pixels = np.ascontiguousarray(np.rint(t * 100).astype(np.int16).reshape(ROWS, COLS)[:, ::-1])
    return pixels, round((first.ta + second.ta) / 2 * 100)


def recompute_pixels(
    raw_words: np.ndarray, eeprom: np.ndarray | Sequence[int], emissivity: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """A recording's pixels and Ta recomputed from its raw words and its sensor's EEPROM
    (:func:`~thermal_odometry_cli.dataset.reader.load_raw_words`, the manifest's
    ``sensor.eeprom`` and ``sensor.emissivity``): (n, 24, 32) int16 and (n,) int16."""
    cal = melexis.extract_parameters(np.asarray(eeprom))
    out = [frame_pixels(r, cal, emissivity) for r in np.asarray(raw_words)]
    if not out:
        return np.zeros((0, ROWS, COLS), np.int16), np.zeros(0, np.int16)
    return np.stack([p for p, _ in out]), np.array([t for _, t in out], np.int16)
