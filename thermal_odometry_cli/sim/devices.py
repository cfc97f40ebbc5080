"""The emulated rig: a GY-MCU90640 and our servo controller on pseudo-terminals.

Both devices speak exactly the real bytes (``rig/camera.py``, ``rig/servo.py``)
on the slave side of a pty, fed by the simulator's physics, so ``todo record``
cannot tell them from hardware. Each device is reached through a stable
symlink (``camera``, ``servo`` in the rig's directory) that points at its
current pty; unplugging removes the link, replugging makes a new pty and
points the link at it, as a USB device would come back under the same name.

Time is virtual: ``speedup`` virtual seconds pass per real second. The
camera is powered on when the rig starts and sends a frame every 1/fps; the
controller runs its queued plan when told ``RUN``, starting at the next
camera frame boundary, and the camera's frame numbering (which keys the
sensor noise) and its Ta clock restart there. That makes a recording's frames
equal to ``todo simulate``'s for the same world and seed; a real rig has no
such alignment, and the recorder does not rely on it.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import math
import os
import pty
import tempfile
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thermal_odometry_cli.errors import SimulationError
from thermal_odometry_cli.mlx90640 import BAUD_CODES, BOARD_REFRESH_CODES, FRAME_HEADER, GY_BAUD
from thermal_odometry_cli.rig.camera import encode_frames
from thermal_odometry_cli.rig.servo import (
    PROTOCOL_VERSION,
    ProtocolError,
    Status,
    format_line,
    parse_line,
)
from thermal_odometry_cli.rig.sweep import PHASE_CODES, SweepError, SweepPlan, command
from thermal_odometry_cli.servo_spec import HOME_SPEED_DPS, STATUS_HZ, ServoParams
from thermal_odometry_cli.sim.i2c_sensor import EmulatedMLX90640, I2CFaults, I2CSocketServer
from thermal_odometry_cli.sim.scene import build_world
from thermal_odometry_cli.sim.sensor import Camera, SensorParams
from thermal_odometry_cli.sim.servo import ServoTrace, simulate_servo

log = logging.getLogger(__name__)

CAMERA_BAUDS = {code: baud for baud, code in BAUD_CODES.items()}
REFRESH_CODES = {code: fps for fps, code in BOARD_REFRESH_CODES.items()}
TERMIOS_BAUDS = {
    getattr(termios, f"B{b}"): b for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800)
}
FIRMWARE = "1.0.0-emulated"
CAMERA_KINDS = ("gy", "i2c")
MAX_STEPS = 32  # the firmware's queue


@dataclass
class Faults:
    """Faults to inject, for tests (virtual seconds after power-on).

    Attributes:
        corrupt_every: Flip one byte in every Nth camera frame (0: never).
        drop_every: Drop 100 bytes from every Nth camera frame (0: never).
        camera_stall_at: The camera stops sending for ``camera_stall_s`` from here.
        camera_stall_s: How long the stall lasts.
        camera_unplug_at: The camera's port vanishes here ...
        camera_unplug_s: ... and comes back (a new pty behind the same link) after this.
        servo_silent_at: The controller stops answering and reporting here.
    """

    corrupt_every: int = 0
    drop_every: int = 0
    camera_stall_at: float | None = None
    camera_stall_s: float = 0.0
    camera_unplug_at: float | None = None
    camera_unplug_s: float = 2.0
    servo_silent_at: float | None = None


@dataclass(frozen=True)
class RigWorld:
    """What the emulated rig looks at: the acquisition ``todo simulate`` would make."""

    environment: str = "garden"
    seed: int = 0
    index: int = 1


class _Pty:
    """One end of a device: a pty whose slave is reached through a symlink."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = -1
        self._slave = -1
        self.dropped = 0
        self.plug()

    def plug(self) -> None:
        self.master, self._slave = pty.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        tmp = self.link.with_name(self.link.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(self._slave))
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.master = self._slave = -1

    def baud(self) -> int:
        """The baud rate the host set on its end."""
        try:
            return TERMIOS_BAUDS.get(termios.tcgetattr(self._slave)[5], 0)
        except termios.error:
            return 0

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view and self.master >= 0:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                # The host is not reading and the kernel's buffer is full: the rest is
                # lost, as bytes sent to a port nobody reads are.
                self.dropped += len(view)
                return
            except OSError as e:
                if e.errno in (errno.EIO, errno.EBADF):
                    return
                raise
            view = view[n:]

    def read(self) -> bytes:
        if self.master < 0:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""


