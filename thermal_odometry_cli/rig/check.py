"""``todo rig check``: both devices answer, the camera sends a frame, the servo moves.

:func:`check` does the version handshake with the servo controller, reads one
frame from the camera (detecting its baud rate), then has the controller make
one small sweep and go home, watching its status lines for how far it went.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.rig.servo import ServoController
from thermal_odometry_cli.rig.sources import camera_for


class CheckError(ThermalOdometryError):
    """A rig check was asked for something it cannot do."""


@dataclass(frozen=True)
class CheckConfig:
    """What ``todo rig check`` checks, and the small move it makes.

    Attributes:
        camera: The camera's port (its baud rate is detected).
        servo: The servo controller's port.
        speed_dps: Speed of the move, deg/s.
        passes: Passes of the move (one: from the low limit up to the high one).
        limits_deg: The move's limits (low, high), deg.
        accel_dps2: The controller's acceleration, deg/s^2.
        timeout_s: Longest wait for the move to end before going home anyway, s.
        poll_s: Pause between looks at the controller's status lines, s.

    Raises:
        CheckError: a setting out of range.
    """

    camera: str
    servo: str
    speed_dps: float = 20.0
    passes: int = 1
    limits_deg: tuple[float, float] = (0.0, 30.0)
    accel_dps2: float = 1000.0
    timeout_s: float = 10.0
    poll_s: float = 0.01

    def __post_init__(self) -> None:
        lo, hi = self.limits_deg
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise CheckError(f"the check's limits must be finite, low < high, not {lo:g}, {hi:g}")
        for name in ("speed_dps", "accel_dps2", "timeout_s", "poll_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise CheckError(f"the check's {name} must be a finite number > 0, not {value:g}")
        if self.passes < 1:
            raise CheckError(f"the check's passes must be >= 1, not {self.passes}")


@dataclass(frozen=True)
class CheckResult:
    """What the devices answered.

    Attributes:
        camera: The camera's port.
        baud: The camera's baud rate (detected); None for a bare MLX90640 on I2C.
        mean_c: The frame's mean pixel temperature, degC.
        ta_c: The sensor's own temperature with that frame, degC.
        servo: The servo controller's port.
        firmware: The controller's firmware version.
        protocol: The line protocol version it speaks.
        moved_deg: The highest commanded angle its status lines showed, deg.
    """

    camera: str
    baud: int | None
    mean_c: float
    ta_c: float
    servo: str
    firmware: str
    protocol: int
    moved_deg: float

    def to_dict(self) -> dict[str, Any]:
        """The result as ``todo rig check --json`` prints it (temperatures and angle rounded)."""
        return {
            "camera": {
                "port": self.camera,
                "baud": self.baud,
                "mean_c": round(self.mean_c, 2),
                "ta_c": self.ta_c,
            },
            "servo": {
                "port": self.servo,
                "firmware": self.firmware,
                "protocol": self.protocol,
                "moved_deg": round(self.moved_deg, 2),
            },
        }


def check(config: CheckConfig) -> CheckResult:
    """Check the rig: the controller's handshake, one camera frame, one small move and back.

    Args:
        config: The ports and the move.

    Returns:
        What each device answered and how far the servo went.

    Raises:
        ServoError: the controller cannot be opened, does not answer, or refuses the move.
        CameraError: the camera cannot be opened or sends no valid frame.
    """
    with ServoController(config.servo) as servo, camera_for(config.camera, None) as cam:
        frame = cam.frames(1)[0]
        assert servo.info is not None  # connect() sets it
        servo.limits(*config.limits_deg, config.accel_dps2)
        servo.home()
        servo.plan(config.speed_dps, config.passes)
        servo.run()
        moved = _watch_move(servo, config)
        servo.home()
    return CheckResult(
        camera=config.camera,
        baud=cam.baud,
        mean_c=float(frame.pixels.mean()) / 100,
        ta_c=frame.ta / 100,
        servo=config.servo,
        firmware=servo.info.firmware,
        protocol=servo.info.protocol,
        moved_deg=moved,
    )


def _watch_move(servo: ServoController, config: CheckConfig) -> float:
    """The highest angle the status lines show until the controller is idle after a pass
    (or ``timeout_s`` passes)."""
    deadline = time.monotonic() + config.timeout_s
    moved = 0.0
    while time.monotonic() < deadline:
        got = servo.poll()
        if got:
            moved = max(moved, max(s.angle_deg for s in got))
            if got[-1].phase == "I" and got[-1].pass_no >= 0:
                break
        time.sleep(config.poll_s)
    return moved
