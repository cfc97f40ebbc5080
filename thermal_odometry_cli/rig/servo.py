"""The servo controller: our line protocol, its host driver, and a Pololu Maestro backend.

The line protocol (115200 baud 8N1; the firmware is ``rig/firmware/todo_servo``;
the full description is in ``docs/hardware.md``). Every line, both ways, is
ASCII, ends with ``*XX`` (the XOR of all bytes before ``*`` in hex, as in NMEA)
and a newline:

=========================== ==========================================================
host -> controller          reply
=========================== ==========================================================
``HELLO``                   ``TODO-SERVO <protocol> fw=<version> range=<deg> max=<dps>``
``LIMITS <lo> <hi> <acc>``  ``OK LIMITS``: sweep limits (deg) and acceleration (deg/s^2)
``PLAN <speed> <passes>``   ``OK PLAN <queued>``: queue a speed step
``RUN``                     ``OK RUN <ms>``: start the queued steps from the low limit
``STOP``                    ``OK STOP``: decelerate to rest, clear the queue
``HOME``                    ``OK HOME``: go to the low limit at 30 deg/s
``QUERY``                   a status line now
(anything else)             ``ERR <what>``
=========================== ==========================================================

Status lines, every 20 ms (each servo update):
``S <ms> <angle_cdeg> <speed_cdps> <phase> <pass>``: the controller's own
millisecond clock, the commanded angle (0.01 deg) and speed (0.01 deg/s), the
phase (``I`` idle, ``A`` accelerating, ``C`` constant speed, ``D``
decelerating / reversing) and the pass number (-1 before the first).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.servo_spec import SERVO_BAUD

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
PHASES = {"I": "idle", "A": "accelerating", "C": "constant", "D": "decelerating"}


class ServoError(ThermalOdometryError):
    """The servo controller does not answer, or answers wrongly."""


class ProtocolError(ServoError):
    """A line that breaks the protocol (bad checksum, unknown shape)."""


def line_checksum(body: str) -> str:
    """The two hex digits that end a line: XOR of its bytes."""
    x = 0
    for b in body.encode("ascii"):
        x ^= b
    return f"{x:02X}"


def format_line(body: str) -> bytes:
    """A protocol line, checksummed and terminated.

    Example:
        >>> format_line("HELLO")
        b'HELLO*42\\n'
    """
    return f"{body}*{line_checksum(body)}\n".encode("ascii")


def parse_line(raw: bytes | str) -> str:
    """The body of a protocol line, its checksum verified.

    Raises:
        ProtocolError: no checksum, or a wrong one.
    """
    try:
        text = raw.decode("ascii") if isinstance(raw, bytes) else raw
        text.encode("ascii")
    except (UnicodeDecodeError, UnicodeEncodeError):
        raise ProtocolError(f"not an ASCII protocol line: {raw[:40]!r}") from None
    text = text.strip()
    body, star, cs = text.rpartition("*")
    if not star or len(cs) != 2:
        raise ProtocolError(f"line without checksum: {text!r}")
    if line_checksum(body).upper() != cs.upper():
        raise ProtocolError(f"bad checksum in {text!r}")
    return body


@dataclass(frozen=True)
class Status:
    """One status line, and when the host received it.

    Attributes:
        ms: The controller's millisecond clock.
        angle_deg: Commanded angle.
        speed_dps: Commanded (signed) speed.
        phase: ``I``, ``A``, ``C`` or ``D``.
        pass_no: Pass number, -1 before the first.
        host_ns: Host clock when the line arrived (0 if unknown).
    """

    ms: int
    angle_deg: float
    speed_dps: float
    phase: str
    pass_no: int
    host_ns: int = 0

    def body(self) -> str:
        return (
            f"S {self.ms} {round(self.angle_deg * 100)} {round(self.speed_dps * 100)} "
            f"{self.phase} {self.pass_no}"
        )

    @classmethod
    def parse(cls, body: str, host_ns: int = 0) -> Status:
        parts = body.split()
        if len(parts) != 6 or parts[0] != "S" or parts[4] not in PHASES:
            raise ProtocolError(f"not a status line: {body!r}")
        try:
            return cls(
                ms=int(parts[1]),
                angle_deg=int(parts[2]) / 100,
                speed_dps=int(parts[3]) / 100,
                phase=parts[4],
                pass_no=int(parts[5]),
                host_ns=host_ns,
            )
        except ValueError:
            raise ProtocolError(f"not a status line: {body!r}") from None


@dataclass(frozen=True)
class ControllerInfo:
    """What the controller said to HELLO."""

    protocol: int
    firmware: str
    range_deg: float
    max_speed_dps: float


def _open(url: str, baud: int, timeout: float) -> Any:
    import serial

    try:
        return serial.serial_for_url(url, baudrate=baud, timeout=timeout)
    except (serial.SerialException, ValueError) as e:
        raise ServoError(
            f"cannot open servo port {url}: {e} (list ports with `todo rig ports`)"
        ) from None


class ServoController:
    """Host driver for our servo controller firmware. Use as a context manager.

    Args:
        url: Port path or pyserial URL (``/dev/ttyACM0``, ``loop://``, ...).
        timeout: How long to wait for a reply, s.
    """

    def __init__(self, url: str, timeout: float = 2.0) -> None:
        self.url = url
        self.timeout = timeout
        self._ser: Any = None
        self._buf = bytearray()
        self.status: list[Status] = []
        self.bad_lines = 0
        self.info: ControllerInfo | None = None

    def __enter__(self) -> ServoController:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def connect(self) -> ControllerInfo:
        """Open the port and do the version handshake.

        Raises:
            ServoError: the port cannot be opened, or nothing answers like our firmware.
        """
        self._ser = _open(self.url, SERVO_BAUD, 0.05)
        # An Uno or Nano resets when its port is opened (DTR) and spends about a
        # second in its bootloader: ask again until the timeout, not just once.
        deadline = time.monotonic() + self.timeout + 2.0
        reply = None
        while reply is None:
            try:
                reply = self._request_once("HELLO", "TODO-SERVO", min(0.5, self.timeout))
            except ServoError:
                if time.monotonic() >= deadline:
                    raise

        parts = dict(p.split("=", 1) for p in reply.split()[2:] if "=" in p)
        try:
            self.info = ControllerInfo(
                protocol=int(reply.split()[1]),
                firmware=parts.get("fw", "?"),
                range_deg=float(parts.get("range", 180)),
                max_speed_dps=float(parts.get("max", 350)),
            )
        except (IndexError, ValueError):
            raise ProtocolError(f"cannot read the controller's HELLO reply {reply!r}") from None
        if self.info.protocol != PROTOCOL_VERSION:
            raise ServoError(
                f"the controller on {self.url} speaks protocol {self.info.protocol}, this todo "
                f"speaks {PROTOCOL_VERSION}; flash the firmware from `todo rig firmware`"
            )
        return self.info

    def close(self) -> None:
        if self._ser is not None:
            self._ser.close()
            self._ser = None

    # -- lines --

    def _send(self, body: str) -> None:
        import serial

        try:
            self._ser.write(format_line(body))
            self._ser.flush()
        except (serial.SerialException, OSError) as e:
            raise ServoError(f"servo port {self.url} failed: {e}") from None

    def lines(self, timeout: float) -> Iterator[str]:
        """Verified line bodies as they arrive, for up to ``timeout`` s (0: what is there).

        Status lines are also kept in ``status``; lines with a bad checksum are
        counted in ``bad_lines`` and skipped.
        """
        import serial

        deadline = time.monotonic() + timeout
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                try:
                    waiting = self._ser.in_waiting
                    if not waiting and time.monotonic() >= deadline:
                        return
                    self._buf += self._ser.read(waiting or 1)
                except (serial.SerialException, OSError, TypeError) as e:
                    raise ServoError(f"servo port {self.url} failed: {e}") from None
                continue
            raw, self._buf = bytes(self._buf[:nl]), self._buf[nl + 1 :]
            now = time.time_ns()
            try:
                body = parse_line(raw)
            except ProtocolError as e:
                self.bad_lines += 1
                log.debug("servo: %s", e)
                continue
            if body.startswith("S "):
                try:
                    self.status.append(Status.parse(body, now))
                except ProtocolError:
                    self.bad_lines += 1
                    continue
            yield body

    def request(self, body: str, expect: str) -> str:
        """Send a command; return the reply line starting with ``expect``.

        Raises:
            ServoError: an ``ERR`` reply, or no reply within the timeout.
        """
        return self._request_once(body, expect, self.timeout)

    def _request_once(self, body: str, expect: str, timeout: float) -> str:
        self._send(body)
        for line in self.lines(timeout):
            if line.startswith(expect):
                return line
            if line.startswith("ERR"):
                raise ServoError(f"the servo controller refused {body!r}: {line}")
        raise ServoError(
            f"no answer to {body.split()[0]} from a servo controller on {self.url} within "
            f"{timeout:g} s; is it the controller's port, and is the todo firmware "
            "flashed? (`todo rig ports`, `todo rig firmware`)"
        )

    def poll(self) -> list[Status]:
        """Read what has arrived without waiting; return the new status lines."""
        before = len(self.status)
        for _ in self.lines(0.0):
            pass
        return self.status[before:]

    # -- commands --

    def limits(self, lo_deg: float, hi_deg: float, accel_dps2: float) -> None:
        self.request(f"LIMITS {lo_deg:g} {hi_deg:g} {accel_dps2:g}", "OK LIMITS")

    def plan(self, speed_dps: float, passes: int) -> int:
        """Queue a speed step; returns the queue length."""
        return int(self.request(f"PLAN {speed_dps:g} {passes}", "OK PLAN").split()[-1])

    def run(self) -> int:
        """Start the queue; returns the controller's ms clock when it started."""
        return int(self.request("RUN", "OK RUN").split()[-1])

    def stop(self) -> None:
        self.request("STOP", "OK STOP")

    def home(self) -> None:
        self.request("HOME", "OK HOME")

    def query(self) -> Status:
        before = len(self.status)
        self._send("QUERY")
        for _ in self.lines(self.timeout):
            if len(self.status) > before:
                return self.status[-1]
        raise ServoError(f"no status from the servo controller on {self.url}")


class MaestroServo:
    """A Pololu Maestro driving the servo (compact protocol), for users who have one.

    The Maestro has no sweep plan and no clock of its own: the host streams
    targets at 50 Hz and labels come from the host clock. Targets are in
    quarter-microseconds; ``us_per_deg`` maps the servo's angle.

    Args:
        url: The Maestro's command port.
        channel: Servo channel.
        us_at_0: Pulse width at 0 deg.
        us_per_deg: Pulse width per degree (1000 us over 180 deg: 5.556).
    """

    def __init__(
        self, url: str, channel: int = 0, us_at_0: float = 1000.0, us_per_deg: float = 1000 / 180
    ) -> None:
        self.url, self.channel = url, channel
        self.us_at_0, self.us_per_deg = us_at_0, us_per_deg
        self._ser: Any = None

    def __enter__(self) -> MaestroServo:
        self._ser = _open(self.url, 9600, 0.5)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._ser is not None:
            self._ser.close()

    @staticmethod
    def _14bit(value: int) -> bytes:
        return bytes([value & 0x7F, (value >> 7) & 0x7F])

    def target_bytes(self, angle_deg: float) -> bytes:
        """The ``set target`` command for an angle: ``84 ch lo hi``."""
        quarter_us = round((self.us_at_0 + angle_deg * self.us_per_deg) * 4)
        return bytes([0x84, self.channel]) + self._14bit(quarter_us)

    def speed_bytes(self, speed_dps: float) -> bytes:
        """The ``set speed`` command: units of 0.25 us per 10 ms (0 = unlimited)."""
        units = round(speed_dps * self.us_per_deg * 4 / 100)
        return bytes([0x87, self.channel]) + self._14bit(units)

    def accel_bytes(self, accel_dps2: float) -> bytes:
        """The ``set acceleration`` command: 0.25 us per 10 ms per 80 ms, 0..255."""
        units = min(255, round(accel_dps2 * self.us_per_deg * 4 / 100 / 12.5))
        return bytes([0x89, self.channel]) + self._14bit(units)

    def set_angle(self, angle_deg: float) -> None:
        self._ser.write(self.target_bytes(angle_deg))

    def position_deg(self) -> float:
        """The Maestro's current (commanded) position: ``90 ch`` -> lo, hi (0.25 us)."""
        self._ser.write(bytes([0x90, self.channel]))
        reply = bytes(self._ser.read(2))
        if len(reply) != 2:
            raise ServoError(f"no answer from a Pololu Maestro on {self.url}")
        quarter_us = reply[0] | (reply[1] << 8)
        return (quarter_us / 4 - self.us_at_0) / self.us_per_deg

    def errors(self) -> int:
        """``A1`` -> two bytes of error flags (0: none)."""
        self._ser.write(b"\xa1")
        reply = bytes(self._ser.read(2))
        if len(reply) != 2:
            raise ServoError(f"no answer from a Pololu Maestro on {self.url}")
        return reply[0] | (reply[1] << 8)

    def go_home(self) -> None:
        self._ser.write(b"\xa2")
