"""``todo rig firmware --build/--flash/--harness``: the servo controller's sketch built by
the real AVR toolchain, flashed with avrdude, and run in simavr.

- :func:`build_firmware` compiles ``todo_servo.ino`` for an ATmega328P board
  (Uno, Nano) with the Arduino AVR core through arduino-mk's ``Arduino.mk``,
  into a ``.hex`` (to flash) and an ``.elf`` (to run in simavr), and reads the
  flash and RAM use off ``avr-size``. The sketch's own compiler warnings are
  collected (the core's are not the sketch's).
- :func:`flash_firmware` uploads a ``.hex`` through the board's bootloader with
  avrdude (``-c arduino``, at the bootloader's baud rate), then says ``HELLO``
  to the firmware to confirm it runs. A port that answers as the camera is
  refused before anything is written.
- :func:`build_harness` compiles ``firmware/simavr/todo_simavr.c`` against
  libsimavr: the program that runs the ELF (or a bootloader) instruction by
  instruction with its UART on a pseudo-terminal and reports the servo pin's
  pulses (:mod:`thermal_odometry_cli.sim.avr_servo`).

Each fails with :class:`ToolchainError` naming the Debian/Ubuntu packages to
install when a tool is missing (and arduino-cli as the alternative elsewhere).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from thermal_odometry_cli.errors import ThermalOdometryError

ARDUINO_DIR = Path("/usr/share/arduino")  # Debian's arduino-core-avr and arduino-mk
ARDUINO_MK = ARDUINO_DIR / "Arduino.mk"
BOOTLOADER = ARDUINO_DIR / "hardware/arduino/avr/bootloaders/optiboot/optiboot_atmega328.hex"
MCU = "atmega328p"
FLASH_BYTES = 32768  # the ATmega328P's; its bootloader takes the top 512 (optiboot)
RAM_BYTES = 2048
PACKAGES_BUILD = "gcc-avr avr-libc arduino-core-avr arduino-mk"
PACKAGES_FLASH = "avrdude"
PACKAGES_SIM = "simavr libsimavr-dev libelf-dev"
HARNESS_SOURCE = "firmware/simavr/todo_simavr.c"  # inside the package's rig/ folder
SKETCH_NAME = "todo_servo"
LIBS = ("-lsimavr", "-lelf")


class ToolchainError(ThermalOdometryError):
    """A tool the build, the upload or the emulation needs is missing or failed."""


@dataclass(frozen=True)
class Board:
    """An ATmega328P board: its arduino-mk names and its bootloader's upload baud rate."""

    tag: str
    sub: str | None
    upload_baud: int
    what: str


BOARDS: dict[str, Board] = {
    "uno": Board("uno", None, 115200, "Arduino Uno (optiboot, 115200 baud)"),
    "nano": Board("nano", "atmega328", 115200, "Arduino Nano, ATmega328P (optiboot, 115200 baud)"),
}


@dataclass(frozen=True)
class FirmwareBuild:
    """What :func:`build_firmware` made."""

    board: str
    hex: Path
    elf: Path
    flash_bytes: int
    ram_bytes: int
    flash_max: int
    ram_max: int
    warnings: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hex"], d["elf"], d["warnings"] = str(self.hex), str(self.elf), list(self.warnings)
        return d


def _missing(tools: list[str], packages: str, files: tuple[Path, ...] = ()) -> None:
    gone = [t for t in tools if shutil.which(t) is None] + [str(f) for f in files if not f.exists()]
    if gone:
        raise ToolchainError(
            f"{', '.join(gone)} not found. On Debian or Ubuntu: sudo apt-get install {packages}. "
            "Elsewhere, install arduino-cli and build the sketch from `todo rig firmware --out "
            "DIR` with `arduino-cli compile --fqbn arduino:avr:uno DIR/todo_servo` "
            "(docs/hardware.md)"
        )


