"""The MLX90640's calibration pipeline, from raw words to degC, vectorised in numpy.

A bare MLX90640 (on an I2C breakout) reports raw ADC words; its EEPROM holds
the factory calibration that turns them into temperatures. This module is
Melexis' published pipeline (the MLX90640 datasheet, section 11, and the
vendor's reference driver) written as array operations over all 768 pixels:

* :func:`extract_parameters`: the EEPROM's 832 words to a :class:`Calibration`
  (supply and PTAT constants, gain, offsets, sensitivities alpha, Kta, Kv, the
  compensation pixels, TGC, KsTa, the four KsTo ranges, the chess/interleaved
  corrections, the broken and outlier pixels);
* :func:`supply_voltage` and :func:`ambient_temperature` from a frame's
  auxiliary words;
* :func:`object_temperature`: the To of every pixel of the frame's subpage, for
  an emissivity and a reflected temperature, with the extended ranges;
* :func:`correct_bad_pixels`: the flagged pixels interpolated as the vendor does;
* :func:`raw_pixels`: the inverse (degC to raw words), for the emulated sensor.

A *frame* is the 834 words the driver reads for one subpage: RAM 0x0400..0x073F
(768 pixel words, 64 auxiliary words), the control register, the subpage number.
Words are unsigned 16-bit as read off the bus; signed quantities are
reinterpreted here.

It is checked against the vendor's own test vector (``tests/data/mlx90640/``):
every extracted parameter, and every pixel's To within 0.01 degC.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.mlx90640 import COLS, PIXELS, RAW_FRAME_WORDS, ROWS
from thermal_odometry_cli.mlx90640 import EEPROM_WORDS as EEPROM_WORDS

FRAME_WORDS = RAW_FRAME_WORDS
"""768 pixel words, 64 auxiliary words, the control register, the subpage number."""

RAM_WORDS = PIXELS + 64
CTRL_INDEX = 832
SUBPAGE_INDEX = 833
KELVIN = 273.15
MAX_NEWTON = 20
BAD_PIXELS_MAX = 4
"""The datasheet's limit on broken plus outlier pixels of a good sensor."""

# Control register 0x800D fields.
CTRL_SUBPAGE_MODE = 0x0001
CTRL_REFRESH_SHIFT = 7
CTRL_RESOLUTION_SHIFT = 10
CTRL_CHESS = 0x1000
CTRL_DEFAULT = 0x1901
"""Factory default: subpage mode, 2 Hz, 18-bit ADC, chess pattern."""
REFRESH_CODES = {0.5: 0, 1.0: 1, 2.0: 2, 4.0: 3, 8.0: 4, 16.0: 5, 32.0: 6, 64.0: 7}
"""Refresh setting (subpages/s) to the control register's bits 9:7."""


class CalibrationError(ThermalOdometryError):
    """EEPROM or frame words that the calibration pipeline cannot use."""


def _s16(w: np.ndarray | int) -> np.ndarray:
    return np.asarray(w, dtype=np.uint16).astype(np.int16).astype(np.int64)


def _signed(v: np.ndarray | int, bits: int) -> np.ndarray:
    """Two's complement of a ``bits``-wide field."""
    v = np.asarray(v, dtype=np.int64)
    return np.where(v >= 1 << (bits - 1), v - (1 << bits), v)


def _nibbles(words: np.ndarray) -> np.ndarray:
    """The four nibbles of each word, low first, flattened: word i gives items 4i..4i+3."""
    w = np.asarray(words, dtype=np.int64)
    return np.stack([(w >> s) & 0xF for s in (0, 4, 8, 12)], axis=-1).reshape(-1)


def _byte(w: int, high: bool) -> int:
    b = (w >> 8) & 0xFF if high else w & 0xFF
    return b - 256 if b > 127 else b


