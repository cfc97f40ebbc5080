"""``todo live``: rotational odometry from the camera's stream, frame by frame.

The camera's frames are kept, the last Nf of them, and at every frame the
estimator (:mod:`~thermal_odometry_cli.evaluation.estimators`: a trained model in
torch, an exported ONNX file, or the phase-correlation baseline) gives the speed
of the window that ends there. The heading is integrated from those speeds the
way ``todo eval`` integrates them (:class:`HeadingIntegrator`: each speed put at
its window's centre), so over the same frames the two give the same heading
errors, to float rounding.

Two ways to run:

- **The camera alone** (``--camera``): what a rover does. Frames are numbered in
  the order they come, a frame the byte stream lost is a drop
  (:class:`StreamNumbering`), and no window spans one.
- **On the rig** (``--camera`` and ``--servo``): the session is a recording. The
  servo sweeps the plan ``todo record`` sweeps, the frames are numbered and
  labelled from the controller's status lines and recorded as an acquisition of
  ``--data`` (:func:`~thermal_odometry_cli.rig.record.record` does all of it and
  hands each labelled batch to this module), and every frame's heading is
  compared with the servo's angle.

``--log FILE.parquet`` keeps every frame with its estimate, heading and latency
(:func:`~thermal_odometry_cli.dataset.capture.log_schema`), crash-safely: a killed
session leaves complete parts that ``todo repair --data FILE.parquet`` joins.
"""

from __future__ import annotations

import contextlib
import logging
import math
import statistics
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.schema import PIXEL_SCALE, FrameBatch
from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.evaluation.estimators import Estimator
from thermal_odometry_cli.rig.sweep import DEFAULT_SPEEDS, parse_speeds

log = logging.getLogger(__name__)

HORIZONS_S = (1.0, 10.0, 60.0)


class LiveError(ThermalOdometryError):
    """A live session that cannot start or go on."""


@dataclass(frozen=True)
class LiveConfig:
    """What ``todo live`` runs.

    Attributes:
        camera: The camera's port.
        servo: The servo controller's port: run the sweep and compare (None: the
            camera alone).
        baud: The camera's baud rate (None: detect it).
        fps: Full frames per second the camera is set to.
        frames: Stop after this many frames (None: until Ctrl-C; on the rig, the
            sweep's end). On the rig, the plan is fitted to it.
        log: A ``.parquet`` file for every frame and its estimate (refused if it exists).
        data, environment, speeds_dps, dwell_s, lens: On the rig: where the session
            is recorded, and the sweep (as ``todo record`` takes them).
        reconnect_s: How long to keep reopening a camera that vanished.
    """

    camera: str
    servo: str | None = None
    baud: int | None = 460800
    fps: float = 8.0
    frames: int | None = None
    log: Path | None = None
    data: Path = Path("data")
    environment: str = "garden"
    speeds_dps: tuple[float, ...] = field(default_factory=lambda: parse_speeds(DEFAULT_SPEEDS))
    dwell_s: float = 30.0
    lens: str = "BAB"
    reconnect_s: float = 30.0

    def __post_init__(self) -> None:
        if self.frames is not None and self.frames < 1:
            raise LiveError("--frames must be >= 1")
        if self.log is not None and Path(self.log).suffix != ".parquet":
            raise LiveError(f"--log must be a .parquet file, got {self.log}")
        if not self.fps > 0:
            raise LiveError("the frame rate must be > 0")


@dataclass(frozen=True)
class LiveEstimate:
    """One frame of a live session.

    Attributes:
        index: The frame's index (a gap is a dropped frame).
        timestamp_ns: When it arrived (host clock; on the rig, the rig's clock).
        speed_dps: The speed of the window ending at it (None until Nf frames follow
            one another without a drop).
        heading_deg: The heading integrated from the estimates, since the first frame.
        latency_ms: The estimate's compute time (None without an estimate).
        frames, dropped: Frames received and dropped so far.
        fps: The frame rate received over the last seconds.
        angle_deg: On the rig, the servo's angle change since the first frame.
        heading_error_deg: On the rig, ``heading_deg - angle_deg``.
    """

    index: int
    timestamp_ns: int
    speed_dps: float | None
    heading_deg: float
    latency_ms: float | None
    frames: int
    dropped: int
    fps: float
    angle_deg: float | None = None
    heading_error_deg: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "timestamp_ns": self.timestamp_ns,
            "speed_dps": self.speed_dps,
            "heading_deg": self.heading_deg,
            "latency_ms": self.latency_ms,
            "frames": self.frames,
            "dropped": self.dropped,
            "fps": self.fps,
            "angle_deg": self.angle_deg,
            "heading_error_deg": self.heading_error_deg,
        }


