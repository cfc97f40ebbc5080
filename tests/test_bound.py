"""The Cramér-Rao bound on a window's speed (evaluation/bound.py), against the closed form."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from thermal_odometry_cli.evaluation.bound import window_fisher
from thermal_odometry_cli.sim.scene import AZ_CELLS, AZ_STEP_DEG, EL_CELLS, World
from thermal_odometry_cli.sim.sensor import Camera, SensorParams

F0 = 1 / 12.0  # cycles per degree: 30 cycles around the panorama


def _shift_world(amplitude: float) -> World:
    """A pure-shift world: a sinusoid in azimuth, the same at every elevation, nothing moving."""
    az = (np.arange(AZ_CELLS) + 0.5) * AZ_STEP_DEG
    row = 20.0 + amplitude * np.sin(2 * np.pi * F0 * az)
    return World(panorama=np.tile(row, (EL_CELLS, 1)).astype(np.float32))


def _closed_form(cam: Camera, amplitude: float, v: float, t0: np.ndarray, tc: float) -> float:
    """J by hand. A pixel at azimuth offset ``c``, exposed over one subpage while the heading
    turns at ``v`` through ``theta_c`` at ``tc``, sees the sinusoid averaged over its box
    footprint (one pitch ``px``: a factor sinc(f0 px)) and over the turn during the subpage
    (``v ts``: sinc(f0 v ts)), centred at the subpage's middle ``tau`` after ``tc``:

        mu = A sinc(f0 px) sinc(f0 v ts) sin(2 pi f0 (theta_c + v tau + c)),

    so d mu / d v = A sinc(f0 px) [f0 ts sinc'(f0 v ts) sin(phi) + 2 pi f0 tau
    sinc(f0 v ts) cos(phi)], with sinc'(x) = (cos(pi x) - sinc(x)) / x, and
    J = sum (d mu / d v)^2 / sigma^2 over the window's pixels.
    """
    ts, px = cam.subpage_s, cam.params.pitch_deg[0]
    tau = t0[:, None, None] + (cam.mask1[None] + 0.5) * ts - tc
    phi = 2 * np.pi * F0 * (30.0 + v * tau + cam.col_az[None, None, :])
    x = F0 * v * ts
    dsinc = (np.cos(np.pi * x) - np.sinc(x)) / x
    d = (
        amplitude
        * np.sinc(F0 * px)
        * (F0 * ts * dsinc * np.sin(phi) + 2 * np.pi * F0 * tau * np.sinc(x) * np.cos(phi))
    )
    sigma2 = (cam.params.noise_rms_c * cam.gain) ** 2 + 0.01**2 / 12
    return float((d**2 / sigma2[None]).sum())


def _fisher(cam: Camera, v: float, t0: np.ndarray, tc: float) -> float:
    def heading(t: np.ndarray) -> np.ndarray:
        return 30.0 + v * (t - tc)

    return float(
        window_fisher(cam.mean_frames, heading, t0[None], np.array([tc]), cam.pixel_noise_var())[0]
    )


@pytest.mark.parametrize("v", [20.0, 100.0, -180.0])
def test_the_bound_of_a_pure_shift_equals_the_closed_form(v: float) -> None:
    cam = Camera(SensorParams(), _shift_world(2.0), sensor_seed=0, noise_seed=0)
    t0 = np.array([0.0, 0.125, 0.25])  # a window of 3 frames at 8 fps, its middle at 0.1875
    j = _fisher(cam, v, t0, 0.1875)
    assert j == pytest.approx(_closed_form(cam, 2.0, v, t0, 0.1875), rel=5e-3)


def test_the_bound_grows_with_the_noise_and_as_the_contrast_falls() -> None:
    t0 = np.array([0.0, 0.125, 0.25])

    def bound(amplitude: float, noise_scale: float) -> float:
        cam = Camera(SensorParams(noise_scale=noise_scale), _shift_world(amplitude), 0, 0)
        return 1 / np.sqrt(_fisher(cam, 100.0, t0, 0.1875))

    base = bound(2.0, 1.0)
    assert bound(2.0, 2.0) == pytest.approx(2 * base, rel=0.01)  # noise dominates rounding
    assert bound(1.0, 1.0) == pytest.approx(2 * base, rel=1e-3)  # half the contrast
    assert bound(2.0, 4.0) > bound(2.0, 2.0) > base > bound(4.0, 1.0)


def test_the_simulator_rebuilds_an_acquisition_frame_for_frame(tiny_with_folds: Path) -> None:
    """The bound renders the windows again: the rebuilt acquisition must be the recorded one."""
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.sim.presets import AcquisitionSim, SimulateConfig

    m = Manifest.read(tiny_with_folds)
    config = SimulateConfig.from_record(dict(m.simulator or {}), tiny_with_folds)
    assert config.to_dict() == {k: v for k, v in (m.simulator or {}).items() if k != "acquisitions"}
    sim = AcquisitionSim(config, "garden", 2, config.counts["garden"][1])  # type: ignore[index]
    first = next(sim.chunks())
    frames = load_frames(tiny_with_folds, acquisitions=["garden-02"], pixels="raw")
    assert frames.pixels is not None
    np.testing.assert_array_equal(frames.pixels[: len(first.pixels)], first.pixels)


def test_eval_and_baseline_report_the_bound_on_simulated_data(tiny_with_folds: Path) -> None:
    from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline

    r = evaluate_baseline(tiny_with_folds, 1, 3, 1)
    d = r.to_dict()
    assert 0 < d["bound_rms"] < d["rmse"]  # the bound is below what the estimator reaches
    assert d["efficiency"] == pytest.approx(d["rmse"] / d["bound_rms"])
    assert all(p["bound"] > 0 and p["efficiency"] > 1 for p in d["per_speed"])
    assert d["calibrated"]["efficiency"] == pytest.approx(d["calibrated"]["rmse"] / d["bound_rms"])
    json.dumps(d)  # plain JSON


def test_a_recording_has_no_bound_not_a_zero_one(make_dataset: object) -> None:
    from thermal_odometry_cli.dataset.split import write_folds
    from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline

    root = make_dataset({"lab": [80], "garden": [80, 80]})  # type: ignore[operator]
    write_folds(root)
    d = evaluate_baseline(root, 1, 3, 1, calibrate=False).to_dict()
    assert "bound_rms" not in d and "efficiency" not in d
    assert all("bound" not in p for p in d["per_speed"])
