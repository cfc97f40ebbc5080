"""`todo repair`: each kind of damage, what it keeps, and its exit status."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.factories import synthetic_batch
from thermal_odometry_cli.dataset import writer as writer_module
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.repair import repair_dataset
from thermal_odometry_cli.dataset.schema import MANIFEST_FILE, Manifest, acquisition_dir
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, WriterConfig
from thermal_odometry_cli.errors import RepairError


def crashed_writer(root: Path, frames: int, unit: int = 8) -> AcquisitionWriter:
    """A writer that wrote ``frames`` frames and then 'died' (never closed)."""
    w = AcquisitionWriter.create(root, "garden", config=WriterConfig(durable_frames=unit))
    w.append(synthetic_batch(frames))
    w._lock_file.close()  # what the kernel does when the process dies
    return w


def test_a_clean_dataset_needs_nothing(dataset: Path) -> None:
    report = repair_dataset(dataset)
    assert (report.actions, report.exit_code) == ([], 0)
    assert (report.acquisitions, report.frames) == (3, 150)


def test_durable_parts_of_a_crashed_recording_are_kept(tmp_path: Path) -> None:
    crashed_writer(tmp_path, 21)  # 16 durable in two parts, 5 only in memory
    report = repair_dataset(tmp_path)
    assert report.actions == ["compacted 2 part(s) of garden-01 into 1 shard(s)"]
    assert report.exit_code == 0
    assert validate_dataset(tmp_path).problems == []
    assert len(load_frames(tmp_path, pixels="none")) == 16


def test_a_partial_part_is_removed_and_its_frames_counted(tmp_path: Path) -> None:
    crashed_writer(tmp_path, 16)
    adir = acquisition_dir(tmp_path, "garden-01")
    part = adir / "part-00000008.parquet"
    (adir / "part-00000008.parquet.8.tmp").write_bytes(part.read_bytes()[:300])
    part.unlink()
    report = repair_dataset(tmp_path)
    assert report.actions == [
        "removed partial acquisitions/garden-01/part-00000008.parquet.8.tmp: 8 frames lost",
        "compacted 1 part(s) of garden-01 into 1 shard(s)",
    ]
    assert (report.lost_frames, report.exit_code) == (8, 3)
    assert validate_dataset(tmp_path).problems == []


def test_a_complete_temporary_part_is_kept(tmp_path: Path) -> None:
    crashed_writer(tmp_path, 16)
    adir = acquisition_dir(tmp_path, "garden-01")
    os.replace(adir / "part-00000008.parquet", adir / "part-00000008.parquet.8.tmp")
    report = repair_dataset(tmp_path)
    assert report.actions[0] == (
        "kept complete acquisitions/garden-01/part-00000008.parquet.8.tmp as part-00000008.parquet"
    )
    assert (report.exit_code, report.frames) == (0, 16)


def test_a_crash_during_compaction_keeps_each_frame_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    w = AcquisitionWriter.create(tmp_path, "garden", config=WriterConfig(durable_frames=8))
    w.append(synthetic_batch(24))

    def die(*args: object) -> None:
        raise SystemExit("killed between the shard and the manifest")

    monkeypatch.setattr(writer_module, "write_manifest", die)
    with pytest.raises(SystemExit):
        w.close()
    monkeypatch.undo()
    adir = acquisition_dir(tmp_path, "garden-01")
    assert sorted(p.name for p in adir.iterdir()) == [
        "part-00000000.parquet",
        "part-00000008.parquet",
        "part-00000016.parquet",
        "shard-0000.parquet",
    ]
    report = repair_dataset(tmp_path)
    assert report.exit_code == 0
    assert report.actions[:3] == [
        f"removing acquisitions/garden-01/part-{i:08d}.parquet (already in a shard)"
        for i in (0, 8, 16)
    ]
    assert sorted(p.name for p in adir.iterdir()) == ["shard-0000.parquet"]
    assert validate_dataset(tmp_path).problems == []
    assert len(load_frames(tmp_path, pixels="none")) == 24


def test_a_lost_manifest_is_rebuilt_from_the_shards(dataset: Path) -> None:
    before = Manifest.read(dataset)
    (dataset / MANIFEST_FILE).unlink()
    report = repair_dataset(dataset)
    assert report.exit_code == 0
    after = Manifest.read(dataset)
    assert [a.id for a in after.acquisitions] == sorted(a.id for a in before.acquisitions)
    assert {a.id: a.shards for a in after.acquisitions} == {
        a.id: a.shards for a in before.acquisitions
    }
    assert after.sensor == before.sensor
    assert validate_dataset(dataset).problems == []


def test_a_corrupt_manifest_is_moved_aside_and_rebuilt(dataset: Path) -> None:
    (dataset / MANIFEST_FILE).write_text("{")
    report = repair_dataset(dataset)
    assert report.actions[0].startswith("moved unreadable manifest aside to manifest.json.corrupt")
    assert (dataset / "manifest.json.corrupt").read_text() == "{"
    assert (report.frames, report.exit_code) == (150, 0)
    assert validate_dataset(dataset).errors == []


def test_a_complete_temporary_manifest_is_kept(dataset: Path) -> None:
    os.replace(dataset / MANIFEST_FILE, dataset / "manifest.json.0.tmp")
    report = repair_dataset(dataset)
    assert report.actions == ["kept complete manifest.json.0.tmp as manifest.json"]
    assert validate_dataset(dataset).problems == []


def test_a_crash_before_the_first_manifest_leaves_nothing_to_keep(tmp_path: Path) -> None:
    (tmp_path / ".manifest.lock").touch()
    (tmp_path / "manifest.json.0.tmp").write_text('{"format": "todo-thermal-od')
    (tmp_path / "acquisitions/garden-01").mkdir(parents=True)
    (tmp_path / "acquisitions/garden-01/.writer.lock").touch()
    report = repair_dataset(tmp_path)
    assert report.exit_code == 0 and report.frames == 0
    assert report.actions[-1].startswith("no frame was ever written")
    assert not (tmp_path / "acquisitions").exists() or not any(
        (tmp_path / "acquisitions").iterdir()
    )
    with AcquisitionWriter.create(tmp_path, "garden") as w:  # the directory is usable again
        w.append(synthetic_batch(8))
    assert validate_dataset(tmp_path).problems == []


def test_repair_keeps_keys_it_does_not_know_and_says_nothing_when_nothing_changed(
    dataset: Path,
) -> None:
    import json

    path = dataset / MANIFEST_FILE
    data = json.loads(path.read_text())
    data["license"] = "CC-BY-4.0"
    path.write_text(json.dumps(data))
    report = repair_dataset(dataset)
    assert (report.actions, report.exit_code) == ([], 0)
    assert json.loads(path.read_text())["license"] == "CC-BY-4.0"
    data["acquisitions"][0]["frames"] = 41
    data["acquisitions"][0]["shards"][0]["frames"] = 41
    path.write_text(json.dumps(data))
    report = repair_dataset(dataset)
    assert report.actions == ["rewrote manifest.json to match the files: lab-01 (41 -> 40 frames)"]
    assert json.loads(path.read_text())["license"] == "CC-BY-4.0"


def test_a_corrupt_shard_is_moved_aside_and_its_frames_counted(dataset: Path) -> None:
    shard = dataset / "acquisitions/garden-02/shard-0000.parquet"
    shard.write_bytes(b"garbage")
    report = repair_dataset(dataset)
    assert report.actions[0].startswith(
        "moved acquisitions/garden-02/shard-0000.parquet aside to shard-0000.parquet.corrupt: "
    )
    assert report.actions[1] == "removed garden-02 from the manifest: it holds no frames"
    assert (report.lost_frames, report.exit_code) == (50, 3)
    assert [p.code for p in validate_dataset(dataset).problems] == ["unlisted-file"]
    assert repair_dataset(dataset).actions == []  # a second repair has nothing to do


def test_a_deleted_shard_counts_as_lost(dataset: Path) -> None:
    (dataset / "acquisitions/lab-01/shard-0000.parquet").unlink()
    report = repair_dataset(dataset)
    assert "acquisitions/lab-01/shard-0000.parquet is missing: 40 frames lost" in report.actions
    assert (report.lost_frames, report.frames, report.exit_code) == (40, 110, 3)


def test_an_unlisted_acquisition_is_added_from_its_shards(dataset: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    AcquisitionWriter.create(other, "kitchen").close()
    with AcquisitionWriter.create(other, "kitchen") as w:
        w.append(synthetic_batch(9))
    shutil.copytree(other / "acquisitions/kitchen-02", dataset / "acquisitions/kitchen-02")
    report = repair_dataset(dataset)
    assert "added kitchen-02 to the manifest from its shards" in report.actions
    assert Manifest.read(dataset).acquisition("kitchen-02").frames == 9
    assert validate_dataset(dataset).problems == []


def test_repair_fails_when_nothing_can_be_rebuilt(tmp_path: Path) -> None:
    with pytest.raises(RepairError, match="no such directory"):
        repair_dataset(tmp_path / "nowhere")
    (tmp_path / "acquisitions/lab-01").mkdir(parents=True)
    (tmp_path / "acquisitions/lab-01/shard-0000.parquet").write_bytes(b"junk")
    with pytest.raises(RepairError, match="no readable manifest and no readable shard"):
        repair_dataset(tmp_path)


def test_repair_refuses_an_acquisition_being_written(tmp_path: Path) -> None:
    with AcquisitionWriter.create(tmp_path, "lab") as w:
        w.append(synthetic_batch(8))
        before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
        with pytest.raises(RepairError, match="being written by another process"):
            repair_dataset(tmp_path)
        assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_repair_refuses_overlapping_files(dataset: Path) -> None:
    adir = dataset / "acquisitions/garden-01"
    shutil.copy(adir / "shard-0000.parquet", adir / "shard-0001.parquet")
    with pytest.raises(RepairError, match="overlapping frames"):
        repair_dataset(dataset)


def test_a_crash_during_compaction_with_a_short_part_keeps_each_frame_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = WriterConfig(durable_frames=8, shard_frames=16)
    w = AcquisitionWriter.create(tmp_path, "garden", config=config)
    batch = synthetic_batch(30)
    w.append(batch.slice(0, 5))
    w.flush()  # a short part, as after a stalled camera: parts of 5, 8, 8, 8, 1 frames
    w.append(batch.slice(5, 30))

    def die(*args: object) -> None:
        raise SystemExit("killed between the shards and the manifest")

    monkeypatch.setattr(writer_module, "write_manifest", die)
    with pytest.raises(SystemExit):
        w.close()
    monkeypatch.undo()
    report = repair_dataset(tmp_path)
    assert report.exit_code == 0
    assert validate_dataset(tmp_path).problems == []
    frames = load_frames(tmp_path, pixels="raw")
    assert frames.pixels is not None
    np.testing.assert_array_equal(frames.pixels, batch.pixels)


def test_resume_after_a_crash_that_left_no_frame(tmp_path: Path) -> None:
    crashed_writer(tmp_path, 3)  # nothing durable
    with AcquisitionWriter.resume(tmp_path, "garden-01") as w:
        w.append(synthetic_batch(8))
    assert Manifest.read(tmp_path).acquisition("garden-01").frames == 8
    assert validate_dataset(tmp_path).problems == []


def test_resume_after_a_crash_recovers_first(tmp_path: Path) -> None:
    crashed_writer(tmp_path, 20)  # 16 durable
    with AcquisitionWriter.resume(tmp_path, "garden-01") as w:
        assert w._next_index == 16
        w.append(synthetic_batch(4, first_index=16, t0_ns=2 * 10**18))
    assert Manifest.read(tmp_path).acquisition("garden-01").frames == 20
    # The pause between the crash and the resume shows as dropped frames, nothing else.
    assert [p.code for p in validate_dataset(tmp_path).problems] == ["frame-drops"]