@dataclass(frozen=True)
class LiveSummary:
    """What a live session did.

    Attributes:
        frames, estimates, dropped: Frames received, estimated, dropped.
        seconds: How long it ran.
        fps: Frames received per second.
        latency_ms: The estimates' compute time: ``median``, ``p99``, ``max``.
        heading_deg: The final heading.
        heading_rmse_deg: On the rig, the heading error by horizon (``"1s"``...),
            as ``todo eval`` computes it over the same frames; None otherwise.
        final_heading_error_deg: On the rig, the heading's error at the last frame.
        acquisition_id: On the rig, the acquisition it was recorded as.
        log: The log file, if one was written.
        estimator: The estimator (:func:`~.evaluation.estimators.describe`).
    """

    frames: int
    estimates: int
    dropped: int
    seconds: float
    fps: float
    latency_ms: dict[str, float | None]
    heading_deg: float
    heading_rmse_deg: dict[str, float] | None
    final_heading_error_deg: float | None
    acquisition_id: str | None
    log: str | None
    estimator: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class HeadingIntegrator:
    """The heading from window speeds as they arrive, as
    :func:`~thermal_odometry_cli.evaluation.metrics.window_heading_errors` puts them.

    A window of ``nf`` frames starting at row ``s`` measures the mean speed centred
    at ``s + (nf - 1) / 2``; the interval from row ``i`` to ``i + 1`` takes the
    speeds of the windows centred within half a frame of ``i + 0.5``, weighted by
    their distance (at odd Nf, the mean of two). An interval no window covers (a
    drop, the start) counts as still. :meth:`heading` is the angle turned from row
    0 to the newest row: the intervals no later window can change, plus the newer
    ones as far as their windows have come.
    """

    def __init__(self, nf: int, fps: float) -> None:
        self.nf, self.fps = nf, fps
        self.total: dict[int, float] = {}
        self.weight: dict[int, float] = {}
        self.final_deg = 0.0
        self.final_upto = 0  # intervals below this are final and summed in final_deg
        self.rows = 0

    def add_row(self) -> int:
        """A new frame; returns its row."""
        self.rows += 1
        return self.rows - 1

    def add(self, start_row: int, speed_dps: float) -> None:
        """The speed of the window starting at ``start_row``."""
        pos = start_row + (self.nf - 1) / 2 - 0.5
        lo = math.floor(pos)
        frac = pos - lo
        for at, w in ((lo, 1.0 - frac), (lo + 1, frac)):
            if w > 0 and at >= 0:
                self.total[at] = self.total.get(at, 0.0) + w * speed_dps
                self.weight[at] = self.weight.get(at, 0.0) + w
        # a later window starts at start_row + 1 or later: it cannot reach below this
        self._finalise(math.floor(start_row + 1 + (self.nf - 1) / 2 - 0.5))

    def _finalise(self, upto: int) -> None:
        for i in range(self.final_upto, upto):
            w = self.weight.pop(i, 0.0)
            t = self.total.pop(i, 0.0)
            if w > 0:
                self.final_deg += t / w / self.fps
        self.final_upto = max(self.final_upto, upto)

    def heading(self) -> float:
        """The angle turned since row 0, up to the newest row (deg)."""
        newest = self.rows - 1
        pending = sum(
            self.total[i] / self.weight[i] / self.fps
            for i in self.total
            if i < newest and self.weight[i] > 0
        )
        return self.final_deg + pending


@dataclass
class _Window:
    """The last Nf frames, all consecutive; their rows."""

    nf: int
    frames: deque[np.ndarray] = field(default_factory=deque)
    rows: deque[int] = field(default_factory=deque)
    last_index: int | None = None

    def push(self, index: int, row: int, pixels_c: np.ndarray) -> bool:
        """Add a frame; True when the last ``nf`` frames follow one another."""
        if self.last_index is not None and index != self.last_index + 1:
            self.frames.clear()
            self.rows.clear()
        self.last_index = index
        self.frames.append(pixels_c)
        self.rows.append(row)
        while len(self.frames) > self.nf:
            self.frames.popleft()
            self.rows.popleft()
        return len(self.frames) == self.nf


