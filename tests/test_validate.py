"""`todo validate` on a corpus of broken datasets: each reports the right problem."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from thermal_odometry_cli.dataset.files import sha256_file
from thermal_odometry_cli.dataset.schema import MANIFEST_FILE
from thermal_odometry_cli.dataset.shards import read_verified, write_shard
from thermal_odometry_cli.dataset.validate import validate_dataset

SHARD = "acquisitions/garden-01/shard-0000.parquet"


def edit_manifest(root: Path, change: Callable[[dict[str, Any]], None]) -> None:
    path = root / MANIFEST_FILE
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def acq(data: dict[str, Any], acq_id: str = "garden-01") -> dict[str, Any]:
    return next(a for a in data["acquisitions"] if a["id"] == acq_id)


def rewrite_shard(root: Path, change: Callable[[dict[str, np.ndarray]], None]) -> None:
    """Rewrite garden-01's shard with changed columns, keeping the manifest in step."""
    path = root / SHARD
    meta, table = read_verified(path)
    cols = {name: table.column(name).combine_chunks() for name in table.column_names}
    arrays = {
        k: (
            v.flatten().to_numpy().reshape(len(v), 24, 32).copy()
            if k == "pixels"
            else v.to_numpy(zero_copy_only=False).copy()
        )
        for k, v in cols.items()
        if k not in ("acquisition_id", "environment", "segment_id")
    }
    arrays["segment_id"] = cols["segment_id"].fill_null(-1).to_numpy().copy()
    change(arrays)
    n = len(arrays["frame_index"])
    seg = arrays["segment_id"]
    new = pa.Table.from_arrays(
        [
            pa.array(["garden-01"] * n),
            pa.array(["garden"] * n),
            pa.array(arrays["frame_index"], pa.int64()),
            pa.array(arrays["timestamp_ns"], pa.int64()),
            pa.array(arrays["sensor_temp"], pa.int16()),
            pa.FixedSizeListArray.from_arrays(
                pa.array(arrays["pixels"].reshape(-1), pa.int16()), 768
            ),
            pa.array(arrays["speed_dps"], pa.float32()),
            pa.array(arrays["angle_deg"], pa.float32()),
            pa.array(seg, pa.int32(), mask=seg == -1),
        ],
        schema=table.schema,
    )
    rec = write_shard(
        root, path, new, kind="shard", acquisition=meta.acquisition, dataset=meta.dataset
    )

    def fix(data: dict[str, Any]) -> None:
        a = acq(data)
        s = a["shards"][0]
        s.update(
            frames=rec.frames,
            first_index=rec.first_index,
            last_index=rec.last_index,
            sha256=rec.sha256,
            bytes=rec.bytes,
        )
        a["frames"] = rec.frames

    edit_manifest(root, fix)


def relist(root: Path) -> None:
    """Make the manifest's sha256 and size of the shard match the file again."""
    path = root / SHARD

    def fix(data: dict[str, Any]) -> None:
        acq(data)["shards"][0].update(sha256=sha256_file(path), bytes=max(path.stat().st_size, 1))

    edit_manifest(root, fix)


def set_col(name: str, index: int | slice, value: Any) -> Callable[[dict[str, np.ndarray]], None]:
    def change(a: dict[str, np.ndarray]) -> None:
        a[name][index] = value

    return change


def drop_rows(rows: slice) -> Callable[[dict[str, np.ndarray]], None]:
    def change(a: dict[str, np.ndarray]) -> None:
        for k in a:
            a[k] = np.delete(a[k], rows, axis=0)

    return change


def wrong_schema(root: Path) -> None:
    pq.write_table(pa.table({"frame": [1, 2, 3]}), root / SHARD)
    relist(root)


def write_bytes(data: bytes) -> Callable[[Path], None]:
    def change(root: Path) -> None:
        (root / SHARD).write_bytes(data)
        relist(root)

    return change


def truncate(root: Path) -> None:
    path = root / SHARD
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    relist(root)


def duplicate_acquisition(data: dict[str, Any]) -> None:
    data["acquisitions"].append(dict(acq(data, "lab-01")))


def frames_disagree(data: dict[str, Any]) -> None:
    a = acq(data)
    a["frames"] += 1
    a["shards"][0]["frames"] += 1
    a["shards"][0]["last_index"] += 1