@dataclass(frozen=True, eq=False)
class Calibration:
    """A sensor's calibration, extracted from its EEPROM (names as in the datasheet).

    Per-pixel arrays are (768,), pixel ``32 * row + column``.
    ``alpha`` is each pixel's sensitivity with the TGC's share of the compensation
    pixels already taken out, as the vendor's driver keeps it.
    """

    k_vdd: int
    vdd25: int
    kv_ptat: float
    kt_ptat: float
    v_ptat25: int
    alpha_ptat: float
    gain_ee: int
    tgc: float
    resolution_ee: int
    ks_ta: float
    ks_to: np.ndarray  # (4,) per temperature range
    ct: np.ndarray  # (4,) range corners, degC
    alpha: np.ndarray
    offset: np.ndarray
    kta: np.ndarray
    kv: np.ndarray
    cp_alpha: np.ndarray  # (2,) per subpage
    cp_offset: np.ndarray  # (2,)
    cp_kta: float
    cp_kv: float
    calibrated_chess: bool
    il_chess_c: np.ndarray  # (3,)
    broken_pixels: tuple[int, ...]
    outlier_pixels: tuple[int, ...]
    eeprom_sha256: str = field(default="")

    @property
    def bad_pixels(self) -> tuple[int, ...]:
        return tuple(sorted(self.broken_pixels + self.outlier_pixels))


def read_words(text: str, what: str = "words") -> np.ndarray:
    """Decimal words separated by commas, spaces or newlines, as uint16.

    Raises:
        CalibrationError: a token that is not an integer in 0..65535.
    """
    tokens = text.replace(",", " ").split()
    try:
        values = np.array([int(t) for t in tokens], dtype=np.int64)
    except ValueError as e:
        raise CalibrationError(f"{what}: not a decimal word ({e})") from None
    if values.size and (values.min() < 0 or values.max() > 0xFFFF):
        raise CalibrationError(f"{what}: words must be in 0..65535")
    return values.astype(np.uint16)


def load_words(path: Path, what: str) -> np.ndarray:
    try:
        return read_words(Path(path).read_text(), f"{what} {path}")
    except OSError as e:
        raise CalibrationError(f"cannot read {what} {path}: {e.strerror}") from None


def eeprom_sha256(eeprom: np.ndarray) -> str:
    """The checksum a dataset keeps beside the EEPROM it was computed with."""
    return hashlib.sha256(np.asarray(eeprom, dtype="<u2").tobytes()).hexdigest()


