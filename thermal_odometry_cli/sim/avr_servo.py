"""The servo controller's real firmware in simavr, driving the simulated servo.

:class:`FirmwareServo` runs the simavr harness (``todo_simavr``, built by
:func:`~thermal_odometry_cli.rig.avr.build_harness`) on an ELF of
``todo_servo.ino``: the AVR's USART0 is a pseudo-terminal the host talks to as
to a real controller, and every pulse the firmware puts on pin 9 is reported
with the AVR cycle it rose at. The servo follows the pulses, not a plan: each
pulse's width is a commanded angle (the servo's 1000-2000 us for 0-180 deg,
:data:`~thermal_odometry_cli.servo_spec.PULSE_US_AT_0`), taken up when the
pulse ends, and the servo's position loop follows that staircase as a
critically damped second-order system (``ServoParams.bandwidth_hz``), as in
:func:`~thermal_odometry_cli.sim.servo.simulate_servo`.

Time: the harness runs the AVR ``speedup`` times faster than the wall clock
(when the machine is fast enough; it says how far it falls behind) and reports
each pulse with the wall time (``CLOCK_MONOTONIC``) it was emitted at.
:meth:`FirmwareServo.heading` takes the caller's virtual time (seconds since the
caller's own ``t0``, times ``speedup``), so the emulated camera sees what the
firmware had commanded by then, exactly as the host receives its lines.
"""

from __future__ import annotations

import logging
import math
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Any

import numpy as np

from thermal_odometry_cli.errors import SimulationError
from thermal_odometry_cli.servo_spec import PULSE_US_AT_0, PULSE_US_AT_RANGE, ServoParams

log = logging.getLogger(__name__)

F_CPU = 16_000_000


