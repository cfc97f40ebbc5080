"""`todo simulate --resume`: an interrupted simulation finished gives, file for file, the
dataset an uninterrupted run gives; other settings are refused; bad numbers never start."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.dataset.files import unlock_acquisition as release_lock
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.dataset.writer import AcquisitionWriter
from thermal_odometry_cli.sim import presets
from thermal_odometry_cli.sim.presets import (
    SimulateConfig,
    SimulationError,
    SimulationInterrupted,
    simulate_dataset,
)
from thermal_odometry_cli.sim.sensor import SensorParams
from thermal_odometry_cli.sim.servo import ServoParams

REPO = Path(__file__).resolve().parents[1]
SEED = 7


def _simulate(data: Path, *extra: str) -> Any:
    args = ["simulate", "--preset", "tiny", "--seed", str(SEED), "--data", str(data), *extra]
    return CliRunner().invoke(cli, args)


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny preset, simulated without interruption."""
    root = tmp_path_factory.mktemp("whole") / "tiny"
    assert _simulate(root, "--quiet").exit_code == 0
    return root


def _files(root: Path) -> dict[str, str]:
    """Every file's sha256 but the manifest's (and its lock's)."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name not in ("manifest.json", ".manifest.lock")
    }


def _manifest(root: Path) -> dict[str, Any]:
    """The manifest, less when the dataset was created."""
    d = dict(json.loads((root / "manifest.json").read_text()))
    d.pop("created_utc")
    return d


def assert_same_dataset(got: Path, want: Path) -> None:
    assert _files(got) == _files(want)
    assert _manifest(got) == _manifest(want)
    a, b = load_frames(got, pixels="raw"), load_frames(want, pixels="raw")
    assert a.pixels is not None and b.pixels is not None
    np.testing.assert_array_equal(a.pixels, b.pixels)
    np.testing.assert_array_equal(a.timestamp_ns, b.timestamp_ns)
    np.testing.assert_array_equal(a.speed_dps, b.speed_dps)
    assert validate_dataset(got).problems == []


def _third_acquisition(calls: list[int]) -> bool:
    calls.append(1)
    return len(calls) == 3


def _stop_starting_the_third(monkeypatch: pytest.MonkeyPatch) -> None:
    real = presets.AcquisitionSim.__init__
    calls: list[int] = []

    def init(self: Any, *a: Any, **kw: Any) -> None:
        if _third_acquisition(calls):
            raise KeyboardInterrupt
        real(self, *a, **kw)

    monkeypatch.setattr(presets.AcquisitionSim, "__init__", init)


def _stop_rendering_the_third(monkeypatch: pytest.MonkeyPatch) -> None:
    real = presets.AcquisitionSim.chunks
    calls: list[int] = []

    def chunks(self: Any) -> Any:
        if _third_acquisition(calls):
            raise KeyboardInterrupt  # its writer is open, no frame appended
        yield from real(self)

    monkeypatch.setattr(presets.AcquisitionSim, "chunks", chunks)


def _stop_after_the_frames_of_the_third(monkeypatch: pytest.MonkeyPatch) -> None:
    real = AcquisitionWriter.append
    calls: list[int] = []

    def append(self: AcquisitionWriter, batch: Any) -> None:
        real(self, batch)
        if _third_acquisition(calls):
            raise KeyboardInterrupt  # all its frames appended: closed whole, not recorded

    monkeypatch.setattr(AcquisitionWriter, "append", append)


def _die_closing_the_third(monkeypatch: pytest.MonkeyPatch) -> None:
    """As a kill would: the writer never closes, status `recording`, its lock let go."""
    real = AcquisitionWriter.close
    calls: list[int] = []

    def close(self: AcquisitionWriter) -> Any:
        if not self._closed and _third_acquisition(calls):
            self._closed = True
            release_lock(self.dir, self._lock_file)
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(AcquisitionWriter, "close", close)


@pytest.mark.parametrize(
    "interrupt",
    [
        # two of the four by default, all with pytest -m slow (.ci/run runs them)
        pytest.param(_stop_starting_the_third, marks=pytest.mark.slow),
        _stop_rendering_the_third,
        pytest.param(_stop_after_the_frames_of_the_third, marks=pytest.mark.slow),
        _die_closing_the_third,
    ],
)
def test_ctrl_c_then_resume_gives_the_uninterrupted_files(
    whole: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, interrupt: Any
) -> None:
    root = tmp_path / "tiny"
    interrupt(monkeypatch)
    result = _simulate(root)
    monkeypatch.undo()
    assert result.exit_code == 130
    assert result.output == (
        f"Interrupted: 2 of 6 acquisitions written to {root}; "
        "run the same command with --resume to finish\n"
    )
    assert _files(root) != _files(whole)
    if interrupt is not _die_closing_the_third:  # Ctrl-C: what is on disk validates at once
        assert validate_dataset(root).errors == []
    again = _simulate(root)
    assert again.exit_code == 1
    assert again.output == (
        f"Error: {root} already holds a dataset, not overwriting; pass another --data or "
        "remove it (it is this simulation, interrupted after 2 of 6 acquisitions: run the same "
        "command with --resume to finish it)\n"
    )
    resumed = _simulate(root, "--resume", "--quiet")
    assert resumed.exit_code == 0, resumed.output
    assert resumed.output.startswith("finished 6 acquisitions, 2880 frames (6.0 min at 8 fps)")
    assert_same_dataset(root, whole)


def test_an_acquisition_cut_short_is_simulated_again_from_its_start(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Three chunks of frames: the first two durable on disk when Ctrl-C comes.
    config = SimulateConfig(data=tmp_path / "x", seed=1, counts={"lab": [1100], "garden": [600]})
    simulate_dataset(config)
    real = presets.AcquisitionSim.chunks
    calls: list[int] = []

    def chunks(self: Any) -> Any:
        for k, batch in enumerate(real(self)):
            calls.append(k)
            if k == 2:
                raise KeyboardInterrupt
            yield batch

    monkeypatch.setattr(presets.AcquisitionSim, "chunks", chunks)
    cut = SimulateConfig(**{**config.__dict__, "data": tmp_path / "y"})
    with pytest.raises(SimulationInterrupted) as e:
        simulate_dataset(cut)
    monkeypatch.undo()
    assert (e.value.done, e.value.total) == (0, 2)
    assert Manifest.read(cut.data).acquisition("lab-01").frames == 1024  # kept, but cut short
    simulate_dataset(SimulateConfig(**{**cut.__dict__, "resume": True}))
    assert_same_dataset(cut.data, config.data)


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_resume_after_a_kill_gives_the_uninterrupted_files(whole: Path, tmp_path: Path) -> None:
    root = tmp_path / "tiny"
    cmd = [sys.executable, "-m", "thermal_odometry_cli", "simulate", "--preset", "tiny"]
    proc = subprocess.Popen(
        [*cmd, "--seed", str(SEED), "--data", str(root), "--quiet"],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    while not (root / "acquisitions" / "kitchen-01").exists():  # the third acquisition
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert _simulate(root, "--resume", "--quiet").exit_code == 0
    assert_same_dataset(root, whole)


def test_resume_of_a_whole_dataset_changes_nothing(whole: Path, tmp_path: Path) -> None:
    before = _files(whole), _manifest(whole)
    result = _simulate(whole, "--resume", "--quiet")
    assert result.exit_code == 0, result.output
    assert (_files(whole), _manifest(whole)) == before


def test_resume_with_nothing_there_simulates_it_all(whole: Path, tmp_path: Path) -> None:
    assert _simulate(tmp_path / "new", "--resume", "--quiet").exit_code == 0
    assert_same_dataset(tmp_path / "new", whole)


@pytest.mark.parametrize(
    ("options", "differs"),
    [
        (["--seed", "8"], "seed 7 (dataset) vs 8 (now)"),
        (["--noise-scale", "0.5"], "sensor.noise_scale 1.0 (dataset) vs 0.5 (now)"),
        (["--lens", "BAA"], "sensor.lens 'BAB' (dataset) vs 'BAA' (now)"),
        (["--speeds", "20:100:20"], "speeds_dps [20.0, 40.0, 60.0, 80.0, 100.0, 120.0,"),
        (["--preset", "demo"], "counts {"),
    ],
)
def test_resume_refuses_other_settings_and_says_which(
    whole: Path, options: list[str], differs: str
) -> None:
    before = _files(whole), _manifest(whole)
    result = _simulate(whole, *options, "--resume")  # the later option wins
    assert result.exit_code == 1
    assert result.output.startswith(f"Error: {whole} was simulated with other settings: ")
    assert differs in result.output
    assert result.output.endswith(
        "; resume it with the settings of its manifest's `simulator` record, or pass "
        "another --data\n"
    )
    assert (_files(whole), _manifest(whole)) == before


def test_resume_refuses_recorded_data(make_dataset: Any) -> None:
    root = make_dataset()
    result = _simulate(root, "--resume")
    assert result.exit_code == 1
    assert result.output == (
        f"Error: {root} holds recorded data, not a simulation: there is nothing to resume; "
        "pass another --data\n"
    )


# --- --json and numbers -----------------------------------------------------------


def test_simulate_json_is_one_object(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        cli, ["simulate", "--preset", "tiny", "--data", str(tmp_path / "t"), "--json"]
    )
    assert result.exit_code == 0, result.output
    got = json.loads(result.output)
    seconds = got.pop("seconds")
    assert isinstance(seconds, float) and seconds > 0
    assert got == {
        "data": str(tmp_path / "t"),
        "preset": "tiny",
        "seed": 0,
        "physics": "realistic",
        "acquisitions": 6,
        "frames": 2880,
        "minutes": 6.0,
    }


@pytest.mark.parametrize("value", ["inf", "nan", "-inf", "1e999"])
def test_simulate_refuses_a_noise_scale_that_is_not_a_number(value: str, tmp_path: Path) -> None:
    result = CliRunner().invoke(
        cli, ["simulate", "--data", str(tmp_path / "t"), "--noise-scale", value]
    )
    assert result.exit_code == 2
    assert f"Invalid value for '--noise-scale': '{value}' is not a finite number." in (
        result.output
    )
    assert not (tmp_path / "t").exists()


def test_simulate_keeps_the_range_of_noise_scale(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["simulate", "--data", str(tmp_path), "--noise-scale", "-1"])
    assert result.exit_code == 2
    assert "Invalid value for '--noise-scale': -1.0 is not in the range x>=0." in result.output


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"sensor": SensorParams(noise_scale=float("nan"))}, "sensor.noise_scale must be a finite"),
        ({"sensor": SensorParams(noise_scale=float("inf"))}, "sensor.noise_scale must be a finite"),
        ({"accel_dps2": float("inf")}, "accel_dps2 must be a finite number, got inf"),
        ({"limits_deg": (0.0, float("nan"))}, r"limits_deg\[1\] must be a finite number"),
        ({"speeds_dps": (20.0, float("inf"))}, r"speeds_dps\[1\] must be a finite number"),
        ({"servo": ServoParams(bandwidth_hz=float("nan"))}, "servo.bandwidth_hz must be a finite"),
        ({"accel_dps2": 0.0}, "accel_dps2 must be > 0"),
    ],
)
def test_simulate_config_refuses_numbers_it_cannot_simulate(
    kw: dict[str, Any], message: str
) -> None:
    with pytest.raises(SimulationError, match=message):
        SimulateConfig(preset="tiny", **kw)
