"""``todo record``: one acquisition from the camera and the servo controller.

The recorder configures both devices, queues the sweep plan on the controller
(``LIMITS``, ``HOME``, one ``PLAN`` per speed step, ``RUN``), then reads frames
and status lines side by side. Each frame is placed on the controller's clock
(:class:`_Clock`), numbered by its time slot since ``RUN`` (:class:`_Numbering`;
a gap shows as missing indices), labelled by
:func:`thermal_odometry_cli.rig.labels.label_frames` once the status lines
covering its exposure have arrived, and appended through the crash-safe writer.
The design, and why: docs/hardware.md, "How frames are numbered and recorded".
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.schema import LENSES_DEG, FrameBatch, SensorConfig
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, refuse_non_dataset
from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.rig.camera import CameraError
from thermal_odometry_cli.rig.labels import Latency, StatusArrays, label_frames, status_arrays
from thermal_odometry_cli.rig.mlx_i2c import BARE_BOARD, MLX90640Camera
from thermal_odometry_cli.rig.servo import ServoController, ServoError, Status
from thermal_odometry_cli.rig.sources import Camera, camera_for, reopen
from thermal_odometry_cli.rig.sweep import DEFAULT_SPEEDS, SweepPlan, parse_speeds

log = logging.getLogger(__name__)


class RecordError(ThermalOdometryError):
    """The recording cannot start or go on."""


@dataclass(frozen=True)
class RecordConfig:
    """What ``todo record`` records.

    Attributes:
        data: Dataset directory.
        environment: Where the rig stands.
        camera: The camera's port.
        servo: The servo controller's port.
        speeds_dps: The speed schedule.
        dwell_s: Time at each speed (at least one pass each way).
        frames: Record exactly this many frames instead (the plan is fitted to it).
        limits_deg: Sweep limits.
        accel_dps2: The controller's acceleration.
        lens: ``BAB`` (55 x 35 deg) or ``BAA`` (110 x 75 deg), for the manifest.
        baud: Camera baud rate; None detects it.
        resume: Continue the environment's last acquisition in new files.
        servo_timeout_s: A controller silent this long stops the recording.
        reconnect_s: How long to keep trying to reopen a camera that vanished.
        latency: The timing model.
    """

    data: Path
    environment: str
    camera: str
    servo: str
    speeds_dps: tuple[float, ...] = field(default_factory=lambda: parse_speeds(DEFAULT_SPEEDS))
    dwell_s: float = 30.0
    frames: int | None = None
    limits_deg: tuple[float, float] = (0.0, 180.0)
    accel_dps2: float = 1500.0
    lens: str = "BAB"
    baud: int | None = 460800
    resume: bool = False
    servo_timeout_s: float = 2.0
    reconnect_s: float = 30.0
    latency: Latency = field(default_factory=Latency)

    def __post_init__(self) -> None:
        if self.lens not in LENSES_DEG:
            raise RecordError(f"--lens must be one of {', '.join(LENSES_DEG)}")
        if self.frames is not None and self.frames < 1:
            raise RecordError("--frames must be >= 1")


@dataclass
class RecordResult:
    acquisition_id: str
    frames: int
    dropped: int
    bad_checksums: int
    resyncs: int
    reconnects: int
    seconds: float


class _Clock:
    """The controller's clock as a function of the host's, from status lines."""

    def __init__(self) -> None:
        self.samples: deque[tuple[float, float]] = deque(maxlen=500)  # (host s, ctrl s)

    def add(self, statuses: list[Status]) -> None:
        for s in statuses:
            self.samples.append((s.host_ns / 1e9, s.ms / 1000))

    def ready(self) -> bool:
        """Enough lines (half a second of them) for a fit that places frames to a slot."""
        return len(self.samples) >= 25

    def to_ctrl(self, host_s: np.ndarray) -> np.ndarray:
        h = np.array([a for a, _ in self.samples])
        c = np.array([b for _, b in self.samples])
        rate = np.polyfit(h - h[0], c, 1)[0] if np.ptp(h) > 0.05 else 1.0
        # Lines arrive late, never early: the status that came fastest fixes the offset.
        offset = float(np.max(c - rate * (h - h[0])))
        return np.asarray(offset + rate * (np.asarray(host_s) - h[0]))


# (index, ctrl arrival s, pixels, ta, a bare sensor's raw words or None)
_Pending = tuple[int, float, np.ndarray, int, np.ndarray | None]


class _Numbering:
    """Frame indices since RUN, from the frames' arrivals on the controller's clock.

    Frame k arrives at ``t_ref`` + k periods or later (reads are late, never
    early); see docs/hardware.md, "How frames are numbered and recorded".
    Numbered frames wait in ``pending`` until the status lines covering their
    exposure have arrived.
    """

    def __init__(self, run_s: float, period: float, transfer_s: float) -> None:
        self.run_s = run_s
        self.period = period
        self.transfer_s = transfer_s
        self.nominal = run_s + period + transfer_s  # frame 0's arrival, if exposed at RUN
        self.t_ref: float | None = None  # set by the first frame exposed after RUN
        # t_ref's floor: a quarter period below the first frame's anchor. The camera's
        # frames come at a phase of their own against RUN (any phase, on a real rig), so
        # the floor follows the first frame, not RUN's nominal slot.
        self.floor: float | None = None
        self.anchors: deque[float] = deque(maxlen=64)
        self.pending: list[_Pending] = []
        self.last_index = -1  # the last index appended to the writer

    def number(self, arrival_ctrl: float) -> int | None:
        """The frame's index since RUN (a gap in the indices is a dropped frame).

        Returns:
            The index, or None for a frame exposed before RUN.
        """
        period = self.period
        if self.t_ref is None:
            start = arrival_ctrl - self.transfer_s - period
            if start < self.run_s - period / 2:
                return None  # exposed before RUN
            self.t_ref = self.nominal
        k = own = round((arrival_ctrl - self.t_ref) / period)
        pending = self.pending
        prev = pending[-1][0] if pending else self.last_index
        if k <= prev:
            # Two frames in one slot: the earlier one, read late, gets its slot back.
            if (
                pending
                and (len(pending) < 2 or pending[-2][0] < pending[-1][0] - 1)
                and (pending[-1][0] - 1 > self.last_index)
            ):
                pending[-1] = (pending[-1][0] - 1, *pending[-1][1:])
                k = max(k, pending[-1][0] + 1)
            else:
                k = prev + 1
        if k == own:
            self.anchors.append(arrival_ctrl - k * period)
            if self.floor is None:
                self.floor = self.anchors[0] - period / 4
            self.t_ref = max(self.floor, float(np.median(self.anchors)))
        return k

    def take_ready(self, latest_s: float, done: bool) -> list[_Pending]:
        """Take the pending frames whose exposure the status lines up to ``latest_s`` cover.

        Args:
            latest_s: The latest status line's time on the controller's clock.
            done: The plan is over: take every pending frame.
        """
        assert self.t_ref is not None
        n = 0
        while n < len(self.pending) and (
            done
            or self.t_ref + self.pending[n][0] * self.period - self.transfer_s + 0.04 <= latest_s
        ):
            n += 1
        ready, self.pending = self.pending[:n], self.pending[n:]
        return ready

    def exposure_start(self, idx: np.ndarray) -> np.ndarray:
        """When the exposures of slots ``idx`` began, on the controller's clock."""
        assert self.t_ref is not None
        return np.asarray(self.t_ref + idx * self.period - self.transfer_s - self.period)


