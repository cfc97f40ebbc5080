"""The fast reader: a whole dataset, or chosen acquisitions, into numpy arrays.

It reads only the shards the manifest lists, into arrays allocated once from the
manifest's frame counts, shard by shard on a small thread pool (pyarrow releases
the GIL while it decodes), converting pixels straight into their slice of the
output. Peak memory is therefore the output arrays plus a few shards in flight.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from thermal_odometry_cli.dataset.schema import (
    COLS,
    NO_SEGMENT,
    PIXEL_SCALE,
    ROWS,
    AcquisitionRecord,
    Manifest,
)
from thermal_odometry_cli.errors import DatasetError, ShardError

log = logging.getLogger(__name__)

PixelMode = Literal["celsius", "raw", "none"]


@dataclass
class Frames:
    """Frames of one or more acquisitions as columns, grouped by acquisition.

    Attributes:
        pixels: (N, 24, 32) float32 degC (``celsius``), int16 centi-degC
            (``raw``), or None (``none``).
        speed_dps: (N,) float32 signed angular speed labels.
        angle_deg: (N,) float32 servo angles.
        segment_id: (N,) int32 constant-speed pass ids, -1 outside them.
        frame_index: (N,) int64 frame indices within their acquisition.
        timestamp_ns: (N,) int64 host timestamps.
        sensor_temp_c: (N,) float32 sensor temperature Ta in degC.
        acquisition: (N,) int16 position of each frame's acquisition in
            ``acquisition_ids``.
        acquisition_ids: The acquisitions loaded, in manifest order.
        environments: The environment of each of ``acquisition_ids``.
        offsets: (A + 1,) int64: acquisition ``a`` is rows ``offsets[a]:offsets[a+1]``.
        fps: The dataset's frame rate.
    """

    pixels: np.ndarray | None
    speed_dps: np.ndarray
    angle_deg: np.ndarray
    segment_id: np.ndarray
    frame_index: np.ndarray
    timestamp_ns: np.ndarray
    sensor_temp_c: np.ndarray
    acquisition: np.ndarray
    acquisition_ids: tuple[str, ...]
    environments: tuple[str, ...]
    offsets: np.ndarray
    fps: float

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def rows(self, acquisition_id: str) -> slice:
        """The rows of one acquisition."""
        a = self.acquisition_ids.index(acquisition_id)
        return slice(int(self.offsets[a]), int(self.offsets[a + 1]))

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays."""
        arrays = [
            self.speed_dps,
            self.angle_deg,
            self.segment_id,
            self.frame_index,
            self.timestamp_ns,
            self.sensor_temp_c,
            self.acquisition,
        ]
        return sum(a.nbytes for a in arrays) + (0 if self.pixels is None else self.pixels.nbytes)


def select_acquisitions(
    manifest: Manifest,
    acquisitions: Iterable[str] | None = None,
    environments: Iterable[str] | None = None,
) -> list[AcquisitionRecord]:
    """The manifest's acquisitions matching both filters (None: all), in manifest order.

    Raises:
        DatasetError: a named acquisition or environment is not in the dataset.
    """
    chosen = list(manifest.acquisitions)
    if environments is not None:
        envs = set(environments)
        unknown = envs - {a.environment for a in chosen}
        if unknown:
            have = sorted({a.environment for a in chosen}) or ["none"]
            raise DatasetError(
                f"no acquisitions of environment(s) {', '.join(sorted(unknown))} in the "
                f"dataset (it has: {', '.join(have)})"
            )
        chosen = [a for a in chosen if a.environment in envs]
    if acquisitions is not None:
        ids = list(acquisitions)
        for i in ids:
            manifest.acquisition(i)  # raises with the list of known ids
        chosen = [a for a in chosen if a.id in set(ids)]
    return chosen


