"""The GY-MCU90640 frame codec: the exact bytes the board sends for one frame.

A frame is 1544 bytes, little-endian (``../shared/reference/hardware.md``):

====== =====================================================================
bytes  meaning
====== =====================================================================
0-1    header ``5A 5A``
2-3    payload length ``02 06`` (0x0602 = 1538: 768 pixels x 2 + Ta x 2)
4-1539 768 pixels, signed int16, degC x 100, row by row; the board puts
       column 1 at the upper-*right*, so each row arrives mirrored
1540   sensor temperature Ta x 100 (signed int16)
1542   checksum: the sum of the first 771 16-bit words, kept to 16 bits
====== =====================================================================

The simulator encodes its frames with :func:`encode_frames` and every frame,
simulated or real, becomes pixels through :func:`decode_frames`, so the
simulated data passes through the same decoder as the camera's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.mlx90640 import (
    BAUD_CODES,
    BOARD_REFRESH_CODES,
    COLS,
    FRAME_HEADER,
    PAYLOAD_LENGTH,
    PIXELS,
    ROWS,
    frame_transfer_s,
)
from thermal_odometry_cli.mlx90640 import BAUD_RATES as BAUD_RATES
from thermal_odometry_cli.mlx90640 import FRAME_BYTES as FRAME_BYTES

HEADER = FRAME_HEADER
_WORDS = 2 + PIXELS + 1  # header, length, pixels, Ta: the words the checksum sums


class FrameDecodeError(ThermalOdometryError):
    """Bytes that are not a valid GY-MCU90640 frame."""


def checksum(words: np.ndarray) -> np.ndarray:
    """The board's checksum of (n, 771) little-endian uint16 words, per frame."""
    return np.asarray(words.astype(np.uint32).sum(axis=-1) & 0xFFFF, dtype=np.uint16)


def encode_frames(pixels: np.ndarray, ta: np.ndarray) -> bytes:
    """Encode frames as the board sends them.

    Args:
        pixels: (n, 24, 32) int16 centi-degC, top-left origin (as stored).
        ta: (n,) int16 sensor temperature, centi-degC.

    Returns:
        ``n * 1544`` bytes.
    """
    n = pixels.shape[0]
    words = np.empty((n, _WORDS + 1), dtype="<u2")
    words[:, 0] = 0x5A5A
    words[:, 1] = PAYLOAD_LENGTH
    words[:, 2 : 2 + PIXELS] = pixels[:, :, ::-1].reshape(n, PIXELS).astype("<i2").view("<u2")
    words[:, 2 + PIXELS] = np.asarray(ta, dtype="<i2").view("<u2")
    words[:, -1] = checksum(words[:, :_WORDS])
    return words.tobytes()


def decode_frames(data: bytes | bytearray | memoryview) -> tuple[np.ndarray, np.ndarray]:
    """Decode whole, aligned frames (each must start with the header).

    Returns:
        pixels (n, 24, 32) int16 with the mirroring undone, and Ta (n,) int16.

    Raises:
        FrameDecodeError: wrong length, header or checksum (says which frame).
    """
    if len(data) % FRAME_BYTES:
        raise FrameDecodeError(
            f"{len(data)} bytes is not a whole number of {FRAME_BYTES}-byte frames"
        )
    words = np.frombuffer(data, dtype="<u2").reshape(-1, _WORDS + 1)
    bad = (words[:, 0] != 0x5A5A) | (words[:, 1] != PAYLOAD_LENGTH)
    if bad.any():
        raise FrameDecodeError(f"frame {int(np.argmax(bad))} does not start with 5A 5A 02 06")
    bad = checksum(words[:, :_WORDS]) != words[:, -1]
    if bad.any():
        raise FrameDecodeError(f"frame {int(np.argmax(bad))}: checksum mismatch")
    signed = words.view("<i2")
    pixels = signed[:, 2 : 2 + PIXELS].reshape(-1, ROWS, COLS)[:, :, ::-1]
    return np.ascontiguousarray(pixels, dtype=np.int16), signed[:, 2 + PIXELS].astype(np.int16)


# --- the stream parser -------------------------------------------------------