def _plan(config: RecordConfig, fps: float, speeds: tuple[float, ...]) -> SweepPlan:
    if config.frames is not None:
        return SweepPlan.for_duration(
            speeds, config.frames / fps, limits_deg=config.limits_deg, accel_dps2=config.accel_dps2
        )
    return SweepPlan(speeds, config.dwell_s, config.limits_deg, config.accel_dps2)


def _remaining_speeds(
    root: Path, acquisition_id: str, speeds: tuple[float, ...]
) -> tuple[float, ...]:
    """The speeds not yet recorded both ways in an acquisition's segments."""
    from thermal_odometry_cli.dataset.reader import load_frames

    f = load_frames(root, acquisitions=[acquisition_id], pixels="none")
    seg = f.segment_id >= 0
    done = set(np.round(f.speed_dps[seg], 1).tolist())
    return tuple(v for v in speeds if not (round(v, 1) in done and round(-v, 1) in done))


def record(
    config: RecordConfig,
    *,
    show_progress: bool = False,
    observer: Callable[[FrameBatch], None] | None = None,
) -> RecordResult:
    """Record one acquisition (or continue one with ``resume``).

    Args:
        config: What to record.
        show_progress: A bar over the plan's speed steps.
        observer: Called with every batch of frames as it is appended to the
            acquisition (numbered and labelled, in frame order): how ``todo live``
            estimates while it records.

    Raises:
        CameraError, ServoError: a device cannot be opened or stops working.
        RecordError: nothing to record.
        DatasetError: the dataset refuses the acquisition.
    """
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.progress import progress_bar

    fps = 8.0
    sensor = SensorConfig(fov_deg=LENSES_DEG[config.lens], refresh_hz=16.0, fps=fps)
    speeds = config.speeds_dps
    resume_id = None
    eeprom_sha256 = None
    if config.resume:
        m = Manifest.read(config.data)
        if m.sensor.eeprom is not None:  # a bare sensor: the same one must be on the bus
            from thermal_odometry_cli.rig.melexis import eeprom_sha256 as sha

            eeprom_sha256 = sha(np.array(m.sensor.eeprom))
        mine = [a for a in m.acquisitions if a.environment == config.environment]
        if not mine:
            raise RecordError(f"no {config.environment} acquisition in {config.data} to resume")
        resume_id = mine[-1].id
        if tuple(mine[-1].speeds_dps) != tuple(speeds):
            raise RecordError(
                f"{resume_id} was recorded with its own schedule "
                f"({', '.join(f'{v:g}' for v in mine[-1].speeds_dps)} deg/s); resume it with "
                "the same --speeds, or record a new acquisition"
            )
        speeds = _remaining_speeds(config.data, resume_id, speeds)
        if not speeds:
            raise RecordError(
                f"{resume_id} already covers every speed both ways; nothing to resume"
            )
    plan = _plan(config, fps, speeds)
    if len(plan.steps()) > MAX_PLAN_STEPS:
        raise RecordError(
            f"the plan has {len(plan.steps())} speed steps; the controller queues at most "
            f"{MAX_PLAN_STEPS}: use fewer --speeds"
        )
    _check_environment(config)
    if not config.resume:  # before any device moves: a folder that is no dataset is refused
        refuse_non_dataset(Path(config.data))
    _warm_up_writer()

    camera = camera_for(config.camera, config.baud, refresh_hz=2 * fps, eeprom_sha256=eeprom_sha256)
    camera.open()
    if isinstance(camera, MLX90640Camera):
        # A bare sensor: frames are stamped when its data-ready bit is seen, and the
        # dataset keeps the EEPROM its raw words (the shards' raw_words) need.
        config = replace(config, latency=replace(config.latency, transfer_s=camera.transfer_s))
        assert camera.eeprom is not None  # open() read it
        sensor = replace(
            sensor,
            board=BARE_BOARD,
            emissivity=camera.emissivity,
            eeprom=tuple(int(w) for w in camera.eeprom),
        )
    try:
        with ServoController(config.servo, timeout=config.servo_timeout_s) as servo:
            camera.configure(fps)  # the board's "8 Hz": 8 full frames/s (the sensor's 16 Hz)
            camera.frames(1, timeout=3.0)  # it answers like a camera
            lo, hi = config.limits_deg
            servo.limits(lo, hi, config.accel_dps2)
            servo.home()
            _wait_home(servo, lo, config.servo_timeout_s + 30)
            for v, n in plan.steps():
                servo.plan(v, n)
            writer = (
                AcquisitionWriter.resume(config.data, resume_id, sensor=sensor)
                if resume_id
                else AcquisitionWriter.create(
                    config.data, config.environment, sensor=sensor, speeds_dps=config.speeds_dps
                )
            )
            bar = progress_bar(
                total=len(plan.steps()),
                desc=f"record {writer.record.id}",
                unit="step",
                enabled=show_progress,
            )
            with writer:
                try:
                    return _run(config, plan, camera, servo, writer, bar, fps, observer)
                except BaseException:
                    # The servo first, then the files (the writer closes on the way out).
                    with contextlib.suppress(ServoError):
                        servo.stop()
                    raise
                finally:
                    bar.close()
    finally:
        camera.close()


