"""The rig commands' library functions, called directly (no click): `rig check`,
`rig capture`, `rig firmware` and `rig ports`, against the emulated devices on ptys."""

from __future__ import annotations

from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from thermal_odometry_cli.dataset.capture import CaptureWriter
from thermal_odometry_cli.rig.camera import CameraError, Frame, GYCamera
from thermal_odometry_cli.rig.capture import (
    CaptureConfig,
    CaptureConfigError,
    CaptureReport,
    capture,
    frames_text,
)
from thermal_odometry_cli.rig.check import CheckConfig, CheckError, CheckResult, check
from thermal_odometry_cli.rig.ports import PortInfo
from thermal_odometry_cli.rig.servo import ServoError
from thermal_odometry_cli.rig.sketch import SketchExistsError, write_sketch
from thermal_odometry_cli.sim.devices import EmulatedRig, Faults, RigWorld


@pytest.fixture
def rig() -> Iterator[EmulatedRig]:
    with EmulatedRig(RigWorld("lab", 0, 1), speedup=8) as r:
        yield r


# --- rig check ------------------------------------------------------------------


def test_check_reads_a_frame_and_moves_the_servo_up_to_the_limit_and_back(
    rig: EmulatedRig,
) -> None:
    r = check(CheckConfig(camera=rig.camera_path, servo=rig.servo_path))
    assert (r.camera, r.baud, r.servo) == (rig.camera_path, 460800, rig.servo_path)
    assert (r.firmware, r.protocol) == ("1.0.0-emulated", 1)
    assert r.moved_deg == pytest.approx(30.0, abs=0.01)  # one pass from 0 to the 30 deg limit
    assert 10 < r.mean_c < 40 and 10 < r.ta_c < 40


def test_check_result_as_json_rounds_the_mean_and_the_angle() -> None:
    r = CheckResult("cam", 460800, 23.456, 26.01, "servo", "1.0.0", 1, 29.996)
    assert r.to_dict() == {
        "camera": {"port": "cam", "baud": 460800, "mean_c": 23.46, "ta_c": 26.01},
        "servo": {"port": "servo", "firmware": "1.0.0", "protocol": 1, "moved_deg": 30.0},
    }


def test_check_opens_the_servo_first_and_says_when_it_is_not_there(rig: EmulatedRig) -> None:
    with pytest.raises(ServoError, match="no answer to HELLO from a servo controller"):
        check(CheckConfig(camera=rig.servo_path, servo=rig.camera_path))


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ({"speed_dps": 0.0}, "speed_dps must be a finite number > 0, not 0"),
        ({"timeout_s": float("nan")}, "timeout_s must be a finite number > 0, not nan"),
        ({"limits_deg": (30.0, 0.0)}, "limits must be finite, low < high, not 30, 0"),
        ({"passes": 0}, "passes must be >= 1, not 0"),
    ],
)
def test_check_config_refuses_impossible_moves(setting: dict[str, object], message: str) -> None:
    with pytest.raises(CheckError, match=message):
        CheckConfig("cam", "servo", **setting)  # type: ignore[arg-type]


# --- rig capture ------------------------------------------------------------------


def test_capture_reads_exactly_the_frames_asked_for_into_the_writer(
    rig: EmulatedRig, tmp_path: Path
) -> None:
    out = tmp_path / "c.parquet"
    with CaptureWriter.create(out) as writer, GYCamera(rig.camera_path, None) as cam:
        report = capture(cam, CaptureConfig(frames=12), writer)
    assert (report.port, report.baud, report.frames) == (rig.camera_path, 460800, 12)
    assert not report.interrupted
    assert (report.bad_checksums, report.resyncs, report.skipped_bytes) == (0, 0, 0)
    assert report.fps is not None and report.fps > 0
    assert report.mean_c is not None and 10 < report.mean_c < 40
    assert pq.read_table(out).column("frame_index").to_pylist() == list(range(12))


def test_capture_counts_the_bad_checksums_it_skipped(tmp_path: Path) -> None:
    with (
        EmulatedRig(RigWorld("lab", 0, 1), speedup=8, faults=Faults(corrupt_every=3)) as rig,
        GYCamera(rig.camera_path, 460800) as cam,
    ):
        report = capture(cam, CaptureConfig(frames=9))
    assert report.frames == 9
    assert report.bad_checksums >= 3 and report.resyncs >= report.bad_checksums


