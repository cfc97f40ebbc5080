"""The simulated rig, calibrated against the published figures (hardware.md)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.rig.camera import FRAME_BYTES, decode_frames, encode_frames
from thermal_odometry_cli.rig.sweep import SweepPlan, parse_speeds
from thermal_odometry_cli.sim.presets import PRESETS, SimulateConfig, simulate_dataset
from thermal_odometry_cli.sim.scene import AZ_CELLS, EL_CELLS, World, build_world
from thermal_odometry_cli.sim.sensor import NOISE_RMS_C, Camera, SensorParams, subpage_mask
from thermal_odometry_cli.sim.servo import ServoParams, simulate_servo

SPEEDS = parse_speeds("20:200:20")


def striped_world(seed: int = 0) -> World:
    """A high-contrast scene: random vertical bars of 10..40 degC, a few degrees wide."""
    rng = np.random.default_rng(seed)
    widths = rng.integers(8, 40, 200)
    values = rng.uniform(10, 40, 200)
    profile = np.repeat(values, widths)[:AZ_CELLS]
    profile = np.resize(profile, AZ_CELLS)
    # Smooth the edges a little so that sub-pixel interpolation is well posed.
    kernel = np.ones(4) / 4
    profile = np.convolve(np.r_[profile[-4:], profile, profile[:4]], kernel, "same")[4:-4]
    return World(panorama=np.tile(profile, (EL_CELLS, 1)).astype(np.float32), ambient_c=22.0)


def quiet_sensor(**kw: object) -> SensorParams:
    return SensorParams(noise_scale=0.0, fixed_pattern_c=0.0, ta_leak=0.0, **kw)  # type: ignore[arg-type]


def estimate_shift(
    a: np.ndarray, b: np.ndarray, where: np.ndarray | None = None, max_shift: float = 20.0
) -> float:
    """Sub-pixel shift s (columns) such that b(x) ~= a(x - s), by least squares over a grid.

    Only the pixels of ``b`` in ``where`` count (default: all).
    """
    cols = np.arange(a.shape[1], dtype=float)
    where = np.ones(b.shape, bool) if where is None else where

    def cost(s: float) -> float:
        x = cols - s
        ok = (x >= 0) & (x <= a.shape[1] - 1)
        use = where & ok[None, :]
        if use.sum() < 8 * a.shape[0]:
            return np.inf
        shifted = np.stack([np.interp(x, cols, row) for row in a])
        return float(np.mean((shifted[use] - b[use]) ** 2))

    grid = np.arange(-max_shift, max_shift + 1e-9, 0.02)
    costs = np.array([cost(s) for s in grid])
    return float(grid[int(np.argmin(costs))])


def fill_subpage(frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """An image of one subpage alone: its pixels, the others from horizontal neighbours."""
    out = frame.astype(float).copy()
    left = np.roll(frame, 1, axis=1)
    right = np.roll(frame, -1, axis=1)
    out[~mask] = ((left + right) / 2)[~mask]
    out[:, 0] = np.where(~mask[:, 0], frame[:, 1], out[:, 0])
    out[:, -1] = np.where(~mask[:, -1], frame[:, -2], out[:, -1])
    return out


def turning(speed: float, heading0: float = 100.0):  # type: ignore[no-untyped-def]
    return lambda t: heading0 + speed * np.asarray(t)


# --- the sensor -------------------------------------------------------------


@pytest.mark.parametrize(("lens", "refresh"), [("BAB", 16.0), ("BAA", 16.0), ("BAB", 4.0)])
def test_static_camera_noise_matches_the_datasheet(lens: str, refresh: float) -> None:
    world = build_world("lab", 1, 2)
    params = SensorParams(lens=lens, refresh_hz=refresh)
    cam = Camera(params, world, sensor_seed=3, noise_seed=4)
    t = np.arange(600) / params.fps
    pixels, _ = cam.frames(t, lambda t: np.full_like(t, 45.0))
    std = (pixels / 100).std(axis=0)
    expected = NOISE_RMS_C[lens][refresh]
    centre = std[8:16, 12:20]
    assert abs(np.median(centre) / expected - 1) < 0.15, (np.median(centre), expected)
    assert abs(np.median(std) / expected - 1) < 0.15
    corners = np.array([std[0, 0], std[0, -1], std[-1, 0], std[-1, -1]])
    assert corners.mean() > 1.2 * np.median(centre)  # corner pixels are noisier


@pytest.mark.parametrize("speed", [40.0, 120.0, -200.0])
def test_image_shift_between_frames_is_speed_over_fps_over_pitch(speed: float) -> None:
    params = quiet_sensor()
    cam = Camera(params, striped_world(), sensor_seed=0, noise_seed=0)
    t = np.arange(6) / params.fps
    pixels, _ = cam.frames(t, turning(speed))
    expected = speed / params.fps / (params.fov_deg[0] / 32)
    # Compare each subpage with itself in the next frame: the checkerboard is fixed
    # on the sensor, so whole frames do not simply shift (it pulls towards zero).
    shifts = []
    for k in range(5):
        for mask in (subpage_mask("chess"), ~subpage_mask("chess")):
            a = fill_subpage(pixels[k] / 100, mask)
            shifts.append(estimate_shift(a, pixels[k + 1] / 100, mask))
    # Positive speed (counter-clockwise) moves the scene to the right: positive shift.
    assert np.sign(np.median(shifts)) == np.sign(speed)
    assert abs(np.median(shifts) / expected - 1) < 0.05, (shifts, expected)


def test_chess_subpages_are_displaced_at_200_and_agree_at_low_speed() -> None:
    params = quiet_sensor()
    mask1 = subpage_mask("chess")
    for speed, expected in (
        (200.0, 200.0 / params.refresh_hz * 32 / params.fov_deg[0]),
        (20.0, None),
    ):
        cam = Camera(params, striped_world(1), sensor_seed=0, noise_seed=0)
        pixels, _ = cam.frames(np.arange(4) / params.fps, turning(speed))
        found = []
        for frame in pixels / 100:
            sub0, sub1 = fill_subpage(frame, ~mask1), fill_subpage(frame, mask1)
            found.append(estimate_shift(sub0, sub1))
        shift = float(np.median(found))
        if expected is not None:
            assert abs(expected - 7.27) < 0.01  # hardware.md: about 7 px
            assert abs(shift / expected - 1) < 0.10, (found, expected)
        else:
            assert abs(shift) < 1.0, found


def test_interleaved_readout_has_no_chess_offset_between_columns() -> None:
    mask = subpage_mask("interleaved")
    assert mask[1].all() and not mask[0].any()


def test_quantised_to_centi_degrees_and_clamped_to_the_sensor_range() -> None:
    pano = np.full((EL_CELLS, AZ_CELLS), 400.0, np.float32)
    pano[:, : AZ_CELLS // 2] = -60.0
    cam = Camera(quiet_sensor(), World(pano), sensor_seed=0, noise_seed=0)
    # Looking at 180 deg: the left half of the image sees 400 degC, the right half -60.
    pixels, _ = cam.frames(np.arange(2) / 8.0, lambda t: np.full_like(t, 180.0))
    assert pixels.dtype == np.int16
    assert pixels.min() == -4000 and pixels.max() == 30000


def test_frames_pass_through_the_boards_bytes() -> None:
    rng = np.random.default_rng(0)
    pixels = rng.integers(-4000, 30000, (3, 24, 32)).astype(np.int16)
    ta = np.array([2950, 3001, -12], np.int16)
    data = encode_frames(pixels, ta)
    assert len(data) == 3 * FRAME_BYTES and data[:4] == b"\x5a\x5a\x02\x06"
    # Row 0 arrives mirrored: its first pixel on the wire is the image's top-right one.
    assert int.from_bytes(data[4:6], "little", signed=True) == pixels[0, 0, -1]
    words = np.frombuffer(data[:FRAME_BYTES], "<u2")
    assert int(words[:771].astype(np.uint32).sum() & 0xFFFF) == int(words[771])
    back, ta_back = decode_frames(data)
    np.testing.assert_array_equal(back, pixels)
    np.testing.assert_array_equal(ta_back, ta)


def test_sensor_temperature_warms_up_then_wanders_slowly() -> None:
    world = build_world("dining", 1, 2)
    cam = Camera(SensorParams(), world, sensor_seed=0, noise_seed=0)
    _, ta = cam.frames(np.arange(8 * 600) / 8.0, lambda t: np.full_like(t, 0.0))
    ta_c = ta / 100
    assert ta_c[0] < ta_c[-1]  # warming up after power-on
    assert abs(ta_c[-1] - (world.ambient_c + 8.0)) < 1.5
    assert np.abs(np.diff(ta_c)).max() < 0.05  # slow: no jumps between frames


# --- the servo and the plan ------------------------------------------------


def test_every_pass_is_a_trapezoid_between_the_limits() -> None:
    plan = SweepPlan(SPEEDS, dwell_s=10.0)
    # Two passes (one each way) at each speed, as a 9 s pass at 20 deg/s fills a 10 s dwell.
    assert [p.speed_dps for p in plan.passes[:4]] == [20.0, -20.0, 40.0, -40.0]
    for p in plan.passes:
        assert {p.start_deg, p.end_deg} == {0.0, 180.0}
        t = np.linspace(p.t_cruise, p.t_decel, 5)[1:-1]
        v = (plan.angle(t + 1e-4) - plan.angle(t - 1e-4)) / 2e-4
        np.testing.assert_allclose(v, p.speed_dps, rtol=1e-6)


def test_plan_for_duration_fits_and_both_directions_come_before_the_end() -> None:
    plan = SweepPlan.for_duration(SPEEDS, 60.0)
    regular = plan.passes[: len(plan.passes) - plan.filler_passes]
    assert regular[-1].t_end <= 60.0 < plan.duration_s
    for v in SPEEDS:
        assert {p.speed_dps for p in regular if abs(p.speed_dps) == v} == {v, -v}


def test_servo_follows_the_plan_with_a_small_lag() -> None:
    plan = SweepPlan((100.0,), dwell_s=6.0)
    servo = ServoParams()
    trace = simulate_servo(plan, servo, plan.duration_s)
    p = plan.passes[1]
    t = np.linspace(p.t_cruise + servo.settle_s, p.t_decel, 20)
    mean_v = (trace.angle(t) - trace.angle(t - 0.125)) / 0.125
    np.testing.assert_allclose(mean_v[1:], p.speed_dps, rtol=0.01)
    lag = (plan.angle(t) - trace.angle(t)) / p.speed_dps
    assert np.all((lag > 0.03) & (lag < 0.09))  # ZOH + the servo's response, ~63 ms


# --- whole datasets ---------------------------------------------------------


def test_paper_preset_is_table_1() -> None:
    counts = {env: (len(v), sum(v)) for env, v in PRESETS["paper"].items()}
    assert counts == {
        "lab": (4, 12114),
        "dining": (4, 12130),
        "kitchen": (4, 12124),
        "garden": (6, 15193),
    }
    assert sum(n for _, n in counts.values()) == 51561


def test_tiny_is_small_enough_for_tests() -> None:
    tiny = PRESETS["tiny"]
    assert set(tiny) == {"lab", "dining", "kitchen", "garden"}
    assert len(tiny["garden"]) >= 3 and sum(map(sum, tiny.values())) <= 3000


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sim") / "tiny"
    simulate_dataset(SimulateConfig(data=root, preset="tiny", seed=5))
    return root


def test_tiny_validates_and_says_it_is_simulated(tiny: Path) -> None:
    assert validate_dataset(tiny).problems == []
    m = Manifest.read(tiny)
    assert m.simulated and all(a.source == "simulated" for a in m.acquisitions)
    assert m.simulator is not None
    assert m.simulator["seed"] == 5 and m.simulator["preset"] == "tiny"
    assert m.simulator["sensor"]["lens"] == "BAB"
    assert set(m.simulator["acquisitions"]) == {a.id for a in m.acquisitions}


def test_every_speed_appears_in_both_directions_in_every_acquisition(tiny: Path) -> None:
    frames = load_frames(tiny, pixels="none")
    for acq in frames.acquisition_ids:
        r = frames.rows(acq)
        seg = frames.segment_id[r] >= 0
        signed = set(np.round(frames.speed_dps[r][seg]).astype(int))
        for v in SPEEDS:
            assert int(v) in signed and -int(v) in signed, (acq, v)


def test_acquisitions_of_one_environment_differ(tiny: Path) -> None:
    frames = load_frames(tiny, environments=["garden"])
    assert frames.pixels is not None
    firsts = [frames.pixels[frames.rows(a)][:50].mean(axis=0) for a in frames.acquisition_ids]
    assert not np.allclose(firsts[0], firsts[1], atol=0.5)


def test_the_same_seed_gives_byte_identical_shards(tiny: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    simulate_dataset(SimulateConfig(data=again, preset="tiny", seed=5))

    def digests(root: Path) -> dict[str, str]:
        return {
            p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*.parquet"))
        }

    assert digests(again) == digests(tiny)
    other = tmp_path / "other"
    simulate_dataset(SimulateConfig(data=other, preset="tiny", seed=6, counts={"lab": [480]}))
    assert (
        digests(other)["acquisitions/lab-01/shard-0000.parquet"]
        != digests(tiny)["acquisitions/lab-01/shard-0000.parquet"]
    )


def test_simulate_refuses_to_overwrite(tiny: Path) -> None:
    from thermal_odometry_cli.errors import AcquisitionExistsError

    with pytest.raises(AcquisitionExistsError, match="already holds a dataset, not overwriting"):
        simulate_dataset(SimulateConfig(data=tiny, preset="tiny"))


@pytest.mark.slow
def test_paper_preset_reproduces_table_1_and_validates(tmp_path: Path) -> None:
    root = tmp_path / "paper"
    simulate_dataset(SimulateConfig(data=root, preset="paper"))
    m = Manifest.read(root)
    per_env = {}
    for a in m.acquisitions:
        n, f = per_env.get(a.environment, (0, 0))
        per_env[a.environment] = (n + 1, f + a.frames)
    assert per_env == {
        "lab": (4, 12114),
        "dining": (4, 12130),
        "kitchen": (4, 12124),
        "garden": (6, 15193),
    }
    assert validate_dataset(root).problems == []