def load_frames(
    root: Path,
    *,
    acquisitions: Iterable[str] | None = None,
    environments: Iterable[str] | None = None,
    pixels: PixelMode = "celsius",
    threads: int = 2,
) -> Frames:
    """Load frames into numpy arrays.

    Args:
        root: Dataset directory.
        acquisitions: Ids to load (default: all).
        environments: Environments to load (default: all).
        pixels: ``celsius`` (float32 degC), ``raw`` (int16 centi-degC as
            stored) or ``none`` (labels only, much faster).
        threads: Shards decoded at once.

    Raises:
        ManifestError: the manifest is missing or invalid.
        DatasetError: a filter names what the dataset lacks, or a shard
            disagrees with the manifest (run ``todo validate``).
        ShardError: a shard cannot be read.
    """
    root = Path(root)
    manifest = Manifest.read(root)
    chosen = select_acquisitions(manifest, acquisitions, environments)
    for a in chosen:
        if a.status != "closed":
            log.warning(
                "%s is still being recorded (or was interrupted): loading its listed shards only",
                a.id,
            )
    counts = np.array([a.frames for a in chosen], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    n = int(offsets[-1])

    out = Frames(
        pixels=(
            None
            if pixels == "none"
            else np.empty((n, ROWS, COLS), np.float32 if pixels == "celsius" else np.int16)
        ),
        speed_dps=np.empty(n, np.float32),
        angle_deg=np.empty(n, np.float32),
        segment_id=np.empty(n, np.int32),
        frame_index=np.empty(n, np.int64),
        timestamp_ns=np.empty(n, np.int64),
        sensor_temp_c=np.empty(n, np.float32),
        acquisition=np.repeat(np.arange(len(chosen), dtype=np.int16), counts),
        acquisition_ids=tuple(a.id for a in chosen),
        environments=tuple(a.environment for a in chosen),
        offsets=offsets,
        fps=manifest.sensor.fps,
    )
    jobs: list[tuple[Path, int, int]] = []
    for a, start in zip(chosen, offsets[:-1], strict=True):
        row = int(start)
        for s in a.shards:
            jobs.append((root / s.path, row, s.frames))
            row += s.frames
    columns = ["frame_index", "timestamp_ns", "sensor_temp", "speed_dps", "angle_deg", "segment_id"]
    if pixels != "none":
        columns.append("pixels")

    import pyarrow as pa

    from thermal_odometry_cli.dataset.shards import iter_batches, null_columns

    memory_pool = pa.default_memory_pool()

    def load(job: tuple[Path, int, int]) -> None:
        path, start, count = job
        end, row = start + count, start
        mismatch = DatasetError(
            f"{path} does not hold the {count} frames the manifest says; "
            f"run `todo validate --data {root}`"
        )
        for b in iter_batches(path, columns):
            n = b.num_rows
            if row + n > end:
                raise mismatch
            nulls = null_columns(b)
            if nulls:
                raise DatasetError(
                    f"{path} has null values in {', '.join(nulls)}; "
                    f"run `todo validate --data {root}`"
                )
            dst = slice(row, row + n)
            col = b.column
            out.frame_index[dst] = col(0).to_numpy()
            out.timestamp_ns[dst] = col(1).to_numpy()
            np.divide(col(2).to_numpy(), PIXEL_SCALE, out=out.sensor_temp_c[dst])
            out.speed_dps[dst] = col(3).to_numpy()
            out.angle_deg[dst] = col(4).to_numpy()
            out.segment_id[dst] = col(5).fill_null(NO_SEGMENT).to_numpy()
            if out.pixels is not None:
                values = col(6).flatten().to_numpy().reshape(n, ROWS, COLS)
                if pixels == "celsius":
                    np.divide(values, PIXEL_SCALE, out=out.pixels[dst], dtype=np.float32)
                else:
                    out.pixels[dst] = values
            row = dst.stop
        if row != end:
            raise mismatch
        # Hand the decoder's freed buffers back now: pyarrow's allocator keeps
        # them per thread otherwise, which costs ~0.6x the output at peak.
        memory_pool.release_unused()

    try:
        if threads > 1 and len(jobs) > 1:
            with ThreadPoolExecutor(max_workers=threads) as pool:
                list(pool.map(load, jobs))
        else:
            for job in jobs:
                load(job)
    except FileNotFoundError as e:
        raise ShardError(
            f"{e.filename} is listed in the manifest but missing; run `todo validate --data {root}`"
        ) from None
    return out


def count_drops(frame_index: np.ndarray, timestamp_ns: np.ndarray, fps: float) -> int:
    """Frames missing from a sequence, from gaps in the indices or in the timestamps.

    A gap of k frame periods between neighbours (by index or by time, whichever
    says more) counts k - 1 dropped frames.

    Example:
        >>> import numpy as np
        >>> count_drops(np.array([0, 1, 3]), np.array([0, 125, 375]) * 10**6, 8.0)
        1
    """
    if len(frame_index) < 2:
        return 0
    by_index = np.diff(frame_index) - 1
    by_time = np.rint(np.diff(timestamp_ns) * (fps / 1e9)) - 1
    return int(np.maximum(np.maximum(by_index, by_time), 0).sum())


def speeds_covered(
    speed_dps: np.ndarray, segment_id: np.ndarray, schedule: Sequence[float] = ()
) -> list[float]:
    """The distinct |speed| of the constant-speed segments, ascending.

    Each segment counts once, at its mean |speed|, snapped to the nearest
    speed of ``schedule`` when within 1% (labels carry the servo's ripple),
    else rounded to 1 deg/s.
    """
    in_seg = segment_id != NO_SEGMENT
    if not in_seg.any():
        return []
    _ids, inverse = np.unique(segment_id[in_seg], return_inverse=True)
    sums = np.bincount(inverse, weights=np.abs(speed_dps[in_seg]).astype(np.float64))
    means = sums / np.bincount(inverse)
    out = np.round(means)
    if len(schedule):
        sched = np.asarray(schedule, dtype=np.float64)
        nearest = sched[np.abs(means[:, None] - sched[None, :]).argmin(axis=1)]
        out = np.where(np.abs(nearest - means) <= 0.01 * nearest, nearest, out)
    return [float(v) for v in np.unique(out)]


def acquisition_slices(frames: Frames) -> Sequence[tuple[str, str, slice]]:
    """(id, environment, rows) for each acquisition in ``frames``."""
    return [
        (a, e, frames.rows(a))
        for a, e in zip(frames.acquisition_ids, frames.environments, strict=True)
    ]


def load_raw_words(root: Path, acquisition_id: str) -> tuple[np.ndarray, np.ndarray]:
    """A bare sensor's raw words of one acquisition, for recomputing its pixels.

    Returns:
        frame_index (n,) int64 and raw_words (n, 2, 834) uint16 (the shards'
        optional ``raw_words`` column; the EEPROM is the manifest's ``sensor.eeprom``).

    Raises:
        DatasetError: the acquisition was not recorded from a bare sensor (no such
            column), or a shard is unreadable.
    """
    from thermal_odometry_cli.dataset.schema import RAW_SHAPE, Manifest
    from thermal_odometry_cli.dataset.shards import RAW_FIELD, read_table

    a = Manifest.read(root).acquisition(acquisition_id)
    index, raw = [], []
    for s in a.shards:
        path = root / s.path
        table = read_table(path)
        if RAW_FIELD.name not in table.column_names:
            raise DatasetError(
                f"{path} has no raw_words: {acquisition_id} was not recorded from a bare "
                "MLX90640 (--camera i2c:...), so its pixels cannot be recomputed"
            )
        index.append(table.column("frame_index").to_numpy())
        col = table.column(RAW_FIELD.name).combine_chunks()
        raw.append(col.values.to_numpy(zero_copy_only=False).reshape(-1, *RAW_SHAPE))
    if not raw:
        return np.zeros(0, np.int64), np.zeros((0, *RAW_SHAPE), np.uint16)
    return np.concatenate(index), np.concatenate(raw)