@dataclass
class ParserStats:
    """What the parser has seen so far.

    Attributes:
        frames: Valid frames yielded.
        bad_checksums: Header-aligned frames whose checksum did not match.
        resyncs: Times it had to skip bytes to find the next header.
        skipped_bytes: Bytes thrown away while resynchronising.
    """

    frames: int = 0
    bad_checksums: int = 0
    resyncs: int = 0
    skipped_bytes: int = 0


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes:
        pixels: (24, 32) int16 centi-degC, top-left origin (mirroring undone).
        ta: Sensor temperature, centi-degC.
        host_ns: Host clock (``time.time_ns``) when its last byte arrived, if known.
        skipped_before: Bytes the parser threw away between the previous valid frame
            and this one (0: it followed it directly; a whole frame's worth or more:
            frames were lost between them).
        lost_before: Frames the source knows it lost just before this one (the bare
            MLX90640's driver, from subpages it did not read in time).
        raw_words: (2, 834) uint16, the raw subpages a bare sensor's pixels were
            computed from (None from the GY-MCU90640, which sends degC).
    """

    pixels: np.ndarray
    ta: int
    host_ns: int = 0
    skipped_before: int = 0
    lost_before: int = 0
    raw_words: np.ndarray | None = None


class FrameParser:
    """Turn a GY-MCU90640 byte stream into frames, whatever the reads look like.

    Feed it bytes as they arrive (any split, any garbage); it resynchronises on
    the four header bytes ``5A 5A 02 06`` (0x5A5A alone also occurs inside pixel
    data), checks each frame's checksum, and yields only valid frames, in order.

    Example:
        >>> p = FrameParser()
        >>> data = encode_frames(np.zeros((2, 24, 32), np.int16), np.array([2500, 2500]))
        >>> len(p.feed(b"junk" + data[:1000])), len(p.feed(data[1000:]))
        (0, 2)
        >>> p.stats.resyncs, p.stats.skipped_bytes
        (1, 4)
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.stats = ParserStats()
        self._skipped_since_frame = 0

    def feed(self, data: bytes, host_ns: int = 0) -> list[Frame]:
        """Add bytes; return the frames they complete (stamped with ``host_ns``)."""
        buf = self._buf
        buf += data
        out: list[Frame] = []
        while True:
            i = buf.find(HEADER)
            if i < 0:
                # Keep what could be the start of a header split across reads.
                keep = next((k for k in (3, 2, 1) if HEADER.startswith(bytes(buf[-k:]))), 0)
                if len(buf) > keep:
                    self._skip(len(buf) - keep)
                return out
            if i > 0:
                self._skip(i)
            if len(buf) < FRAME_BYTES:
                return out
            frame = bytes(buf[:FRAME_BYTES])
            words = np.frombuffer(frame, dtype="<u2")
            if int(checksum(words[:_WORDS][None])[0]) != int(words[-1]):
                self.stats.bad_checksums += 1
                self._skip(1)  # not a frame after all: look for the next header
                continue
            pixels, ta = decode_frames(frame)
            del buf[:FRAME_BYTES]
            self.stats.frames += 1
            out.append(Frame(pixels[0], int(ta[0]), host_ns, self._skipped_since_frame))
            self._skipped_since_frame = 0

    def _skip(self, n: int) -> None:
        del self._buf[:n]
        self.stats.resyncs += 1
        self.stats.skipped_bytes += n
        self._skipped_since_frame += n

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)


# --- the board's commands and the driver --------------------------------------

_BAUD_CODES = BAUD_CODES
_REFRESH_CODES = BOARD_REFRESH_CODES


class CameraError(ThermalOdometryError):
    """The camera cannot be opened, or what is on the port is not a GY-MCU90640."""


def command(cmd: int, data: int) -> bytes:
    """A 4-byte board command: ``A5 cmd data checksum``.

    Example:
        >>> command(0x45, 0x5F).hex(" ")
        'a5 45 5f 49'
    """
    return bytes([0xA5, cmd, data, (0xA5 + cmd + data) & 0xFF])


def baud_command(baud: int) -> bytes:
    if baud not in _BAUD_CODES:
        raise CameraError(f"the GY-MCU90640 supports {sorted(_BAUD_CODES)} baud, not {baud}")
    return command(0x15, _BAUD_CODES[baud])


def refresh_command(hz: float) -> bytes:
    """The board's refresh setting (its "8 Hz" is 8 full frames/s: the sensor's 16 Hz)."""
    if hz not in _REFRESH_CODES:
        raise CameraError(
            f"the board's refresh settings are {sorted(_REFRESH_CODES)} Hz, not {hz:g}"
        )
    return command(0x25, _REFRESH_CODES[hz])


