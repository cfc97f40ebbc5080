"""The camera a name on the command line means: a GY-MCU90640's serial port, or a bare
MLX90640 on I2C (``i2c:BUS[:ADDRESS]``).

Both drivers give the same frames (:class:`~thermal_odometry_cli.rig.camera.Frame`,
centi-degC, the same orientation) through the same calls (``open``, ``close``,
``configure(fps)``, ``read``, ``frames``, ``stats``, ``transfer_s``), so
``record``, ``rig capture``, ``rig check`` and ``live`` take either.
"""

from __future__ import annotations

import time
from typing import TypeAlias

from thermal_odometry_cli.rig.camera import CameraError, GYCamera
from thermal_odometry_cli.rig.i2c import is_i2c
from thermal_odometry_cli.rig.mlx_i2c import MLX90640Camera

Camera: TypeAlias = GYCamera | MLX90640Camera


def camera_for(
    name: str, baud: int | None = 460800, refresh_hz: float = 16.0, eeprom_sha256: str | None = None
) -> Camera:
    """The driver for ``name`` (not opened).

    Args:
        name: A serial port or pyserial URL, or ``i2c:BUS[:ADDRESS]``.
        baud: The GY-MCU90640's baud rate (None detects it); unused on I2C.
        refresh_hz: The bare sensor's refresh setting (subpages/s).
        eeprom_sha256: A bare sensor must have this EEPROM (a dataset's record).
    """
    if is_i2c(name):
        return MLX90640Camera(name, refresh_hz=refresh_hz, eeprom_sha256=eeprom_sha256)
    return GYCamera(name, baud)


def reopen(camera: Camera, within_s: float, then: str = "") -> None:
    """Reopen a camera that vanished (unplugged, the bus gone), backing off from 50 ms to
    1 s between tries, until ``within_s`` runs out.

    Raises:
        CameraError: it did not come back (``then``: what the caller says next).
    """
    camera.close()
    deadline = time.monotonic() + within_s
    delay = 0.05
    while time.monotonic() < deadline:
        time.sleep(delay)
        try:
            camera.open()
            return
        except CameraError:
            delay = min(delay * 2, 1.0)
    raise CameraError(
        f"the camera on {camera.url} vanished and did not come back within {within_s:g} s"
        + (f"; {then}" if then else "")
    )