def with_nulls(column: str) -> Callable[[Path], None]:
    """Rewrite garden-01's shard with a null in ``column`` (the schema marks it non-null)."""

    def change(root: Path) -> None:
        path = root / SHARD
        table = pq.read_table(path)
        i = table.schema.get_field_index(column)
        col = table.column(column).combine_chunks()
        mask = np.zeros(len(col), bool)
        mask[3] = True
        if column == "pixels":
            flat = col.flatten().to_numpy().copy()
            values = pa.array(flat, pa.int16(), mask=np.arange(len(flat)) == 100)
            arr: pa.Array = pa.FixedSizeListArray.from_arrays(values, 768)
        else:
            arr = pa.array(col.to_numpy(zero_copy_only=False), col.type, mask=mask)
        field = pa.field(column, col.type, nullable=True)
        table = table.set_column(i, field, arr).replace_schema_metadata(table.schema.metadata)
        pq.write_table(table, path)
        relist(root)

    return change


def bad_shard_metadata(root: Path) -> None:
    path = root / SHARD
    table = pq.read_table(path)
    md = dict(table.schema.metadata)
    md[b"todo.acquisition"] = b"[1, 2]"
    pq.write_table(table.replace_schema_metadata(md), path)
    relist(root)


def zero_rows(root: Path) -> None:
    path = root / SHARD
    table = pq.read_table(path)
    md = dict(table.schema.metadata)
    md[b"todo.frames"] = b"[0, 0, 0]"
    pq.write_table(table.slice(0, 0).replace_schema_metadata(md), path)
    relist(root)


def shard_is_a_directory(root: Path) -> None:
    (root / SHARD).unlink()
    (root / SHARD).mkdir()


def shard_in_a_subdirectory(root: Path) -> None:
    sub = root / "spare"
    sub.mkdir()
    os.replace(root / SHARD, sub / "shard-0000.parquet")
    edit_manifest(root, lambda d: acq(d)["shards"][0].update(path="spare/shard-0000.parquet"))


def deeply_nested(root: Path) -> None:
    (root / MANIFEST_FILE).write_text("[" * 100_000 + "]" * 100_000)


def _two_shards_overlapping(root: Path) -> None:
    """garden-01 as two shards whose index ranges go back (each fine on its own)."""
    path = root / SHARD
    meta, table = read_verified(path)
    second = path.with_name("shard-0001.parquet")
    rec = write_shard(
        root,
        second,
        table.slice(20, 20),
        kind="shard",
        acquisition=meta.acquisition,
        dataset=meta.dataset,
    )

    def add(data: dict[str, Any]) -> None:
        a = acq(data)
        a["shards"].append(rec.to_dict())
        a["frames"] += rec.frames

    edit_manifest(root, add)


BROKEN: dict[str, tuple[Callable[[Path], None], set[str]]] = {
    "manifest missing": (lambda r: (r / MANIFEST_FILE).unlink(), {"manifest"}),
    "manifest unreadable": (lambda r: (r / MANIFEST_FILE).write_text("{oops"), {"manifest"}),
    "manifest invalid": (
        lambda r: edit_manifest(r, lambda d: d["sensor"].update(fps=-1)),
        {"manifest"},
    ),
    "shard missing": (lambda r: (r / SHARD).unlink(), {"missing-shard"}),
    "sha256 differs": (
        lambda r: edit_manifest(r, lambda d: acq(d)["shards"][0].update(sha256="0" * 64)),
        {"sha256-mismatch"},
    ),
    "wrong schema": (wrong_schema, {"wrong-schema"}),
    "truncated": (truncate, {"truncated-file"}),
    "empty": (write_bytes(b""), {"empty-file"}),
    "random bytes": (write_bytes(np.random.default_rng(0).bytes(5000)), {"not-parquet"}),
    "frame counts disagree": (
        lambda r: edit_manifest(r, frames_disagree),
        {"frame-count", "index-range"},
    ),
    "duplicate frame index": (
        lambda r: rewrite_shard(r, set_col("frame_index", slice(5, 60), np.arange(4, 59))),
        {"duplicate-index"},
    ),
    "decreasing frame index": (_two_shards_overlapping, {"decreasing-index", "timestamp-order"}),
    "timestamps not increasing": (
        lambda r: rewrite_shard(r, set_col("timestamp_ns", 9, 0)),
        {"timestamp-order"},
    ),
    "wrong frame rate": (
        lambda r: rewrite_shard(
            r, lambda a: a.update(timestamp_ns=a["timestamp_ns"][0] + np.arange(60) * 62_500_000)
        ),
        {"frame-rate"},
    ),
    "pixels out of range": (
        lambda r: rewrite_shard(r, set_col("pixels", (3, 0, 0), 31000)),
        {"pixel-range"},
    ),
    "dead frame": (lambda r: rewrite_shard(r, set_col("pixels", 7, 2500)), {"dead-frame"}),
    "NaN label": (lambda r: rewrite_shard(r, set_col("speed_dps", 2, np.nan)), {"nan"}),
    "NaN angle": (lambda r: rewrite_shard(r, set_col("angle_deg", 2, np.inf)), {"nan"}),
    "label beyond the speed range": (
        lambda r: rewrite_shard(r, set_col("speed_dps", 13, 250.0)),
        {"speed-range"},
    ),
    "segment disagrees on speed": (
        lambda r: rewrite_shard(r, set_col("speed_dps", 4, 23.0)),
        {"segment-speed"},
    ),
    "segment speed not scheduled": (
        lambda r: rewrite_shard(r, set_col("speed_dps", slice(0, 12), 30.0)),
        {"segment-not-scheduled"},
    ),
    "duplicate acquisition ids": (
        lambda r: edit_manifest(r, duplicate_acquisition),
        {"duplicate-acquisition"},
    ),
    "unknown environment": (
        lambda r: edit_manifest(
            r, lambda d: d.update(environments=["dining", "kitchen", "garden"])
        ),
        {"unknown-environment"},
    ),
    "null pixel value": (with_nulls("pixels"), {"null-values"}),
    "null frame index": (with_nulls("frame_index"), {"null-values"}),
    "null timestamp": (with_nulls("timestamp_ns"), {"null-values"}),
    "null speed": (with_nulls("speed_dps"), {"null-values"}),
    "null acquisition id": (with_nulls("acquisition_id"), {"null-values"}),
    "shard metadata not an object": (bad_shard_metadata, {"bad-metadata"}),
    "zero-row shard": (zero_rows, {"empty-shard"}),
    "shard is a directory": (shard_is_a_directory, {"not-a-file"}),
    "shard outside its acquisition directory": (
        shard_in_a_subdirectory,
        {"shard-outside-acquisition"},
    ),
    "deeply nested manifest": (deeply_nested, {"manifest"}),
    "format version not an integer": (
        lambda r: edit_manifest(r, lambda d: d.update(format_version=True)),
        {"manifest"},
    ),
    "units not an object": (lambda r: edit_manifest(r, lambda d: d.update(units=5)), {"manifest"}),
    "id disagrees with its environment": (
        lambda r: edit_manifest(r, lambda d: acq(d, "lab-01").update(environment="kitchen")),
        {"manifest"},
    ),
    "source disagrees with the dataset": (
        lambda r: edit_manifest(r, lambda d: acq(d).update(source="simulated")),
        {"source-mismatch"},
    ),
    "interrupted recording": (
        lambda r: edit_manifest(r, lambda d: acq(d).update(status="recording")),
        {"not-closed"},
    ),
}


