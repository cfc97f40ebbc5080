"""The writer and the reader: exact round trips, durability units, refusals, resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tests.factories import SPEEDS, synthetic_batch
from thermal_odometry_cli.dataset import writer as writer_module
from thermal_odometry_cli.dataset.reader import count_drops, load_frames
from thermal_odometry_cli.dataset.schema import (
    NO_SEGMENT,
    FrameBatch,
    Manifest,
    SensorConfig,
    acquisition_dir,
)
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, WriterConfig
from thermal_odometry_cli.errors import (
    AcquisitionExistsError,
    DatasetError,
    DatasetMismatchError,
    ManifestError,
)


@st.composite
def frame_batches(draw: st.DrawFn) -> FrameBatch:
    n = draw(st.integers(1, 40))
    pixels = draw(arrays(np.int16, (n, 24, 32), elements=st.integers(-4000, 30000)))
    gaps = draw(arrays(np.int64, n, elements=st.integers(1, 3)))
    ts_steps = draw(arrays(np.int64, n, elements=st.integers(1, 10**9)))
    seg = draw(arrays(np.int32, n, elements=st.integers(-1, 5)))
    return FrameBatch(
        pixels=pixels,
        timestamp_ns=np.cumsum(ts_steps),
        sensor_temp=draw(arrays(np.int16, n, elements=st.integers(-4000, 12000))),
        speed_dps=draw(arrays(np.float32, n, elements=st.floats(-200, 200, width=32))),
        angle_deg=draw(arrays(np.float32, n, elements=st.floats(0, 180, width=32))),
        segment_id=seg,
        frame_index=np.cumsum(gaps) - 1,
    )


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(batch=frame_batches(), unit=st.integers(1, 9))
def test_round_trip_is_exact_for_random_frames(
    tmp_path_factory: pytest.TempPathFactory, batch: FrameBatch, unit: int
) -> None:
    root = tmp_path_factory.mktemp("rt")
    with AcquisitionWriter.create(root, "kitchen", config=WriterConfig(durable_frames=unit)) as w:
        w.append(batch)
    raw = load_frames(root, pixels="raw")
    assert raw.pixels is not None
    np.testing.assert_array_equal(raw.pixels, batch.pixels)
    np.testing.assert_array_equal(raw.timestamp_ns, batch.timestamp_ns)
    np.testing.assert_array_equal(raw.frame_index, batch.frame_index)
    np.testing.assert_array_equal(raw.speed_dps, batch.speed_dps)
    np.testing.assert_array_equal(raw.angle_deg, batch.angle_deg)
    np.testing.assert_array_equal(raw.segment_id, batch.segment_id)
    np.testing.assert_array_equal(raw.sensor_temp_c, batch.sensor_temp / np.float32(100))
    hot = load_frames(root, pixels="celsius")
    assert hot.pixels is not None and hot.pixels.dtype == np.float32
    np.testing.assert_array_equal(hot.pixels, (batch.pixels / 100).astype(np.float32))


def test_frames_become_durable_one_unit_at_a_time(tmp_path: Path) -> None:
    w = AcquisitionWriter.create(tmp_path, "lab", config=WriterConfig(durable_frames=8))
    batch = synthetic_batch(21)
    w.append(batch.slice(0, 5))
    assert (w.frames_written, w.frames_buffered) == (0, 5)
    w.append(batch.slice(5, 21))
    assert (w.frames_written, w.frames_buffered) == (16, 5)
    parts = sorted(p.name for p in acquisition_dir(tmp_path, "lab-01").glob("part-*"))
    assert parts == ["part-00000000.parquet", "part-00000008.parquet"]
    assert Manifest.read(tmp_path).acquisition("lab-01").status == "recording"
    record = w.close()
    assert (record.status, record.frames) == ("closed", 21)
    files = sorted(p.name for p in acquisition_dir(tmp_path, "lab-01").iterdir())
    assert files == ["shard-0000.parquet"]


def test_a_slow_camera_is_made_durable_after_durable_seconds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = [100.0]
    monkeypatch.setattr(writer_module.time, "monotonic", lambda: clock[0])
    config = WriterConfig(durable_frames=8, durable_seconds=1.0)
    batch = synthetic_batch(3)
    with AcquisitionWriter.create(tmp_path, "lab", config=config) as w:
        w.append(batch.slice(0, 1))
        clock[0] += 0.6
        w.append(batch.slice(1, 2))
        assert (w.frames_written, w.frames_buffered) == (0, 2)  # oldest is 0.6 s old
        clock[0] += 0.5
        w.poll()  # the camera stalled: nothing appended, but the oldest frame is 1.1 s old
        assert (w.frames_written, w.frames_buffered) == (2, 0)
        w.append(batch.slice(2, 3))
        assert (w.frames_written, w.frames_buffered) == (2, 1)


def test_multi_shard_acquisitions_read_back_in_order(tmp_path: Path) -> None:
    batch = synthetic_batch(103)
    config = WriterConfig(durable_frames=7, shard_frames=20)
    with AcquisitionWriter.create(tmp_path, "lab", config=config) as w:
        for start in range(0, 103, 11):
            w.append(batch.slice(start, start + 11))
    record = Manifest.read(tmp_path).acquisition("lab-01")
    # Shards hold whole parts (7 frames, the last 5) up to 20 frames: 14, 14, ..., 7 + 7 + 5.
    assert [s.frames for s in record.shards] == [14] * 6 + [19]
    with AcquisitionWriter.create(tmp_path, "garden", config=config) as w:
        w.append(synthetic_batch(30, seed=3))
    frames = load_frames(tmp_path, pixels="raw", threads=3)
    assert frames.pixels is not None
    np.testing.assert_array_equal(frames.pixels[:103], batch.pixels)
    np.testing.assert_array_equal(frames.pixels[103:], synthetic_batch(30, seed=3).pixels)
    np.testing.assert_array_equal(frames.frame_index, np.r_[np.arange(103), np.arange(30)])
    assert validate_dataset(tmp_path).problems == []


def test_an_exception_inside_the_block_still_leaves_a_valid_acquisition(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt), AcquisitionWriter.create(tmp_path, "garden") as w:
        w.append(synthetic_batch(13))
        raise KeyboardInterrupt
    assert validate_dataset(tmp_path).problems == []
    assert len(load_frames(tmp_path, pixels="none")) == 13


def test_writer_refuses_to_overwrite_an_acquisition(tmp_path: Path) -> None:
    with AcquisitionWriter.create(tmp_path, "garden") as w:
        w.append(synthetic_batch(8))
    with pytest.raises(
        AcquisitionExistsError, match=r"garden-01 exists already .* not overwriting"
    ):
        AcquisitionWriter.create(tmp_path, "garden", acquisition_id="garden-01")
    # Without an id it takes the next free index.
    with AcquisitionWriter.create(tmp_path, "garden") as w:
        assert w.record.id == "garden-02"


def test_writer_refuses_other_sensor_settings_and_unknown_environments(tmp_path: Path) -> None:
    with AcquisitionWriter.create(tmp_path, "garden") as w:
        w.append(synthetic_batch(8))
    with pytest.raises(
        DatasetMismatchError, match=r"fov_deg \[55.0, 35.0\] \(dataset\) vs \[110.0, 75.0\]"
    ):
        AcquisitionWriter.create(tmp_path, "garden", sensor=SensorConfig(fov_deg=(110.0, 75.0)))
    with pytest.raises(DatasetMismatchError, match="unknown environment 'attic'"):
        AcquisitionWriter.create(tmp_path, "attic")
    with pytest.raises(DatasetMismatchError, match="holds recorded data"):
        AcquisitionWriter.create(tmp_path, "garden", simulated=True)


def test_writer_refuses_a_non_empty_directory_without_manifest(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match=r"not empty and has no manifest.json"):
        AcquisitionWriter.create(tmp_path, "lab")


def test_writer_refuses_indices_that_go_back(tmp_path: Path) -> None:
    with AcquisitionWriter.create(tmp_path, "lab") as w:
        w.append(synthetic_batch(8))
        with pytest.raises(DatasetMismatchError, match="frame indices must increase"):
            w.append(synthetic_batch(4, first_index=3, t0_ns=2 * 10**18))


def test_resume_writes_new_files_and_leaves_old_ones_untouched(tmp_path: Path) -> None:
    batch = synthetic_batch(30, speeds=SPEEDS)
    with AcquisitionWriter.create(tmp_path, "dining") as w:
        w.append(batch.slice(0, 20))
    adir = acquisition_dir(tmp_path, "dining-01")
    before = {p.name: p.read_bytes() for p in adir.iterdir()}
    with AcquisitionWriter.resume(tmp_path, "dining-01") as w:
        rest = batch.slice(20, 30)
        rest.frame_index = None  # numbered on from the last frame
        w.append(rest)
    after = {p.name: p.read_bytes() for p in adir.iterdir()}
    assert sorted(after) == ["shard-0000.parquet", "shard-0001.parquet"]
    assert after["shard-0000.parquet"] == before["shard-0000.parquet"]
    frames = load_frames(tmp_path, pixels="raw")
    np.testing.assert_array_equal(frames.frame_index, np.arange(30))
    assert frames.pixels is not None
    np.testing.assert_array_equal(frames.pixels, batch.pixels)
    assert validate_dataset(tmp_path).problems == []


def test_resume_refuses_an_unknown_acquisition_and_other_settings(tmp_path: Path) -> None:
    with AcquisitionWriter.create(tmp_path, "dining") as w:
        w.append(synthetic_batch(8))
    with pytest.raises(ManifestError, match=r"no acquisition 'dining-02'.*dining-01"):
        AcquisitionWriter.resume(tmp_path, "dining-02")
    with pytest.raises(DatasetMismatchError, match=r"fps 8.0"):
        AcquisitionWriter.resume(tmp_path, "dining-01", sensor=SensorConfig(fps=4.0))


def test_two_writers_cannot_hold_one_acquisition(tmp_path: Path) -> None:
    with AcquisitionWriter.create(tmp_path, "lab") as w:
        w.append(synthetic_batch(3))
        with pytest.raises(DatasetError, match="being written by another process"):
            AcquisitionWriter.resume(tmp_path, "lab-01")


def test_reader_selects_acquisitions_and_environments(dataset: Path) -> None:
    garden = load_frames(dataset, environments=["garden"], pixels="none")
    assert garden.acquisition_ids == ("garden-01", "garden-02")
    assert len(garden) == 110 and garden.pixels is None
    assert garden.rows("garden-02") == slice(60, 110)
    np.testing.assert_array_equal(garden.acquisition, np.repeat([0, 1], [60, 50]))
    one = load_frames(dataset, acquisitions=["lab-01"])
    assert one.pixels is not None and one.pixels.shape == (40, 24, 32)
    with pytest.raises(DatasetError, match=r"no acquisitions of environment.* attic"):
        load_frames(dataset, environments=["attic"])
    with pytest.raises(ManifestError, match="no acquisition 'lab-09'"):
        load_frames(dataset, acquisitions=["lab-09"])


def test_reader_maps_null_segments_to_minus_one(dataset: Path) -> None:
    frames = load_frames(dataset, acquisitions=["lab-01"], pixels="none")
    # synthetic_batch: 12 segment frames, then 2 reversal frames, repeating.
    assert list(frames.segment_id[10:16]) == [0, 0, NO_SEGMENT, NO_SEGMENT, 1, 1]


def test_count_drops_uses_index_and_time_gaps() -> None:
    ms = 10**6
    assert count_drops(np.array([0, 1, 2]), np.array([0, 125, 250]) * ms, 8.0) == 0
    assert count_drops(np.array([0, 1, 4]), np.array([0, 125, 500]) * ms, 8.0) == 2
    # Consecutive indices but a 375 ms gap in time: 2 frames the recorder never saw.
    assert count_drops(np.array([0, 1, 2]), np.array([0, 125, 500]) * ms, 8.0) == 2
