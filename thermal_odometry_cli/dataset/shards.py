"""Parquet shards: the Arrow schema of a frame row, verified reads and writes, compaction.

Each shard file is self-describing: besides its rows it carries, in the Parquet
key-value metadata, the acquisition header and the sensor settings, so the
manifest can be rebuilt from the shards alone (``todo repair``). Compacting
parts into shards is shared by the writer (on close) and by ``todo repair``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from thermal_odometry_cli.dataset.files import atomic_write, sha256_file
from thermal_odometry_cli.dataset.schema import (
    COLS,
    FORMAT_VERSION,
    NO_SEGMENT,
    PIXELS,
    RAW_SHAPE,
    ROWS,
    SHARD_FILE,
    SHARD_RE,
    UNITS,
    AcquisitionRecord,
    FrameBatch,
    Manifest,
    ShardRecord,
    acquisition_dir,
    strict_json_dumps,
)
from thermal_odometry_cli.errors import DatasetError, ShardError

PIXELS_TYPE = pa.list_(pa.int16(), PIXELS)

FRAME_SCHEMA = pa.schema(
    [
        pa.field("acquisition_id", pa.string(), nullable=False),
        pa.field("environment", pa.string(), nullable=False),
        pa.field("frame_index", pa.int64(), nullable=False),
        pa.field(
            "timestamp_ns", pa.int64(), nullable=False, metadata={"unit": UNITS["timestamp_ns"]}
        ),
        pa.field(
            "sensor_temp", pa.int16(), nullable=False, metadata={"unit": UNITS["sensor_temp"]}
        ),
        pa.field(
            "pixels",
            PIXELS_TYPE,
            nullable=False,
            metadata={"unit": UNITS["pixels"], "shape": f"{ROWS},{COLS}"},
        ),
        pa.field("speed_dps", pa.float32(), nullable=False, metadata={"unit": UNITS["speed_dps"]}),
        pa.field("angle_deg", pa.float32(), nullable=False, metadata={"unit": UNITS["angle_deg"]}),
        pa.field("segment_id", pa.int32(), nullable=True),
    ]
)
"""One row per frame. ``segment_id`` is null for frames outside constant-speed passes."""

COLUMNS = tuple(FRAME_SCHEMA.names)

RAW_FIELD = pa.field(
    "raw_words",
    pa.list_(pa.uint16(), RAW_SHAPE[0] * RAW_SHAPE[1]),
    nullable=True,
    metadata={
        "shape": f"{RAW_SHAPE[0]},{RAW_SHAPE[1]}",
        "what": "a bare MLX90640's raw subpage words the pixels were computed from "
        "(subpage 0, then 1; the EEPROM is the manifest's sensor.eeprom)",
    },
)
"""The optional column of a recording from a bare sensor (docs/data-format.md)."""
RAW_SCHEMA = FRAME_SCHEMA.append(RAW_FIELD)

META_KIND = b"todo.kind"
META_VERSION = b"todo.format_version"
META_ACQUISITION = b"todo.acquisition"
META_DATASET = b"todo.dataset"
META_RANGE = b"todo.frames"

WRITE_OPTIONS: dict[str, Any] = {
    "compression": "zstd",
    "compression_level": 3,
    "write_page_checksum": True,
    "use_dictionary": ["acquisition_id", "environment"],
    "write_statistics": ["frame_index", "timestamp_ns", "speed_dps", "segment_id"],
}


@dataclass(frozen=True)
class ShardMeta:
    """What a shard says about itself in its key-value metadata."""

    kind: str  # "part" or "shard"
    acquisition: dict[str, Any]
    dataset: dict[str, Any]
    frames: int
    first_index: int
    last_index: int


def batch_to_table(batch: FrameBatch, acquisition_id: str, environment: str) -> pa.Table:
    """Build the Arrow table of a batch (frame_index must be set)."""
    assert batch.frame_index is not None
    n = len(batch)
    flat = pa.array(np.ascontiguousarray(batch.pixels).reshape(-1), type=pa.int16())
    seg = batch.segment_id
    return pa.Table.from_arrays(
        [
            pa.array([acquisition_id] * n, type=pa.string()),
            pa.array([environment] * n, type=pa.string()),
            pa.array(batch.frame_index, type=pa.int64()),
            pa.array(batch.timestamp_ns, type=pa.int64()),
            pa.array(batch.sensor_temp, type=pa.int16()),
            pa.FixedSizeListArray.from_arrays(flat, PIXELS),
            pa.array(batch.speed_dps, type=pa.float32()),
            pa.array(batch.angle_deg, type=pa.float32()),
            pa.array(seg, type=pa.int32(), mask=seg == NO_SEGMENT),
            *(
                []
                if batch.raw_words is None
                else [
                    pa.FixedSizeListArray.from_arrays(
                        pa.array(np.ascontiguousarray(batch.raw_words).reshape(-1), pa.uint16()),
                        RAW_SHAPE[0] * RAW_SHAPE[1],
                    )
                ]
            ),
        ],
        schema=FRAME_SCHEMA if batch.raw_words is None else RAW_SCHEMA,
    )


def table_to_batch(table: pa.Table) -> FrameBatch:
    """The inverse of :func:`batch_to_table` (copies nothing it need not)."""
    pix = table.column("pixels").combine_chunks()
    n = table.num_rows
    values = pix.values.to_numpy(zero_copy_only=False) if n else np.zeros(0, np.int16)
    seg = table.column("segment_id").fill_null(NO_SEGMENT).to_numpy()
    raw = None
    if RAW_FIELD.name in table.column_names:
        col = table.column(RAW_FIELD.name).combine_chunks()
        raw = col.values.to_numpy(zero_copy_only=False).reshape(n, *RAW_SHAPE)
    return FrameBatch(
        pixels=values.reshape(n, ROWS, COLS),
        timestamp_ns=table.column("timestamp_ns").to_numpy(),
        sensor_temp=table.column("sensor_temp").to_numpy(),
        speed_dps=table.column("speed_dps").to_numpy(),
        angle_deg=table.column("angle_deg").to_numpy(),
        segment_id=seg.astype(np.int32),
        frame_index=table.column("frame_index").to_numpy(),
        raw_words=raw,
    )


def write_shard(
    root: Path,
    path: Path,
    table: pa.Table,
    *,
    kind: str,
    acquisition: dict[str, Any],
    dataset: dict[str, Any],
) -> ShardRecord:
    """Atomically write a verified-on-read Parquet file and return its manifest record.

    Args:
        root: The dataset root (the record's path is relative to it).
        path: Final path of the file.
        table: Rows in :data:`FRAME_SCHEMA`, frame indices increasing.
        kind: ``part`` (a durable unit) or ``shard`` (compacted).
        acquisition: The acquisition header stored in the file.
        dataset: The dataset header (sensor settings) stored in the file.
    """
    idx = table.column("frame_index")
    first, last = int(idx[0].as_py()), int(idx[-1].as_py())
    meta = {
        META_KIND: kind.encode(),
        META_VERSION: str(FORMAT_VERSION).encode(),
        META_ACQUISITION: strict_json_dumps(acquisition, "acquisition", sort_keys=True).encode(),
        META_DATASET: strict_json_dumps(dataset, "dataset", sort_keys=True).encode(),
        META_RANGE: json.dumps([table.num_rows, first, last]).encode(),
    }
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), **meta})
    atomic_write(
        path,
        lambda f: pq.write_table(table, f, row_group_size=max(table.num_rows, 1), **WRITE_OPTIONS),
        frames=table.num_rows,
    )
    return ShardRecord(
        path=path.relative_to(root).as_posix(),
        frames=table.num_rows,
        first_index=first,
        last_index=last,
        sha256=sha256_file(path),
        bytes=path.stat().st_size,
    )


def _describe_unreadable(path: Path, error: Exception) -> str:
    """Say in words why a file is not a readable Parquet file."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(4)
            f.seek(max(size - 4, 0))
            tail = f.read(4)
    except OSError as e:
        return f"cannot be read: {e.strerror}"
    if size == 0:
        return "is empty (0 bytes)"
    if head != b"PAR1":
        return "is not a Parquet file (no PAR1 magic at the start)"
    if tail != b"PAR1":
        return f"is a truncated Parquet file ({size} bytes, no footer)"
    return f"is a corrupt Parquet file ({error})"


def check_schema(schema: pa.Schema) -> list[str]:
    """Differences between a file's schema and :data:`FRAME_SCHEMA`, in words."""
    problems = []
    for f in FRAME_SCHEMA:
        i = schema.get_field_index(f.name)
        if i < 0:
            problems.append(f"missing column {f.name!r}")
        elif not schema.field(i).type.equals(f.type):
            problems.append(f"column {f.name!r} is {schema.field(i).type}, expected {f.type}")
    i = schema.get_field_index(RAW_FIELD.name)
    if i >= 0 and not schema.field(i).type.equals(RAW_FIELD.type):
        problems.append(f"column 'raw_words' is {schema.field(i).type}, expected {RAW_FIELD.type}")
    extra = sorted(set(schema.names) - set(FRAME_SCHEMA.names) - {RAW_FIELD.name})
    if extra:
        problems.append(f"unexpected column(s) {', '.join(map(repr, extra))}")
    return problems


def read_meta(path: Path) -> tuple[ShardMeta, pa.Schema]:
    """Read and check a shard's footer, without reading its rows.

    Raises:
        ShardError: when the file is unreadable, has the wrong schema or lacks metadata.
    """
    try:
        pf = pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as e:
        raise ShardError(f"{path} {_describe_unreadable(path, e)}") from None
    schema = pf.schema_arrow
    problems = check_schema(schema)
    if problems:
        raise ShardError(f"{path} has the wrong schema: {'; '.join(problems)}")
    md = schema.metadata or {}
    try:
        version = int(md[META_VERSION])
        frames, first, last = (int(v) for v in json.loads(md[META_RANGE]))
        meta = ShardMeta(
            kind=md[META_KIND].decode(),
            acquisition=json.loads(md[META_ACQUISITION]),
            dataset=json.loads(md[META_DATASET]),
            frames=frames,
            first_index=first,
            last_index=last,
        )
        if not (isinstance(meta.acquisition, dict) and isinstance(meta.dataset, dict)):
            raise TypeError("todo.acquisition and todo.dataset must be JSON objects")
        if meta.kind not in ("part", "shard"):
            raise ValueError(f"todo.kind is {meta.kind!r}")
    except (KeyError, ValueError, TypeError, RecursionError) as e:
        raise ShardError(
            f"{path} lacks valid todo metadata ({e}); it was not written by todo"
        ) from None
    if version != FORMAT_VERSION:
        raise ShardError(f"{path} is format version {version}, expected {FORMAT_VERSION}")
    if pf.metadata.num_rows != meta.frames:
        raise ShardError(
            f"{path} holds {pf.metadata.num_rows} rows but its metadata says {meta.frames}"
        )
    if meta.frames == 0:
        raise ShardError(f"{path} holds no frames")
    return meta, schema


NON_NULLABLE = tuple(f.name for f in FRAME_SCHEMA if not f.nullable)


def null_columns(data: pa.Table | pa.RecordBatch) -> list[str]:
    """Columns that hold nulls where the format allows none (pixel values included)."""
    bad = [c for c in NON_NULLABLE if c in data.column_names and data.column(c).null_count]
    if "pixels" in data.column_names and "pixels" not in bad:
        pix = data.column("pixels")
        chunks = pix.chunks if isinstance(pix, pa.ChunkedArray) else [pix]
        if any(ch.flatten().null_count or len(ch.flatten()) != len(ch) * PIXELS for ch in chunks):
            bad.append("pixels")
    return bad


def read_table(path: Path, columns: list[str] | None = None) -> pa.Table:
    """Read a shard's rows, verifying page checksums.

    Raises:
        ShardError: when the file is unreadable or its pages are corrupt.
    """
    try:
        return pq.read_table(
            path, columns=columns, page_checksum_verification=True, use_threads=False
        )
    except (pa.ArrowException, OSError) as e:
        raise ShardError(f"{path} {_describe_unreadable(path, e)}") from None


def iter_batches(
    path: Path, columns: list[str], batch_size: int = 1024
) -> Iterator[pa.RecordBatch]:
    """Stream a shard's rows in small batches, verifying page checksums.

    Small batches keep the decoder's transient memory to a few MB, whatever
    the shard's size (the reader's peak-memory budget depends on it).

    Raises:
        ShardError: when the file is unreadable or its pages are corrupt.
    """
    try:
        pf = pq.ParquetFile(path, page_checksum_verification=True)
        yield from pf.iter_batches(batch_size=batch_size, columns=columns, use_threads=False)
    except (pa.ArrowException, OSError) as e:
        raise ShardError(f"{path} {_describe_unreadable(path, e)}") from None


def read_verified(path: Path) -> tuple[ShardMeta, pa.Table]:
    """Read a whole shard and check that its rows agree with its own metadata.

    Raises:
        ShardError: when anything about the file is wrong.
    """
    meta, _ = read_meta(path)
    table = read_table(path)
    nulls = null_columns(table)
    if nulls:
        raise ShardError(f"{path} has null values in {', '.join(nulls)}")
    idx = table.column("frame_index").to_numpy()
    if len(idx) != meta.frames or (
        len(idx) and (int(idx[0]) != meta.first_index or int(idx[-1]) != meta.last_index)
    ):
        raise ShardError(f"{path}: frame indices disagree with the file's metadata")
    if len(idx) > 1 and not bool(np.all(np.diff(idx) > 0)):
        raise ShardError(f"{path}: frame indices are not strictly increasing")
    return meta, table


SHARD_FRAMES = 16384
"""The most frames in one compacted shard, unless the writer is configured otherwise."""


def acquisition_header(record: AcquisitionRecord) -> dict[str, Any]:
    """The part of an acquisition record that every one of its files carries."""
    return {
        "id": record.id,
        "environment": record.environment,
        "index": record.index,
        "speeds_dps": list(record.speeds_dps),
        "max_speed_dps": record.max_speed_dps,
        "started_utc": record.started_utc,
        "source": record.source,
    }


def dataset_header(manifest: Manifest) -> dict[str, Any]:
    """The dataset-level facts every file carries (to rebuild a lost manifest).

    It leaves out when the dataset was created, so that the same frames give
    byte-identical files (the simulator relies on it).
    """
    d = manifest.to_dict()
    for key in ("acquisitions", "created_utc"):
        d.pop(key)
    return d


def next_shard_seq(adir: Path) -> int:
    """The sequence number of the next shard in an acquisition's directory (0 for the first)."""
    seqs = [int(m.group(1)) for p in adir.iterdir() if (m := SHARD_RE.match(p.name))]
    return max(seqs, default=-1) + 1


def compact(
    root: Path,
    record: AcquisitionRecord,
    manifest: Manifest,
    parts: list[Path],
    *,
    first_seq: int,
    shard_frames: int = SHARD_FRAMES,
) -> list[ShardRecord]:
    """Join part files into shards of at most ``shard_frames`` frames.

    The parts are left in place: the caller deletes them once the manifest
    lists the shards.

    Args:
        root: The dataset root.
        record: The acquisition the parts belong to.
        manifest: The dataset's manifest (for the header each shard carries).
        parts: The part files, in any order.
        first_seq: The first new shard's sequence number (see :func:`next_shard_seq`).
        shard_frames: The most frames in one shard (whole parts only, so a
            shard may hold fewer).

    Returns:
        The new shards' records, in frame order.

    Raises:
        ShardError: a part does not verify.
        DatasetError: a shard of that name exists already.
    """
    if not parts:
        return []
    # Whole parts only: a part never straddles two shards, so after a crash during
    # compaction every part is either inside a finished shard or in none.
    groups: list[list[pa.Table]] = []
    size = 0
    for p in sorted(parts):
        table = read_verified(p)[1].replace_schema_metadata(None)
        if not groups or size + table.num_rows > shard_frames:
            groups.append([])
            size = 0
        groups[-1].append(table)
        size += table.num_rows
    out = []
    adir = acquisition_dir(root, record.id)
    for k, group in enumerate(groups):
        path = adir / SHARD_FILE.format(seq=first_seq + k)
        if path.exists():
            raise DatasetError(f"{path} exists already, not overwriting")
        rec = write_shard(
            root,
            path,
            pa.concat_tables(group),
            kind="shard",
            acquisition=acquisition_header(record),
            dataset=dataset_header(manifest),
        )
        out.append(rec)
    return out