QUERY_MODE = command(0x35, 0x01)
AUTO_MODE = command(0x35, 0x02)
SAVE = command(0x65, 0x01)
QUERY_EMISSIVITY = command(0x55, 0x01)


def emissivity_command(eps: float) -> bytes:
    value = round(eps * 100)
    if not 1 <= value <= 100:
        raise CameraError(f"emissivity must be in (0, 1], got {eps:g}")
    return command(0x45, value)


class GYCamera:
    """Driver of a GY-MCU90640 on a serial port. Use as a context manager.

    Args:
        url: Port path or pyserial URL.
        baud: 460800 (8 fps needs it), 115200 or 9600; None detects it.
    """

    def __init__(self, url: str, baud: int | None = 460800) -> None:
        self.url = url
        self.baud = baud
        self.parser = FrameParser()
        self._ser: Any = None

    def __enter__(self) -> GYCamera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the port (detecting the baud rate if none was given).

        Raises:
            CameraError: the port cannot be opened, or sends no valid frame.
        """
        if self.baud is None:
            self.baud = detect_baud(self.url)
        self._ser = _open_serial(self.url, self.baud)

    def close(self) -> None:
        if self._ser is not None:
            self._ser.close()
            self._ser = None

    def send(self, data: bytes) -> None:
        import serial

        try:
            self._ser.write(data)
            self._ser.flush()
        except (serial.SerialException, OSError) as e:
            raise CameraError(f"camera port {self.url} failed: {e}") from None

    def set_refresh(self, hz: float) -> None:
        self.send(refresh_command(hz))

    def configure(self, fps: float) -> None:
        """Full frames per second, sent as they come (auto-output mode)."""
        self.send(refresh_command(fps))
        self.send(AUTO_MODE)

    @property
    def stats(self) -> ParserStats:
        return self.parser.stats

    @property
    def transfer_s(self) -> float:
        """One frame's time on the wire at this baud rate."""
        return frame_transfer_s(self.baud or 460800)

    def set_emissivity(self, eps: float) -> None:
        self.send(emissivity_command(eps))

    def read(self, timeout: float = 1.0) -> list[Frame]:
        """The frames that arrive within ``timeout`` s (returns as soon as there is one).

        Raises:
            CameraError: the port failed (unplugged).
        """
        import serial

        deadline = time.monotonic() + timeout
        while True:
            try:
                chunk = self._ser.read(max(1, self._ser.in_waiting))
            except (serial.SerialException, OSError, TypeError) as e:
                raise CameraError(f"camera port {self.url} failed: {e}") from None
            frames = self.parser.feed(chunk, time.time_ns()) if chunk else []
            if frames or time.monotonic() >= deadline:
                return frames

    def frames(self, count: int, timeout: float = 3.0) -> list[Frame]:
        """Exactly ``count`` frames.

        Raises:
            CameraError: fewer arrive, with none for ``timeout`` s.
        """
        out: list[Frame] = []
        while len(out) < count:
            got = self.read(timeout)
            if not got:
                raise CameraError(
                    f"no valid frame from {self.url} in {timeout:g} s at {self.baud} baud "
                    f"({self.parser.stats.skipped_bytes} bytes skipped, "
                    f"{self.parser.stats.bad_checksums} bad checksums): is it the camera's port?"
                )
            out += got
        return out[:count]


def _open_serial(url: str, baud: int) -> Any:
    import serial

    try:
        return serial.serial_for_url(url, baudrate=baud, timeout=0.05)
    except (serial.SerialException, ValueError, OSError) as e:
        raise CameraError(
            f"cannot open camera port {url}: {e} (list ports with `todo rig ports`)"
        ) from None


def detect_baud(url: str, timeout: float = 1.5) -> int:
    """The baud rate at which ``url`` sends valid GY-MCU90640 frames.

    Raises:
        CameraError: none of 460800, 115200, 9600 gives a valid frame.
    """
    for baud in BAUD_RATES:
        ser = _open_serial(url, baud)
        try:
            parser = FrameParser()
            # At least 2.5 frames' time: one frame takes 1.6 s at 9600 baud.
            deadline = time.monotonic() + max(timeout, frame_transfer_s(baud, frames=2.5))
            while time.monotonic() < deadline:
                if parser.feed(ser.read(4096)):
                    return baud
        finally:
            ser.close()
    raise CameraError(
        f"no GY-MCU90640 frames on {url} at {', '.join(map(str, BAUD_RATES))} baud: "
        "is it the camera's port, and is the board powered?"
    )