def extract_parameters(eeprom: Iterable[int] | np.ndarray) -> Calibration:
    """Every calibration parameter of a sensor from its 832 EEPROM words.

    Raises:
        CalibrationError: not 832 words, an EEPROM that reads as blank (all 0x0000
            or 0xFFFF) or whose constants cannot be from a sensor (zero gain or
            Vdd slope), more than 4 bad pixels, or two bad pixels side by side.
    """
    ee = np.asarray(list(eeprom) if not isinstance(eeprom, np.ndarray) else eeprom)
    if ee.shape != (EEPROM_WORDS,):
        raise CalibrationError(f"an MLX90640 EEPROM is {EEPROM_WORDS} words, got {ee.size}")
    ee = ee.astype(np.int64)
    if (ee == 0).all() or (ee == 0xFFFF).all():
        raise CalibrationError("the EEPROM reads as blank: is the sensor powered and answering?")
    w = [int(x) for x in ee]

    # Supply and PTAT (datasheet 11.1.1, 11.1.2).
    k_vdd = 32 * _byte(w[51], high=True)
    vdd25 = (((w[51] & 0xFF) - 256) << 5) - 8192
    kv_ptat = float(_signed((w[50] & 0xFC00) >> 10, 6)) / 4096
    kt_ptat = float(_signed(w[50] & 0x03FF, 10)) / 8
    v_ptat25 = int(_s16(w[49]))
    alpha_ptat = (w[16] & 0xF000) / 2**14 + 8.0
    gain_ee = int(_s16(w[48]))
    if k_vdd == 0 or gain_ee == 0 or kt_ptat == 0:
        raise CalibrationError(
            "the EEPROM's constants cannot be a sensor's (zero gain, Vdd or PTAT slope): "
            "it is corrupt or was misread"
        )
    tgc = _byte(w[60], high=False) / 32.0
    resolution_ee = (w[56] & 0x3000) >> 12
    ks_ta = _byte(w[60], high=True) / 8192.0

    # KsTo and the range corners (11.1.10, extended ranges).
    step = ((w[63] & 0x3000) >> 12) * 10
    ct2 = ((w[63] & 0x00F0) >> 4) * step
    ct = np.array([-40.0, 0.0, ct2, ct2 + ((w[63] & 0x0F00) >> 8) * step])
    ks_to_scale = float(1 << ((w[63] & 0x000F) + 8))
    ks_to = (
        np.array([_byte(w[61], False), _byte(w[61], True), _byte(w[62], False), _byte(w[62], True)])
        / ks_to_scale
    )

    # Compensation pixels (11.1.6 - 11.1.9).
    cp_alpha_scale = 2.0 ** (((w[32] & 0xF000) >> 12) + 27)
    cp_off0 = int(_signed(w[58] & 0x03FF, 10))
    cp_offset = np.array([cp_off0, cp_off0 + int(_signed((w[58] & 0xFC00) >> 10, 6))])
    a0 = float(_signed(w[57] & 0x03FF, 10)) / cp_alpha_scale
    cp_alpha = np.array([a0, (1 + float(_signed((w[57] & 0xFC00) >> 10, 6)) / 128) * a0])
    kta_scale1 = 2.0 ** (((w[56] & 0x00F0) >> 4) + 8)
    kta_scale2 = w[56] & 0x000F
    kv_scale = 2.0 ** ((w[56] & 0x0F00) >> 8)
    cp_kta = _byte(w[59], high=False) / kta_scale1
    cp_kv = _byte(w[59], high=True) / kv_scale

    pix = ee[64 : 64 + PIXELS]
    row = np.arange(PIXELS) // COLS
    col = np.arange(PIXELS) % COLS

    # Offsets (11.1.4): reference + row and column corrections + per-pixel remainder.
    occ_row = _signed(_nibbles(ee[18:24]), 4)
    occ_col = _signed(_nibbles(ee[24:32]), 4)
    occ_rem_scale, occ_col_scale, occ_row_scale = (
        (w[16] & 0xF),
        (w[16] >> 4) & 0xF,
        (w[16] >> 8) & 0xF,
    )
    offset = (
        int(_s16(w[17]))
        + (occ_row[row] << occ_row_scale)
        + (occ_col[col] << occ_col_scale)
        + _signed((pix & 0xFC00) >> 10, 6) * (1 << occ_rem_scale)
    )

    # Sensitivities (11.1.5).
    acc_row = _signed(_nibbles(ee[34:40]), 4)
    acc_col = _signed(_nibbles(ee[40:48]), 4)
    acc_rem_scale, acc_col_scale, acc_row_scale = (
        (w[32] & 0xF),
        (w[32] >> 4) & 0xF,
        (w[32] >> 8) & 0xF,
    )
    alpha_scale = 2.0 ** (((w[32] & 0xF000) >> 12) + 30)
    alpha = (
        w[33]
        + (acc_row[row] << acc_row_scale)
        + (acc_col[col] << acc_col_scale)
        + _signed((pix & 0x03F0) >> 4, 6) * (1 << acc_rem_scale)
    ) / alpha_scale
    alpha = alpha - tgc * (cp_alpha[0] + cp_alpha[1]) / 2

    # Kta and Kv (11.1.3): four values by row and column parity.
    split = 2 * (row % 2) + col % 2  # 0: odd row odd col (1-based), 1: odd row even col, ...
    kta_rc = np.array(
        [_byte(w[54], True), _byte(w[55], True), _byte(w[54], False), _byte(w[55], False)]
    )
    kta = (kta_rc[split] + _signed((pix & 0x000E) >> 1, 3) * (1 << kta_scale2)) / kta_scale1
    kv_t = _signed(
        np.array([(w[52] >> 12) & 0xF, (w[52] >> 4) & 0xF, (w[52] >> 8) & 0xF, w[52] & 0xF]), 4
    )
    kv = kv_t[split] / kv_scale

    # Chess/interleaved corrections (11.1.11).
    il_chess_c = np.array(
        [
            float(_signed(w[53] & 0x003F, 6)) / 16.0,
            float(_signed((w[53] & 0x07C0) >> 6, 5)) / 2.0,
            float(_signed((w[53] & 0xF800) >> 11, 5)) / 8.0,
        ]
    )
    calibrated_chess = (w[10] & 0x0800) == 0

    broken = tuple(int(i) for i in np.flatnonzero(pix == 0))
    outliers = tuple(int(i) for i in np.flatnonzero((pix != 0) & (pix & 1 == 1)))
    _check_bad_pixels(broken, outliers)

    return Calibration(
        k_vdd=k_vdd,
        vdd25=vdd25,
        kv_ptat=kv_ptat,
        kt_ptat=kt_ptat,
        v_ptat25=v_ptat25,
        alpha_ptat=alpha_ptat,
        gain_ee=gain_ee,
        tgc=tgc,
        resolution_ee=resolution_ee,
        ks_ta=ks_ta,
        ks_to=ks_to,
        ct=ct,
        alpha=alpha,
        offset=offset.astype(np.float64),
        kta=kta,
        kv=kv,
        cp_alpha=cp_alpha,
        cp_offset=cp_offset.astype(np.float64),
        cp_kta=cp_kta,
        cp_kv=cp_kv,
        calibrated_chess=calibrated_chess,
        il_chess_c=il_chess_c,
        broken_pixels=broken,
        outlier_pixels=outliers,
        eeprom_sha256=eeprom_sha256(ee),
    )


