"""The MLX90640 and its GY-MCU90640 board: the hardware's facts, in one place.

Everything here comes from the sensor's datasheet or the board's manual
(``../shared/reference/hardware.md``): the frame's size and layout, how long a
frame takes on the wire, the refresh settings and their noise, the lenses'
fields of view, the two readout patterns, and the checks that a setting is one
the hardware has. The dataset's schema, the rig's codec and driver, the
simulator, training and evaluation all take these facts from here.

This is the lowest layer: it imports nothing from the package but
:mod:`thermal_odometry_cli.errors`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import TypeGuard

import numpy as np

# --- the frame ---------------------------------------------------------------

ROWS = 24
COLS = 32
PIXELS = ROWS * COLS
PIXEL_MIN_C = -40.0  # MLX90640 object range
PIXEL_MAX_C = 300.0

FRAME_HEADER = b"\x5a\x5a\x02\x06"
"""``5A 5A`` and the payload length ``02 06``: how each of the board's frames starts."""
FRAME_BYTES = 1544
"""One frame on the wire: header 2, length 2, pixels 768 x 2, Ta 2, checksum 2."""
PAYLOAD_LENGTH = 0x0602  # 1538: the pixels and Ta, 2 bytes each

EEPROM_WORDS = 832
"""The bare sensor's EEPROM, 0x2400..0x273F: its factory calibration."""
RAW_FRAME_WORDS = 834
"""One raw subpage as read off the bare sensor: 768 pixel words, 64 auxiliary words,
the control register, the subpage number."""

# --- the serial line ---------------------------------------------------------

BITS_PER_BYTE = 10  # 8N1: a start bit, 8 data bits, a stop bit
BAUD_RATES = (460800, 115200, 9600)
"""The board's baud rates, fastest first (the order they are tried in)."""
GY_BAUD = 460800
"""The board's fastest rate, the one 8 frames/s needs."""
BAUD_CODES = {9600: 0x01, 115200: 0x02, 460800: 0x03}
"""The data byte of the board's baud-rate command for each rate."""
BOARD_REFRESH_CODES = {0.5: 0x00, 1.0: 0x01, 2.0: 0x02, 4.0: 0x03, 8.0: 0x04}
"""The data byte of the board's refresh command per full frames/s (its "8 Hz" is the
sensor's 16 Hz)."""


def frame_transfer_s(baud: float, frames: float = 1) -> float:
    """Time to send ``frames`` frames over the serial line at ``baud``.

    Computed as ``frames * 1544 * 10 / baud``, in that order.

    Example:
        >>> round(frame_transfer_s(460800) * 1000, 1)
        33.5
    """
    return frames * FRAME_BYTES * BITS_PER_BYTE / baud


# --- timing and noise --------------------------------------------------------

REFRESH_RATES_HZ = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0)
"""MLX90640 refresh-rate register settings; the rate is per subpage."""

# Datasheet Fig. 19 (read off the graph), RMS temporal noise in degC per refresh setting.
NOISE_RMS_C: dict[str, dict[float, float]] = {
    "BAA": dict(
        zip(REFRESH_RATES_HZ, (0.10, 0.13, 0.18, 0.25, 0.36, 0.52, 0.73, 1.04), strict=True)
    ),
    "BAB": dict(zip(REFRESH_RATES_HZ, (0.18, 0.25, 0.35, 0.48, 0.68, 0.98, 1.4, 2.0), strict=True)),
}

# --- optics ------------------------------------------------------------------

LENSES_DEG = {"BAB": (55.0, 35.0), "BAA": (110.0, 75.0)}
"""Field of view (horizontal, vertical) in degrees of each lens."""

# --- readout -----------------------------------------------------------------

READING_PATTERNS = ("chess", "interleaved")
"""``chess`` (factory default): the subpages are a checkerboard's two colours;
``interleaved`` (TV mode): alternate rows."""


def subpage_mask(pattern: str) -> np.ndarray:
    """(24, 32) bool: True where a pixel belongs to subpage 1."""
    r, c = np.mgrid[0:ROWS, 0:COLS]
    return np.asarray(((r + c) % 2 == 1) if pattern == "chess" else (r % 2 == 1))


def mirror_dims(reading_pattern: str) -> tuple[int, ...]:
    """The image axes to flip so that the subpages stay where they are: ``(-1,)``
    (left-right) for interleaved readout, ``(-2, -1)`` (the 180-degree turn) for chess."""
    mask = subpage_mask(reading_pattern)
    for dims in ((-1,), (-2, -1)):
        if (np.flip(mask, dims) == mask).all():
            return dims
    raise ValueError(f"no mirror keeps the {reading_pattern} subpages in place")


# --- checks: a message saying what is wrong, or None -------------------------


def lens_problem(lens: object) -> str | None:
    """Why ``lens`` is not one of the MLX90640's lenses, or None if it is."""
    if lens in LENSES_DEG:
        return None
    return f"lens must be one of {sorted(LENSES_DEG)}, got {lens!r}"


def fov_problem(fov_deg: Iterable[object]) -> str | None:
    """Why ``fov_deg`` is not a lens's field of view (two angles in (0, 180) deg), or None.

    Raises:
        TypeError: ``fov_deg`` is not iterable (a manifest can hold anything).
    """
    fov = tuple(fov_deg)
    if len(fov) == 2 and all(_finite_number(v) and 0 < v < 180 for v in fov):
        return None
    return f"fov_deg must be two angles in (0, 180), got {fov_deg!r}"


def refresh_problem(refresh_hz: object) -> str | None:
    """Why ``refresh_hz`` is not an MLX90640 refresh setting, or None if it is."""
    if refresh_hz in REFRESH_RATES_HZ:
        return None
    return f"refresh_hz must be one of {REFRESH_RATES_HZ}, got {refresh_hz!r}"


def reading_pattern_problem(pattern: object) -> str | None:
    """Why ``pattern`` is not an MLX90640 readout pattern, or None if it is."""
    if pattern in READING_PATTERNS:
        return None
    return f"reading_pattern must be 'chess' or 'interleaved', got {pattern!r}"


def _finite_number(v: object) -> TypeGuard[float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
