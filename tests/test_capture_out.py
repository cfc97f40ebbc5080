"""`todo rig capture --out`: frames reach the disk as they arrive, and an interrupted
capture keeps them (a failing camera, Ctrl-C, a kill), against the emulated camera on a pty."""

from __future__ import annotations

import importlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.dataset.capture import CaptureError, CaptureWriter, spool_dir
from thermal_odometry_cli.rig.camera import Frame, GYCamera
from thermal_odometry_cli.sim.devices import EmulatedRig, Faults, RigWorld

REPO = Path(__file__).resolve().parents[1]


def _frames(n: int, start: int = 0) -> list[Frame]:
    return [
        Frame(np.full((24, 32), 2000 + k, np.int16), 2500 + k, 1_000_000 + k)
        for k in range(start, start + n)
    ]


def _capture(camera: str, out: Path, frames: int = 100_000) -> list[str]:
    return ["rig", "capture", "--camera", camera, "--frames", str(frames), "--out", str(out)]


# --- the writer ---------------------------------------------------------------


def test_the_writer_joins_its_parts_into_one_file_with_every_frame(tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    with CaptureWriter.create(out, durable_frames=4, row_group_frames=10) as w:
        w.append(_frames(9))
        assert w.frames_durable == 8  # two parts of 4 on disk, one frame held
        assert len(list(spool_dir(out).glob("part-*.parquet"))) == 2
        assert not out.exists()  # the output appears only complete
        w.append(_frames(16, start=9))
    assert (w.close().path, w.close().frames) == (out, 25)
    assert not spool_dir(out).exists()
    table = pq.read_table(out)
    assert table.column("frame_index").to_pylist() == list(range(25))
    assert table.column("sensor_temp").to_pylist() == [2500 + k for k in range(25)]
    assert table.column("acquisition_id").unique().to_pylist() == ["capture-01"]
    pixels = np.array(table.column("pixels").to_pylist()).reshape(25, 24, 32)
    np.testing.assert_array_equal(pixels[:, 0, 0], 2000 + np.arange(25))
    # Parts of 4, grouped until at least 10 frames: 12, 12, 1.
    md = pq.ParquetFile(out).metadata
    assert [md.row_group(i).num_rows for i in range(md.num_row_groups)] == [12, 12, 1]


def test_the_writer_refuses_to_overwrite_a_file(tmp_path: Path) -> None:
    out = tmp_path / "still.parquet"
    out.write_bytes(b"precious")
    with pytest.raises(
        CaptureError, match=r"still\.parquet exists already, not overwriting; pass another --out"
    ):
        CaptureWriter.create(out)
    assert out.read_bytes() == b"precious" and not spool_dir(out).exists()


def test_the_writer_refuses_a_file_that_appears_while_capturing(tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    w = CaptureWriter.create(out, durable_frames=4)
    w.append(_frames(6))
    out.write_bytes(b"someone else's")
    with pytest.raises(CaptureError, match=r"appeared while capturing, not overwriting"):
        w.close()
    assert out.read_bytes() == b"someone else's"
    kept = pq.ParquetDataset(sorted(spool_dir(out).glob("part-*.parquet"))).read()
    assert kept.num_rows == 6  # the frames are kept in the spool


def test_a_capture_without_frames_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    with CaptureWriter.create(out) as w:
        w.append([])
    assert w.close().path is None and w.close().frames == 0
    assert list(tmp_path.iterdir()) == []


# --- the command, against the emulated camera ------------------------------------


def test_capture_saves_every_frame_asked_for(tmp_path: Path) -> None:
    out = tmp_path / "still.parquet"
    with EmulatedRig(RigWorld("lab", 0, 1), speedup=8) as rig:
        result = CliRunner().invoke(cli, _capture(rig.camera_path, out, frames=30))
    assert result.exit_code == 0, result.output
    assert result.output.endswith(f"; saved to {out}\n")
    assert result.output.startswith(f"30 frames from {rig.camera_path} at 460800 baud: ")
    table = pq.read_table(out)
    assert table.column("frame_index").to_pylist() == list(range(30))
    assert np.all(np.diff(table.column("timestamp_ns").to_numpy()) > 0)
    assert not spool_dir(out).exists()


def test_capture_refuses_an_existing_file_before_opening_the_camera(tmp_path: Path) -> None:
    out = tmp_path / "still.parquet"
    out.write_bytes(b"precious")
    result = CliRunner().invoke(cli, _capture("/nope/cam", out))
    assert result.exit_code == 1
    assert result.output == (
        f"Error: {out} exists already, not overwriting; pass another --out or remove it\n"
    )
    assert out.read_bytes() == b"precious"


def test_a_camera_that_vanishes_keeps_every_frame_received(tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    faults = Faults(camera_unplug_at=3.0, camera_unplug_s=600)  # gone for good
    with EmulatedRig(RigWorld("garden", 0, 1), speedup=8, faults=faults) as rig:
        result = CliRunner().invoke(cli, _capture(rig.camera_path, out))
    assert result.exit_code == 1
    m = re.fullmatch(
        rf"Error: camera port {re.escape(rig.camera_path)} failed: .*; "
        rf"(\d+) frames saved to {re.escape(str(out))}\n",
        result.output,
    )
    assert m, result.output
    saved = int(m.group(1))
    assert 15 <= saved <= 24  # 3 s at 8 fps, less what arrived before the port was opened
    assert pq.read_table(out).column("frame_index").to_pylist() == list(range(saved))
    assert not spool_dir(out).exists()


def test_a_camera_that_stops_sending_keeps_every_frame_received(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rig_cli = importlib.import_module("thermal_odometry_cli.cli.rig")  # not the `rig` group
    monkeypatch.setattr(rig_cli, "CAPTURE_TIMEOUT_S", 0.5)
    out = tmp_path / "c.parquet"
    faults = Faults(camera_stall_at=2.0, camera_stall_s=600)
    with EmulatedRig(RigWorld("lab", 0, 1), speedup=8, faults=faults) as rig:
        result = CliRunner().invoke(cli, _capture(rig.camera_path, out))
    assert result.exit_code == 1
    m = re.fullmatch(
        rf"Error: {re.escape(rig.camera_path)} stopped sending: no valid frame for 0\.5 s "
        rf"after (\d+) frames \(0 bytes skipped, 0 bad checksums\); "
        rf"\1 frames saved to {re.escape(str(out))}\n",
        result.output,
    )
    assert m, result.output
    assert pq.read_table(out).num_rows == int(m.group(1)) > 0


def test_ctrl_c_keeps_every_frame_received_and_exits_130(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "c.parquet"
    real_read = GYCamera.read
    reads: list[int] = []

    def read_then_ctrl_c(self: GYCamera, timeout: float = 1.0) -> list[Frame]:
        got = real_read(self, timeout)
        reads.append(len(got))
        if sum(reads) >= 12:
            raise KeyboardInterrupt  # after those frames were received and handed over
        return got

    with EmulatedRig(RigWorld("lab", 0, 1), speedup=8) as rig:
        monkeypatch.setattr(GYCamera, "read", read_then_ctrl_c)
        result = CliRunner().invoke(cli, _capture(rig.camera_path, out))
    assert result.exit_code == 130
    received = sum(reads[:-1])  # the last read's frames never reached the command
    assert result.output == f"Interrupted: {received} frames saved to {out}\n"
    assert pq.read_table(out).num_rows == received


def _capture_process(camera: str, out: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "thermal_odometry_cli", *_capture(camera, out)],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        # a shell's background job ignores SIGINT, and a child would inherit that
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _wait_for_parts(out: Path, proc: subprocess.Popen[bytes], parts: int) -> int:
    """Wait until the capture has made ``parts`` parts durable; return their frames."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        found = sorted(spool_dir(out).glob("part-*.parquet"))
        if len(found) >= parts:
            return sum(pq.ParquetFile(p).metadata.num_rows for p in found)
        time.sleep(0.05)
    raise AssertionError(f"the capture wrote no parts: {proc.communicate()}")


def test_sigint_keeps_every_frame_received(tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    with EmulatedRig(RigWorld("kitchen", 0, 1), speedup=4) as rig:
        proc = _capture_process(rig.camera_path, out)
        durable = _wait_for_parts(out, proc, 2)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr
    m = re.fullmatch(
        rf"Interrupted: (\d+) frames saved to {re.escape(str(out))}\n", stderr.decode()
    )
    assert m, stderr
    assert stdout == b""
    assert pq.read_table(out).num_rows == int(m.group(1)) >= durable
    assert not spool_dir(out).exists()


def test_a_killed_capture_leaves_its_frames_in_the_spool(tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    with EmulatedRig(RigWorld("dining", 0, 1), speedup=4) as rig:
        proc = _capture_process(rig.camera_path, out)
        durable = _wait_for_parts(out, proc, 2)
        proc.kill()
        proc.communicate(timeout=30)
        assert not out.exists()
        # Every part on disk is complete: the frames up to the last second are kept.
        parts = sorted(spool_dir(out).glob("part-*.parquet"))
        kept = pq.ParquetDataset(parts).read()
        assert kept.num_rows >= durable
        assert kept.column("frame_index").to_pylist() == list(range(kept.num_rows))
        again = CliRunner().invoke(cli, _capture(rig.camera_path, out, frames=2))
    assert again.exit_code == 1
    assert again.output.startswith(
        f"Error: {spool_dir(out)} holds the frames of an interrupted capture into c.parquet"
    )