def test_capture_raises_when_the_camera_stops_sending() -> None:
    faults = Faults(camera_stall_at=2.0, camera_stall_s=600)
    with (
        EmulatedRig(RigWorld("lab", 0, 1), speedup=8, faults=faults) as rig,
        GYCamera(rig.camera_path, 460800) as cam,
        pytest.raises(
            CameraError,
            match=r"stopped sending: no valid frame for 0\.5 s after \d+ frames "
            r"\(0 bytes skipped, 0 bad checksums\)$",
        ),
    ):
        capture(cam, CaptureConfig(frames=100_000, stall_timeout_s=0.5))


def test_capture_says_when_a_port_never_sends_a_frame(rig: EmulatedRig) -> None:
    with (
        GYCamera(rig.servo_path, 460800) as cam,
        pytest.raises(
            CameraError,
            match=r"^no valid frame from .* in 0\.5 s at 460800 baud \(\d+ bytes skipped, "
            r"0 bad checksums\): is it the camera's port\?$",
        ),
    ):
        capture(cam, CaptureConfig(frames=1, stall_timeout_s=0.5))


def test_ctrl_c_ends_a_capture_with_every_frame_received(
    rig: EmulatedRig, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_read = GYCamera.read
    reads: list[int] = []

    def read_then_ctrl_c(self: GYCamera, timeout: float = 1.0) -> list[Frame]:
        got = real_read(self, timeout)
        reads.append(len(got))
        if sum(reads) >= 5:
            raise KeyboardInterrupt  # these frames never reach the capture
        return got

    monkeypatch.setattr(GYCamera, "read", read_then_ctrl_c)
    with GYCamera(rig.camera_path, 460800) as cam:
        report = capture(cam, CaptureConfig(frames=100_000))
    assert report.interrupted
    assert report.frames == sum(reads[:-1])


def test_capture_report_rate_and_json_worked_by_hand() -> None:
    r = CaptureReport("cam", 460800, 5, 0.5, 1, 2, 3, 23.456)
    assert r.fps == 8.0  # 4 frame intervals in 0.5 s
    assert r.to_dict() == {
        "port": "cam",
        "baud": 460800,
        "frames": 5,
        "fps": 8.0,
        "bad_checksums": 1,
        "resyncs": 2,
        "skipped_bytes": 3,
        "mean_c": 23.46,
    }
    one = CaptureReport("cam", 460800, 1, 0.0, 0, 0, 0, None, interrupted=True)
    assert (one.fps, one.to_dict()["fps"], one.to_dict()["mean_c"]) == (None, None, None)
    assert (frames_text(1), frames_text(2), frames_text(0)) == ("1 frame", "2 frames", "0 frames")


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ({"frames": 0}, "a capture needs at least 1 frame, not 0"),
        ({"frames": 1, "stall_timeout_s": 0.0}, "stall_timeout_s must be a finite number > 0"),
        ({"frames": 1, "read_timeout_s": float("inf")}, "read_timeout_s must be a finite"),
    ],
)
def test_capture_config_refuses_impossible_settings(
    setting: dict[str, object], message: str
) -> None:
    with pytest.raises(CaptureConfigError, match=message):
        CaptureConfig(**setting)  # type: ignore[arg-type]


# --- rig firmware, rig ports --------------------------------------------------------


def test_the_sketch_is_written_byte_for_byte_and_never_overwritten(tmp_path: Path) -> None:
    target = write_sketch(tmp_path / "fw")
    assert target == tmp_path / "fw/todo_servo/todo_servo.ino"
    shipped = resources.files("thermal_odometry_cli.rig").joinpath(
        "firmware/todo_servo/todo_servo.ino"
    )
    assert target.read_bytes() == shipped.read_bytes()
    target.write_text("// edited")
    with pytest.raises(SketchExistsError, match=r"todo_servo\.ino exists already, not overwriting"):
        write_sketch(tmp_path / "fw")
    assert target.read_text() == "// edited"


def test_a_port_as_json() -> None:
    assert PortInfo("/dev/ttyUSB0", "CP2102", "camera", "GY-MCU90640 at 460800 baud").to_dict() == {
        "device": "/dev/ttyUSB0",
        "description": "CP2102",
        "kind": "camera",
        "detail": "GY-MCU90640 at 460800 baud",
    }