def _check_bad_pixels(broken: tuple[int, ...], outliers: tuple[int, ...]) -> None:
    bad = sorted(broken + outliers)
    if len(bad) > BAD_PIXELS_MAX:
        raise CalibrationError(
            f"the EEPROM flags {len(broken)} broken and {len(outliers)} outlier pixels, more "
            f"than the {BAD_PIXELS_MAX} a good sensor has: it is corrupt or was misread"
        )
    for i, a in enumerate(bad):
        for b in bad[i + 1 :]:
            if abs(a // COLS - b // COLS) < 2 and abs(a % COLS - b % COLS) < 2:
                raise CalibrationError(
                    f"the EEPROM flags adjacent bad pixels {a} and {b}: the vendor's "
                    "interpolation cannot correct them"
                )


# --- per frame ----------------------------------------------------------------


def _frame(frame: np.ndarray) -> np.ndarray:
    f = np.asarray(frame)
    if f.shape[-1] != FRAME_WORDS:
        raise CalibrationError(f"a raw frame is {FRAME_WORDS} words, got {f.shape[-1]}")
    return f.astype(np.int64)


def frame_subpage(frame: np.ndarray) -> int:
    s = int(_frame(frame)[SUBPAGE_INDEX])
    if s not in (0, 1):
        raise CalibrationError(f"a frame's subpage word must be 0 or 1, got {s}")
    return s


def frame_chess(frame: np.ndarray) -> bool:
    """Whether the frame was measured in the chess pattern (control register bit 12)."""
    return bool(int(_frame(frame)[CTRL_INDEX]) & CTRL_CHESS)


def supply_voltage(frame: np.ndarray, cal: Calibration) -> float:
    """Vdd (V) from the frame's auxiliary word 810, at the ADC resolution it was read at."""
    f = _frame(frame)
    resolution_ram = (int(f[CTRL_INDEX]) >> CTRL_RESOLUTION_SHIFT) & 3
    correction = 2.0**cal.resolution_ee / 2.0**resolution_ram
    return float((correction * _s16(f[810]) - cal.vdd25) / cal.k_vdd + 3.3)


def ambient_temperature(frame: np.ndarray, cal: Calibration, vdd: float | None = None) -> float:
    """Ta (degC), the sensor's own temperature, from the PTAT and VBE words."""
    f = _frame(frame)
    vdd = supply_voltage(f, cal) if vdd is None else vdd
    ptat = float(_s16(f[800]))
    ptat_art = ptat / (ptat * cal.alpha_ptat + float(_s16(f[768]))) * 2.0**18
    return float((ptat_art / (1 + cal.kv_ptat * (vdd - 3.3)) - cal.v_ptat25) / cal.kt_ptat + 25)


def pixel_subpages(chess: bool) -> np.ndarray:
    """(768,) the subpage each pixel is measured in, in the chess or the interleaved pattern."""
    p = np.arange(PIXELS)
    il = (p // COLS) % 2
    return np.asarray(il ^ (p % 2) if chess else il)


def _conversion_pattern() -> np.ndarray:
    p = np.arange(PIXELS)
    il = (p // COLS) % 2
    return ((p + 2) // 4 - (p + 3) // 4 + (p + 1) // 4 - p // 4) * (1 - 2 * il)


@dataclass(frozen=True)
class _Terms:
    """What the To equation needs besides a pixel's raw word, for one frame."""

    vdd: float
    ta: float
    gain: float
    offset: np.ndarray  # (768,) offset at this Ta and Vdd
    pattern_c: np.ndarray  # (768,) the pattern correction added (0 in the calibrated mode)
    cp: float  # the compensation pixel of this subpage, gain and offset applied
    alpha: np.ndarray  # (768,) at this Ta
    subpage: int
    mine: np.ndarray  # (768,) bool: the pixels measured in this subpage


def _terms(frame: np.ndarray, cal: Calibration) -> _Terms:
    f = _frame(frame)
    subpage = frame_subpage(f)
    chess = frame_chess(f)
    vdd = supply_voltage(f, cal)
    ta = ambient_temperature(f, cal, vdd)
    gain_raw = int(_s16(f[778]))
    if gain_raw == 0:
        raise CalibrationError("the frame's gain word (778) is 0: the frame is corrupt")
    gain = cal.gain_ee / gain_raw
    dta, dvdd = ta - 25, vdd - 3.3
    cp_scale = (1 + cal.cp_kta * dta) * (1 + cal.cp_kv * dvdd)
    cp0 = float(_s16(f[776])) * gain - cal.cp_offset[0] * cp_scale
    if chess == cal.calibrated_chess:
        cp1 = float(_s16(f[808])) * gain - cal.cp_offset[1] * cp_scale
        pattern_c = np.zeros(PIXELS)
    else:
        cp1 = float(_s16(f[808])) * gain - (cal.cp_offset[1] + cal.il_chess_c[0]) * cp_scale
        il = (np.arange(PIXELS) // COLS) % 2
        pattern_c = cal.il_chess_c[2] * (2 * il - 1) - cal.il_chess_c[1] * _conversion_pattern()
    offset = cal.offset * (1 + cal.kta * dta) * (1 + cal.kv * dvdd)
    alpha = cal.alpha * (1 + cal.ks_ta * dta)
    return _Terms(
        vdd,
        ta,
        gain,
        offset,
        pattern_c,
        (cp0, cp1)[subpage],
        alpha,
        subpage,
        pixel_subpages(chess) == subpage,
    )


def _to_from_ir(ir: np.ndarray, alpha: np.ndarray, ta_tr: float, cal: Calibration) -> np.ndarray:
    """To (degC) from the compensated IR signal (11.2.2.9), with the extended ranges."""
    ks1 = cal.ks_to[1]
    sx = ks1 * np.sqrt(np.sqrt(alpha**3 * (ir + alpha * ta_tr)))
    to = np.sqrt(np.sqrt(ir / (alpha * (1 - ks1 * KELVIN) + sx) + ta_tr)) - KELVIN
    corr = np.array(
        [
            1 / (1 + cal.ks_to[0] * (cal.ct[1] - cal.ct[0])),
            1.0,
            1 + cal.ks_to[1] * (cal.ct[2] - cal.ct[1]),
            (1 + cal.ks_to[1] * (cal.ct[2] - cal.ct[1]))
            * (1 + cal.ks_to[2] * (cal.ct[3] - cal.ct[2])),
        ]
    )
    r = np.searchsorted(cal.ct[1:], to, side="right")  # 0: below ct1, ... 3: from ct3 up
    return np.asarray(
        np.sqrt(np.sqrt(ir / (alpha * corr[r] * (1 + cal.ks_to[r] * (to - cal.ct[r]))) + ta_tr))
        - KELVIN
    )


def _ta_tr(ta: float, emissivity: float, tr: float) -> float:
    ta4 = (ta + KELVIN) ** 4
    tr4 = (tr + KELVIN) ** 4
    return tr4 - (tr4 - ta4) / emissivity


@dataclass(frozen=True)
class Decoded:
    """One subpage, decoded.

    Attributes:
        subpage: 0 or 1.
        ta: Ambient (sensor) temperature, degC.
        vdd: Supply voltage, V.
        to: (24, 32) object temperature, degC; NaN where the other subpage's pixels are.
    """

    subpage: int
    ta: float
    vdd: float
    to: np.ndarray


def object_temperature(
    frame: np.ndarray,
    cal: Calibration,
    emissivity: float = 1.0,
    tr: float | None = None,
    correct_bad: bool = True,
) -> Decoded:
    """The To of every pixel of the frame's subpage (datasheet 11.2).

    Args:
        frame: 834 raw words.
        cal: The sensor's calibration.
        emissivity: The object's emissivity, in (0, 1].
        tr: Reflected temperature, degC; default Ta - 8 (the vendor's choice for a
            sensor in open air).
        correct_bad: Replace the EEPROM's broken and outlier pixels of this subpage by
            the vendor's interpolation (:func:`correct_bad_pixels`).

    Raises:
        CalibrationError: a frame that is not 834 words, has no valid subpage or gain.
    """
    if not 0 < emissivity <= 1:
        raise CalibrationError(f"emissivity must be in (0, 1], got {emissivity:g}")
    f = _frame(frame)
    t = _terms(f, cal)
    tr = t.ta - 8 if tr is None else tr
    ir = _s16(f[:PIXELS]) * t.gain - t.offset + t.pattern_c - cal.tgc * t.cp
    ir = ir / emissivity
    with np.errstate(invalid="ignore"):
        to = _to_from_ir(ir, t.alpha, _ta_tr(t.ta, emissivity, tr), cal)
    to = np.where(t.mine, to, np.nan)
    if correct_bad and cal.bad_pixels:
        to = correct_bad_pixels(to, cal.bad_pixels, frame_chess(f), t.mine)
    return Decoded(t.subpage, t.ta, t.vdd, to.reshape(ROWS, COLS))


def correct_bad_pixels(
    to: np.ndarray, bad: Iterable[int], chess: bool, mine: np.ndarray | None = None
) -> np.ndarray:
    """Replace bad pixels' To by their neighbours', as the vendor's driver does.

    Chess pattern: the median of the four diagonal neighbours (the same subpage),
    or the mean of the two there are at an edge. Interleaved: from the same row,
    the neighbour whose gradient is smaller. Only pixels in ``mine`` (default all)
    are replaced.
    """
    out = np.asarray(to, dtype=np.float64).reshape(PIXELS).copy()
    src = out.copy()
    bad_set = set(int(b) for b in bad)
    for p in sorted(bad_set):
        if mine is not None and not mine[p]:
            continue
        r, c = divmod(p, COLS)
        if chess:
            near = [
                src[(r + dr) * COLS + c + dc]
                for dr, dc in ((-1, -1), (-1, 1), (1, -1), (1, 1))
                if 0 <= r + dr < ROWS and 0 <= c + dc < COLS
            ]
            out[p] = float(np.median(near)) if len(near) == 4 else float(np.mean(near))
        elif c == 0:
            out[p] = src[p + 1]
        elif c == COLS - 1:
            out[p] = src[p - 1]
        elif c in (1, COLS - 2) or (p - 2) in bad_set or (p + 2) in bad_set:
            out[p] = (src[p - 1] + src[p + 1]) / 2
        else:
            right, left = src[p + 1] - src[p + 2], src[p - 1] - src[p - 2]
            out[p] = src[p - 1] + left if abs(right) > abs(left) else src[p + 1] + right
    return out.reshape(np.shape(to))


# --- the inverse, for the emulated sensor ---------------------------------------


def raw_pixels(
    frame_aux: np.ndarray,
    to: np.ndarray,
    cal: Calibration,
    emissivity: float = 1.0,
    tr: float | None = None,
) -> np.ndarray:
    """The 768 raw pixel words that make :func:`object_temperature` read ``to``.

    Args:
        frame_aux: An 834-word frame whose auxiliary words, control register and
            subpage are set (its pixel words are ignored).
        to: (24, 32) or (768,) target To, degC; only this subpage's pixels are used.

    Returns:
        (768,) uint16: the nearest raw words (other subpage's pixels: 0). Words are
        integers, so the round trip is exact to within half a count's worth of degC.
    """
    f = _frame(frame_aux)
    t = _terms(f, cal)
    tr = t.ta - 8 if tr is None else tr
    ta_tr = _ta_tr(t.ta, emissivity, tr)
    target = np.asarray(to, dtype=np.float64).reshape(PIXELS)
    # Newton's method on To(ir), all pixels at once, from the signal without the KsTo
    # terms; dTo/dir is nearly 1 / (4 alpha T^3). Converges to 1e-9 degC in a few steps.
    k4 = (target + KELVIN) ** 4
    ir = t.alpha * (k4 - ta_tr)
    for _ in range(MAX_NEWTON):
        with np.errstate(invalid="ignore"):
            got = _to_from_ir(ir, t.alpha, ta_tr, cal)
        miss = target - got
        if np.nanmax(np.abs(miss)) < 1e-9:
            break
        ir = ir + miss * 4 * t.alpha * (got + KELVIN) ** 3
    ir = ir * emissivity
    raw = (ir + t.offset - t.pattern_c + cal.tgc * t.cp) / t.gain
    raw = np.clip(np.rint(raw), -32768, 32767).astype(np.int64)
    raw = np.where(t.mine, raw, 0)
    return (raw & 0xFFFF).astype(np.uint16)


def aux_words(
    cal: Calibration, ta: float, vdd: float = 3.3, ptat: int = 1685, gain_word: int = 6518
) -> np.ndarray:
    """(64,) auxiliary words that read as ``ta`` and ``vdd`` at the EEPROM's ADC resolution.

    The compensation pixels read as a blind pixel does at that Ta (their own offsets),
    the gain word as the sensor's typical one. Ta and Vdd are words too: they round
    trip within their quantisation (about 0.01 degC and 0.3 mV).
    """
    aux = np.zeros(64, dtype=np.int64)
    v_word = round((vdd - 3.3) * cal.k_vdd + cal.vdd25)
    vdd_q = (v_word - cal.vdd25) / cal.k_vdd + 3.3
    ptat_art = ((ta - 25) * cal.kt_ptat + cal.v_ptat25) * (1 + cal.kv_ptat * (vdd_q - 3.3))
    vbe = round(ptat * 2.0**18 / ptat_art - ptat * cal.alpha_ptat)
    gain = cal.gain_ee / gain_word
    dta, dvdd = ta - 25, vdd_q - 3.3
    cp_scale = (1 + cal.cp_kta * dta) * (1 + cal.cp_kv * dvdd)
    aux[0] = vbe  # 768
    aux[8] = round(cal.cp_offset[0] * cp_scale / gain)  # 776
    aux[10] = gain_word  # 778
    aux[32] = ptat  # 800
    aux[40] = round(cal.cp_offset[1] * cp_scale / gain)  # 808
    aux[42] = v_word  # 810
    return (aux & 0xFFFF).astype(np.uint16)


def control_word(refresh_hz: float, chess: bool = True, resolution: int = 2) -> int:
    """The control register 0x800D for a refresh setting and pattern (subpage mode on).

    Raises:
        CalibrationError: a refresh rate or resolution the sensor does not have.
    """
    if refresh_hz not in REFRESH_CODES:
        raise CalibrationError(
            f"the MLX90640's refresh settings are {sorted(REFRESH_CODES)} Hz, not {refresh_hz:g}"
        )
    if resolution not in (0, 1, 2, 3):
        raise CalibrationError(f"ADC resolution code must be 0..3 (16..19 bit), got {resolution}")
    return (
        CTRL_SUBPAGE_MODE
        | REFRESH_CODES[refresh_hz] << CTRL_REFRESH_SHIFT
        | resolution << CTRL_RESOLUTION_SHIFT
        | (CTRL_CHESS if chess else 0)
    )


def encode_frame(
    cal: Calibration,
    to: np.ndarray,
    subpage: int,
    ta: float,
    control: int,
    vdd: float = 3.3,
    emissivity: float = 1.0,
    tr: float | None = None,
) -> np.ndarray:
    """The 834 words a sensor with this calibration reports for one subpage seeing ``to``."""
    f = np.zeros(FRAME_WORDS, dtype=np.int64)
    f[PIXELS:RAM_WORDS] = aux_words(cal, ta, vdd)
    f[CTRL_INDEX] = control
    f[SUBPAGE_INDEX] = subpage
    f[:PIXELS] = raw_pixels(f, to, cal, emissivity, tr)
    return f.astype(np.uint16)
