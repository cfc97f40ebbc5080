"""`todo record` end to end, against the emulated rig on ptys, with and without faults."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.rig.camera import CameraError
from thermal_odometry_cli.rig.record import RecordConfig, RecordError, record
from thermal_odometry_cli.rig.servo import ServoError
from thermal_odometry_cli.sim.devices import EmulatedRig, Faults, RigWorld
from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset

REPO = Path(__file__).resolve().parents[1]


def run(root: Path, rig: EmulatedRig, frames: int = 480, **kw: object) -> object:
    config = RecordConfig(
        data=root,
        environment=rig.world_spec.environment,
        camera=rig.camera_path,
        servo=rig.servo_path,
        frames=frames,
        **kw,  # type: ignore[arg-type]
    )
    return record(config)


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_record_gives_the_frames_todo_simulate_gives(tmp_path: Path) -> None:
    # At 2x real time a frame period is 62.5 ms. At 5x (25 ms) a host that is late by
    # half a period (12.5 ms) for several frames in a row, as a loaded 2-core machine
    # is about 1 run in 10, cannot be told from a dropped frame; at 1x (the real rig)
    # it would need 62 ms. The tests below record at 4x to 8x, without this exact check.
    with EmulatedRig(RigWorld("garden", 0, 1), speedup=2) as rig:
        result = run(tmp_path / "rec", rig)
    assert validate_dataset(tmp_path / "rec").errors == []
    rec = load_frames(tmp_path / "rec", pixels="raw")
    # The emulated rig renders the ideal physics (docs/simulator.md says why).
    simulate_dataset(
        SimulateConfig(data=tmp_path / "sim", seed=0, counts={"garden": [480]}, physics="ideal")
    )
    sim = load_frames(tmp_path / "sim", pixels="raw")
    assert rec.pixels is not None and sim.pixels is not None
    assert len(rec) >= 470, result  # a frame or two may be lost to the host's scheduling
    # Every recorded frame is, byte for byte, the simulated frame of the same index.
    np.testing.assert_array_equal(rec.pixels, sim.pixels[rec.frame_index])
    same_segment = rec.segment_id == sim.segment_id[rec.frame_index]
    assert same_segment.mean() > 0.95  # labels differ only where the host clock blurs a boundary


def test_record_survives_corrupted_and_dropped_bytes(tmp_path: Path) -> None:
    faults = Faults(corrupt_every=7, drop_every=11)
    with EmulatedRig(RigWorld("lab", 1, 1), speedup=8, faults=faults) as rig:
        result = run(tmp_path, rig)
    assert result.bad_checksums > 0  # type: ignore[attr-defined]
    assert validate_dataset(tmp_path).errors == []
    n = len(load_frames(tmp_path, pixels="none"))
    # Every 7th frame corrupted and every 11th cut short are lost; the rest are kept.
    assert abs(n - 480 * (1 - 1 / 7 - 1 / 11)) < 20, n


def test_a_camera_that_vanishes_is_reopened_and_the_gap_recorded(tmp_path: Path) -> None:
    faults = Faults(camera_unplug_at=20.0, camera_unplug_s=4.0)
    with EmulatedRig(RigWorld("kitchen", 0, 1), speedup=8, faults=faults) as rig:
        result = run(tmp_path, rig)
    assert result.reconnects == 1  # type: ignore[attr-defined]
    report = validate_dataset(tmp_path)
    assert report.errors == []
    assert [p.code for p in report.warnings] == ["frame-drops"]


def test_a_servo_that_stops_answering_stops_the_recording(tmp_path: Path) -> None:
    faults = Faults(servo_silent_at=25.0)
    with (
        EmulatedRig(RigWorld("dining", 0, 1), speedup=8, faults=faults) as rig,
        pytest.raises(ServoError, match=r"stopped answering.*continue with --resume"),
    ):
        run(tmp_path, rig, servo_timeout_s=0.5)
    assert validate_dataset(tmp_path).errors == []
    assert Manifest.read(tmp_path).acquisition("dining-01").status == "closed"


def test_wrong_ports_fail_with_a_message(tmp_path: Path) -> None:
    with EmulatedRig(RigWorld("lab", 0, 1), speedup=4) as rig:
        with pytest.raises(CameraError, match="cannot open camera port /nope"):
            record(RecordConfig(tmp_path, "lab", "/nope", rig.servo_path, frames=480))
        with pytest.raises(ServoError, match="no answer to HELLO"):
            record(
                RecordConfig(
                    tmp_path,
                    "lab",
                    rig.camera_path,
                    rig.camera_path,
                    frames=480,
                    servo_timeout_s=0.3,
                )
            )


def _record_process(root: Path, rig: EmulatedRig) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "thermal_odometry_cli",
            "record",
            "--env",
            "garden",
            "--camera",
            rig.camera_path,
            "--servo",
            rig.servo_path,
            "--frames",
            "480",
            "--data",
            str(root),
            "--quiet",
        ],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _wait_for_frames(root: Path, proc: subprocess.Popen[bytes], at_least_files: int) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list(root.glob("acquisitions/*/part-*.parquet"))) >= at_least_files:
            return
        time.sleep(0.05)
    raise AssertionError("the recorder wrote nothing")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_recording_is_valid_and_resumes(tmp_path: Path, sig: int) -> None:
    root = tmp_path / "data"
    with EmulatedRig(RigWorld("garden", 3, 1), speedup=6) as rig:
        proc = _record_process(root, rig)
        _wait_for_frames(root, proc, 3)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        if sig == signal.SIGINT:
            assert proc.returncode == 130, err
            assert validate_dataset(root).errors == []  # Ctrl-C: finished files, valid at once
        else:
            assert proc.returncode == -signal.SIGKILL
        frames_before = len(load_frames(root, pixels="none")) if sig == signal.SIGINT else None
        resumed = record(
            RecordConfig(root, "garden", rig.camera_path, rig.servo_path, resume=True, dwell_s=0.0)
        )
    assert validate_dataset(root).errors == []
    after = load_frames(root, pixels="none")
    assert resumed.frames > 0  # type: ignore[attr-defined]
    if frames_before is not None:
        assert len(after) > frames_before
    assert Manifest.read(root).acquisition("garden-01").status == "closed"


def test_a_stalled_camera_leaves_a_gap_and_the_recording_goes_on(tmp_path: Path) -> None:
    faults = Faults(camera_stall_at=20.0, camera_stall_s=3.0)
    with EmulatedRig(RigWorld("lab", 2, 1), speedup=8, faults=faults) as rig:
        result = run(tmp_path, rig)
    report = validate_dataset(tmp_path)
    assert report.errors == []
    assert [p.code for p in report.warnings] == ["frame-drops"]
    assert result.dropped >= 20  # type: ignore[attr-defined]  # 3 s at 8 fps


def test_resume_numbers_its_segments_after_the_old_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from thermal_odometry_cli.dataset.writer import AcquisitionWriter

    speeds = (40.0, 80.0, 160.0)
    real_append = AcquisitionWriter.append

    def append_then_stop(self: AcquisitionWriter, batch: object) -> None:
        real_append(self, batch)  # type: ignore[arg-type]
        if self.frames_written + self.frames_buffered >= 90:
            raise KeyboardInterrupt  # Ctrl-C during the 80 deg/s step

    with EmulatedRig(RigWorld("garden", 4, 1), speedup=8) as rig:
        config = RecordConfig(
            tmp_path, "garden", rig.camera_path, rig.servo_path, speeds_dps=speeds, dwell_s=0.0
        )
        monkeypatch.setattr(AcquisitionWriter, "append", append_then_stop)
        with pytest.raises(KeyboardInterrupt):
            record(config)
        monkeypatch.undo()
        first = load_frames(tmp_path, pixels="none")
        record(RecordConfig(**{**config.__dict__, "resume": True}))
        with pytest.raises(RecordError, match="own schedule"):
            record(RecordConfig(**{**config.__dict__, "resume": True, "speeds_dps": (40.0, 200.0)}))
    assert validate_dataset(tmp_path).errors == []
    after = load_frames(tmp_path, pixels="none")
    new = after.segment_id[len(first) :]
    assert new[new >= 0].min() > first.segment_id.max()  # the new session's segments are new


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_a_camera_port_answers_the_servo_probe_without_a_traceback(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from thermal_odometry_cli.cli import cli

    with EmulatedRig(RigWorld("lab", 0, 1), speedup=4) as rig:
        result = CliRunner().invoke(cli, ["rig", "ports", "--json", rig.camera_path])
        assert result.exit_code == 0, result.output
        assert '"kind": "camera"' in result.output
        result = CliRunner().invoke(
            cli,
            [
                "rig",
                "capture",
                "--camera",
                rig.camera_path,
                "--frames",
                "2",
                "--out",
                "/nope/x.parquet",
            ],
        )
        assert result.exit_code == 1 and result.output.startswith(
            "Error: cannot write /nope/x.parquet"
        )
