"""``todo train --augment``: each transform is one the camera could have produced.

The physical checks render with the simulator: the augmented window must equal
what the camera records of the transformed world, to the sensor's 0.01 degC.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from thermal_odometry_cli.model.checkpoint import RUN_FILE
from thermal_odometry_cli.sim.scene import World, build_world
from thermal_odometry_cli.sim.sensor import Camera, SensorParams, subpage_mask
from thermal_odometry_cli.training.augment import Augmenter, mirror_dims
from thermal_odometry_cli.training.fit import TrainConfig, train

FPS = 8.0


def render(
    world: World, speed: float, heading0: float = 30.0, n: int = 3, pattern: str = "chess"
) -> np.ndarray:
    """``n`` noiseless frames (degC) of ``world`` while the camera turns at ``speed``.

    Noise, fixed pattern and the Ta leak are off: they are no part of the scene
    (the simulator's noise gain and its offsets' statistics are symmetric).
    """
    params = SensorParams(
        noise_scale=0.0, fixed_pattern_c=0.0, ta_leak=0.0, reading_pattern=pattern
    )
    cam = Camera(params, world, sensor_seed=0, noise_seed=0)
    pixels, _ = cam.frames(np.arange(n) / FPS, lambda t: heading0 + speed * np.asarray(t))
    return pixels / 100.0


def mirrored_world(world: World, dims: tuple[int, ...]) -> World:
    """The world mirrored as the image is over ``dims``: (-2, -1) puts what was at
    (az, el) at (-az, -el), (-1,) at (-az, el).

    The camera reads the panorama's cells as intervals (azimuth k to k + 1 cell
    widths), so reversing the cells mirrors the azimuth exactly.
    """
    return World(panorama=np.ascontiguousarray(np.flip(world.panorama, dims)))


GARDEN = World(panorama=build_world("garden", 1, 2).panorama)  # without its movers


@pytest.mark.parametrize(
    ("pattern", "speed"), [("chess", 60.0), ("chess", -200.0), ("interleaved", 160.0)]
)
def test_the_mirrored_window_is_the_opposite_turn_of_the_mirrored_world(
    pattern: str, speed: float
) -> None:
    dims = mirror_dims(pattern)
    assert dims == ((-2, -1) if pattern == "chess" else (-1,))
    recorded = render(GARDEN, speed, pattern=pattern)
    opposite = render(mirrored_world(GARDEN, dims), -speed, heading0=-30.0, pattern=pattern)
    assert np.abs(np.flip(recorded, dims) - opposite).max() <= 0.0101
    # and not trivially: the mirrored window is far from the window itself
    assert np.abs(np.flip(recorded, dims) - recorded).max() > 1.0
    # while the other mirror swaps the subpages' timing: no camera records that
    wrong = (-1,) if pattern == "chess" else (-2, -1)
    not_seen = render(mirrored_world(GARDEN, wrong), -speed, heading0=-30.0, pattern=pattern)
    assert np.abs(np.flip(recorded, wrong) - not_seen).max() > 0.5


def test_the_mirror_keeps_the_subpages_where_they_are() -> None:
    chess, rows = subpage_mask("chess"), subpage_mask("interleaved")
    assert (chess[::-1, ::-1] == chess).all() and (rows[:, ::-1] == rows).all()
    assert not (chess[::-1] == chess).all() and not (chess[:, ::-1] == chess).all()
    assert not (rows[::-1, ::-1] == rows).all()


def test_mixing_two_windows_of_one_speed_is_the_window_of_the_mixed_scene() -> None:
    a, b = (
        World(panorama=w.panorama)
        for w in (build_world("garden", 1, 2), build_world("kitchen", 3, 4))
    )
    ca, cb = np.cos(2.0), np.sin(2.0)  # one weight negative: an inverted scene too
    mixed = World(panorama=ca * a.panorama + cb * b.panorama)
    speed = 140.0
    expected = render(mixed, speed)
    got = ca * render(a, speed) + cb * render(b, speed)
    assert np.abs(got - expected).max() <= 0.011  # two roundings to 0.01 degC
    # while mixing windows of two speeds is not
    assert np.abs(ca * render(a, speed) + cb * render(b, 120.0) - expected).max() > 1.0


def _batch(aug: Augmenter, x: torch.Tensor, y: torch.Tensor, seed: int = 0):  # type: ignore[no-untyped-def]
    gen = torch.Generator().manual_seed(seed)
    plan = aug.plan(len(y), gen)
    idx = torch.arange(len(y))
    return plan, *aug.apply(x, y, idx, plan)


def test_the_augmenter_turns_and_mixes_rendered_windows_into_the_rendered_transformed_world() -> (
    None
):
    kitchen = World(panorama=build_world("kitchen", 3, 4).panorama)
    speed = 100.0
    raw = np.stack([render(GARDEN, speed), render(kitchen, speed)])  # (2, 3, 24, 32) degC
    x = torch.from_numpy(raw - raw.mean(axis=(1, 2, 3), keepdims=True)).float()  # normalised
    aug = Augmenter(torch.tensor([speed, speed]))
    a, b = np.cos(2.5), np.sin(2.5)
    # window 0 mixed with window 1 (aug.order lists the group: find window 1's place), turned
    plan = {
        "partner": torch.tensor([int((aug.order == 1).nonzero()), 0]),
        "a": torch.tensor([a, 1.0]).float(),
        "b": torch.tensor([b, 0.0]).float(),
        "turn": torch.tensor([True, False]),
    }
    xb, yb = aug.apply(x, torch.tensor([speed, speed]), torch.arange(2), plan)
    world = World(panorama=a * GARDEN.panorama + b * kitchen.panorama)
    expected = render(mirrored_world(world, (-2, -1)), -speed, heading0=-30.0)
    expected -= expected.mean()
    assert np.abs(xb[0].numpy() - expected).max() < 0.02  # roundings to 0.01 degC
    assert yb.tolist() == [-speed, speed]
    assert torch.equal(xb[1], x[1])


def test_a_window_alone_at_its_speed_is_never_mixed() -> None:
    y = torch.tensor([20.0] * 10 + [200.0])
    aug = Augmenter(y)
    for seed in range(20):
        plan = aug.plan(len(y), torch.Generator().manual_seed(seed))
        assert plan["b"][-1] == 0 and abs(plan["a"][-1]) == 1


def test_windows_are_mixed_only_with_windows_of_the_same_speed() -> None:
    y = torch.tensor([20.0, -20.0, 40.0, 20.0, 40.0, 200.0, -20.0, 20.0] * 50)
    aug = Augmenter(y)
    plan, _, _ = _batch(aug, torch.zeros(len(y), 1, 2, 2), y)
    partner = aug.order[plan["partner"]]
    assert torch.equal(y[partner], y)
    assert (partner != torch.arange(len(y))).float().mean() > 0.5  # real partners, mostly
    mixed = plan["b"] != 0
    assert 0.4 < mixed.float().mean() < 0.6 and 0.4 < plan["turn"].float().mean() < 0.6
    # weights on the unit circle keep the noise level; unmixed windows are kept or inverted
    assert torch.allclose(plan["a"] ** 2 + plan["b"] ** 2, torch.ones(len(y)))
    assert set(plan["a"][~mixed].tolist()) <= {1.0, -1.0}


def test_apply_mixes_turns_and_negates_the_label_of_turned_windows() -> None:
    gen = torch.Generator().manual_seed(1)
    y = torch.tensor([60.0, 60.0, -100.0, -100.0] * 8)
    x = torch.randn(len(y), 3, 6, 8, generator=gen)
    x -= x.mean(dim=(1, 2, 3), keepdim=True)
    aug = Augmenter(y)
    plan, xb, yb = _batch(aug, x, y, seed=2)
    other = aug.order[plan["partner"]]
    want = plan["a"].view(-1, 1, 1, 1) * x + plan["b"].view(-1, 1, 1, 1) * x[other]
    turn = plan["turn"]
    assert torch.allclose(xb[~turn], want[~turn])
    assert torch.allclose(xb[turn], want[turn].flip((-2, -1)))
    assert torch.equal(yb, torch.where(turn, -y, y))
    assert xb.mean(dim=(1, 2, 3)).abs().max() < 1e-5  # still zero-mean windows


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_augmented_training_is_its_own_recipe_and_deterministic(
    tiny_with_folds: Path, tmp_path: Path
) -> None:
    plain = TrainConfig(data=tiny_with_folds, runs=tmp_path / "plain", epochs=2, threads=1)
    assert "augment" not in plain.recipe()  # runs made before --augment stay the same run
    cfg = TrainConfig(data=tiny_with_folds, runs=tmp_path / "a", epochs=2, threads=1, augment=True)
    r1 = train(cfg)
    r2 = train(TrainConfig(**{**cfg.__dict__, "runs": tmp_path / "b"}))
    assert r1.losses == r2.losses
    assert json.loads((r1.run_dir / RUN_FILE).read_text())["recipe"]["augment"] is True
    assert r1.losses != train(plain).losses