MAX_PLAN_STEPS = 32  # the firmware's PLAN queue


def _check_environment(config: RecordConfig) -> None:
    """Refuse an environment the dataset does not know before moving anything."""
    from thermal_odometry_cli.dataset.schema import ENVIRONMENTS, MANIFEST_FILE, Manifest
    from thermal_odometry_cli.errors import DatasetMismatchError

    known = (
        Manifest.read(config.data).environments
        if (config.data / MANIFEST_FILE).exists()
        else ENVIRONMENTS
    )
    if config.environment not in known:
        raise DatasetMismatchError(
            f"unknown environment {config.environment!r}; this dataset has: {', '.join(known)}"
        )


def _warm_up_writer() -> None:
    """Pay pyarrow's first-write costs now (imports, codec set-up: about 0.25 s).

    Paid at the first part instead, they would stall the loop while frames pile
    up in the port's buffer, and some would be lost."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from thermal_odometry_cli.dataset.shards import WRITE_OPTIONS, batch_to_table

    z = np.zeros(1)
    batch = FrameBatch(np.zeros((1, 24, 32), np.int16), z, z, z, z, z - 1, np.zeros(1, np.int64))
    pq.write_table(
        batch_to_table(batch, "warm-01", "warm"), pa.BufferOutputStream(), **WRITE_OPTIONS
    )


def _wait_home(servo: ServoController, lo: float, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = servo.poll()
        if got and got[-1].phase == "I" and abs(got[-1].angle_deg - lo) < 0.5:
            return
        time.sleep(0.005)
    raise ServoError(f"the servo did not reach home ({lo:g} deg) within {timeout:g} s")


def _run(
    config: RecordConfig,
    plan: SweepPlan,
    camera: Camera,
    servo: ServoController,
    writer: AcquisitionWriter,
    bar: Any,
    fps: float,
    observer: Callable[[FrameBatch], None] | None = None,
) -> RecordResult:
    """Run the plan and record its frames until it ends (or ``frames`` are numbered)."""
    lat = config.latency
    period = 1.0 / fps
    run_ms = servo.run()
    run_s = run_ms / 1000
    clock = _Clock()
    numbering = _Numbering(run_s, period, lat.transfer_s)
    recent: deque[Status] = deque(maxlen=10 * 50)
    host_at_run: int | None = None
    base_index = writer.next_frame_index
    reconnects = 0
    started = time.monotonic()
    last_status = time.monotonic()
    step_ends = np.cumsum([n for _, n in plan.steps()])
    shown_step = 0
    end_s = run_s + plan.duration_s if config.frames is None else run_s + config.frames * period
    early: list[Any] = []  # frames read before the clock fit is ready
    seg_base = _next_segment(config, writer)

    while True:
        got = servo.poll()
        if got:
            last_status = time.monotonic()
            clock.add(got)
            recent.extend(got)
            done_passes = got[-1].pass_no + (1 if got[-1].phase == "I" else 0)
            step = int(np.searchsorted(step_ends, max(done_passes, 0), side="right"))
            if step > shown_step:
                bar.update(step - shown_step)
                shown_step = step
        elif time.monotonic() - last_status > config.servo_timeout_s:
            raise _servo_silent(config, servo, writer)
        try:
            frames = camera.read(0.02)
        except CameraError as e:
            log.warning("camera vanished (%s); reconnecting", e)
            _reconnect(camera, config)
            reconnects += 1
            frames = []
        if frames and not clock.ready():
            early += frames  # numbered once the clock fit can place them
            frames = []
        elif early and clock.ready():
            frames, early = early + frames, []
        if frames:
            arrivals = clock.to_ctrl(np.array([f.host_ns / 1e9 for f in frames]))
            if host_at_run is None:
                host_at_run = int(frames[0].host_ns - (arrivals[0] - run_s) * 1e9)
                # A resumed acquisition's clock goes on after its last frame.
                host_at_run = max(host_at_run, writer.last_timestamp_ns or 0)
            for f, a in zip(frames, arrivals, strict=True):
                k = numbering.number(float(a))
                if k is not None and (config.frames is None or k < config.frames):
                    numbering.pending.append((k, float(a), f.pixels, f.ta, f.raw_words))
        # Label what the status lines already cover (exposures placed by index).
        if numbering.pending and recent and numbering.t_ref is not None:
            latest = recent[-1].ms / 1000
            ready = numbering.take_ready(latest, done=latest > end_s + 0.2)
            if ready:
                _append(
                    writer,
                    ready,
                    numbering,
                    status_arrays(list(recent), run_ms),
                    lat,
                    host_at_run=host_at_run or 0,
                    first_index=base_index,
                    first_segment=seg_base,
                    observer=observer,
                )
        writer.poll()
        _show_rate(bar, writer, camera, time.monotonic() - started)
        if recent and recent[-1].ms / 1000 > end_s + 0.2:
            break  # the plan is done; what was pending has just been written
        if config.frames is not None and numbering.last_index + 1 >= config.frames:
            break
    bar.update(len(step_ends) - shown_step)
    st = camera.stats
    n = writer.frames_written + writer.frames_buffered
    return RecordResult(
        acquisition_id=writer.record.id,
        frames=n,
        dropped=max(0, numbering.last_index + 1 - n),
        bad_checksums=st.bad_checksums,
        resyncs=st.resyncs,
        reconnects=reconnects,
        seconds=time.monotonic() - started,
    )


def _append(
    writer: AcquisitionWriter,
    ready: list[_Pending],
    numbering: _Numbering,
    status: StatusArrays,
    lat: Latency,
    *,
    host_at_run: int,
    first_index: int,
    first_segment: int,
    observer: Callable[[FrameBatch], None] | None = None,
) -> None:
    """Label numbered frames from the status lines and append them to the writer.

    Args:
        host_at_run: The host clock at RUN (ns): the origin of the timestamps.
        first_index: The index of this session's frame 0 (after a resumed
            acquisition's frames).
        first_segment: This session's first segment id (likewise).
    """
    period = numbering.period
    idx = np.array([p[0] for p in ready])
    labels = label_frames(status, numbering.exposure_start(idx) - numbering.run_s, period, lat)
    batch = FrameBatch(
        pixels=np.stack([p[2] for p in ready]),
        # The arrival on the rig clock from the index, free of the host's read jitter.
        timestamp_ns=host_at_run
        + np.rint(((idx + 1) * period + lat.transfer_s) * 1e9).astype(np.int64),
        sensor_temp=np.array([p[3] for p in ready]),
        raw_words=(
            np.stack([p[4] for p in ready])  # type: ignore[misc]
            if all(p[4] is not None for p in ready)
            else None
        ),
        speed_dps=labels.speed_dps,
        angle_deg=labels.angle_deg,
        segment_id=np.where(labels.segment_id >= 0, labels.segment_id + first_segment, -1).astype(
            np.int32
        ),
        frame_index=first_index + idx,
    )
    writer.append(batch)
    numbering.last_index = int(idx[-1])
    if observer is not None:
        observer(batch)


def _servo_silent(
    config: RecordConfig, servo: ServoController, writer: AcquisitionWriter
) -> ServoError:
    """Command the servo home (in case it still listens); the error that stops the recording."""
    with contextlib.suppress(ServoError):
        servo.home()
    return ServoError(
        f"the servo controller on {config.servo} stopped answering; the recording "
        f"was stopped (and the servo commanded home). {writer.frames_written} frames "
        f"are saved in {writer.record.id}: continue with --resume"
    )


def _show_rate(bar: Any, writer: AcquisitionWriter, camera: Camera, elapsed: float) -> None:
    """Frames so far, their rate and the link's errors, beside the progress bar."""
    st = camera.stats
    bar.set_postfix_str(
        f"{writer.frames_written + writer.frames_buffered} frames, "
        f"{(writer.frames_written + writer.frames_buffered) / max(elapsed, 1e-9):.1f} fps, "
        f"{st.bad_checksums} bad, {st.resyncs} resyncs"
    )


def _next_segment(config: RecordConfig, writer: AcquisitionWriter) -> int:
    """The first segment id of this session: after those already in a resumed acquisition."""
    if not writer.record.shards:
        return 0
    from thermal_odometry_cli.dataset.reader import load_frames

    f = load_frames(config.data, acquisitions=[writer.record.id], pixels="none")
    return int(f.segment_id.max(initial=-1)) + 1


def _reconnect(camera: Camera, config: RecordConfig) -> None:
    reopen(camera, config.reconnect_s, "the frames so far are saved: continue with --resume")
