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

import numpy as np

from thermal_odometry_cli.dataset.schema import COLS, PIXELS, ROWS
from thermal_odometry_cli.errors import ThermalOdometryError

HEADER = b"\x5a\x5a\x02\x06"
FRAME_BYTES = 1544
PAYLOAD_LENGTH = 0x0602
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
