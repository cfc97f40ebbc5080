"""The servo and its controller: the hardware's facts, beside the camera's.

The controller is ours (``rig/firmware/todo_servo``, described in
``docs/hardware.md``); the servo is a positional hobby servo (MG996R-like).
The recorder's labeller takes the servo's timing from here, the rig's driver
the controller's line rate, and the simulator the servo's response.

This is the lowest layer: it imports nothing from the package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SERVO_BAUD = 115200
"""The controller's serial line (8N1)."""
STATUS_HZ = 50
"""Status lines per second: one per servo position update (every 20 ms)."""
HOME_SPEED_DPS = 30.0
"""How fast ``HOME`` turns the servo to the low limit."""
PULSE_US_AT_0 = 1000.0
PULSE_US_AT_RANGE = 2000.0
"""The pulse widths (us) of the servo's 0 deg and of its full range: the firmware's
``US_AT_0`` and ``US_AT_180``, and what the simulated servo turns to."""


@dataclass(frozen=True)
class ServoParams:
    """A positional hobby servo (defaults: MG996R-like, with a small camera on it).

    Attributes:
        range_deg: Mechanical range.
        max_speed_dps: Fastest it turns (MG996R: about 0.17 s / 60 deg).
        bandwidth_hz: Natural frequency of its position loop.
        update_hz: Rate of position pulses from the controller.
    """

    range_deg: float = 180.0
    max_speed_dps: float = 350.0
    bandwidth_hz: float = 6.0
    update_hz: float = float(STATUS_HZ)

    @property
    def lag_s(self) -> float:
        """Mean delay of the response behind the command (ZOH + second order)."""
        return 0.5 / self.update_hz + 2.0 / (2 * math.pi * self.bandwidth_hz)

    @property
    def settle_s(self) -> float:
        """Time after a change of speed until the velocity is within 0.1% again."""
        return 0.5 / self.update_hz + 9.2 / (2 * math.pi * self.bandwidth_hz)
