"""``todo rig capture --out``: a camera's frames saved as one Parquet file, crash-safely.

A capture can run for hours, and a camera can stop answering or a person can
press Ctrl-C at any moment, so the frames are made durable as they arrive:

1. :meth:`CaptureWriter.create` refuses an output file that exists, and makes
   a spool directory beside it, ``FILE.parquet.partial/``.
2. Frames are buffered for at most ``durable_seconds`` (or ``durable_frames``
   frames), then written to the spool as one *complete* Parquet file
   (``part-NNNNNNNN.parquet``: written under a temporary name, fsynced,
   renamed into place, the directory fsynced).
3. :meth:`CaptureWriter.close` (also on a camera error or Ctrl-C, through the
   context manager) joins the parts into ``FILE.parquet``, row group by row
   group, under a temporary name in the same folder, fsynced and moved into
   place with ``os.replace``, then removes the spool.

Why a spool of complete files rather than one Parquet file growing row group
by row group: a Parquet file can be read only once its footer is written, so
a capture killed mid-way (SIGKILL, power loss, a full disk) would leave a file
that no reader opens. Each part is complete on its own: a kill loses at most
the frames of the last ``durable_seconds``, and what is left is a folder of
complete Parquet files in the same row format (``part-*.parquet``, numbered by
their first frame; a ``*.tmp`` beside them is the unit being written when the
process died). Memory holds one durable unit while capturing and one row group
while joining.

The rows are in the dataset's row format (``dataset/shards.py``), unlabelled:
speed 0, angle 0, no segment, acquisition ``capture-01``.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Protocol

import numpy as np

from thermal_odometry_cli.dataset.files import atomic_write, fsync_dir, remove_durably
from thermal_odometry_cli.dataset.schema import (
    NO_SEGMENT,
    PART_FILE,
    PART_RE,
    TEMP_RE,
    FrameBatch,
)
from thermal_odometry_cli.errors import DatasetError

CAPTURE_ID = "capture-01"
CAPTURE_ENVIRONMENT = "capture"
SPOOL_SUFFIX = ".partial"


class CaptureError(DatasetError):
    """A capture cannot be written where it was asked to go."""


class CapturedFrame(Protocol):
    """What the writer needs of a frame (:class:`thermal_odometry_cli.rig.camera.Frame`)."""

    @property
    def pixels(self) -> np.ndarray: ...

    @property
    def ta(self) -> int: ...

    @property
    def host_ns(self) -> int: ...


@dataclass(frozen=True)
class CaptureResult:
    """What a closed capture left on disk.

    Attributes:
        path: The Parquet file, or None when no frame was received (nothing written).
        frames: Frames in it.
    """

    path: Path | None
    frames: int


def spool_dir(out: Path) -> Path:
    """Where the durable parts of a capture into ``out`` are kept until it closes."""
    return out.with_name(out.name + SPOOL_SUFFIX)


class CaptureWriter:
    """Save camera frames to one Parquet file as they arrive. Use as a context manager.

    Leaving the ``with`` block, normally or by an exception (a camera error,
    Ctrl-C), closes it: every frame appended is in the output file.

    Example:
        >>> with CaptureWriter.create(Path("still.parquet")) as w:  # doctest: +SKIP
        ...     w.append(camera.read())
    """

    def __init__(
        self,
        out: Path,
        *,
        durable_frames: int,
        durable_seconds: float,
        row_group_frames: int,
        schema: Any = None,
        to_table: Callable[[Sequence[Any], int], Any] | None = None,
    ) -> None:
        self.out = out
        self.schema = schema
        self.to_table = to_table or _table
        self.spool = spool_dir(out)
        self.durable_frames = durable_frames
        self.durable_seconds = durable_seconds
        self.row_group_frames = row_group_frames
        self._buffer: list[Any] = []
        self._buffer_since = 0.0
        self._parts: list[Path] = []
        self._written = 0
        self._result: CaptureResult | None = None

    @classmethod
    def create(
        cls,
        out: Path,
        *,
        durable_frames: int = 256,
        durable_seconds: float = 1.0,
        row_group_frames: int = 16384,
        schema: Any = None,
        to_table: Callable[[Sequence[Any], int], Any] | None = None,
    ) -> CaptureWriter:
        """Start a capture into ``out`` (which must not exist).

        Args:
            out: The Parquet file to write.
            durable_frames: Most frames held in memory before they are written.
            durable_seconds: Write what is held once its oldest frame is this old.
            row_group_frames: Frames per row group of the output file.
            schema: The rows' Arrow schema (default: the dataset's frame rows; ``todo
                live --log`` writes :data:`LOG_SCHEMA`).
            to_table: ``(items, first) -> Table``: the rows of the appended items, the
                first of them the ``first``-th appended (default: camera frames,
                unlabelled, numbered from ``first``).

        Raises:
            CaptureError: ``out`` or its spool exists, or cannot be written.
        """
        if durable_frames < 1 or not durable_seconds > 0 or row_group_frames < 1:
            raise CaptureError(
                "durable_frames and row_group_frames must be >= 1 and durable_seconds > 0"
            )
        out = Path(out)
        spool = spool_dir(out)
        if out.exists():
            raise CaptureError(
                f"{out} exists already, not overwriting; pass another --out or remove it"
            )
        if spool.exists():
            raise CaptureError(
                f"{spool} holds the frames of an interrupted capture into {out.name} (each "
                "part-*.parquet in it is a complete Parquet file of its frames); move it away "
                "or pass another --out"
            )
        try:
            spool.mkdir()
            fsync_dir(spool.parent)
        except OSError as e:
            raise CaptureError(f"cannot write {out}: {e.strerror or e}") from None
        return cls(
            out,
            durable_frames=durable_frames,
            durable_seconds=durable_seconds,
            row_group_frames=row_group_frames,
            schema=schema,
            to_table=to_table,
        )

    @property
    def frames(self) -> int:
        """Frames appended so far."""
        return self._written + len(self._buffer)

    @property
    def frames_durable(self) -> int:
        """Frames already on disk (what a kill now would keep)."""
        return self._written

    def append(self, frames: Sequence[Any]) -> None:
        """Add frames; they reach the disk within ``durable_seconds``.

        Raises:
            CaptureError: the writer is closed, or the disk refuses a part.
        """
        if self._result is not None:
            raise CaptureError(f"the capture into {self.out} is closed")
        if not frames:
            self.poll()
            return
        if not self._buffer:
            self._buffer_since = time.monotonic()
        self._buffer.extend(frames)
        while len(self._buffer) >= self.durable_frames:
            self._write_part(self.durable_frames)
        self.poll()

    def poll(self) -> None:
        """Write what is held if its oldest frame is ``durable_seconds`` old."""
        if self._buffer and time.monotonic() - self._buffer_since >= self.durable_seconds:
            self._write_part(len(self._buffer))

    def _write_part(self, n: int) -> None:
        import pyarrow.parquet as pq

        from thermal_odometry_cli.dataset.shards import WRITE_OPTIONS

        head, self._buffer = self._buffer[:n], self._buffer[n:]
        self._buffer_since = time.monotonic()
        table = self.to_table(head, self._written)
        path = self.spool / PART_FILE.format(first_index=self._written)
        try:
            atomic_write(path, lambda f: pq.write_table(table, f, **WRITE_OPTIONS), frames=n)
        except OSError as e:
            self._buffer = head + self._buffer  # kept for close to try again
            raise CaptureError(f"cannot write {path}: {e.strerror or e}") from None
        self._parts.append(path)
        self._written += n

    def close(self) -> CaptureResult:
        """Write what is held, join the parts into the output file, remove the spool.

        Returns:
            Where the frames are and how many; a capture that received no frame
            writes nothing.

        Raises:
            CaptureError: the output file appeared meanwhile, or cannot be
                written; the frames stay in the spool.
        """
        if self._result is not None:
            return self._result
        if self._buffer:
            self._write_part(len(self._buffer))
        if not self._parts:
            self._remove_spool()
            self._result = CaptureResult(None, 0)
            return self._result
        if self.out.exists():
            raise CaptureError(
                f"{self.out} appeared while capturing, not overwriting; the frames are in "
                f"{self.spool}"
            )
        try:
            atomic_write(self.out, self._join, frames=self._written)
        except OSError as e:
            raise CaptureError(
                f"cannot write {self.out}: {e.strerror or e}; the frames are in {self.spool}"
            ) from None
        self._remove_spool()
        self._result = CaptureResult(self.out, self._written)
        return self._result

    def _join(self, f: BinaryIO) -> None:
        """Copy the parts into ``f`` as row groups of up to ``row_group_frames`` frames."""
        join_parts(self._parts, f, self.row_group_frames, self.schema)

    def _remove_spool(self) -> None:
        leftovers = [
            p for p in self.spool.iterdir() if PART_RE.match(p.name) or TEMP_RE.match(p.name)
        ]
        remove_durably(leftovers)
        with contextlib.suppress(OSError):  # something not ours in it: leave it
            os.rmdir(self.spool)
            fsync_dir(self.spool.parent)

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def join_parts(parts: Sequence[Path], f: BinaryIO, row_group_frames: int, schema: Any) -> None:
    """Copy complete part files into ``f`` as row groups of up to ``row_group_frames``
    rows (``schema``: theirs; None: the dataset's frame rows)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from thermal_odometry_cli.dataset.shards import FRAME_SCHEMA, WRITE_OPTIONS

    schema = FRAME_SCHEMA if schema is None else schema
    with pq.ParquetWriter(f, schema, **WRITE_OPTIONS) as writer:
        group: list[pa.Table] = []
        size = 0
        for part in parts:
            table = pq.read_table(part, page_checksum_verification=True)
            group.append(table.replace_schema_metadata(schema.metadata))
            size += table.num_rows
            if size >= row_group_frames:
                writer.write_table(pa.concat_tables(group), row_group_size=size)
                group, size = [], 0
        if group:
            writer.write_table(pa.concat_tables(group), row_group_size=size)


def _table(frames: Sequence[CapturedFrame], first_index: int) -> Any:
    """The rows of ``frames`` (a pyarrow Table), numbered from ``first_index``."""
    from thermal_odometry_cli.dataset.shards import batch_to_table

    n = len(frames)
    batch = FrameBatch(
        pixels=np.stack([f.pixels for f in frames]).astype(np.int16, copy=False),
        timestamp_ns=np.array([f.host_ns for f in frames], dtype=np.int64),
        sensor_temp=np.array([f.ta for f in frames], dtype=np.int16),
        speed_dps=np.zeros(n, np.float32),
        angle_deg=np.zeros(n, np.float32),
        segment_id=np.full(n, NO_SEGMENT, np.int32),
        frame_index=np.arange(first_index, first_index + n, dtype=np.int64),
    )
    return batch_to_table(batch, CAPTURE_ID, CAPTURE_ENVIRONMENT)


# --- `todo live --log`: the capture's rows with the estimates beside them ---------

LOG_COLUMNS = (
    ("estimate_dps", "deg/s", "the window ending at this frame's speed estimate; null until Nf"),
    ("heading_deg", "deg", "the heading integrated from the estimates up to this frame"),
    ("latency_ms", "ms", "the estimate's compute time"),
)


def log_schema() -> Any:
    """The rows of a ``todo live --log`` file: the dataset's frame rows (labelled from the
    servo's status lines with ``--servo``, otherwise null speed and angle), then one
    nullable float32 column per :data:`LOG_COLUMNS`."""
    import pyarrow as pa

    from thermal_odometry_cli.dataset.shards import FRAME_SCHEMA

    extra = [
        pa.field(name, pa.float32(), nullable=True, metadata={"unit": unit, "what": what})
        for name, unit, what in LOG_COLUMNS
    ]
    rows = [
        f.with_nullable(True) if f.name in ("speed_dps", "angle_deg") else f for f in FRAME_SCHEMA
    ]
    return pa.schema([*rows, *extra], metadata=FRAME_SCHEMA.metadata)


def capture_path(path: Path) -> Path | None:
    """The output file ``path`` names, if it names a capture or a live log (the file, or
    its spool ``FILE.parquet.partial``); None for anything else (a dataset folder)."""
    path = Path(path)
    if path.name.endswith(".parquet" + SPOOL_SUFFIX):
        return path.with_name(path.name[: -len(SPOOL_SUFFIX)])
    if path.suffix == ".parquet":
        return path
    return None


def check_capture(path: Path) -> list[str]:
    """What is wrong with a capture or live log file, in words (empty: it is valid):
    unreadable or damaged (its page checksums), a schema that is neither the frame
    rows nor a live log's, frame indices that do not increase, pixels off the rails."""
    import pyarrow.parquet as pq

    from thermal_odometry_cli.dataset.shards import FRAME_SCHEMA

    try:
        table = pq.read_table(path, page_checksum_verification=True)
    except FileNotFoundError:
        return [f"{path}: no such file"]
    except Exception as e:  # pyarrow's errors for damaged files vary
        return [f"{path}: not a readable Parquet file ({str(e).splitlines()[0][:160]})"]
    names = table.schema.names
    problems = []
    for schema in (FRAME_SCHEMA, log_schema()):
        if names == schema.names and all(
            table.schema.field(f.name).type.equals(f.type) for f in schema
        ):
            break
    else:
        problems.append(f"{path}: its columns are neither a capture's nor a live log's: {names}")
        return problems
    idx = table.column("frame_index").to_numpy()
    if len(idx) > 1 and not (np.diff(idx) > 0).all():
        problems.append(
            f"{path}: frame_index does not increase at row {int(np.argmin(np.diff(idx) > 0)) + 1}"
        )
    pix = table.column("pixels").combine_chunks().values.to_numpy(zero_copy_only=False)
    if len(pix) and (pix.min() < -4000 or pix.max() > 30000):
        problems.append(f"{path}: pixels outside -40..300 degC")
    return problems


@dataclass(frozen=True)
class CaptureRepair:
    """What :func:`repair_capture` did.

    Attributes:
        path: The output file.
        frames: Rows in it.
        lost_frames: Rows that were being written when the process died (lost).
        actions: What was done, in words.
    """

    path: Path
    frames: int
    lost_frames: int
    actions: tuple[str, ...]


def repair_capture(path: Path) -> CaptureRepair:
    """Finish a capture or live log that a crash left as its spool: join the complete
    parts into the output file (the unit being written when it died is lost; its
    frame count is in its name), then remove the spool. A finished file is checked
    and left as it is.

    Raises:
        CaptureError: nothing there, both the file and its spool exist, a finished
            file that does not check (:func:`check_capture`), or a part that does not
            read (it is left where it is).
    """
    import pyarrow.parquet as pq

    out = capture_path(path) or Path(path)
    spool = spool_dir(out)
    if not spool.is_dir():
        if not out.is_file():
            raise CaptureError(f"no capture or live log at {out}, and no spool {spool}")
        problems = check_capture(out)
        if problems:
            raise CaptureError(f"cannot repair {out}: {'; '.join(problems)}")
        n = pq.ParquetFile(out).metadata.num_rows
        return CaptureRepair(out, n, 0, ())
    if out.exists():
        raise CaptureError(
            f"both {out} and its spool {spool} exist; move one of them away and run it again"
        )
    parts = sorted(p for p in spool.iterdir() if PART_RE.match(p.name))
    temps = [p for p in spool.iterdir() if TEMP_RE.match(p.name)]
    lost = sum(int(m.group("frames")) for p in temps if (m := TEMP_RE.match(p.name)))
    schema = None
    for p in parts:
        try:
            got = pq.read_schema(p)
            pq.read_table(p, page_checksum_verification=True)
        except Exception as e:  # pyarrow's errors for damaged files vary
            raise CaptureError(
                f"cannot repair {out}: {p} does not read ({str(e).splitlines()[0][:120]}); "
                "move it away and run it again"
            ) from None
        schema = schema or got.remove_metadata()
    actions = [f"removed partial {t.name}: its frames were lost" for t in temps]
    frames = 0
    if parts:
        frames = sum(pq.ParquetFile(p).metadata.num_rows for p in parts)
        atomic_write(out, lambda f: join_parts(parts, f, 16384, schema), frames=frames)
        actions.append(f"joined {len(parts)} part(s) of {spool.name} into {out.name}")
    remove_durably([*parts, *temps])
    with contextlib.suppress(OSError):
        os.rmdir(spool)
        fsync_dir(spool.parent)
    return CaptureRepair(out, frames, lost, tuple(actions))