class EmulatedRig:
    """An emulated camera and servo controller, running until stopped.

    Args:
        world: Which simulated acquisition the camera sees.
        speedup: Virtual seconds per real second.
        sensor: The simulated camera.
        servo: The simulated servo.
        faults: Faults to inject.
        directory: Where the ``camera`` and ``servo`` links go (default: a new
            temporary directory).
        servo_firmware: An ELF of the controller's firmware to run in simavr
            (:class:`~thermal_odometry_cli.sim.avr_servo.FirmwareServo`) instead of
            the emulated controller: the host talks to the real program, and the
            servo, so the camera's view, follows the pulses it puts on pin 9.
        camera_kind: ``gy`` (a GY-MCU90640 on a pty) or ``i2c`` (a bare MLX90640's
            registers on the emulated I2C bus, :mod:`~thermal_odometry_cli.sim.i2c_sensor`,
            at ``i2c:DIR/camera``).
        i2c_faults: Faults of the bare sensor (``camera_kind="i2c"``).

    Raises:
        SimulationError: an environment the simulator has no model of, or
            ``speedup`` not > 0.
        SensorError: a sensor setting that is NaN or infinite.
    """

    def __init__(
        self,
        world: RigWorld | None = None,
        *,
        speedup: float = 1.0,
        sensor: SensorParams | None = None,
        servo: ServoParams | None = None,
        faults: Faults | None = None,
        directory: Path | None = None,
        servo_firmware: Path | None = None,
        camera_kind: str = "gy",
        i2c_faults: I2CFaults | None = None,
    ) -> None:
        from thermal_odometry_cli.dataset.schema import ENVIRONMENTS
        from thermal_odometry_cli.sim.presets import _seed

        self.world_spec = world or RigWorld()
        if self.world_spec.environment not in ENVIRONMENTS:
            raise SimulationError(f"the simulator has no model of {self.world_spec.environment!r}")
        if not speedup > 0:
            raise SimulationError("speedup must be > 0")
        self.speedup = speedup
        self.sensor = sensor or SensorParams()
        self.servo_params = servo or ServoParams()
        self.faults = faults or Faults()
        w = self.world_spec
        env_code = ENVIRONMENTS.index(w.environment)
        self.world = build_world(
            w.environment,
            layout_seed=_seed(w.seed, 1, env_code),
            acquisition_seed=_seed(w.seed, 2, env_code, w.index),
        )
        self.camera_model = Camera(
            self.sensor,
            self.world,
            sensor_seed=_seed(w.seed, 4),
            noise_seed=_seed(w.seed, 3, env_code, w.index),
        )
        self._tmp = None if directory else tempfile.TemporaryDirectory(prefix="todo-rig-")
        self.directory = Path(directory or self._tmp.name)  # type: ignore[union-attr]
        self.directory.mkdir(parents=True, exist_ok=True)
        if camera_kind not in CAMERA_KINDS:
            raise SimulationError(f"camera kind must be one of {CAMERA_KINDS}, not {camera_kind!r}")
        self.camera_kind = camera_kind
        self._camera = _Pty(self.directory / "camera")
        if camera_kind == "i2c":
            self._camera.unplug()  # no board on a pty: the sensor's bus takes its name
        self.i2c_sensor: EmulatedMLX90640 | None = None
        self._i2c: I2CSocketServer | None = None
        if camera_kind == "i2c":
            self.i2c_sensor = EmulatedMLX90640(self._i2c_scene, self.now, faults=i2c_faults)
            self._i2c = I2CSocketServer(self.i2c_sensor, self.directory / "camera")
        self.firmware = None
        if servo_firmware is not None:
            from thermal_odometry_cli.sim.avr_servo import FirmwareServo

            self.firmware = FirmwareServo(
                servo_firmware, self.directory / "servo", speedup=speedup, servo=self.servo_params
            )
        self._servo = _Pty(self.directory / "servo") if self.firmware is None else None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._t0 = 0.0
        self.failed = False
        # Camera board state.
        self.camera_baud = GY_BAUD
        self.fps = self.sensor.fps
        self.auto_mode = True
        self.emissivity = 95
        self.frames_sent = 0
        # The middle of each sent frame's exposure (virtual s), by a digest of its pixels:
        # what a test compares a recording's labels with (:meth:`exposure_of`).
        self.exposures: dict[bytes, float] = {}
        # Controller state.
        self.limits = (0.0, 180.0, 1500.0)
        self.queue: list[tuple[float, int]] = []
        self.run_at: float | None = None  # virtual time the plan started
        self.plan: SweepPlan | None = None
        self.trace: ServoTrace | None = None
        self.rest_angle = 0.0
        self.hold_from: tuple[float, float, float] | None = None  # (t, angle, speed) of a stop/home

    # -- life cycle --

    @property
    def camera_path(self) -> str:
        if self._i2c is not None:
            return f"i2c:{self._i2c.path}"
        return str(self._camera.link)

    @property
    def servo_path(self) -> str:
        return str(self.directory / "servo")

    def now(self) -> float:
        """Virtual seconds since power-on."""
        return (time.monotonic() - self._t0) * self.speedup

    def _sleep_until(self, v: float) -> bool:
        """Wait until virtual time ``v``; False if stopped meanwhile."""
        delay = (v - self.now()) / self.speedup
        return not self._stop.wait(max(delay, 0.0))

    def start(self) -> EmulatedRig:
        self._t0 = time.monotonic()
        if self.firmware is not None:
            self.firmware.t0 = self._t0
            self.firmware.start()
        if self._i2c is not None:  # on the bus before start() returns, as a powered sensor is
            assert self.i2c_sensor is not None
            self.i2c_sensor.power_on()
            self._i2c.plug()
        camera = self._run_camera if self._i2c is None else self._run_i2c
        for target in (camera,) + ((self._run_servo,) if self._servo else ()):
            t = threading.Thread(
                target=self._guard, args=(target,), daemon=True, name=target.__name__
            )
            t.start()
            self._threads.append(t)
        return self

    def _guard(self, target: Callable[[], None]) -> None:
        try:
            target()
        except Exception:  # a device thread must not die silently: say why, then stop
            log.exception("emulated device %s failed", target.__name__)
            self.failed = True

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)
        self._camera.unplug()
        if self._i2c is not None:
            self._i2c.unplug()
        if self._servo is not None:
            self._servo.unplug()
        if self.firmware is not None:
            self.firmware.stop()
        if self._tmp is not None:
            self._tmp.cleanup()

    def __enter__(self) -> EmulatedRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the servo's true motion --

    def heading(self, t: np.ndarray) -> np.ndarray:
        """The servo's true angle at virtual times ``t``."""
        if self.firmware is not None:
            return self.firmware.heading(t)
        with self._lock:
            run_at, trace, plan, hold = self.run_at, self.trace, self.plan, self.hold_from
            rest = self.rest_angle
        t = np.asarray(t, dtype=np.float64)
        out = np.full_like(t, rest)
        if run_at is not None and trace is not None and plan is not None:
            out = np.where(t >= run_at, trace.angle(t - run_at), out)
        if hold is not None:
            t_h, a_h, v_h = hold
            if v_h == 0:
                moved = np.full_like(t, a_h)
            else:  # HOME: straight to the low limit at a gentle speed
                lo = self.limits[0]
                moved = np.maximum(a_h - abs(v_h) * np.maximum(t - t_h, 0.0), lo)
            out = np.where(t >= t_h, moved, out)
        return out

    def commanded(self, v: float) -> Status:
        """What the controller commands at virtual time ``v`` (its status line)."""
        ms = round(v * 1000)
        with self._lock:
            run_at, plan, hold, rest = self.run_at, self.plan, self.hold_from, self.rest_angle
        if hold is not None and v >= hold[0]:
            angle = float(self.heading(np.array([v]))[0])
            moving = hold[2] != 0 and angle > self.limits[0]
            return Status(ms, angle, -HOME_SPEED_DPS if moving else 0.0, "A" if moving else "I", -1)
        if run_at is None or plan is None or v < run_at:
            return Status(ms, rest, 0.0, "I", -1)
        c = command(plan, np.array([v - run_at]))
        return Status(
            ms,
            float(c.angle_deg[0]),
            float(c.speed_dps[0]),
            PHASE_CODES[int(c.phase[0])],
            int(c.pass_no[0]),
        )

    # -- the camera --

    def exposure_of(self, pixels: np.ndarray) -> float | None:
        """The virtual time of the middle of the exposure of a frame this camera sent with
        these ``(24, 32)`` int16 pixels, or None if it sent none."""
        key = hashlib.blake2b(np.asarray(pixels, np.int16)[None].tobytes(), digest_size=16)
        return self.exposures.get(key.digest())

    def _run_camera(self) -> None:
        k = 0
        first = 0  # frame number keying the noise restarts when the plan runs
        f = self.faults
        while not self._stop.is_set():
            period = 1.0 / self.fps
            done = (k + 1) * period + self.sensor.transfer_s
            if not self._sleep_until(done):
                return
            t_frame = k * period
            if f.camera_unplug_at is not None and t_frame >= f.camera_unplug_at:
                f.camera_unplug_at = None
                self._camera.unplug()
                log.info("emulated camera unplugged at %.2f s", t_frame)
                if not self._sleep_until(self.now() + f.camera_unplug_s):
                    return
                self._camera.plug()
                k = math.ceil(self.now() / period)
                continue
            self._camera_commands()
            stalled = (
                f.camera_stall_at is not None
                and f.camera_stall_at <= t_frame < f.camera_stall_at + f.camera_stall_s
            )
            with self._lock:
                run_at = self.run_at
            if run_at is not None and k == round(run_at * self.fps):
                first = k
                self.camera_model._walk = 0.0  # the camera's Ta clock restarts with the plan
            if self.auto_mode and not stalled:
                self._send_frame(k, first, run_at)
            k += 1

    def _run_i2c(self) -> None:
        """The bare sensor answers on the bus by itself; this only unplugs and replugs it."""
        assert self._i2c is not None
        f = self.faults
        while f.camera_unplug_at is not None:
            if not self._sleep_until(f.camera_unplug_at):
                return
            f.camera_unplug_at = None
            self._i2c.unplug()
            log.info("emulated I2C sensor gone at %.2f s", self.now())
            if not self._sleep_until(self.now() + f.camera_unplug_s):
                return
            self._i2c.plug()

    def _i2c_scene(self, k: int, t_start: float) -> tuple[np.ndarray, float]:
        """What the bare sensor sees in frame ``k`` (both subpages, from ``t_start``): the
        simulator's frame for that time, numbered from RUN as the board's frames are."""
        with self._lock:
            run_at = self.run_at
        offset = run_at if run_at is not None else 0.0
        period = 2.0 / self.i2c_sensor.refresh_hz  # type: ignore[union-attr]
        if run_at is not None and t_start >= run_at - period / 2:
            number = round((t_start - run_at) / period)
        else:
            number = 10**9 + k
        pixels, ta = self.camera_model.frames(
            np.array([t_start - offset]), lambda tt: self.heading(tt + offset), np.array([number])
        )
        key = hashlib.blake2b(pixels.tobytes(), digest_size=16).digest()
        self.exposures[key] = t_start + self.camera_model.subpage_s
        self.frames_sent += 1
        return pixels[0] / 100.0, float(ta[0]) / 100.0

    def _send_frame(self, k: int, first: int, run_at: float | None) -> None:
        period = 1.0 / self.fps
        offset = run_at if run_at is not None else 0.0
        t = np.array([k * period - offset])
        # Frames before the plan runs draw their noise from a separate key range.
        number = np.array([k - first if run_at is not None else 10**9 + k])
        pixels, ta = self.camera_model.frames(t, lambda tt: self.heading(tt + offset), number)
        key = hashlib.blake2b(pixels.tobytes(), digest_size=16).digest()
        self.exposures[key] = float(t[0]) + offset + self.camera_model.subpage_s
        data = encode_frames(pixels, ta)
        f = self.faults
        self.frames_sent += 1
        if f.corrupt_every and self.frames_sent % f.corrupt_every == 0:
            b = bytearray(data)
            b[700] ^= 0x55
            data = bytes(b)
        if f.drop_every and self.frames_sent % f.drop_every == 0:
            data = data[:500] + data[600:]
        if self._camera.baud() not in (0, self.camera_baud):
            data = bytes(np.random.default_rng(k).integers(0, 256, len(data), dtype=np.uint8))
        self._camera.write(data)

    def _camera_commands(self) -> None:
        data = self._camera.read()
        for i in range(len(data) - 3):
            if data[i] != 0xA5 or (data[i] + data[i + 1] + data[i + 2]) & 0xFF != data[i + 3]:
                continue
            cmd, arg = data[i + 1], data[i + 2]
            if cmd == 0x15 and arg in CAMERA_BAUDS:
                self.camera_baud = CAMERA_BAUDS[arg]
            elif cmd == 0x25 and arg in REFRESH_CODES:
                self.fps = REFRESH_CODES[arg]
            elif cmd == 0x35 and arg == 0x01:
                self.auto_mode = False
                self._send_frame(int(self.now() * self.fps), 0, self.run_at)
            elif cmd == 0x35 and arg == 0x02:
                self.auto_mode = True
            elif cmd == 0x45 and arg <= 100:
                self.emissivity = arg
            elif cmd == 0x55:
                self._camera.write(
                    FRAME_HEADER[:2] + bytes([self.emissivity, (0xB4 + self.emissivity) & 0xFF])
                )

    # -- the servo controller --

    def _run_servo(self) -> None:
        assert self._servo is not None
        buf = b""
        tick = 1.0 / STATUS_HZ
        n = 0
        while not self._stop.is_set():
            n += 1
            if not self._sleep_until(n * tick):
                return
            silent_at = self.faults.servo_silent_at
            if silent_at is not None and self.now() >= silent_at:
                self._servo.read()
                continue
            buf += self._servo.read()
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                self._servo.write(self._answer(raw))
            self._servo.write(format_line(self.commanded(n * tick).body()))

    def _answer(self, raw: bytes) -> bytes:
        try:
            body = parse_line(raw)
        except ProtocolError:
            return format_line("ERR checksum")
        words = body.split()
        v = self.now()
        try:
            if body == "HELLO":
                return format_line(
                    f"TODO-SERVO {PROTOCOL_VERSION} fw={FIRMWARE} "
                    f"range={self.servo_params.range_deg:g} max={self.servo_params.max_speed_dps:g}"
                )
            if words[0] == "LIMITS" and len(words) == 4:
                lo, hi, acc = (float(x) for x in words[1:])
                if not (0 <= lo < hi <= self.servo_params.range_deg and acc > 0):
                    return format_line("ERR limits")
                self.limits = (lo, hi, acc)
                return format_line("OK LIMITS")
            if words[0] == "PLAN" and len(words) == 3:
                speed, passes = float(words[1]), int(words[2])
                if (
                    not (0 < speed <= self.servo_params.max_speed_dps and passes >= 1)
                    or len(self.queue) >= MAX_STEPS
                ):
                    return format_line("ERR plan")
                self.queue.append((speed, passes))
                return format_line(f"OK PLAN {len(self.queue)}")
            if body == "RUN":
                return self._start_run(v)
            if body in ("STOP", "HOME"):
                angle = float(self.heading(np.array([v]))[0])
                with self._lock:
                    self.queue = []
                    self.hold_from = (v, angle, HOME_SPEED_DPS if body == "HOME" else 0.0)
                return format_line(f"OK {body}")
            if body == "QUERY":
                return format_line(self.commanded(v).body())
        except (ValueError, IndexError):
            return format_line("ERR bad arguments")
        return format_line("ERR unknown command")

    def _start_run(self, v: float) -> bytes:
        lo, hi, acc = self.limits
        if not self.queue:
            return format_line("ERR nothing planned")
        try:
            plan = SweepPlan(
                tuple(s for s, _ in self.queue),
                limits_deg=(lo, hi),
                accel_dps2=acc,
                explicit_steps=tuple(self.queue),
            )
        except SweepError as e:
            return format_line(f"ERR {e}")
        trace = simulate_servo(plan, self.servo_params, plan.duration_s + 2.0)
        # The next camera frame boundary after now (not after the command arrived:
        # computing the trace took time, and the camera must not have passed it).
        run_at = (math.floor(self.now() * self.fps) + 2) / self.fps
        with self._lock:
            self.plan, self.trace, self.run_at, self.hold_from = plan, trace, run_at, None
            self.rest_angle = lo
        return format_line(f"OK RUN {round(run_at * 1000)}")