def _sketch_text() -> str:
    return (
        resources.files("thermal_odometry_cli.rig")
        .joinpath(f"firmware/{SKETCH_NAME}/{SKETCH_NAME}.ino")
        .read_text(encoding="utf-8")
    )


MAKEFILE = """\
# Written by `todo rig firmware --build`: arduino-mk builds the sketch beside it.
ARDUINO_DIR = {arduino_dir}
BOARD_TAG = {tag}
{sub}
# Debian's avr-gcc 5.4 hides DECIMAL_DIG from C++; the Arduino core's WString.cpp needs it
CPPFLAGS += -DDECIMAL_DIG=__DECIMAL_DIG__
CXXFLAGS += -Wall -Wextra
include {arduino_mk}
"""


def build_firmware(board: str = "uno", out: Path = Path("firmware")) -> FirmwareBuild:
    """Compile the servo controller's sketch for ``board`` into ``out``.

    Writes ``out/todo_servo/`` (the sketch and the Makefile arduino-mk reads),
    builds there, and copies ``todo_servo-BOARD.hex`` and ``.elf`` into ``out``.

    Raises:
        ToolchainError: ``board`` is not known, the toolchain is missing, the build
            fails (its compiler output is in the message), or the program does not
            fit the chip.
    """
    if board not in BOARDS:
        raise ToolchainError(f"--board must be one of {', '.join(BOARDS)}, got {board!r}")
    _missing(["avr-gcc", "avr-size", "make"], PACKAGES_BUILD, (ARDUINO_MK,))
    b = BOARDS[board]
    sketch = out / SKETCH_NAME
    sketch.mkdir(parents=True, exist_ok=True)
    (sketch / f"{SKETCH_NAME}.ino").write_text(_sketch_text(), encoding="utf-8")
    (sketch / "Makefile").write_text(
        MAKEFILE.format(
            arduino_dir=ARDUINO_DIR,
            tag=b.tag,
            sub=f"BOARD_SUB = {b.sub}" if b.sub else "",
            arduino_mk=ARDUINO_MK,
        ),
        encoding="utf-8",
    )
    build_dir = f"build-{board}"
    done = subprocess.run(
        ["make", f"OBJDIR={build_dir}"], cwd=sketch, capture_output=True, text=True
    )
    output = done.stdout + done.stderr
    if done.returncode != 0:
        errors = [ln for ln in output.splitlines() if "error" in ln.lower()][:8]
        raise ToolchainError(
            f"the sketch did not build for {board}:\n"
            + "\n".join(errors or output[-2000:].split("\n"))
        )
    warnings = tuple(
        ln.strip() for ln in output.splitlines() if f"{SKETCH_NAME}.ino" in ln and "warning" in ln
    )
    elf = next((sketch / build_dir).glob("*.elf"))
    hex_out, elf_out = out / f"{SKETCH_NAME}-{board}.hex", out / f"{SKETCH_NAME}-{board}.elf"
    shutil.copyfile(elf.with_suffix(".hex"), hex_out)
    shutil.copyfile(elf, elf_out)
    flash, ram = memory_use(elf_out)
    app_max = FLASH_BYTES - 512  # optiboot's 512 bytes at the top
    if flash > app_max or ram > RAM_BYTES:
        raise ToolchainError(
            f"the firmware takes {flash} bytes of flash and {ram} of RAM; the {board} has "
            f"{app_max} and {RAM_BYTES}"
        )
    return FirmwareBuild(board, hex_out, elf_out, flash, ram, app_max, RAM_BYTES, warnings)