class FirmwareServo:
    """The firmware in simavr and the servo its pulses drive.

    Args:
        elf: The firmware (``todo rig firmware --build``'s ``.elf``).
        link: Where the symlink to the AVR's UART pty goes.
        speedup: AVR seconds per wall second.
        t0: The caller's ``time.monotonic()`` at its virtual time 0.
        servo: The servo's response and range.
        harness: The ``todo_simavr`` program (default: built now, or from its cache).
        hex_image: An Intel HEX to load and reset into instead of (or before) ``elf``:
            a program as avrdude uploads it, or a bootloader.
        reset_delay_s: Wall seconds the AVR sits in its bootloader before the program
            starts, dropping what the host sends (a board the host's opening of the port
            reset: about 0.5-1.6 s on an Uno).
    """

    def __init__(
        self,
        elf: Path | None,
        link: Path,
        *,
        speedup: float = 1.0,
        t0: float | None = None,
        servo: ServoParams | None = None,
        harness: Path | None = None,
        hex_image: Path | None = None,
        reset_delay_s: float = 0.0,
    ) -> None:
        if elf is not None and not Path(elf).is_file():
            raise SimulationError(
                f"{elf} is not a firmware file; build one with `todo rig firmware --build`"
            )
        self.elf, self.link, self.speedup = elf, Path(link), speedup
        self.t0 = time.monotonic() if t0 is None else t0
        self.servo = servo or ServoParams()
        self.harness = harness
        self.hex_image = hex_image
        self.reset_delay_s = reset_delay_s
        self._lock = threading.Lock()
        self._ends: list[float] = []  # virtual time each pulse ended
        self._rises: list[float] = []  # AVR time (s since its reset) each pulse rose
        self._widths: list[float] = []  # its width, us
        self._state: list[tuple[float, float]] = []  # servo (angle, speed) as it ended
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self._errors: IO[str] | None = None
        self.lag_s = 0.0  # how far the AVR fell behind the wall clock, at worst

    # -- life cycle --

    def start(self) -> FirmwareServo:
        from thermal_odometry_cli.rig.avr import build_harness

        exe = self.harness or build_harness()
        cmd = [str(exe), "--speedup", repr(self.speedup), "--link", str(self.link)]
        cmd += ["--reset-delay", repr(self.reset_delay_s)]
        cmd += ["--hex", str(self.hex_image)] if self.hex_image else []
        cmd += [str(self.elf)] if self.elf else []
        # simavr's messages go to a file, not a pipe: nothing reads a pipe while it runs,
        # and a full one would stop the AVR
        self._errors = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (closed by stop)
        self._proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=self._errors, text=True, bufsize=1
        )
        assert self._proc.stdout is not None
        for line in self._proc.stdout:
            if line.startswith("uart "):
                break  # its port is there (the program may still be in its reset delay)
        else:
            self._proc.wait()
            self._errors.seek(0)
            err = self._errors.read()
            raise SimulationError(f"the simavr harness did not start: {err.strip()[-400:]}")
        self._reader = threading.Thread(target=self._read, daemon=True, name="simavr-pulses")
        self._reader.start()
        return self

    def stop(self) -> None:
        if self._proc and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
        if self._reader:
            self._reader.join(timeout=5)
        if self._errors is not None:
            self._errors.close()

    def __enter__(self) -> FirmwareServo:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    # -- pulses --

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            words = line.split()
            if words[:1] == ["P"] and len(words) == 4:
                rise, width, wall = int(words[1]), int(words[2]), float(words[3])
                self._pulse(rise / F_CPU, width / (F_CPU / 1e6), wall)
            elif words[:1] == ["lag"] and len(words) == 2:
                self.lag_s = float(words[1])
                if self.lag_s > 0.2:
                    log.warning("simavr runs %.2f s behind the wall clock", self.lag_s)

    def _pulse(self, rise_avr_s: float, width_us: float, wall: float) -> None:
        """A pulse that rose at AVR time ``rise_avr_s``, when the wall clock was ``wall``:
        when it ends, the servo's new commanded angle. It is placed by the wall clock,
        so that if simavr falls behind, the servo (and the camera's view) follows what
        the firmware had commanded by then, as the host sees its lines arrive."""
        v = (wall - self.t0) * self.speedup + width_us * 1e-6
        with self._lock:
            if self._ends:
                x, s = self._evolve(self._ends[-1], self._widths[-1], self._state[-1], v)
            else:
                x, s = float(self.angle_of(width_us)), 0.0  # at rest where the first pulse says
            self._ends.append(v)
            self._rises.append(rise_avr_s)
            self._widths.append(width_us)
            self._state.append((x, s))

    def angle_of(self, width_us: Any) -> Any:
        """The angle a pulse of ``width_us`` commands (the servo's pulse-to-angle map)."""
        span = PULSE_US_AT_RANGE - PULSE_US_AT_0
        return (np.asarray(width_us) - PULSE_US_AT_0) / span * self.servo.range_deg

    def _evolve(
        self, t_from: Any, width_us: Any, state: tuple[Any, Any], t: Any
    ) -> tuple[Any, Any]:
        """The servo's (angle, speed) at ``t``, from ``state`` at ``t_from`` following the
        angle ``width_us`` commands (critically damped, natural frequency ``wn``); numbers
        or arrays of one shape."""
        wn = 2 * math.pi * self.servo.bandwidth_hz
        target = self.angle_of(width_us)
        e0 = state[0] - target
        b = state[1] + wn * e0
        tau = np.maximum(np.asarray(t) - t_from, 0.0)
        decay = np.exp(-wn * tau)
        return target + (e0 + b * tau) * decay, (b - wn * (e0 + b * tau)) * decay

    def pulses(self) -> tuple[np.ndarray, np.ndarray]:
        """Every pulse so far: when it ended (virtual s) and its width (us)."""
        with self._lock:
            return np.array(self._ends), np.array(self._widths)

    def rises(self) -> np.ndarray:
        """When every pulse so far rose, in seconds of the AVR's own clock since its reset
        (the firmware's status lines count 20 ms periods of the same clock)."""
        with self._lock:
            return np.array(self._rises)

    def commanded(self, t: np.ndarray) -> np.ndarray:
        """The angle commanded at virtual times ``t``: the last pulse ended by then
        (NaN before the first)."""
        ends, widths = self.pulses()
        t = np.asarray(t, dtype=np.float64)
        if len(ends) == 0:
            return np.full(t.shape, np.nan)
        k = np.searchsorted(ends, t, side="right") - 1
        out = np.asarray(self.angle_of(widths[np.maximum(k, 0)]), dtype=np.float64)
        return np.where(k >= 0, out, np.nan)

    def heading(self, t: np.ndarray) -> np.ndarray:
        """The servo's true angle at virtual times ``t`` (before the first pulse: where
        the first pulse puts it; the firmware's first pulse is its rest angle)."""
        t = np.asarray(t, dtype=np.float64)
        with self._lock:
            if not self._ends:
                return np.zeros(t.shape)
            ends = np.array(self._ends)
            widths = np.array(self._widths)
            state = np.array(self._state)
        k = np.maximum(np.searchsorted(ends, t, side="right") - 1, 0)
        x, _ = self._evolve(ends[k], widths[k], (state[k, 0], state[k, 1]), np.maximum(t, ends[0]))
        return np.asarray(x, dtype=np.float64)
