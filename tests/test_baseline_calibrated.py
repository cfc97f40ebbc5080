"""The baseline calibrated like the CNN: the lens remap, the gain fitted on training folds
only, and raw beside calibrated wherever the baseline is reported."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner, Result

from thermal_odometry_cli.dataset.files import update_manifest
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import Fold
from thermal_odometry_cli.dataset.split import fold as get_fold
from thermal_odometry_cli.evaluation import baseline as baseline_module
from thermal_odometry_cli.evaluation import calibration as calibration_module
from thermal_odometry_cli.evaluation.baseline import baseline_speeds, window_speeds
from thermal_odometry_cli.evaluation.calibration import (
    Calibration,
    CalibrationError,
    LeakedFoldError,
    ShiftCache,
    calibrate,
    fit_gain,
)
from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline
from thermal_odometry_cli.evaluation.remap import (
    BaselineLensError,
    DeclaredLens,
    apply_remap,
    equal_angle_remap,
    remap_from_coordinates,
)
from thermal_odometry_cli.evaluation.result import BaselineResult
from thermal_odometry_cli.lens import Lens, pixel_directions, project

FPS = 8.0
PX = 55.0 / 32 * FPS  # deg/s per pixel of shift per frame, BAB at 8 fps


def todo(*argv: str) -> Result:
    from thermal_odometry_cli.cli import cli

    return CliRunner().invoke(cli, list(argv))


# --- the remap ---------------------------------------------------------------


def smooth_scene(seed: int = 0) -> tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], float]:
    """A smooth thermal world as a function of direction (az, el in degrees), and its
    curvature bound sum_k A_k ((2 pi / la_k)^2 + (2 pi / le_k)^2) in degC per deg^2."""
    rng = np.random.default_rng(seed)
    k = 8
    la = rng.uniform(12, 40, k) * rng.choice([-1, 1], k)  # wavelengths, degrees
    le = rng.uniform(15, 60, k) * rng.choice([-1, 1], k)
    phase = rng.uniform(0, 2 * np.pi, k)
    amp = rng.uniform(0.5, 1.5, k)

    def scene(az: np.ndarray, el: np.ndarray) -> np.ndarray:
        waves = amp[:, None, None] * np.sin(
            2 * np.pi * (az / la[:, None, None] + el / le[:, None, None]) + phase[:, None, None]
        )
        return np.asarray(25 + waves.sum(axis=0))

    curvature = float((amp * ((2 * np.pi / la) ** 2 + (2 * np.pi / le) ** 2)).sum())
    return scene, curvature


@pytest.mark.parametrize("fov", [(55.0, 35.0), (110.0, 75.0)])
def test_the_remap_of_an_equal_angle_lens_is_the_identity_exactly(fov: tuple[float, float]) -> None:
    lens = Lens("equal-angle", *fov)
    remap = equal_angle_remap(lens)
    assert remap.identity
    images = np.random.default_rng(1).normal(25, 5, (7, 24, 32))
    assert apply_remap(remap, images) is images
    # the general path, through project(), gives weights of exactly 1 and 0 too
    x, y = project(lens, *pixel_directions(lens))
    general = remap_from_coordinates(x, y)
    assert general.identity
    assert np.array_equal(
        (images.reshape(7, 768)[..., general.index] * general.weight).sum(1), images
    )


def test_a_rectilinear_image_remapped_is_the_equal_angle_image_within_interpolation_error() -> None:
    scene, curvature = smooth_scene()
    rect, grid = Lens("rectilinear", 55.0, 35.0), Lens("equal-angle", 55.0, 35.0)
    seen = scene(*pixel_directions(rect))  # what the rectilinear camera records
    wanted = scene(*pixel_directions(grid))  # the same world on equal angles
    back = apply_remap(equal_angle_remap(rect), seen)
    # bilinear error <= (h^2 / 8) (|f_xx| + |f_yy|); a rectilinear 55 deg pixel spans at
    # most 1 / fx rad = 1.87 deg, so h = 1 px is at most 1.87 deg
    bound = 1.87**2 / 8 * curvature
    x, y = project(rect, *pixel_directions(grid))
    inside = (x >= 0) & (x <= 31) & (y >= 0) & (y <= 23)  # the rest reads the border
    assert inside.sum() > 0.9 * 768
    err = np.abs(back - wanted)[inside]
    assert err.max() < bound, (err.max(), bound)
    assert np.abs(seen - wanted).max() > 4 * err.max()  # without the remap: far off


@pytest.mark.parametrize("speed", [120.0, 200.0])
@pytest.mark.parametrize("chess", [False, True])
def test_the_remap_takes_the_rectilinear_bias_out_of_the_baseline(
    speed: float, chess: bool
) -> None:
    scene, _ = smooth_scene()
    rect = Lens("rectilinear", 55.0, 35.0)
    az, el = pixel_directions(rect)
    step = speed / FPS  # degrees the world moves right per frame
    frames = np.stack([scene(az - t * step, el) for t in range(3)])[None]
    raw = float(baseline_speeds(frames, 55.0, FPS, chess=chess)[0])
    remapped = float(
        baseline_speeds(frames, 55.0, FPS, chess=chess, remap=equal_angle_remap(rect))[0]
    )
    assert abs(remapped - speed) < 0.15 * PX, remapped  # 0.15 px
    assert abs(raw - speed) > 3 * abs(remapped - speed), (raw, remapped)


def test_the_remap_resamples_each_subpage_image_not_the_interleaved_frame(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from thermal_odometry_cli.mlx90640 import subpage_mask

    seen: list[np.ndarray] = []

    def record(remap: Any, images: np.ndarray) -> np.ndarray:
        seen.append(images.copy())
        return apply_remap(remap, images)

    monkeypatch.setattr(baseline_module, "apply_remap", record)
    frames = np.random.default_rng(2).normal(25, 3, (2, 24, 32))
    baseline_module.pair_shifts(
        frames[:1], frames[1:], chess=True, remap=equal_angle_remap(Lens("rectilinear"))
    )
    m = subpage_mask("chess")
    expected = [
        baseline_module._subpage_images(frames[i : i + 1], mask) for mask in (m, ~m) for i in (0, 1)
    ]
    assert len(seen) == 4
    for got in seen:
        assert any(np.array_equal(got, e) for e in expected)
    assert not any(np.array_equal(got, frames[i : i + 1]) for got in seen for i in (0, 1))


def test_a_declared_lens_that_folds_the_image_is_refused_naming_the_flags() -> None:
    with pytest.raises(BaselineLensError) as e:
        DeclaredLens("rectilinear", -5.0).lens((55.0, 35.0))
    assert str(e.value).startswith(
        "--lens rectilinear --lens-k1 -5 with the dataset's 55 x 35 deg field of view: "
    )
    with pytest.raises(BaselineLensError, match="--lens must be one of equal-angle, rectilinear"):
        DeclaredLens("fisheye")


# --- the gain ----------------------------------------------------------------


def test_the_gain_is_fitted_by_least_squares_and_outliers_get_no_weight() -> None:
    rng = np.random.default_rng(0)
    speeds = np.tile(np.r_[20:201:20, -np.r_[20:201:20]].astype(float), 20)
    group = np.repeat(np.arange(4), len(speeds) // 4)
    estimate = speeds / 1.04 + rng.normal(0, 1.0, len(speeds))  # a 4% scale error
    fit = fit_gain(estimate, speeds, group)
    assert fit.gain == pytest.approx(1.04, abs=0.003)
    assert not fit.offsets_used and fit.offset_positive == fit.offset_negative == 0.0
    # a tenth of the windows failed outright (a featureless wall: a random peak anywhere)
    failed = np.arange(len(speeds)) % 10 == 0
    broken = np.where(failed, rng.uniform(-200, 200, len(speeds)), estimate)
    robust = fit_gain(broken, speeds, group)
    assert robust.gain == pytest.approx(1.04, abs=0.005)
    assert robust.n_outliers >= failed.sum() * 0.9
    plain = float(broken @ speeds / (broken @ broken))  # what plain least squares gives
    assert abs(plain - 1.04) > 10 * abs(robust.gain - 1.04)


def test_offsets_by_direction_are_kept_only_where_they_help() -> None:
    rng = np.random.default_rng(3)
    speeds = np.tile(np.r_[20:201:20, -np.r_[20:201:20]].astype(float), 20)
    group = np.repeat(np.arange(4), len(speeds) // 4)
    noise = rng.normal(0, 0.5, len(speeds))
    # every estimate 1.5 deg/s too large in magnitude: backlash-like
    estimate = speeds + 1.5 * np.sign(speeds) + noise
    fit = fit_gain(estimate, speeds, group)
    assert fit.offsets_used
    assert fit.gain == pytest.approx(1.0, abs=0.005)
    assert fit.offset_positive == pytest.approx(-1.5, abs=0.2)
    assert fit.offset_negative == pytest.approx(1.5, abs=0.2)
    assert fit.cv_error_offsets is not None and fit.cv_error_gain is not None
    assert fit.cv_error_offsets < 0.99 * fit.cv_error_gain
    calibrated = fit.apply(estimate)
    assert np.sqrt(np.mean((calibrated - speeds) ** 2)) < 0.6
    # no bias by direction: the offsets are not kept
    plain = fit_gain(speeds + noise, speeds, group)
    assert not plain.offsets_used
    # a single training acquisition: nothing to test the offsets on
    alone = fit_gain(estimate, speeds, np.zeros(len(speeds)))
    assert not alone.offsets_used and alone.cv_error_gain is None


def test_a_gain_cannot_be_fitted_on_nothing() -> None:
    with pytest.raises(CalibrationError, match="no training windows"):
        fit_gain(np.zeros(0), np.zeros(0), np.zeros(0))
    with pytest.raises(CalibrationError, match="estimated no motion on any training window"):
        fit_gain(np.zeros(5), np.ones(5), np.arange(5))


# --- training folds only -----------------------------------------------------


@pytest.fixture(scope="module")
def shifts() -> ShiftCache:
    """Pair shifts shared by this module's calibrations of the tiny preset."""
    return ShiftCache()


