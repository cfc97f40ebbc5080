"""``todo simulate``: whole datasets from the simulated rig.

Each acquisition: a world for its environment, the sweep plan for its length,
the servo's response to it, and the camera rendering frame after frame; the
frames go through the GY-MCU90640 codec (the board's exact bytes and back) and
into the dataset through the crash-safe writer, labelled from the servo's
true motion:

labelled by the same labeller a recording uses (``rig/labels.py``), from the
status stream the servo controller would send for the plan: commanded speed
in constant-speed segments (after the servo has settled), the lagged
commanded motion elsewhere; the servo's true motion only drives the images.

Presets: ``paper`` reproduces Table 1 of the paper exactly (51,561 frames),
``demo`` is sized for ``todo demo``, ``tiny`` for tests.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.files import (
    manifest_lock,
    remove_durably,
    update_manifest,
    write_manifest,
)
from thermal_odometry_cli.dataset.schema import (
    ACQUISITION_ID,
    ENVIRONMENTS,
    MANIFEST_FILE,
    MANIFEST_LOCK_FILE,
    FrameBatch,
    Manifest,
    SensorConfig,
    acquisition_dir,
)
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, WriterConfig
from thermal_odometry_cli.errors import AcquisitionExistsError, ThermalOdometryError
from thermal_odometry_cli.errors import SimulationError as SimulationError
from thermal_odometry_cli.rig.camera import decode_frames, encode_frames
from thermal_odometry_cli.rig.labels import Latency, label_frames, plan_status
from thermal_odometry_cli.rig.sweep import DEFAULT_SPEEDS, SweepPlan, parse_speeds
from thermal_odometry_cli.servo_spec import ServoParams
from thermal_odometry_cli.sim.physics import (
    DEFAULT_PHYSICS,
    MountDraw,
    SensorDraw,
    ServoDraw,
    draw_mount,
    draw_sensor,
    draw_servo,
    draws_record,
    physics_problem,
)
from thermal_odometry_cli.sim.realistic import RealisticCamera
from thermal_odometry_cli.sim.scene import build_world
from thermal_odometry_cli.sim.sensor import Camera, SensorParams
from thermal_odometry_cli.sim.servo import simulate_servo

log = logging.getLogger(__name__)

SIMULATOR_VERSION = 1
CHUNK_FRAMES = 512
EPOCH = datetime(2026, 6, 1, tzinfo=UTC)  # simulated recordings are dated from here


def _split(total: int, parts: int) -> list[int]:
    """``total`` frames over ``parts`` acquisitions, the first ones one frame longer."""
    base, extra = divmod(total, parts)
    return [base + (i < extra) for i in range(parts)]


PRESETS: dict[str, dict[str, list[int]]] = {
    # Table 1 of the paper: acquisitions and frames per environment.
    "paper": {
        "lab": _split(12114, 4),
        "dining": _split(12130, 4),
        "kitchen": _split(12124, 4),
        "garden": _split(15193, 6),
    },
    # Enough for the CNN to learn something in a few minutes on 2 cores.
    "demo": {"lab": [1200] * 2, "dining": [1200] * 2, "kitchen": [1200] * 2, "garden": [1200] * 3},
    # Every environment and three garden folds in under 3,000 frames, for tests.
    "tiny": {"lab": [480], "dining": [480], "kitchen": [480], "garden": [480] * 3},
}


class SimulationInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped :func:`simulate_dataset`; what is on disk validates and resumes.

    A ``KeyboardInterrupt``, so that whoever does not know it still stops.

    Attributes:
        data: The dataset directory.
        done: Acquisitions written whole.
        total: Acquisitions the simulation makes.
    """

    def __init__(self, data: Path, done: int, total: int) -> None:
        super().__init__(f"{done} of {total} acquisitions written to {data}")
        self.data, self.done, self.total = data, done, total


