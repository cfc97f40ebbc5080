"""`todo live`: the speed at every frame from the camera's stream, the heading `todo eval`
integrates, drops counted, and a log that a kill does not lose."""

from __future__ import annotations

import json
import os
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
from thermal_odometry_cli.dataset.capture import check_capture, spool_dir
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.evaluation.estimators import baseline_estimator, load_estimator
from thermal_odometry_cli.evaluation.evaluate import _all_windows, _heading
from thermal_odometry_cli.live import HeadingIntegrator, LiveConfig, StreamNumbering, run_live
from thermal_odometry_cli.sim.devices import EmulatedRig, RigWorld

REPO = Path(__file__).resolve().parents[1]


def test_the_heading_puts_each_speed_at_its_windows_centre() -> None:
    # Nf=3 at 8 fps, windows at rows 0, 1, 2 (frames 0..4) measuring 8, 16, 24 deg/s: the
    # intervals 0..3 take 8, (8 + 16) / 2, (16 + 24) / 2 and 24 deg/s, so the heading at
    # frame 4 is (8 + 12 + 20 + 24) / 8 = 8 deg.
    h = HeadingIntegrator(3, 8.0)
    for _ in range(3):
        h.add_row()
    h.add(0, 8.0)
    assert h.heading() == pytest.approx(2.0)  # interval 0 final, interval 1 at 8 deg/s so far
    for row, v in ((1, 16.0), (2, 24.0)):
        h.add_row()
        h.add(row, v)
    assert h.heading() == pytest.approx(8.0)
    assert h.final_deg == pytest.approx((8 + 12 + 20) / 8)  # interval 3 may still change


def test_a_frame_the_stream_lost_is_a_drop_and_a_late_read_is_not() -> None:
    from thermal_odometry_cli.rig.camera import FrameParser, encode_frames

    frames = encode_frames(np.zeros((5, 24, 32), np.int16), np.full(5, 2500))
    size = len(frames) // 5
    corrupt = bytearray(frames)
    corrupt[2 * size + 100] ^= 0xFF  # frame 2's checksum fails
    parser = FrameParser()
    n = StreamNumbering()
    got = [n.number(f.skipped_before) for f in parser.feed(b"tail of a frame" + corrupt[:size])]
    got += [n.number(f.skipped_before) for f in parser.feed(bytes(corrupt[size : 3 * size]))]
    # frames 3 and 4 read late, together: no drop between them
    got += [n.number(f.skipped_before) for f in parser.feed(bytes(corrupt[3 * size :]))]
    assert got == [0, 1, 3, 4]


def _rig_session(tmp_path: Path, run: Path, speedup: float, frames: int) -> tuple[object, Path]:
    import torch

    torch.set_num_threads(1)
    est = load_estimator(run)
    data = tmp_path / "data"
    with EmulatedRig(RigWorld("garden", 0, 1), speedup=speedup) as rig:
        summary = run_live(
            LiveConfig(
                camera=rig.camera_path,
                servo=rig.servo_path,
                frames=frames,
                log=tmp_path / "live.parquet",
                data=data,
            ),
            est,
        )
    return summary, data


def test_live_on_the_rig_gives_the_heading_errors_todo_eval_gives(
    tmp_path: Path, tiny_run: Path
) -> None:
    summary, data = _rig_session(tmp_path, tiny_run, speedup=4, frames=488)
    s = summary.to_dict()  # type: ignore[attr-defined]
    assert s["acquisition_id"] == "garden-01"
    assert validate_dataset(data).errors == []
    # what `todo eval` computes, over the frames the session recorded
    est = load_estimator(tiny_run)
    frames = load_frames(data, acquisitions=["garden-01"], pixels="celsius")
    allw = _all_windows(frames, est.nf, est.input_nr)
    speeds = est.predict_windows(allw.x)
    want = _heading(frames, est.nf, allw.start, speeds, 8.0)
    assert s["frames"] == len(frames) >= 481 and s["estimates"] == len(allw.start)
    assert set(s["heading_rmse_deg"]) == {"1s", "10s", "60s"}
    for k, v in want.items():
        assert s["heading_rmse_deg"][k] == pytest.approx(v, rel=1e-6), k
    # the log: every frame, its estimate (none for the first Nf - 1), labels from the servo
    table = pq.read_table(tmp_path / "live.parquet")
    assert check_capture(tmp_path / "live.parquet") == []
    assert table.num_rows == len(frames)
    logged = table.column("estimate_dps").to_numpy(zero_copy_only=False)
    assert np.isnan(logged[: est.nf - 1]).all()
    np.testing.assert_allclose(logged[~np.isnan(logged)], speeds, atol=1e-3)
    np.testing.assert_array_equal(table.column("frame_index").to_numpy(), frames.frame_index)