def memory_use(elf: Path) -> tuple[int, int]:
    """Flash bytes (.text + .data) and static RAM bytes (.data + .bss + .noinit) of ``elf``,
    from ``avr-size``."""
    _missing(["avr-size"], PACKAGES_BUILD)
    out = subprocess.run(
        ["avr-size", "-C", f"--mcu={MCU}", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    program = re.search(r"Program:\s+(\d+) bytes", out)
    data = re.search(r"Data:\s+(\d+) bytes", out)
    if not program or not data:
        raise ToolchainError(f"cannot read avr-size's output:\n{out}")
    return int(program.group(1)), int(data.group(1))


def build_harness(out: Path | None = None) -> Path:
    """Compile the simavr harness (``todo_simavr``) into ``out`` (default: a cache folder
    under the system's temporary directory, rebuilt when its source changes).

    Raises:
        ToolchainError: gcc or libsimavr is missing, or the build fails.
    """
    import hashlib

    _missing(["gcc"], PACKAGES_SIM)
    src = resources.files("thermal_odometry_cli.rig").joinpath(HARNESS_SOURCE).read_bytes()
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        raise ToolchainError(
            f"libsimavr's headers are not installed. On Debian or Ubuntu: sudo apt-get install "
            f"{PACKAGES_SIM}"
        )
    tag = hashlib.sha256(src).hexdigest()[:12]
    folder = out or Path(tempfile.gettempdir()) / f"todo-simavr-{tag}"
    exe = folder / "todo_simavr"
    if out is None and exe.exists():
        return exe
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "todo_simavr.c").write_bytes(src)
    tmp = folder / f".todo_simavr.{tag}.tmp"
    done = subprocess.run(
        ["gcc", "-O2", "-Wall", "-Wextra", "-o", str(tmp), str(folder / "todo_simavr.c"), *LIBS],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise ToolchainError(
            f"the simavr harness did not build ({done.stderr.strip()[-800:]}); on Debian or "
            f"Ubuntu: sudo apt-get install {PACKAGES_SIM}"
        )
    tmp.replace(exe)  # atomic: a parallel build never runs a half-written program
    return exe


def avrdude_command(
    hex_file: Path, port: str, board: str = "uno", baud: int | None = None
) -> list[str]:
    """The avrdude command that uploads ``hex_file`` through ``board``'s bootloader."""
    b = BOARDS[board]
    return [
        "avrdude",
        "-p",
        MCU,
        "-c",
        "arduino",
        "-P",
        port,
        "-b",
        str(baud or b.upload_baud),
        "-D",
        "-U",
        f"flash:w:{hex_file}:i",
    ]


def flash_firmware(
    port: str,
    hex_file: Path,
    board: str = "uno",
    baud: int | None = None,
    hello_timeout: float = 5.0,
) -> str:
    """Upload ``hex_file`` to the board on ``port`` and return the firmware's ``HELLO``
    version.

    Raises:
        ToolchainError: avrdude is missing or fails, the port answers as the camera,
            or the firmware does not answer after the upload.
    """
    from thermal_odometry_cli.rig.camera import detect_baud
    from thermal_odometry_cli.rig.servo import ServoController

    if board not in BOARDS:
        raise ToolchainError(f"--board must be one of {', '.join(BOARDS)}, got {board!r}")
    if not hex_file.exists():
        raise ToolchainError(
            f"{hex_file} does not exist; build it with `todo rig firmware --build`"
        )
    try:
        detect_baud(port, 1.0)
    except ThermalOdometryError:
        pass
    else:
        raise ToolchainError(
            f"{port} answers as the GY-MCU90640 camera; not writing firmware to it "
            "(`todo rig ports` says which port is which)"
        )
    _missing(["avrdude"], PACKAGES_FLASH)
    done = subprocess.run(
        avrdude_command(hex_file, port, board, baud), capture_output=True, text=True
    )
    if done.returncode != 0:
        tail = "\n".join(done.stderr.strip().splitlines()[-6:])
        raise ToolchainError(f"avrdude could not upload to {port}:\n{tail}")
    try:
        with ServoController(port, timeout=hello_timeout) as s:
            assert s.info is not None
            return s.info.firmware
    except ThermalOdometryError as e:
        raise ToolchainError(
            f"uploaded, but the firmware does not answer HELLO on {port}: {e}"
        ) from None