@dataclass(frozen=True)
class SimulateConfig:
    """What ``todo simulate`` generates.

    Attributes:
        data: Dataset directory to create.
        preset: ``paper``, ``demo`` or ``tiny``: the acquisitions and their lengths.
        seed: Fixes everything: worlds, the sensor, the noise.
        speeds_dps: The speed schedule.
        accel_dps2: The controller's acceleration.
        limits_deg: The sweep's angle limits.
        sensor: The simulated camera.
        servo: The simulated servo.
        counts: Frames per acquisition per environment (default: the preset's).
        resume: Finish the simulation of these settings that ``data`` holds,
            interrupted: keep the acquisitions written whole, simulate the rest
            (the one that was being written from its start). The result is the
            uninterrupted run's, file for file.
        physics: ``realistic`` (the default: lens, mount, parallax, sensor
            residuals, servo and clock errors, drawn from ``seed``; see
            :mod:`thermal_odometry_cli.sim.physics`) or ``ideal`` (the
            equal-angle camera turning about its optical centre, frame for
            frame the simulator before issue 15).

    Raises:
        SimulationError: a setting is out of range or not a finite number.
    """

    data: Path = Path("data")
    preset: str = "demo"
    seed: int = 0
    speeds_dps: tuple[float, ...] = field(default_factory=lambda: parse_speeds(DEFAULT_SPEEDS))
    accel_dps2: float = 1500.0
    limits_deg: tuple[float, float] = (0.0, 180.0)
    sensor: SensorParams = field(default_factory=SensorParams)
    servo: ServoParams = field(default_factory=ServoParams)
    counts: dict[str, list[int]] | None = None
    resume: bool = False
    physics: str = DEFAULT_PHYSICS

    def __post_init__(self) -> None:
        problem = physics_problem(self.physics)
        if problem is not None:
            raise SimulationError(problem)
        self._check_numbers()
        if self.counts is None:
            if self.preset not in PRESETS:
                raise SimulationError(
                    f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}"
                )
            object.__setattr__(self, "counts", PRESETS[self.preset])
        if self.seed < 0:
            raise SimulationError(f"seed must be >= 0, got {self.seed}")
        assert self.counts is not None
        unknown = set(self.counts) - set(ENVIRONMENTS)
        if unknown:
            raise SimulationError(f"the simulator has no model of {', '.join(sorted(unknown))}")

    def _check_numbers(self) -> None:
        """Refuse non-finite settings (``nan`` passes every ``<`` check and poisons the frames)."""
        numbers: list[tuple[str, Any]] = [
            ("accel_dps2", self.accel_dps2),
            *((f"limits_deg[{i}]", v) for i, v in enumerate(self.limits_deg)),
            *((f"speeds_dps[{i}]", v) for i, v in enumerate(self.speeds_dps)),
            *((f"sensor.{k}", v) for k, v in asdict(self.sensor).items()),
            *((f"servo.{k}", v) for k, v in asdict(self.servo).items()),
        ]
        for name, v in numbers:
            if isinstance(v, int | float) and not isinstance(v, bool) and not math.isfinite(v):
                raise SimulationError(f"{name} must be a finite number, got {v!r}")
        if not self.accel_dps2 > 0:
            raise SimulationError(f"accel_dps2 must be > 0, got {self.accel_dps2!r}")
        if self.sensor.noise_scale < 0:
            raise SimulationError(f"noise_scale must be >= 0, got {self.sensor.noise_scale!r}")

    @classmethod
    def from_record(cls, record: dict[str, Any], data: Path = Path("data")) -> SimulateConfig:
        """The settings a dataset's ``simulator`` record (:meth:`to_dict`) was made with, so
        that its acquisitions can be simulated again (:class:`AcquisitionSim`) exactly.

        Raises:
            SimulationError: the record is not one this simulator wrote.
        """
        try:
            return cls(
                data=Path(data),
                preset=str(record["preset"]),
                seed=int(record["seed"]),
                speeds_dps=tuple(float(v) for v in record["speeds_dps"]),
                accel_dps2=float(record["accel_dps2"]),
                limits_deg=tuple(float(v) for v in record["limits_deg"]),  # type: ignore[arg-type]
                sensor=SensorParams(**record["sensor"]),
                servo=ServoParams(**record["servo"]),
                counts={e: [int(n) for n in v] for e, v in record["counts"].items()},
                physics=str(record.get("physics", "ideal")),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise SimulationError(
                f"the dataset's simulator record cannot be simulated again ({e}): it was made "
                "by another version of the simulator, or edited"
            ) from None

    @property
    def total_frames(self) -> int:
        assert self.counts is not None
        return sum(sum(v) for v in self.counts.values())

    @property
    def realistic(self) -> bool:
        return self.physics == "realistic"

    def sensor_draw(self) -> SensorDraw | None:
        """The physical sensor the realistic physics draws (None: ideal)."""
        return draw_sensor(self.sensor.lens, _seed(self.seed, 15)) if self.realistic else None

    def servo_draw(self) -> ServoDraw | None:
        """The servo unit the realistic physics draws (None: ideal)."""
        return draw_servo(_seed(self.seed, 15)) if self.realistic else None

    def to_dict(self) -> dict[str, Any]:
        sensor, servo = self.sensor_draw(), self.servo_draw()
        draws = {} if sensor is None or servo is None else {"draws": draws_record(sensor, servo)}
        # An ideal simulation's record is the one made before there was a choice, key for
        # key (so its files are too); a missing ``physics`` means ideal (Manifest.physics).
        physics = {"physics": self.physics, **draws} if self.realistic else {}
        return {
            "simulator_version": SIMULATOR_VERSION,
            **physics,
            "preset": self.preset,
            "seed": self.seed,
            "speeds_dps": list(self.speeds_dps),
            "accel_dps2": self.accel_dps2,
            "limits_deg": list(self.limits_deg),
            "sensor": self.sensor.to_dict(),
            "servo": asdict(self.servo),
            "counts": self.counts,
            "chunk_frames": CHUNK_FRAMES,
        }


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0])


