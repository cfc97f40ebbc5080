"""The MLX90640 calibration pipeline against Melexis' own test vector, and its inverse.

The vector (tests/data/mlx90640/, Apache 2.0, see its README) is the vendor's
worked example: an EEPROM dump, two raw subpage frames, every parameter the
vendor extracted and the To of every pixel. Every parameter and every pixel
must match (To within 0.01 degC).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from thermal_odometry_cli.rig import melexis as m
from thermal_odometry_cli.rig.melexis import CalibrationError

VECTOR = Path(__file__).parent / "data" / "mlx90640"


def _vendor_parameters() -> dict[str, float]:
    out = {}
    for line in (VECTOR / "parameters_extract.csv").read_text().splitlines():
        parts = line.split(",")
        if len(parts) > 2 and parts[1].strip().endswith("="):
            out[parts[1].strip()[:-1].strip()] = float(parts[2])
    return out


P = _vendor_parameters()


def _array(name: str, n: int) -> np.ndarray:
    return np.array([P[f"{name}[{i}]"] for i in range(n)])


@pytest.fixture(scope="module")
def eeprom() -> np.ndarray:
    return m.load_words(VECTOR / "eeprom_832.txt", "EEPROM")


@pytest.fixture(scope="module")
def cal(eeprom: np.ndarray) -> m.Calibration:
    return m.extract_parameters(eeprom)


def _frame(k: int) -> np.ndarray:
    return m.load_words(VECTOR / f"frame{k}_834.txt", "frame")


def test_the_vector_is_whole() -> None:
    # 13 scalars, ksTo and ct, alpha, offset, kta, kv, the CP pixels, ilChessC, bad pixels
    assert len(P) == 13 + 4 + 4 + 4 * 768 + 2 + 2 + 3 + 5 + 5
    assert m.load_words(VECTOR / "eeprom_832.txt", "").shape == (832,)
    assert _frame(0).shape == _frame(1).shape == (834,)


def test_every_scalar_parameter(cal: m.Calibration) -> None:
    exact = {
        "kVdd": cal.k_vdd,
        "vdd25": cal.vdd25,
        "vPTAT25": cal.v_ptat25,
        "gainEE": cal.gain_ee,
        "resolutionEE": cal.resolution_ee,
        "KtPTAT": cal.kt_ptat,
        "alphaPTAT": cal.alpha_ptat,
        "tgc": cal.tgc,
        "cpKv": cal.cp_kv,
    }
    for name, value in exact.items():
        assert value == P[name], name
    # The vendor's sheet prints these to 6 decimals.
    for name, value in {"KvPTAT": cal.kv_ptat, "cpKta": cal.cp_kta, "KsTa": cal.ks_ta}.items():
        assert value == pytest.approx(P[name], abs=5e-7), name
    assert P["calibrationModeEE"] == 128 and cal.calibrated_chess  # 0x80: chess
    np.testing.assert_allclose(cal.ks_to, _array("ksTo", 4), atol=5e-7)
    np.testing.assert_array_equal(cal.ct, _array("ct", 4))
    np.testing.assert_allclose(cal.cp_alpha, _array("cpAlpha", 2), rtol=1e-9)
    np.testing.assert_array_equal(cal.cp_offset, _array("cpOffset", 2))
    np.testing.assert_array_equal(cal.il_chess_c, _array("ilChessC", 3))
    # 0xFFFF marks an empty slot in the vendor's lists: this sensor has no bad pixel.
    assert (_array("brokenPixels", 5) == 0xFFFF).all() and cal.broken_pixels == ()
    assert (_array("outlierPixels", 5) == 0xFFFF).all() and cal.outlier_pixels == ()


def test_every_pixel_parameter(cal: m.Calibration) -> None:
    np.testing.assert_array_equal(cal.offset, _array("offset", 768))
    np.testing.assert_array_equal(cal.kv, _array("kv", 768))  # exact binary fractions
    np.testing.assert_allclose(cal.kta, _array("kta", 768), atol=5e-9)  # printed to 8 decimals
    np.testing.assert_allclose(cal.alpha, _array("alpha", 768), rtol=1e-9)


@pytest.mark.parametrize("k", [0, 1])
def test_every_pixel_to_within_a_hundredth(cal: m.Calibration, k: int) -> None:
    expected = np.loadtxt(VECTOR / f"expected_To_frame{k}.csv", delimiter=",")
    d = m.object_temperature(_frame(k), cal, emissivity=1.0)  # tr defaults to Ta - 8
    assert d.subpage == k
    mine = ~np.isnan(d.to)
    assert mine.sum() == 384 and (mine == (m.pixel_subpages(True) == k).reshape(24, 32)).all()
    assert np.abs(d.to[mine] - expected[mine]).max() < 0.01
    # The vendor's sheet for subpage 1 is the whole image: subpage 0's pixels as frame 0.
    previous = np.loadtxt(VECTOR / "expected_To_frame0.csv", delimiter=",")
    assert ((expected[~mine] == 0) if k == 0 else (expected[~mine] == previous[~mine])).all()
    assert 3.2 < d.vdd < 3.4 and 30 < d.ta < 40


def test_emissivity_and_reflected_temperature_move_to_as_physics_says(cal: m.Calibration) -> None:
    f = _frame(0)
    base = m.object_temperature(f, cal).to
    mine = ~np.isnan(base)
    # The scene (about 28 degC) is warmer than what it reflects (tr = Ta - 8, about
    # 26 degC): a lower emissivity, more of the signal reflected, means a warmer object;
    # a hotter surrounding reflected in it explains more of the signal: a colder one.
    assert (base[mine] > m.object_temperature(f, cal).ta - 8).all()
    assert (m.object_temperature(f, cal, emissivity=0.9).to[mine] > base[mine]).all()
    grey = m.object_temperature(f, cal, emissivity=0.9).to[mine]
    hot = m.object_temperature(f, cal, emissivity=0.9, tr=50.0).to[mine]
    assert (hot < grey).all()
    # A black body reflects nothing: tr does not matter at emissivity 1.
    np.testing.assert_array_equal(m.object_temperature(f, cal, tr=50.0).to[mine], base[mine])
    with pytest.raises(CalibrationError, match="emissivity"):
        m.object_temperature(f, cal, emissivity=0)


def test_extended_ranges_are_continuous(cal: m.Calibration) -> None:
    """Across the corners ct (0, 300 degC) To has no jump: the range's correction joins."""
    ir = np.linspace(-250, 400000, 20001)  # from about -80 degC
    alpha = np.full_like(ir, cal.alpha[100])
    to = m._to_from_ir(ir, alpha, m._ta_tr(30.0, 1.0, 22.0), cal)
    assert (np.diff(to) > 0).all()
    assert to.min() < 0 < 300 < to.max()
    step = np.diff(to)
    for corner in (0.0, 300.0):
        i = int(np.searchsorted(to, corner))  # the step that crosses the corner
        assert abs(step[i - 1] - (step[i - 2] + step[i]) / 2) < 0.01 * step[i - 1]