class LiveOdometry:
    """The speed at every frame and the heading, from frames as they come.

    Args:
        estimator: What gives a window's speed.
        fps: The frame rate (deg/s to deg per frame).
        on_estimate: Called with every frame's :class:`LiveEstimate`.
    """

    def __init__(
        self,
        estimator: Estimator,
        fps: float,
        on_estimate: Callable[[LiveEstimate], None] | None = None,
    ) -> None:
        self.estimator = estimator
        self.fps = fps
        self.on_estimate = on_estimate
        self.window = _Window(estimator.nf)
        self.heading = HeadingIntegrator(estimator.nf, fps)
        self.frames = 0
        self.dropped = 0
        self.first_index: int | None = None
        self.last_index: int | None = None
        self.starts: list[int] = []
        self.speeds: list[float] = []
        self.angles: list[float] = []
        self.latencies: list[float] = []
        self.arrivals: deque[float] = deque(maxlen=64)
        self.angle0: float | None = None
        self.last: LiveEstimate | None = None

    def push(
        self, index: int, timestamp_ns: int, pixels: np.ndarray, angle_deg: float | None = None
    ) -> LiveEstimate:
        """One frame: ``pixels`` (24, 32) int16 centi-degC as the camera sends them;
        ``angle_deg`` the servo's angle at it, on the rig."""
        if self.last_index is not None:
            if index <= self.last_index:
                raise LiveError(f"frame {index} came after frame {self.last_index}")
            self.dropped += index - self.last_index - 1
        if self.first_index is None:
            self.first_index = index
        self.last_index = index
        self.frames += 1
        self.arrivals.append(time.monotonic())
        row = self.heading.add_row()
        # as the reader converts them, so the windows are ``todo eval``'s to the bit
        celsius = np.divide(pixels, PIXEL_SCALE, dtype=np.float32)
        speed = latency = None
        if self.window.push(index, row, celsius):
            x = np.stack(self.window.frames)[None]
            t0 = time.perf_counter()
            speed = float(self.estimator(x)[0])
            latency = (time.perf_counter() - t0) * 1e3
            start = self.window.rows[0]
            self.heading.add(start, speed)
            self.starts.append(start)
            self.speeds.append(speed)
            self.latencies.append(latency)
        angle = heading_error = None
        if angle_deg is not None:
            if self.angle0 is None:
                self.angle0 = float(angle_deg)
            self.angles.append(float(angle_deg))
            angle = float(angle_deg) - self.angle0
        heading = self.heading.heading()
        if angle is not None:
            heading_error = heading - angle
        est = LiveEstimate(
            index=index,
            timestamp_ns=int(timestamp_ns),
            speed_dps=speed,
            heading_deg=heading,
            latency_ms=latency,
            frames=self.frames,
            dropped=self.dropped,
            fps=self._rate(),
            angle_deg=angle,
            heading_error_deg=heading_error,
        )
        self.last = est
        if self.on_estimate is not None:
            self.on_estimate(est)
        return est

    def _rate(self) -> float:
        a = self.arrivals
        return (len(a) - 1) / (a[-1] - a[0]) if len(a) > 1 and a[-1] > a[0] else 0.0

    def heading_errors(self) -> dict[str, float] | None:
        """On the rig: the heading error by horizon over every frame so far, as ``todo
        eval`` computes it (:func:`~.evaluation.metrics.window_heading_errors`)."""
        from thermal_odometry_cli.evaluation.metrics import window_heading_errors

        if not self.angles or len(self.angles) != self.frames:
            return None
        return window_heading_errors(
            np.asarray(self.angles, np.float64),
            self.estimator.nf,
            np.asarray(self.starts, np.int64),
            np.asarray(self.speeds, np.float64),
            self.fps,
            HORIZONS_S,
        )


class StreamNumbering:
    """Frame indices from the camera alone: consecutive, except where the byte stream lost
    frames.

    The board sends every frame; one the host loses (a USB-serial buffer that
    overflowed, bytes corrupted on the wire) shows in the stream as bytes the
    parser threw away between two valid frames (a bad checksum, a resync:
    :attr:`~thermal_odometry_cli.rig.camera.Frame.skipped_before`): those bytes, in
    frames (at least one), are the drops before the next frame. A pause of the host
    does not lose frames (they wait in the port's buffer and come in a burst), so
    arrival times are not used: counting a late read as a drop would cut windows
    that are whole.
    """

    def __init__(self) -> None:
        self.next_index: int | None = None

    def number(self, skipped_before: int, lost: int = 0) -> int:
        """The index of the next frame, ``skipped_before`` bytes thrown away before it;
        ``lost``: frames known lost besides (a reconnect)."""
        from thermal_odometry_cli.mlx90640 import FRAME_BYTES

        if self.next_index is None:  # bytes before the first frame: joining mid-stream
            self.next_index = 0
        elif skipped_before > 0:
            lost += max(1, round(skipped_before / FRAME_BYTES))
        k = self.next_index + lost
        self.next_index = k + 1
        return k