@pytest.fixture(scope="module")
def fold1(tiny_with_folds: Path, shifts: ShiftCache) -> tuple[Fold, Calibration]:
    """Fold 1 of the tiny preset and the baseline's calibration on it at Nf = 3."""
    manifest = Manifest.read(tiny_with_folds)
    f = get_fold(manifest, 1)
    return f, calibrate(tiny_with_folds, manifest, f, 3, DeclaredLens(), cache=shifts)


def test_a_leaked_fold_is_refused_before_any_frame_is_read(
    tiny_with_folds: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    read: list[Any] = []
    monkeypatch.setattr(calibration_module, "load_frames", lambda *a, **kw: read.append(kw))
    manifest = Manifest.read(tiny_with_folds)
    leaked = Fold(1, ("garden-01",), ("lab-01", "garden-01", "garden-02"))
    with pytest.raises(LeakedFoldError) as e:
        calibrate(tiny_with_folds, manifest, leaked, 3, DeclaredLens())
    assert str(e.value) == (
        "fold 1 holds garden-01 out for testing and lists it among its training acquisitions: "
        "the baseline's gain would be fitted on the frames it is tested on; run `todo split` "
        "to write the folds again"
    )
    assert "\n" not in str(e.value) and read == []


def test_todo_baseline_refuses_a_leaked_fold_in_one_line(tiny_copy: Path) -> None:
    def leak(m: Manifest) -> Manifest:
        assert m.folds is not None
        folds = [dict(f) for f in m.folds["folds"]]
        folds[0]["train"] = [*folds[0]["train"], "garden-01"]  # fold 1 holds out garden-01
        return replace(m, folds={**m.folds, "folds": folds})

    update_manifest(tiny_copy, leak)
    r = todo("baseline", "--fold", "1", "--data", str(tiny_copy))
    assert r.exit_code == 1
    assert r.output == (
        f"Error: the dataset in {tiny_copy} has unusable folds: fold 1 holds garden-01 out for "
        f"testing and trains on it too; run `todo split --data {tiny_copy}` to write them again\n"
    )


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_no_held_out_frame_reaches_the_fit(
    tiny_with_folds: Path,
    fold1: tuple[Fold, Calibration],
    shifts: ShiftCache,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from thermal_odometry_cli.dataset.reader import load_frames as real

    f, clean = fold1
    read: list[str] = []

    def poisoned(*args: Any, **kw: Any) -> Any:
        frames = real(*args, **kw)
        read.extend(frames.acquisition_ids)
        for held in set(f.test) & set(frames.acquisition_ids):
            assert frames.pixels is not None
            rows = frames.rows(held)  # whatever reads the held-out frames gets noise
            noise = np.random.default_rng(0).normal(0, 50, frames.pixels[rows].shape)
            frames.pixels[rows] = noise.astype(np.float32)
        return frames

    manifest = Manifest.read(tiny_with_folds)
    f2 = get_fold(manifest, 2)  # trains on garden-01, which fold 1 holds out
    clean2 = calibrate(tiny_with_folds, manifest, f2, 3, DeclaredLens(), cache=shifts)
    monkeypatch.setattr(calibration_module, "load_frames", poisoned)
    again = calibrate(tiny_with_folds, manifest, f, 3, DeclaredLens())
    assert sorted(read) == sorted(f.train) and not set(read) & set(f.test)
    assert again == clean  # gain, offsets, windows: to the bit
    # the poison bites where the frames are trained on: fold 2's fit changes
    assert calibrate(tiny_with_folds, manifest, f2, 3, DeclaredLens()).fit != clean2.fit
    assert clean.train_acquisitions == f.train
    assert 0.9 < clean.fit.gain < 1.1  # a few percent of scale to correct


def test_the_fit_uses_the_windows_the_cnn_trains_on(
    tiny_with_folds: Path, fold1: tuple[Fold, Calibration]
) -> None:
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.windows import make_windows

    f, c = fold1
    frames = load_frames(tiny_with_folds, acquisitions=list(f.train), pixels="none")
    frames.pixels = np.zeros((len(frames), 24, 32), np.float32)  # the windows' rows only
    assert c.n_windows == len(make_windows(frames, 3, 1).y)


def test_a_shared_cache_gives_the_same_calibration(
    tiny_with_folds: Path, fold1: tuple[Fold, Calibration], shifts: ShiftCache
) -> None:
    manifest = Manifest.read(tiny_with_folds)
    f2 = get_fold(manifest, 2)
    cached = calibrate(tiny_with_folds, manifest, f2, 3, DeclaredLens(), cache=shifts)
    fresh = calibrate(tiny_with_folds, manifest, f2, 3, DeclaredLens())
    assert cached == fresh


def test_pairs_estimated_in_chunks_give_the_same_numbers(
    tiny_with_folds: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from thermal_odometry_cli.dataset.reader import load_frames

    frames = load_frames(tiny_with_folds, acquisitions=["garden-01"], pixels="celsius")
    assert frames.pixels is not None
    start = np.arange(0, 200)
    whole = window_speeds(frames.pixels, start, 3, 55.0, FPS)
    monkeypatch.setattr(baseline_module, "CHUNK_PAIRS", 37)
    assert np.array_equal(window_speeds(frames.pixels, start, 3, 55.0, FPS), whole)


# --- raw and calibrated, everywhere ------------------------------------------


@pytest.fixture(scope="module")
def tiny_ideal(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The `tiny` preset (seed 2) with ``--physics ideal``, which renders the datasets of
    before issue 15 byte for byte, with its garden folds."""
    from thermal_odometry_cli.dataset.split import write_folds
    from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset

    root = tmp_path_factory.mktemp("tiny-ideal") / "tiny"
    simulate_dataset(SimulateConfig(data=root, preset="tiny", seed=2, physics="ideal"))
    write_folds(root)
    return root


@pytest.fixture(scope="module")
def fold1_json(tiny_ideal: Path) -> dict[str, Any]:
    r = todo("baseline", "--fold", "1", "--data", str(tiny_ideal), "--json", "-q")
    assert r.exit_code == 0, r.output
    out: dict[str, Any] = json.loads(r.stdout)
    return out


def test_the_raw_baseline_is_unchanged_to_the_bit(
    tiny_ideal: Path, fold1_json: dict[str, Any]
) -> None:
    # the numbers todo baseline --json printed before the calibration existed (604367d)
    assert fold1_json["rmse"] == 1.7962004724808234
    assert fold1_json["mae"] == 1.5294781338599879
    assert fold1_json["heading_rmse_deg"] == {"1s": 2.91446734342934, "10s": 8.370281363147079}
    raw = evaluate_baseline(tiny_ideal, 1, calibrate=False).to_dict()
    assert raw["calibration"] is None and raw["calibrated"] is None
    assert {k: v for k, v in fold1_json.items() if k not in ("calibration", "calibrated")} == {
        k: v for k, v in raw.items() if k not in ("calibration", "calibrated")
    }


def test_todo_baseline_json_reports_raw_and_calibrated(
    tiny_ideal: Path, fold1_json: dict[str, Any]
) -> None:
    assert list(fold1_json)[-2:] == ["calibration", "calibrated"]
    cal = fold1_json["calibration"]
    f = get_fold(Manifest.read(tiny_ideal), 1)
    assert cal["train_acquisitions"] == list(f.train)
    assert cal["n_windows"] == 1620 and cal["gain"] == pytest.approx(1.0024, abs=1e-4)
    assert cal["lens"] == {
        "projection": "equal-angle",
        "hfov_deg": 55.0,
        "vfov_deg": 35.0,
        "k1": 0.0,
        "k2": 0.0,
    }
    assert cal["offsets_used"] is True  # they help here: the raw estimates run ~0.8 deg/s long
    assert cal["offset_positive"] == pytest.approx(-0.89, abs=0.01)
    assert cal["offset_negative"] == pytest.approx(0.60, abs=0.01)
    assert {"n_outliers", "cv_median_abs_error", "train_rmse_before", "train_rmse_after"} <= set(
        cal
    )
    calibrated = fold1_json["calibrated"]
    assert calibrated["model"] == "phase-correlation-calibrated"
    assert calibrated["n_windows"] == fold1_json["n_windows"]
    assert calibrated["rmse"] == pytest.approx(1.647, abs=1e-3)  # raw: 1.796
    assert calibrated["mse"] == pytest.approx(calibrated["rmse"] ** 2)
    assert set(calibrated["heading_rmse_deg"]) == set(fold1_json["heading_rmse_deg"])


@pytest.fixture(scope="module")
def ideal1(tiny_ideal: Path) -> BaselineResult:
    """The baseline, raw and calibrated, on fold 1 of the ideal `tiny` preset."""
    return evaluate_baseline(tiny_ideal, 1)


def test_todo_baseline_prints_the_calibration_after_the_raw_numbers(
    ideal1: BaselineResult,
) -> None:
    from thermal_odometry_cli.evaluation.report import format_baseline

    lines = format_baseline(ideal1).splitlines()  # what todo baseline prints
    assert lines[0] == "fold 1 (garden-01), phase-correlation, Nf=3 Nr=1, 0 parameters, 324 windows"
    assert lines[1].startswith("  RMSE 1.80 deg/s   MAE 1.53 deg/s")
    assert lines[16] == (
        "calibrated on fold 1's training acquisitions only: lens equal-angle (55 x 35 deg, "
        "k1 0, k2 0), gain 1.0024, offsets -0.89 deg/s where the estimate is >= 0 and +0.60 "
        "deg/s where it is < 0; fitted on 1620 windows of 5 training acquisitions, 219 of them "
        "outliers given no weight (RMSE there 17.63 -> 17.55 deg/s)"
    )
    assert lines[17].startswith("  RMSE 1.65 deg/s   MAE 1.39 deg/s")
    # the raw report (the bound's line with it: simulated), the calibration, the calibrated
    assert len(lines) == 16 + 1 + 15


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_declaring_the_recorded_lens_calibrates_the_realistic_baseline(
    tiny_with_folds: Path,
) -> None:
    manifest = json.loads((tiny_with_folds / "manifest.json").read_text())
    drawn = manifest["simulator"]["draws"]["sensor"]  # the lens the simulator drew
    args = ["baseline", "--fold", "1", "--data", str(tiny_with_folds), "--json", "-q"]
    plain = json.loads(todo(*args).stdout)
    lens = ["--lens", drawn["projection"], "--lens-k1", str(drawn["k1"]),
            "--lens-k2", str(drawn["k2"])]  # fmt: skip
    r = todo(*args, *lens)
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert {k: out[k] for k in ("rmse", "mae", "per_speed")} == {
        k: plain[k] for k in ("rmse", "mae", "per_speed")
    }  # the raw baseline never remaps
    got = out["calibration"]["lens"]
    assert (got["projection"], got["k1"], got["k2"]) == (
        drawn["projection"],
        drawn["k1"],
        drawn["k2"],
    )
    # seed 2 draws a rectilinear lens, k1 -0.122: the gain alone cannot undo it (a turn moves
    # the edges 12% further than the middle), the remap can (measured: raw 2.40 deg/s, gain
    # alone 2.41, with the lens 2.15)
    assert out["calibrated"]["rmse"] < 0.95 * plain["rmse"]
    assert out["calibrated"]["rmse"] < 0.95 * plain["calibrated"]["rmse"]


def test_todo_baseline_refuses_a_lens_that_folds_the_image(tiny_with_folds: Path) -> None:
    bad = todo("baseline", "--fold", "1", "--data", str(tiny_with_folds), "--lens",
               "rectilinear", "--lens-k1", "-5")  # fmt: skip
    assert bad.exit_code == 2
    assert bad.output.startswith("Error: --lens rectilinear --lens-k1 -5 with the dataset's")
    assert len(bad.output.splitlines()) == 1


def test_eval_shows_the_calibrated_baseline_beside_the_raw_one(ideal1: BaselineResult) -> None:
    from thermal_odometry_cli.evaluation.folds import FoldsSummary, format_folds, summarize_folds
    from thermal_odometry_cli.evaluation.report import format_with_baseline
    from thermal_odometry_cli.evaluation.result import WithBaseline

    base = ideal1
    cnn = replace(base, model="cnn", params=381393)  # stands in for a trained CNN
    both = WithBaseline(cnn, base)  # type: ignore[arg-type]
    assert base.calibrated is not None and base.calibration is not None
    text = format_with_baseline(both).splitlines()
    assert text[-2].startswith(
        f"  beside it, the phase-correlation baseline on the same windows: RMSE {base.rmse:.2f}"
    )
    assert text[-1].startswith(
        f"  beside it, the baseline calibrated (equal-angle lens, gain "
        f"{base.calibration.fit.gain:.4f}"
    )
    assert f"fitted on {base.calibration.n_windows} training windows" in text[-1]
    shown = both.to_dict()["baseline"]
    assert shown["rmse"] == base.rmse and shown["calibrated"]["rmse"] == base.calibrated.rmse
    assert shown["calibration"]["gain"] == base.calibration.fit.gain
    summary = summarize_folds([both])
    assert isinstance(summary, FoldsSummary)
    assert summary.median["baseline_calibrated_rmse"] == base.calibrated.rmse
    table = format_folds(summary).splitlines()
    assert "base RMSE cal RMSE   gain" in table[0]
    assert (
        f"{base.rmse:9.2f} {base.calibrated.rmse:8.2f} {base.calibration.fit.gain:6.3f}" in table[1]
    )


def test_the_sweep_reports_the_calibrated_baseline_beside_the_raw_one(tmp_path: Path) -> None:
    from thermal_odometry_cli.sweep import SweepRow, write_results

    row = SweepRow(
        nf=3, nr=1, fold=1, params=381393, n_windows=324, mse=400.0, rmse=20.0,
        mse_normalized=0.01, baseline_mse=3.24, baseline_rmse=1.8,
        baseline_mse_normalized=0.000081, baseline_calibrated_mse=2.72,
        baseline_calibrated_rmse=1.65, baseline_calibrated_mse_normalized=0.000068,
        baseline_gain=1.0024, baseline_offset_positive=-0.89, baseline_offset_negative=0.6,
        baseline_calibration_windows=1620,
    )  # fmt: skip
    written = write_results([row, replace(row, fold=2, nr=2)], tmp_path)
    with open(written[0]) as f:
        header = next(csv.reader(f))
    assert header == [
        "nf", "nr", "fold", "params", "n_windows", "mse", "rmse", "mse_normalized",
        "baseline_mse", "baseline_rmse", "baseline_mse_normalized",
        "baseline_calibrated_mse", "baseline_calibrated_rmse",
        "baseline_calibrated_mse_normalized", "baseline_gain", "baseline_offset_positive",
        "baseline_offset_negative", "baseline_calibration_windows", "model", "macs",
        # `todo sweep --edge`'s columns, empty without it (docs/sweep.md)
        "rmse_int8", "latency_ms_torch", "latency_ms_onnx_fp32", "latency_ms_onnx_int8",
        "latency_ms_baseline",
    ]  # fmt: skip
    md = written[1].read_text().splitlines()
    assert md[0].endswith("| baseline RMSE median | calibrated baseline RMSE median |")
    assert md[2].endswith("| 1.80 | 1.65 |")
    assert md[-1].endswith("| 1.80 | 1.65 | 1.0024 |")


def test_the_shared_shift_cache_estimates_a_changed_acquisition_again(tiny_copy: Path) -> None:
    import os

    from thermal_odometry_cli.evaluation.calibration import acquisition_shifts
    from thermal_odometry_cli.lens import Lens

    cache = ShiftCache(limit=1)
    acq = Manifest.read(tiny_copy).acquisitions[0].id
    first = acquisition_shifts(tiny_copy, acq, Lens(), True, cache)
    assert acquisition_shifts(tiny_copy, acq, Lens(), True, cache) is first  # a hit
    shard = next((tiny_copy / "acquisitions" / acq).glob("*.parquet"))
    st = shard.stat()
    os.utime(shard, ns=(st.st_atime_ns, st.st_mtime_ns + 1))  # touched: estimated again
    again = acquisition_shifts(tiny_copy, acq, Lens(), True, cache)
    assert again is not first
    np.testing.assert_array_equal(again.shifts, first.shifts)
    other = Manifest.read(tiny_copy).acquisitions[1].id
    acquisition_shifts(tiny_copy, other, Lens(), True, cache)  # the limit evicts the oldest
    assert cache.get(tiny_copy, acq, Lens(), True) is None
    assert ShiftCache.shared() is ShiftCache.shared()