class AcquisitionSim:
    """One simulated acquisition: its world, sweep plan, servo motion and camera.

    Args:
        config: The simulation settings.
        environment: Its environment.
        index: Its 1-based index in the environment (it seeds the placement).
        frames: How many frames it records.

    Raises:
        SimulationError: the sweep plan does not fit ``frames``.
    """

    def __init__(self, config: SimulateConfig, environment: str, index: int, frames: int) -> None:
        env_code = ENVIRONMENTS.index(environment)
        self.config, self.frames = config, frames
        self.world = build_world(
            environment,
            layout_seed=_seed(config.seed, 1, env_code),
            acquisition_seed=_seed(config.seed, 2, env_code, index),
            physics=config.physics,
        )
        self.fps = config.sensor.fps
        sensor = config.sensor_draw()
        self.mount: MountDraw | None = None
        if sensor is None:
            self.camera: Camera = Camera(
                config.sensor,
                self.world,
                sensor_seed=_seed(config.seed, 4),
                noise_seed=_seed(config.seed, 3, env_code, index),
            )
        else:
            self.mount = draw_mount(_seed(config.seed, 15), env_code, index)
            self.camera = RealisticCamera(
                config.sensor,
                self.world,
                sensor_seed=_seed(config.seed, 4),
                noise_seed=_seed(config.seed, 3, env_code, index),
                sensor=sensor,
                mount=self.mount,
            )
        # The frames come at the sensor's own clock; the host and the plan assume the nominal.
        self.period_s = 1.0 / self.fps if sensor is None else self.camera.frame_period_s
        self.t_end = frames * max(self.period_s, 1.0 / self.fps) + 1.0
        try:
            self.plan = SweepPlan.for_duration(
                config.speeds_dps,
                frames / self.fps,
                limits_deg=config.limits_deg,
                accel_dps2=config.accel_dps2,
            )
            self.trace = simulate_servo(
                self.plan, config.servo, self.t_end, unit=config.servo_draw()
            )
        except ThermalOdometryError as e:
            raise SimulationError(f"{environment}-{index:02d}: {e}") from None
        self.rng = np.random.default_rng(_seed(config.seed, 5, env_code, index))  # host jitter
        self.started = EPOCH + timedelta(days=7 * env_code + index, hours=self.world.params["hour"])

    @property
    def started_utc(self) -> str:
        return self.started.isoformat(timespec="seconds")

    def chunks(self) -> Iterator[FrameBatch]:
        """The frames, labelled, in chunks of :data:`CHUNK_FRAMES`."""
        s = self.config.sensor
        period = 1.0 / self.fps
        status = plan_status(self.plan, self.t_end)
        latency = Latency(
            transfer_s=s.transfer_s,
            lag_s=self.config.servo.lag_s,
            settle_s=self.config.servo.settle_s,
        )
        epoch_ns = int(self.started.timestamp() * 1e9)
        for start in range(0, self.frames, CHUNK_FRAMES):
            k = np.arange(start, min(start + CHUNK_FRAMES, self.frames))
            t0 = k * self.period_s
            pixels, ta = self.camera.frames(t0, self.trace.angle, k)
            pixels, ta = decode_frames(encode_frames(pixels, ta))  # the board's bytes, and back
            jitter = self.rng.uniform(0, s.latency_jitter_s, len(k))
            arrival = t0 + self.period_s + s.transfer_s + jitter
            # Ideal: the true exposure start; realistic: as record labels, the start from the
            # arrival and the nominal timing (the drawn clock is not the nominal one).
            start_s = t0 if self.mount is None else arrival - s.transfer_s - period
            labels = label_frames(status, start_s, period, latency)
            yield FrameBatch(
                pixels=pixels,
                timestamp_ns=epoch_ns + np.rint(arrival * 1e9).astype(np.int64),
                sensor_temp=ta,
                speed_dps=labels.speed_dps,
                angle_deg=labels.angle_deg,
                segment_id=labels.segment_id,
                frame_index=k.astype(np.int64),
            )

    def batch(self) -> FrameBatch:
        """All its frames at once."""
        return FrameBatch.concat(list(self.chunks()))