LOG_ID = "live-01"
LOG_ENVIRONMENT = "live"


def _log_table(rows: Sequence[tuple[Any, ...]], first: int) -> Any:
    """The :func:`~.dataset.capture.log_schema` rows of ``(estimate, pixels, ta, speed,
    angle, segment)`` items (``first``: how many came before; the rows carry their own
    frame indices)."""
    import pyarrow as pa

    from thermal_odometry_cli.dataset.capture import log_schema
    from thermal_odometry_cli.dataset.schema import NO_SEGMENT, PIXELS

    n = len(rows)
    ests = [r[0] for r in rows]

    def f32(values: Any) -> Any:
        v = np.array([math.nan if x is None else x for x in values], np.float32)
        return pa.array(v, pa.float32(), mask=~np.isfinite(v))

    pixels = np.stack([r[1] for r in rows]).astype(np.int16, copy=False).reshape(-1)
    seg = np.array([r[5] for r in rows], np.int32)
    arrays = [
        pa.array([LOG_ID] * n, pa.string()),
        pa.array([LOG_ENVIRONMENT] * n, pa.string()),
        pa.array([e.index for e in ests], pa.int64()),
        pa.array([e.timestamp_ns for e in ests], pa.int64()),
        pa.array([r[2] for r in rows], pa.int16()),
        pa.FixedSizeListArray.from_arrays(pa.array(pixels, pa.int16()), PIXELS),
        f32(r[3] for r in rows),  # no servo: null, not a made-up 0
        f32(r[4] for r in rows),
        pa.array(seg, pa.int32(), mask=seg == NO_SEGMENT),
        f32(e.speed_dps for e in ests),
        f32(e.heading_deg for e in ests),
        f32(e.latency_ms for e in ests),
    ]
    return pa.Table.from_arrays(arrays, schema=log_schema())


def run_live(
    config: LiveConfig,
    estimator: Estimator,
    *,
    on_estimate: Callable[[LiveEstimate], None] | None = None,
    show_progress: bool = False,
) -> LiveSummary:
    """Run a live session until ``config.frames``, the sweep's end, or Ctrl-C.

    Ctrl-C (``KeyboardInterrupt``) ends the session: the log is closed with every
    frame in it and the summary is returned; on the rig, the recording is closed
    as ``todo record`` closes it.

    Raises:
        CameraError, ServoError: a device cannot be opened or stops working.
        LiveError: the estimator's windows do not fit the camera (Nf).
        CaptureError: the log exists, or cannot be written.
    """
    from thermal_odometry_cli.dataset.capture import CaptureWriter, log_schema

    if estimator.nf < 1:
        raise LiveError(f"the estimator's windows have {estimator.nf} frames")
    writer = (
        CaptureWriter.create(Path(config.log), schema=log_schema(), to_table=_log_table)
        if config.log is not None
        else None
    )
    pending: list[tuple[Any, ...]] = []

    def keep(
        est: LiveEstimate, pixels: np.ndarray, ta: int, labels: tuple[float, float, int]
    ) -> None:
        if on_estimate is not None:
            on_estimate(est)
        if writer is not None:
            pending.append((est, pixels, ta, *labels))

    _warm_up(estimator, writer is not None)
    odo = LiveOdometry(estimator, config.fps)
    started = time.monotonic()
    acquisition: str | None = None
    with writer if writer is not None else contextlib.nullcontext():
        try:
            if config.servo is None:
                _camera_alone(config, odo, keep, writer, pending)
            else:
                acquisition = _on_the_rig(config, odo, keep, writer, pending, show_progress)
        except KeyboardInterrupt:
            log.info("interrupted: the session ends here, everything so far is kept")
        finally:
            if writer is not None and pending:
                writer.append(pending[:])
                pending.clear()
    lat = sorted(odo.latencies)
    seconds = time.monotonic() - started
    last = odo.last
    from thermal_odometry_cli.evaluation.estimators import describe

    return LiveSummary(
        frames=odo.frames,
        estimates=len(odo.speeds),
        dropped=odo.dropped,
        seconds=seconds,
        fps=odo.frames / seconds if seconds > 0 else 0.0,
        latency_ms={
            "median": statistics.median(lat) if lat else None,
            "p99": lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else None,
            "max": lat[-1] if lat else None,
        },
        heading_deg=odo.heading.heading(),
        heading_rmse_deg=odo.heading_errors(),
        final_heading_error_deg=None if last is None else last.heading_error_deg,
        acquisition_id=acquisition,
        log=None if writer is None else str(writer.out),
        estimator=describe(estimator),
    )