def test_a_clean_dataset_passes(dataset: Path) -> None:
    report = validate_dataset(dataset)
    assert report.problems == []
    assert report.ok(strict=True)
    assert (report.acquisitions, report.frames) == (3, 150)


@pytest.mark.parametrize("case", list(BROKEN))
def test_each_broken_dataset_reports_its_problem(dataset: Path, case: str) -> None:
    break_it, codes = BROKEN[case]
    break_it(dataset)
    report = validate_dataset(dataset)
    assert {p.code for p in report.problems} == codes, "\n".join(map(str, report.problems))
    assert all(p.severity == "error" for p in report.problems)
    assert not report.ok()


def test_frame_drops_are_reported_as_a_warning(dataset: Path) -> None:
    rewrite_shard(dataset, drop_rows(slice(20, 23)))
    report = validate_dataset(dataset)
    assert [str(p) for p in report.problems] == [
        "warning acquisitions/garden-01@frame 23: 3 dropped frame(s) "
        "(largest gap 500 ms, at 1/8 s per frame) [frame-drops]"
    ]
    assert report.ok() and not report.ok(strict=True)


def test_leftover_and_unlisted_files_are_warnings(dataset: Path) -> None:
    adir = dataset / "acquisitions/garden-01"
    (adir / "part-00000060.parquet.8.tmp").write_bytes(b"PAR1")
    (adir / "notes.txt").write_text("mine")
    (dataset / "acquisitions/lab-07").mkdir()
    report = validate_dataset(dataset)
    assert [str(p) for p in report.problems] == [
        "warning acquisitions/lab-07: not in the manifest and holds no frames (it has: nothing); "
        "remove it once you have looked at it [unlisted-file]",
        "warning acquisitions/garden-01/notes.txt: file not listed in the manifest [unlisted-file]",
        "warning acquisitions/garden-01/part-00000060.parquet.8.tmp: leftover temporary file "
        "(a write was interrupted); `todo repair` sorts it out [leftover-temp]",
    ]
    assert report.ok() and not report.ok(strict=True)


def test_an_unreadable_file_names_what_is_wrong_without_a_traceback(dataset: Path) -> None:
    truncate(dataset)
    (problem,) = validate_dataset(dataset).problems
    assert problem.where == SHARD
    assert problem.message.startswith("file is a truncated Parquet file (")