def test_bad_pixels_are_flagged_and_interpolated(eeprom: np.ndarray) -> None:
    ee = eeprom.copy()
    ee[64 + 100] = 0  # broken: a zero word
    ee[64 + 301] |= 1  # outlier: bit 0
    cal = m.extract_parameters(ee)
    assert cal.broken_pixels == (100,) and cal.outlier_pixels == (301,)
    f = _frame(0)
    raw = m.object_temperature(f, cal, correct_bad=False).to.reshape(-1)
    fixed = m.object_temperature(f, cal).to.reshape(-1)
    # Pixel 100 (row 3, column 4) is in subpage 1; 301 (row 9, column 13) in subpage 0.
    assert np.isnan(fixed[100])
    diag = [raw[301 + d] for d in (-33, -31, 31, 33)]
    assert fixed[301] == pytest.approx(float(np.median(diag)))
    assert fixed[301] != raw[301]
    untouched = np.setdiff1d(np.arange(768), [301])
    np.testing.assert_array_equal(np.isnan(fixed[untouched]), np.isnan(raw[untouched]))


def test_interleaved_bad_pixel_takes_the_smoother_side() -> None:
    to = np.tile(np.arange(32, dtype=float) ** 2, (24, 1))
    out = m.correct_bad_pixels(to, [5 * 32 + 10], chess=False)
    # Left: 81 + (81 - 64) = 98; right: 121 + (121 - 144) = 98: both sides agree on x^2.
    assert out[5, 10] == pytest.approx(98.0)
    edge = m.correct_bad_pixels(to, [5 * 32], chess=False)
    assert edge[5, 0] == to[5, 1]


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda ee: ee[:100], "832 words"),
        (lambda ee: np.zeros(832, np.uint16), "blank"),
        (lambda ee: np.where(np.arange(832) == 48, 0, ee), "zero gain"),
        (
            lambda ee: np.where(np.isin(np.arange(832), 64 + np.arange(0, 500, 100)), 0, ee),
            "5 broken",
        ),
        (lambda ee: np.where(np.isin(np.arange(832), [64 + 40, 64 + 41]), 0, ee), "adjacent"),
    ],
)
def test_a_corrupt_eeprom_is_refused(eeprom: np.ndarray, change, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(CalibrationError, match=match):
        m.extract_parameters(change(eeprom))


def test_words_parse_from_any_separator() -> None:
    np.testing.assert_array_equal(m.read_words("1, 2\n3 65535,\n"), [1, 2, 3, 65535])
    with pytest.raises(CalibrationError, match=r"0\.\.65535"):
        m.read_words("70000")
    with pytest.raises(CalibrationError, match="not a decimal word"):
        m.read_words("0x10")


@pytest.mark.parametrize("refresh", [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0])
@pytest.mark.parametrize("chess", [True, False])
def test_round_trip_within_the_quantisation(
    cal: m.Calibration, refresh: float, chess: bool
) -> None:
    """degC to raw words to degC: within half a count of each pixel, in both patterns and
    (a pattern the EEPROM was not calibrated in) with the vendor's pattern correction."""
    rng = np.random.default_rng(int(refresh * 10) + chess)
    target = rng.uniform(-30, 250, 768)
    ctrl = m.control_word(refresh, chess)
    for sub in (0, 1):
        ta = float(rng.uniform(20, 45))
        f = m.encode_frame(cal, target, sub, ta, ctrl, vdd=3.28)
        d = m.object_temperature(f, cal)
        assert d.subpage == sub and abs(d.ta - ta) < 0.02 and abs(d.vdd - 3.28) < 1e-3
        to = d.to.reshape(-1)
        mine = m.pixel_subpages(chess) == sub
        assert np.isnan(to[~mine]).all()
        steps = []
        for d_count in (1, -1):
            moved = f.copy()
            moved[:768] = (f[:768].astype(np.int64) + d_count) & 0xFFFF
            steps.append(np.abs(m.object_temperature(moved, cal).to.reshape(-1) - to)[mine])
        half_count = np.maximum(*steps) / 2
        err = np.abs(to[mine] - target[mine])
        # Ta is a word too: its rounding (under 0.02 degC) moves every pixel a little.
        assert (err <= half_count + 0.005).all(), (err - half_count).max()


def test_control_word_fields() -> None:
    assert m.control_word(2.0, True, 2) == m.CTRL_DEFAULT == 0x1901
    assert m.control_word(64.0, False, 3) == 0x0001 | 7 << 7 | 3 << 10
    with pytest.raises(CalibrationError, match="refresh"):
        m.control_word(10.0)