def _warm_up(estimator: Estimator, log: bool) -> None:
    """Pay the first estimate's and the first log write's one-off costs (an estimator's
    first call sets up its kernels, pyarrow's first write its codecs: up to a second)
    before the camera streams, so that they do not hold up the first frames."""
    estimator(np.full((1, estimator.nf, 24, 32), 20.0, np.float32))
    if log:
        import pyarrow as pa
        import pyarrow.parquet as pq

        from thermal_odometry_cli.dataset.shards import WRITE_OPTIONS

        est = LiveEstimate(0, 0, None, 0.0, None, 1, 0, 0.0)
        row = (est, np.zeros((24, 32), np.int16), 0, math.nan, math.nan, -1)
        pq.write_table(_log_table([row], 0), pa.BufferOutputStream(), **WRITE_OPTIONS)


def _flush(writer: Any, pending: list[tuple[Any, ...]]) -> None:
    if writer is not None:
        if pending:
            writer.append(pending[:])
            pending.clear()
        else:
            writer.poll()


def _camera_alone(
    config: LiveConfig,
    odo: LiveOdometry,
    keep: Callable[..., None],
    writer: Any,
    pending: list[tuple[Any, ...]],
) -> None:
    """Frames from the camera alone, numbered by arrival, until ``frames`` or Ctrl-C."""
    from thermal_odometry_cli.rig.camera import CameraError
    from thermal_odometry_cli.rig.sources import camera_for

    camera = camera_for(config.camera, config.baud, refresh_hz=2 * config.fps)
    camera.open()
    try:
        camera.configure(config.fps)
        numbering = StreamNumbering()
        nan = float("nan")
        lost = 0
        while config.frames is None or odo.frames < config.frames:
            try:
                frames = camera.read(0.05)
            except CameraError as e:
                log.warning("camera vanished (%s); reconnecting", e)
                gone = time.monotonic()
                _reconnect(camera, config)
                lost += max(1, round((time.monotonic() - gone) * config.fps))
                continue
            for f in frames:
                if config.frames is not None and odo.frames >= config.frames:
                    break
                est = odo.push(
                    numbering.number(f.skipped_before, lost + f.lost_before), f.host_ns, f.pixels
                )
                lost = 0
                keep(est, f.pixels, f.ta, (nan, nan, -1))
            _flush(writer, pending)
    finally:
        camera.close()


def _reconnect(camera: Any, config: LiveConfig) -> None:
    from thermal_odometry_cli.rig.sources import reopen

    reopen(camera, config.reconnect_s)


def _on_the_rig(
    config: LiveConfig,
    odo: LiveOdometry,
    keep: Callable[..., None],
    writer: Any,
    pending: list[tuple[Any, ...]],
    show_progress: bool,
) -> str:
    """The sweep, recorded as ``todo record`` records it, each labelled batch estimated."""
    from thermal_odometry_cli.rig.record import RecordConfig, record

    assert config.servo is not None
    rc = RecordConfig(
        data=Path(config.data),
        environment=config.environment,
        camera=config.camera,
        servo=config.servo,
        speeds_dps=config.speeds_dps,
        dwell_s=config.dwell_s,
        frames=config.frames,
        lens=config.lens,
        baud=config.baud,
        reconnect_s=config.reconnect_s,
    )

    def observe(batch: FrameBatch) -> None:
        assert batch.frame_index is not None
        for i in range(len(batch)):
            est = odo.push(
                int(batch.frame_index[i]),
                int(batch.timestamp_ns[i]),
                batch.pixels[i],
                float(batch.angle_deg[i]),
            )
            keep(
                est,
                batch.pixels[i],
                int(batch.sensor_temp[i]),
                (float(batch.speed_dps[i]), float(batch.angle_deg[i]), int(batch.segment_id[i])),
            )
        _flush(writer, pending)

    result = record(rc, show_progress=show_progress, observer=observe)
    return result.acquisition_id