@pytest.mark.slow  # opt-in: real time (8 fps) takes a minute
@pytest.mark.parametrize(("speedup", "frames"), [(1.0, 488), (4.0, 488)])
def test_live_drops_no_frame_at_8_fps_or_four_times_faster(
    tmp_path: Path, tiny_run: Path, speedup: float, frames: int
) -> None:
    summary, _ = _rig_session(tmp_path, tiny_run, speedup=speedup, frames=frames)
    s = summary.to_dict()  # type: ignore[attr-defined]
    assert s["dropped"] == 0 and s["frames"] == frames
    assert s["estimates"] == frames - 2  # Nf = 3: every frame from the third on


def test_live_json_prints_a_line_per_frame_then_the_summary() -> None:
    with EmulatedRig(RigWorld("lab", 0, 1), speedup=4) as rig:
        r = CliRunner().invoke(
            cli, ["live", "--camera", rig.camera_path, "--baseline", "--frames", "20", "--json"]
        )
    assert r.exit_code == 0, r.output
    lines = [json.loads(line) for line in r.stdout.splitlines()]
    assert len(lines) == 21 and set(lines[-1]) == {"summary"}
    assert [x["speed_dps"] is None for x in lines[:3]] == [True, True, False]
    assert lines[-1]["summary"]["frames"] == 20
    assert lines[-1]["summary"]["estimator"]["estimator"] == "phase-correlation"


def test_live_needs_one_estimator() -> None:
    r = CliRunner().invoke(cli, ["live", "--camera", "loop://"])
    assert r.exit_code == 2 and "give one of --run, --checkpoint or --baseline" in r.output


def test_a_killed_live_log_is_repaired_and_validates(tmp_path: Path) -> None:
    log = tmp_path / "flight.parquet"
    with EmulatedRig(RigWorld("kitchen", 0, 1), speedup=4) as rig:
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "thermal_odometry_cli",
                "live",
                "--camera",
                rig.camera_path,
                "--baseline",
                "--log",
                str(log),
                "--quiet",
            ],
            env=env,
        )
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                parts = (
                    list(spool_dir(log).glob("part-*.parquet")) if spool_dir(log).exists() else []
                )
                if len(parts) >= 2:
                    break
                time.sleep(0.05)
            assert len(parts) >= 2, "no part of the log was written"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
    assert not log.exists()
    runner = CliRunner()
    before = runner.invoke(cli, ["validate", "--data", str(log)])
    assert before.exit_code == 1 and "todo repair --data" in before.output
    fixed = runner.invoke(cli, ["repair", "--data", str(log)])
    assert fixed.exit_code in (0, 3), fixed.output
    assert "repaired" in fixed.output
    after = runner.invoke(cli, ["validate", "--data", str(log)])
    assert after.exit_code == 0, after.output
    table = pq.read_table(log)
    assert table.num_rows >= 2
    speeds = table.column("speed_dps")
    assert speeds.null_count == table.num_rows  # no servo: no label, not a made-up 0
    idx = table.column("frame_index").to_numpy()
    assert (np.diff(idx) > 0).all()


def test_the_baseline_estimates_a_window_the_way_todo_baseline_does() -> None:
    from thermal_odometry_cli.evaluation.baseline import baseline_speeds

    rng = np.random.default_rng(0)
    x = rng.normal(20, 2, (5, 3, 24, 32)).astype(np.float32)
    est = baseline_estimator(3, 55.0, 8.0)
    np.testing.assert_array_equal(est(x), baseline_speeds(x, 55.0, 8.0).astype(np.float32))
