"""The crash-safe, append-only writer of one acquisition.

How it stays safe (see ``docs/data-format.md``, "Durability"):

1. ``create`` registers the acquisition in the manifest with status
   ``recording`` before any frame is written.
2. Frames are buffered in memory and written as a *part* file of at most
   ``durable_frames`` frames (8 = one second at 8 fps), or sooner when the
   oldest buffered frame is ``durable_seconds`` old. Each part is written under
   a temporary name, fsynced, renamed into place and the directory fsynced, so
   a part is either complete on disk or absent.
3. ``close`` (also on an exception or Ctrl-C, through the context manager)
   writes the last part, compacts the parts into shards of up to
   ``shard_frames`` frames, then writes the manifest (status ``closed``, the
   shards with their sha256, the frame counts), and only then deletes the parts.

A SIGKILL at any instant therefore loses at most the frames still buffered (one
durable unit); ``todo repair`` or ``writer.resume`` finishes what was on disk.
"""

from __future__ import annotations

import logging
import shlex
import time
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np

from thermal_odometry_cli import __version__
from thermal_odometry_cli.dataset.files import (
    fsync_dir,
    lock_acquisition,
    manifest_lock,
    remove_durably,
    unlock_acquisition,
    write_manifest,
)
from thermal_odometry_cli.dataset.schema import (
    ACQUISITION_ID,
    MANIFEST_FILE,
    MANIFEST_LOCK_FILE,
    NO_SEGMENT,
    PART_FILE,
    AcquisitionRecord,
    FrameBatch,
    Manifest,
    SensorConfig,
    acquisition_dir,
)
from thermal_odometry_cli.dataset.shards import (
    SHARD_FRAMES,
    acquisition_header,
    batch_to_table,
    compact,
    dataset_header,
    next_shard_seq,
    write_shard,
)
from thermal_odometry_cli.errors import (
    AcquisitionExistsError,
    DatasetError,
    DatasetMismatchError,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WriterConfig:
    """How often the writer makes frames durable and how large shards get.

    Attributes:
        durable_frames: Frames per part file: the most a crash can lose.
        durable_seconds: Write a part once its oldest frame is this old, even if
            fewer than ``durable_frames`` frames arrived (a slow camera).
        shard_frames: Most frames in one compacted shard (whole parts only, so a
            shard may be smaller).
    """

    durable_frames: int = 8
    durable_seconds: float = 1.0
    shard_frames: int = SHARD_FRAMES

    def __post_init__(self) -> None:
        if self.durable_frames < 1:
            raise DatasetError(f"durable_frames must be >= 1, got {self.durable_frames}")
        if not self.durable_seconds > 0:
            raise DatasetError(f"durable_seconds must be > 0, got {self.durable_seconds}")
        if self.shard_frames < self.durable_frames:
            raise DatasetError("shard_frames must be >= durable_frames")


def refuse_non_dataset(root: Path) -> None:
    """Refuse to start a dataset in a folder that holds other things and no manifest.

    Only an empty folder (or one holding nothing but the manifest lock) may
    become a new dataset; the caller checks this before taking the lock, so
    that a refused folder is left exactly as it was.

    Raises:
        DatasetError: ``root`` has files but no manifest.
    """
    if (root / MANIFEST_FILE).exists() or not root.exists():
        return
    if any(p.name != MANIFEST_LOCK_FILE for p in root.iterdir()):
        raise DatasetError(
            f"{root} is not empty and has no {MANIFEST_FILE}; not writing into it "
            "(if it is a dataset that lost its manifest, run "
            f"`todo repair --data {shlex.quote(str(root))}`)"
        )


class AcquisitionWriter:
    """Append frames to one acquisition, crash-safely. Use as a context manager.

    Create one with :meth:`create` (a new acquisition) or :meth:`resume`
    (continue one, in new files). Leaving the ``with`` block, normally or by an
    exception (Ctrl-C included), closes it: every appended frame is written,
    and the acquisition validates.

    Example:
        >>> with AcquisitionWriter.create(Path("data"), "garden") as w:  # doctest: +SKIP
        ...     w.append(batch)
    """

    def __init__(
        self,
        root: Path,
        record: AcquisitionRecord,
        manifest: Manifest,
        config: WriterConfig,
        *,
        next_index: int,
        next_seq: int,
        lock_file: BinaryIO,
    ) -> None:
        self.root = root
        self.record = record
        self._manifest = manifest
        self.config = config
        self.dir = acquisition_dir(root, record.id)
        self._next_index = next_index
        self._next_seq = next_seq
        self._lock_file = lock_file
        self._buffer: list[FrameBatch] = []
        self._buffered = 0
        self._buffer_since = 0.0
        self._parts: list[Path] = []
        self._written = 0  # frames made durable by this writer
        self._closed = False
        self._last_ts: int | None = None

    # -- opening --

    @classmethod
    def create(
        cls,
        root: Path,
        environment: str,
        *,
        sensor: SensorConfig | None = None,
        speeds_dps: tuple[float, ...] = (),
        max_speed_dps: float | None = None,
        acquisition_id: str | None = None,
        simulated: bool = False,
        simulator: dict[str, Any] | None = None,
        environments: tuple[str, ...] | None = None,
        started_utc: str | None = None,
        config: WriterConfig | None = None,
    ) -> AcquisitionWriter:
        """Start a new acquisition in the dataset at ``root`` (created if needed).

        Args:
            root: Dataset directory.
            environment: Where it is recorded (one of the dataset's environments).
            sensor: Camera settings; must equal the dataset's if it exists.
            speeds_dps: The speed schedule (magnitudes, deg/s).
            max_speed_dps: Largest |label| allowed; defaults to max(speeds_dps) or 200.
            acquisition_id: Defaults to the next free ``{environment}-{NN}``.
            simulated: Whether the frames come from the simulator (a new dataset
                takes it; an existing one must match).
            simulator: The simulator's parameters, for a new simulated dataset.
            environments: Environment names of a new dataset (default: the paper's four).
            started_utc: When recording started (ISO 8601); default now.
            config: Durability settings.

        Raises:
            AcquisitionExistsError: the acquisition is already there.
            DatasetMismatchError: the dataset has other sensor settings, or is
                simulated where this is not (or the reverse), or does not know
                the environment.
        """
        config = config or WriterConfig()
        root = Path(root)
        # Before the lock, which would create a file in a folder that is no dataset;
        # checked again under it, where _open_or_create_manifest reads the manifest.
        refuse_non_dataset(root)
        with manifest_lock(root):
            manifest = cls._open_or_create_manifest(
                root, sensor, simulated, simulator, environments
            )
            if environment not in manifest.environments:
                raise DatasetMismatchError(
                    f"unknown environment {environment!r}; this dataset has: "
                    f"{', '.join(manifest.environments)}"
                )
            index = manifest.next_index(environment)
            if acquisition_id is not None:
                prefix, _, number = acquisition_id.rpartition("-")
                if prefix != environment or not number.isdigit():
                    raise DatasetMismatchError(
                        f"acquisition id {acquisition_id!r} does not name environment "
                        f"{environment!r}: ids are {{environment}}-{{index:02d}}, e.g. "
                        f"{ACQUISITION_ID.format(environment=environment, index=index)}"
                    )
                index = int(number)
            acq_id = ACQUISITION_ID.format(environment=environment, index=index)
            if any(a.id == acq_id for a in manifest.acquisitions):
                raise AcquisitionExistsError(
                    f"acquisition {acq_id} exists already in {root}, not overwriting "
                    "(use --resume to continue it, or another --data)"
                )
            adir = acquisition_dir(root, acq_id)
            if adir.exists() and any(adir.iterdir()):
                raise AcquisitionExistsError(
                    f"{adir} exists already and is not empty, not overwriting "
                    f"(run `todo repair --data {root}` to list it in the manifest)"
                )
            speeds = tuple(float(s) for s in speeds_dps)
            record = AcquisitionRecord(
                id=acq_id,
                environment=environment,
                index=index,
                status="recording",
                speeds_dps=speeds,
                max_speed_dps=float(max_speed_dps or max(speeds, default=200.0)),
                started_utc=started_utc or datetime.now(UTC).isoformat(timespec="seconds"),
                source="simulated" if manifest.simulated else "recorded",
            )
            # The manifest first: from here on a crash leaves a dataset that lists the
            # acquisition as `recording`, which `todo repair` knows how to finish.
            manifest = manifest.with_acquisition(record)
            write_manifest(root, manifest)
            adir.mkdir(parents=True, exist_ok=True)
            fsync_dir(adir.parent)
            lock = lock_acquisition(adir)
        return cls(root, record, manifest, config, next_index=0, next_seq=0, lock_file=lock)

    @classmethod
    def resume(
        cls,
        root: Path,
        acquisition_id: str,
        *,
        sensor: SensorConfig | None = None,
        config: WriterConfig | None = None,
    ) -> AcquisitionWriter:
        """Continue an acquisition in new files; old files are left untouched.

        An acquisition left in status ``recording`` by a crash is first
        recovered (as ``todo repair`` would).

        Raises:
            ManifestError: there is no such acquisition.
            DatasetMismatchError: ``sensor`` differs from the dataset's.
            DatasetError: another process is writing it.
        """
        from thermal_odometry_cli.dataset.repair import recover_acquisition

        config = config or WriterConfig()
        root = Path(root)
        manifest = Manifest.read(root)
        record = manifest.acquisition(acquisition_id)
        if sensor is not None and sensor != manifest.sensor:
            raise DatasetMismatchError(cls._sensor_diff(manifest.sensor, sensor, root))
        adir = acquisition_dir(root, acquisition_id)
        adir.mkdir(parents=True, exist_ok=True)
        lock = lock_acquisition(adir)
        try:
            if record.status == "recording":
                recover_acquisition(root, acquisition_id, keep_empty=True)
            with manifest_lock(root):
                manifest = Manifest.read(root)
                record = replace(manifest.acquisition(acquisition_id), status="recording")
                manifest = manifest.with_acquisition(record)
                write_manifest(root, manifest)
        except BaseException:
            lock.close()
            raise
        last = max((s.last_index for s in record.shards), default=-1)
        writer = cls(
            root,
            record,
            manifest,
            config,
            next_index=last + 1,
            next_seq=next_shard_seq(adir),
            lock_file=lock,
        )
        if record.shards:  # new frames must come after the old ones in time too
            from thermal_odometry_cli.dataset.reader import load_frames

            old = load_frames(root, acquisitions=[acquisition_id], pixels="none")
            writer._last_ts = int(old.timestamp_ns[-1]) if len(old) else None
        return writer

    @staticmethod
    def _sensor_diff(have: SensorConfig, want: SensorConfig, root: Path) -> str:
        a, b = have.to_dict(), want.to_dict()
        diffs = [f"{k} {a[k]!r} (dataset) vs {b[k]!r} (new)" for k in a if a[k] != b[k]]
        return (
            f"the dataset in {root} was recorded with other sensor settings: "
            f"{'; '.join(diffs)}; record into another --data"
        )

    @classmethod
    def _open_or_create_manifest(
        cls,
        root: Path,
        sensor: SensorConfig | None,
        simulated: bool,
        simulator: dict[str, Any] | None,
        environments: tuple[str, ...] | None,
    ) -> Manifest:
        if (root / MANIFEST_FILE).exists():
            manifest = Manifest.read(root)
            if sensor is not None and sensor != manifest.sensor:
                raise DatasetMismatchError(cls._sensor_diff(manifest.sensor, sensor, root))
            if manifest.simulated != simulated:
                kind = "simulated" if manifest.simulated else "recorded"
                raise DatasetMismatchError(
                    f"the dataset in {root} holds {kind} data; keep simulated and recorded "
                    "acquisitions in separate datasets (use another --data)"
                )
            return manifest
        refuse_non_dataset(root)
        kw: dict[str, Any] = {}
        if environments is not None:
            kw["environments"] = environments
        return Manifest(
            sensor=sensor or SensorConfig(),
            simulated=simulated,
            simulator=simulator,
            created_utc=datetime.now(UTC).isoformat(timespec="seconds"),
            software=f"thermal-odometry-cli {__version__}",
            **kw,
        )

    # -- writing --

    @property
    def last_timestamp_ns(self) -> int | None:
        """The timestamp of the last frame appended (or on disk, after resume)."""
        return self._last_ts

    @property
    def next_frame_index(self) -> int:
        """The index a frame appended without one gets: one past the last frame.

        That is the last frame appended, or after :meth:`resume` the last one
        on disk (0 for a new acquisition).
        """
        return self._next_index

    @property
    def frames_written(self) -> int:
        """Frames this writer has made durable so far."""
        return self._written

    @property
    def frames_buffered(self) -> int:
        """Frames appended but not yet durable (what a crash now would lose)."""
        return self._buffered

    def append(self, batch: FrameBatch) -> None:
        """Append consecutive frames; they become durable in units of ``durable_frames``.

        Frames without ``frame_index`` are numbered on from the last one. Given
        indices must increase (a gap marks dropped frames).

        Raises:
            DatasetMismatchError: indices do not increase, or timestamps go back.
        """
        if self._closed:
            raise DatasetError(f"the writer of {self.record.id} is closed")
        n = len(batch)
        if n == 0:
            return
        if batch.frame_index is None:
            batch.frame_index = np.arange(self._next_index, self._next_index + n, dtype=np.int64)
        idx = batch.frame_index
        if int(idx[0]) < self._next_index or (n > 1 and not bool(np.all(np.diff(idx) > 0))):
            raise DatasetMismatchError(
                f"{self.record.id}: frame indices must increase; got {int(idx[0])} after "
                f"{self._next_index - 1}"
            )
        ts = batch.timestamp_ns
        if (self._last_ts is not None and int(ts[0]) <= self._last_ts) or (
            n > 1 and not bool(np.all(np.diff(ts) > 0))
        ):
            raise DatasetMismatchError(f"{self.record.id}: timestamps must increase")
        self._next_index = int(idx[-1]) + 1
        self._last_ts = int(ts[-1])
        if not self._buffered:
            self._buffer_since = time.monotonic()
        self._buffer.append(batch)
        self._buffered += n
        unit = self.config.durable_frames
        while self._buffered >= unit:
            self._write_part(unit)
        self.poll()

    def append_frame(
        self,
        pixels: np.ndarray,
        *,
        timestamp_ns: int,
        sensor_temp: int,
        speed_dps: float,
        angle_deg: float,
        segment_id: int = NO_SEGMENT,
        frame_index: int | None = None,
    ) -> None:
        """Append one frame (pixels: (24, 32) int16 centi-degC). See :meth:`append`."""
        self.append(
            FrameBatch(
                pixels=np.asarray(pixels)[None],
                timestamp_ns=np.array([timestamp_ns]),
                sensor_temp=np.array([sensor_temp]),
                speed_dps=np.array([speed_dps]),
                angle_deg=np.array([angle_deg]),
                segment_id=np.array([segment_id]),
                frame_index=None if frame_index is None else np.array([frame_index]),
            )
        )

    def flush(self) -> None:
        """Make every buffered frame durable now (a part smaller than the unit)."""
        if self._buffered:
            self._write_part(self._buffered)

    def poll(self) -> None:
        """Flush if the oldest buffered frame is ``durable_seconds`` old.

        :meth:`append` checks this itself; a recorder whose camera has stalled
        calls it from its loop so that frames already received still become
        durable on time.
        """
        if self._buffered and time.monotonic() - self._buffer_since >= self.config.durable_seconds:
            self.flush()

    def _take(self, n: int) -> FrameBatch:
        joined = FrameBatch.concat(self._buffer) if len(self._buffer) > 1 else self._buffer[0]
        head, rest = joined.slice(0, n), joined.slice(n, len(joined))
        self._buffer = [rest] if len(rest) else []
        self._buffered = len(rest)
        self._buffer_since = time.monotonic()
        return head

    def _write_part(self, n: int) -> None:
        batch = self._take(n)
        assert batch.frame_index is not None
        path = self.dir / PART_FILE.format(first_index=int(batch.frame_index[0]))
        write_shard(
            self.root,
            path,
            batch_to_table(batch, self.record.id, self.record.environment),
            kind="part",
            acquisition=acquisition_header(self.record),
            dataset=dataset_header(self._manifest),
        )
        self._parts.append(path)
        self._written += n

    # -- closing --

    def close(self) -> AcquisitionRecord:
        """Write what is buffered, compact parts into shards, write the manifest.

        Returns:
            The acquisition's record as the manifest now lists it.
        """
        if self._closed:
            return self.record
        try:
            self.flush()
            shards = compact(
                self.root,
                self.record,
                self._manifest,
                self._parts,
                first_seq=self._next_seq,
                shard_frames=self.config.shard_frames,
            )
            with manifest_lock(self.root):
                manifest = Manifest.read(self.root)
                current = manifest.acquisition(self.record.id)
                all_shards = current.shards + tuple(shards)
                self.record = replace(
                    current,
                    status="closed",
                    shards=all_shards,
                    frames=sum(s.frames for s in all_shards),
                )
                write_manifest(self.root, manifest.with_acquisition(self.record))
            remove_durably(self._parts)
            self._parts = []
        finally:
            self._closed = True
            unlock_acquisition(self.dir, self._lock_file)
        return self.record

    def __enter__(self) -> AcquisitionWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            log.info("closing %s after %s", self.record.id, exc_type.__name__)
        self.close()