def sensor_config(params: SensorParams) -> SensorConfig:
    """The dataset's sensor record for a simulated camera."""
    return SensorConfig(
        fov_deg=params.fov_deg,
        refresh_hz=params.refresh_hz,
        fps=params.fps,
        reading_pattern=params.reading_pattern,
    )


def simulate_dataset(config: SimulateConfig, *, show_progress: bool = False) -> Manifest:
    """Generate a whole dataset in ``config.data`` (or finish one, with ``config.resume``).

    Ctrl-C closes the acquisition being written (the dataset validates) and
    raises :class:`SimulationInterrupted`; the same settings with ``resume``
    then finish it.

    Raises:
        AcquisitionExistsError: ``config.data`` already holds a dataset (and
            ``resume`` is off).
        SimulationError: the settings cannot be simulated, or (``resume``) the
            dataset was simulated with other settings, or is no simulation.
        SimulationInterrupted: Ctrl-C.
    """
    from thermal_odometry_cli.progress import progress

    root = Path(config.data)
    jobs = _jobs(config)
    sim = _settings(config)
    sim["acquisitions"] = {}
    if (root / MANIFEST_FILE).exists() and not config.resume:
        raise AcquisitionExistsError(
            f"{root} already holds a dataset, not overwriting; pass another --data or remove it"
            + _unfinished_hint(root, config, jobs)
        )
    if config.resume:
        sim["acquisitions"] = _prepare_resume(root, config, jobs)
    bar = progress(
        range(config.total_frames),
        desc=f"simulate {config.preset}",
        unit="frame",
        enabled=show_progress,
    )
    ticks = iter(bar)
    try:
        for env, index, n in jobs:
            acq_id = ACQUISITION_ID.format(environment=env, index=index)
            if acq_id in sim["acquisitions"]:  # written whole before an interrupt
                for _ in range(n):
                    next(ticks, None)
                continue
            acq = AcquisitionSim(config, env, index, n)
            with AcquisitionWriter.create(
                root,
                env,
                sensor=sensor_config(config.sensor),
                speeds_dps=config.speeds_dps,
                acquisition_id=acq_id,
                simulated=True,
                simulator=sim,
                started_utc=acq.started_utc,
                config=WriterConfig(durable_frames=CHUNK_FRAMES),
            ) as w:
                for batch in acq.chunks():
                    w.append(batch)
                    for _ in range(len(batch)):
                        next(ticks, None)
            sim["acquisitions"] = {
                **sim["acquisitions"],
                w.record.id: {
                    **acq.world.params,
                    "passes": len(acq.plan.passes),
                    "dwell_s": round(acq.plan.dwell_s, 3),
                    **({"mount": asdict(acq.mount)} if acq.mount is not None else {}),
                },
            }
            # The simulator's record of an acquisition is what marks it whole (see _whole).
            record = dict(sim)
            update_manifest(root, lambda m: replace(m, simulator=record))  # noqa: B023
    except KeyboardInterrupt as e:
        raise SimulationInterrupted(root, len(sim["acquisitions"]), len(jobs)) from e
    for _ in ticks:  # finish the bar
        pass
    return Manifest.read(root)


def _jobs(config: SimulateConfig) -> list[tuple[str, int, int]]:
    """(environment, index, frames) of every acquisition, in the order they are simulated."""
    assert config.counts is not None
    return [
        (env, i + 1, n) for env in ENVIRONMENTS for i, n in enumerate(config.counts.get(env, []))
    ]


