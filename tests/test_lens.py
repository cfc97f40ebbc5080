"""The lens models (``thermal_odometry_cli/lens.py``), against geometry worked out by hand.

Issue 15's "geometry by hand", its optics part: which way each pixel looks under
each projection, how far a rotation moves a column, and that the field of view
comes out as declared. The simulator does not use these models yet.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from thermal_odometry_cli.errors import SensorError, ThermalOdometryError
from thermal_odometry_cli.lens import (
    PROJECTIONS,
    Lens,
    LensError,
    directions,
    horizontal_shift,
    pixel_directions,
    pixel_grid,
    project,
)
from thermal_odometry_cli.sim.sensor import SensorParams, pixel_offsets_deg

DISTORTIONS = [(0.0, 0.0), (-0.05, 0.01)]

# --- equal-angle: today's simulator ------------------------------------------------


def test_equal_angle_gives_every_pixel_the_pitch_fov_over_32() -> None:
    az, el = pixel_directions(Lens.of_sensor("BAB"))
    # BAB: pitch 55 / 32 = 1.71875 deg (exact in binary); column 0 sits 15.5 pitches
    # left of the axis: -15.5 * 1.71875 = -26.640625; column 31 at +26.640625.
    assert az[:, 0].tolist() == [-26.640625] * 24
    assert az[:, 31].tolist() == [26.640625] * 24
    # rows: pitch 35 / 24 deg, row 0 is 11.5 pitches up: 11.5 * 35 / 24 = 16.7708333...
    assert el[0, 0] == pytest.approx(16.770833333333, abs=1e-12)
    assert np.diff(az, axis=1) == pytest.approx(np.full((24, 31), 1.71875), abs=1e-12)


@pytest.mark.parametrize("sensor", ["BAB", "BAA"])
def test_equal_angle_is_what_the_simulator_renders_bit_for_bit(sensor: str) -> None:
    az, el = pixel_directions(Lens.of_sensor(sensor))
    col_az, row_el = pixel_offsets_deg(SensorParams(lens=sensor))
    # sim/sensor.py counts azimuth counter-clockwise (pitch_deg = fov / COLS), so its
    # column offsets are -az
    assert np.array_equal(az, np.broadcast_to(-col_az, (24, 32)))
    assert np.array_equal(el, np.broadcast_to(row_el[:, None], (24, 32)))


@pytest.mark.parametrize(("sensor", "fov"), [("BAB", 55.0), ("BAA", 110.0)])
@pytest.mark.parametrize("rotation", [0.01, 1.0, -7.5, 25.0])
def test_equal_angle_shifts_every_column_by_rotation_times_32_over_fov(
    sensor: str, fov: float, rotation: float
) -> None:
    # one pitch is fov / 32 deg, so a turn of d deg moves every column d * 32 / fov px:
    # BAB, 1 deg -> 0.581818... px; BAA, 25 deg -> 7.2727... px
    x = np.arange(32.0)
    shift = horizontal_shift(Lens.of_sensor(sensor), x, rotation)
    assert shift == pytest.approx(np.full(32, rotation * 32 / fov), abs=1e-12)
    if (sensor, rotation) == ("BAB", 1.0):
        assert shift[0] == pytest.approx(0.5818181818, abs=1e-10)


def test_a_positive_rotation_is_the_simulators_heading_and_moves_the_scene_right() -> None:
    # the simulator's heading counts counter-clockwise: turning left, the scene moves to
    # higher columns (docs/simulator.md: at -200 deg/s "the scene moves left")
    for projection in PROJECTIONS:
        assert horizontal_shift(Lens.of_sensor("BAB", projection), 3.0, 1.0) > 0


# --- rectilinear: a rotation is not a shift ----------------------------------------------


def test_rectilinear_focal_length_puts_the_outer_edges_at_half_the_fov() -> None:
    # the outer edge of column 0 is 16 px from the axis and looks 27.5 deg off it:
    # 16 = f tan(27.5 deg) = f * 0.52056705 -> f = 30.735714 px
    fx, fy = Lens.of_sensor("BAB", "rectilinear").focal_px
    assert fx == pytest.approx(30.735714, abs=1e-6)
    # vertically 12 = fy tan(17.5 deg) = fy * 0.31529879 -> fy = 38.059138 px
    assert fy == pytest.approx(38.059138, abs=1e-6)


def test_a_rectilinear_rotation_moves_column_x_by_1_plus_x_over_f_squared() -> None:
    lens = Lens.of_sensor("BAB", "rectilinear")
    d = 0.001  # deg: small, so the second-order term (about d_rad * tan(a)) stays < 2e-5
    # x - 15.5 = f tan(a), so dx/da = f (1 + tan(a)^2) = f (1 + ((x - 15.5) / f)^2).
    # d = 0.001 deg = 1.7453293e-5 rad; f = 30.735714 px:
    #   at the axis (x = 15.5):       d f            = 5.364394e-4 px
    #   at column 0 (x - 15.5 = -15.5): d f (1 + (15.5 / 30.735714)^2)
    #                                 = 5.364394e-4 * 1.2543178 = 6.728655e-4 px
    f = 30.735714031538656
    x = np.array([15.5, 0.0, 31.0, 8.0])
    shift = horizontal_shift(lens, x, d)
    expected = math.radians(d) * f * (1 + ((x - 15.5) / f) ** 2)
    assert shift == pytest.approx(expected, rel=1e-4)
    assert shift[0] == pytest.approx(5.364394e-4, rel=1e-6)
    assert shift[1] == pytest.approx(6.728655e-4, rel=1e-4)
    # the ratio edge / centre is 1 + (15.5 / f)^2 = 1.2543178, at both edges
    assert shift[1] / shift[0] == pytest.approx(1.2543178, abs=1e-4)
    assert shift[2] / shift[0] == pytest.approx(1.2543178, abs=1e-4)


def test_a_rectilinear_lens_cannot_see_behind_itself() -> None:
    x, y = project(Lens.of_sensor("BAB", "rectilinear"), np.array([120.0]), np.array([0.0]))
    assert np.isnan(x).all() and np.isnan(y).all()


# --- the field of view, every projection ------------------------------------------------


@pytest.mark.parametrize("projection", PROJECTIONS)
@pytest.mark.parametrize(("sensor", "fov"), [("BAB", (55.0, 35.0)), ("BAA", (110.0, 75.0))])
@pytest.mark.parametrize(("k1", "k2"), DISTORTIONS)
def test_the_fov_between_the_outer_edges_is_the_declared_one(
    projection: str, sensor: str, fov: tuple[float, float], k1: float, k2: float
) -> None:
    # the datasheet's FOV is between the 50% points; with a box footprint the outermost
    # pixel's 50% point is its outer edge: x = -0.5 and 31.5, y = -0.5 and 23.5
    lens = Lens.of_sensor(sensor, projection, k1, k2)
    az, _ = directions(lens, np.array([-0.5, 31.5]), np.array([11.5, 11.5]))
    _, el = directions(lens, np.array([15.5, 15.5]), np.array([-0.5, 23.5]))
    assert az[1] - az[0] == pytest.approx(fov[0], abs=1e-9)
    assert el[0] - el[1] == pytest.approx(fov[1], abs=1e-9)
    # symmetric about the axis, which looks straight ahead
    assert az[0] == pytest.approx(-fov[0] / 2, abs=1e-9)
    centre = directions(lens, np.array([15.5]), np.array([11.5]))
    assert (float(centre[0][0]), float(centre[1][0])) == (0.0, 0.0)


def test_the_projections_differ_where_the_hand_formulas_say() -> None:
    # BAB, column 0's centre is 15.5 px out, where the edge (16 px) is 27.5 deg:
    # equidistant: theta = 27.5 * 15.5 / 16 = 26.640625 deg (same as equal-angle on the
    #   horizontal axis)
    # rectilinear: atan(15.5 / 16 * tan(27.5 deg)) = atan(0.50429933) = 26.76178 deg
    # equisolid: 2 asin(15.5 / 16 * sin(13.75 deg)) = 2 asin(0.23025821) = 26.624548 deg
    row = np.array([11.5])
    col = np.array([0.0])
    for projection, expected in [
        ("equidistant", -26.640625),
        ("rectilinear", -26.76178),
        ("equisolid", -26.624548),
    ]:
        az, el = directions(Lens.of_sensor("BAB", projection), col, row)
        assert az[0] == pytest.approx(expected, abs=1e-5), projection
        assert el[0] == 0.0


# --- round trips ------------------------------------------------------------------------


@pytest.mark.parametrize("projection", PROJECTIONS)
@pytest.mark.parametrize("sensor", ["BAB", "BAA"])
@pytest.mark.parametrize(("k1", "k2"), DISTORTIONS)
def test_pixel_to_direction_to_pixel_is_the_identity(
    projection: str, sensor: str, k1: float, k2: float
) -> None:
    lens = Lens.of_sensor(sensor, projection, k1, k2)
    az, el = pixel_directions(lens)
    assert az.shape == el.shape == (24, 32)
    x, y = project(lens, az, el)
    gx, gy = pixel_grid()
    assert np.abs(x - gx).max() < 1e-9
    assert np.abs(y - gy).max() < 1e-9
    # and direction -> pixel -> direction, off the pixel centres too
    az2, el2 = directions(lens, *project(lens, az / 2, el / 3))
    assert np.abs(az2 - az / 2).max() < 1e-9
    assert np.abs(el2 - el / 3).max() < 1e-9


# --- distortion ---------------------------------------------------------------------------


def test_pincushion_pulls_the_mid_field_inwards_when_the_fov_is_held() -> None:
    # Convention: ideal radius r -> distorted r_d = r (1 + k1 r^2 + k2 r^4); k1 > 0 is
    # pincushion. Equidistant BAB: r = theta, the edge ray h = 27.5 deg = 0.47996554 rad
    # lands 16 px out, so fx = 16 / (h (1 + k1 h^2)). A ray h / 2 = 13.75 deg off the axis
    # lands at fx (h/2)(1 + k1 h^2 / 4) = 8 (1 + k1 h^2 / 4) / (1 + k1 h^2) px out.
    # h^2 = 0.23036692. k1 = 0.1: 8 * 1.00575917 / 1.02303669 = 7.864892 px
    #                   k1 = -0.1: 8 * 0.99424083 / 0.97696331 = 8.141479 px (barrel)
    #                   k1 = 0: 8 px exactly (equidistant is linear in theta)
    for k1, expected in [(0.1, 7.864892), (-0.1, 8.141479), (0.0, 8.0)]:
        lens = Lens.of_sensor("BAB", "equidistant", k1=k1)
        x, y = project(lens, np.array([13.75]), np.array([0.0]))
        assert x[0] - 15.5 == pytest.approx(expected, abs=1e-6), k1
        assert y[0] == 11.5
    # fx with k1 = 0.1: 16 / (0.47996554 * 1.02303669) = 32.585074 px (33.335726 without)
    assert Lens.of_sensor("BAB", "equidistant", k1=0.1).focal_px[0] == pytest.approx(
        32.585074, abs=1e-6
    )


def test_with_the_fov_held_pincushion_makes_the_edge_pixel_look_further_out() -> None:
    # Equidistant BAB, k1 = 0.1: fx = 32.585074 px (above). Column 0's centre is 15.5 px
    # out: r_d = 15.5 / 32.585074 = 0.47567791. Undistort, r = r_d / (1 + 0.1 r^2) by
    # fixed-point iteration from r = r_d: 0.4651529, 0.4656038, 0.4655846, 0.4655855,
    # 0.4655854 rad = 26.67608 deg, further out than the undistorted 26.640625 deg.
    # (At one and the same focal length pincushion would do the opposite, r < r_d; but
    # the focal length is fixed by the field of view, so the edges stay put and the
    # pixels inside them look further out.)
    pin = Lens.of_sensor("BAB", "equidistant", k1=0.1)
    az, el = directions(pin, np.array([0.0]), np.array([11.5]))
    assert az[0] == pytest.approx(-26.67608, abs=1e-5)
    assert el[0] == 0.0
    plain, _ = directions(Lens.of_sensor("BAB", "equidistant"), np.array([0.0]), np.array([11.5]))
    assert plain[0] == pytest.approx(-26.640625, abs=1e-12)


# --- refusals ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"projection": "fisheye"}, "lens.projection must be one of equal-angle, rectilinear"),
        ({"hfov_deg": float("nan")}, "lens.hfov_deg must be a finite angle in (0, 180]"),
        ({"vfov_deg": float("inf")}, "lens.vfov_deg must be a finite angle"),
        ({"hfov_deg": 0.0}, "lens.hfov_deg must be a finite angle"),
        ({"hfov_deg": -5.0}, "lens.hfov_deg"),
        ({"projection": "rectilinear", "hfov_deg": 180.0}, "in (0, 180) deg for a rectilinear"),
        ({"projection": "equidistant", "hfov_deg": 180.5}, "in (0, 180] deg for a equidistant"),
        ({"projection": "equisolid", "vfov_deg": 200.0}, "lens.vfov_deg"),
        ({"hfov_deg": True}, "lens.hfov_deg"),
        ({"k1": float("nan")}, "lens.k1 must be a finite number, got nan"),
        ({"k2": float("-inf")}, "lens.k2 must be a finite number, got -inf"),
        ({"projection": "rectilinear", "hfov_deg": 110, "k1": -0.5}, "fold the image back"),
        ({"projection": "equisolid", "hfov_deg": 180, "vfov_deg": 180}, "180 deg off axis"),
    ],
)
def test_a_lens_that_cannot_be_is_refused_naming_the_field(
    kwargs: dict[str, object], message: str
) -> None:
    with pytest.raises(LensError) as caught:
        Lens(**kwargs)  # type: ignore[arg-type]
    assert message in str(caught.value)


def test_the_wide_fisheyes_are_accepted() -> None:
    Lens("equidistant", 180.0, 180.0)
    Lens("equisolid", 180.0, 120.0)
    Lens("rectilinear", 179.0, 120.0)


def test_an_unknown_sensor_is_refused_as_the_hardware_module_refuses_it() -> None:
    with pytest.raises(LensError, match=r"lens must be one of \['BAA', 'BAB'\], got 'BAC'"):
        Lens.of_sensor("BAC")


def test_a_lens_error_is_a_sensor_error_and_a_library_error() -> None:
    assert issubclass(LensError, SensorError)
    assert issubclass(LensError, ThermalOdometryError)
    assert issubclass(LensError, ValueError)
