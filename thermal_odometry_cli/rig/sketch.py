"""``todo rig firmware``: the servo controller's Arduino sketch, written out for flashing.

The sketch ships inside the package (``rig/firmware/todo_servo/todo_servo.ino``);
:func:`write_sketch` copies it, byte for byte, into the folder the Arduino
tools expect (a sketch lives in a folder of its own name).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from thermal_odometry_cli.errors import ThermalOdometryError

SKETCH = "firmware/todo_servo/todo_servo.ino"  # inside the package's rig/ folder
SKETCH_DIR = "todo_servo"  # the folder it is written into


class SketchExistsError(ThermalOdometryError):
    """The sketch is already where it would be written."""


def write_sketch(out: Path) -> Path:
    """Write the servo controller's sketch as ``out/todo_servo/todo_servo.ino``.

    Args:
        out: The folder to write it into (made if missing).

    Returns:
        The sketch file written.

    Raises:
        SketchExistsError: the file is there already (it is never overwritten).
        OSError: the folder cannot be made or written.
    """
    target = out / SKETCH_DIR / Path(SKETCH).name
    if target.exists():
        raise SketchExistsError(f"{target} exists already, not overwriting")
    src = resources.files("thermal_odometry_cli.rig").joinpath(SKETCH)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(src.read_text(encoding="utf-8"), encoding="utf-8")
    return target