def _settings(config: SimulateConfig) -> dict[str, Any]:
    """The settings as the manifest's ``simulator`` record holds them (through JSON)."""
    return dict(json.loads(json.dumps(config.to_dict())))


def _settings_diff(have: Any, want: dict[str, Any], prefix: str = "") -> list[str]:
    """Where the dataset's simulator settings differ from ``want``, in words."""
    if not isinstance(have, dict):
        return [f"{prefix.rstrip('.') or 'simulator'} {have!r} (dataset)"]
    out = []
    for key in sorted(set(have) | set(want)):
        if key == "acquisitions" and not prefix:
            continue
        a, b = have.get(key), want.get(key)
        if isinstance(a, dict) and isinstance(b, dict) and key != "counts":
            out += _settings_diff(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key} {a!r} (dataset) vs {b!r} (now)")
    return out


def _whole(manifest: Manifest, jobs: list[tuple[str, int, int]]) -> dict[str, Any]:
    """The simulator records of the acquisitions written whole, in simulation order.

    Whole: closed, with every frame, and recorded by the simulator (it records
    an acquisition only after its writer closed it).
    """
    listed = {a.id: a for a in manifest.acquisitions}
    records = dict((manifest.simulator or {}).get("acquisitions") or {})
    out = {}
    for env, index, n in jobs:
        acq_id = ACQUISITION_ID.format(environment=env, index=index)
        a = listed.get(acq_id)
        if a is not None and a.status == "closed" and a.frames == n and acq_id in records:
            out[acq_id] = records[acq_id]
    return out


def _unfinished_hint(root: Path, config: SimulateConfig, jobs: list[tuple[str, int, int]]) -> str:
    try:
        m = Manifest.read(root)
    except ThermalOdometryError:
        return ""
    if not m.simulated or _settings_diff(dict(m.simulator or {}), _settings(config)):
        return ""
    done = len(_whole(m, jobs))
    if done == len(jobs):
        return ""
    return (
        f" (it is this simulation, interrupted after {done} of {len(jobs)} acquisitions: "
        "run the same command with --resume to finish it)"
    )


def _prepare_resume(
    root: Path, config: SimulateConfig, jobs: list[tuple[str, int, int]]
) -> dict[str, Any]:
    """Check an interrupted simulation, bring it to a state to go on from.

    A crash is first repaired as ``todo repair`` would; acquisitions not
    written whole are then removed (they are simulated again from their
    start: the same seed gives the same frames). Nothing is changed when the
    settings differ.

    Returns:
        The simulator records of the acquisitions that are kept.
    """
    from thermal_odometry_cli.dataset.repair import repair_dataset

    want = _settings(config)
    if (root / MANIFEST_FILE).exists():
        _check_resumable(root, Manifest.read(root), want)
    if not root.is_dir() or not any(p.name != MANIFEST_LOCK_FILE for p in root.iterdir()):
        return {}  # interrupted before anything was written: start from the beginning
    repair_dataset(root)
    if not (root / MANIFEST_FILE).exists():
        return {}  # nothing was ever written (repair removed what was left)
    with manifest_lock(root):
        manifest = Manifest.read(root)
        _check_resumable(root, manifest, want)
        whole = _whole(manifest, jobs)
        dropped = [a for a in manifest.acquisitions if a.id not in whole]
        kept = manifest
        for a in dropped:
            kept = kept.without_acquisition(a.id)
        write_manifest(root, replace(kept, simulator={**want, "acquisitions": whole}))
    for a in dropped:
        log.info("simulating %s again from its start (%d frames were written)", a.id, a.frames)
        remove_durably([root / s.path for s in a.shards])
        adir = acquisition_dir(root, a.id)
        if adir.is_dir() and not any(adir.iterdir()):
            adir.rmdir()
    return whole


def _check_resumable(root: Path, manifest: Manifest, want: dict[str, Any]) -> None:
    if not manifest.simulated or manifest.simulator is None:
        raise SimulationError(
            f"{root} holds recorded data, not a simulation: there is nothing to resume; "
            "pass another --data"
        )
    diffs = _settings_diff(dict(manifest.simulator), want)
    if diffs:
        raise SimulationError(
            f"{root} was simulated with other settings: {'; '.join(diffs)}; resume it with the "
            "settings of its manifest's `simulator` record, or pass another --data"
        )
