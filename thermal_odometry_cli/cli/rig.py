"""``todo rig ...`` and ``todo record``: the camera, the servo, and recording with both."""

from __future__ import annotations

import contextlib
import math
import shlex
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

import click

from thermal_odometry_cli.cli.common import (
    EXIT_INTERRUPTED,
    FiniteFloat,
    FrameCount,
    TodoGroup,
    data_option,
    echo_json,
    is_quiet,
    json_option,
    lens_option,
    quiet_option,
)
from thermal_odometry_cli.dataset.schema import ENVIRONMENTS
from thermal_odometry_cli.rig.avr import BOARDS
from thermal_odometry_cli.rig.capture import CAPTURE_TIMEOUT_S, frames_text

if TYPE_CHECKING:
    from thermal_odometry_cli.dataset.capture import CaptureWriter


@click.group(cls=TodoGroup)
def rig() -> None:
    """Find, check and drive the camera and the servo controller.

    \b
    Examples:
      todo rig ports
      todo rig sim --env garden --speedup 4
      todo rig check --camera /dev/ttyUSB0 --servo /dev/ttyACM0
    """


@rig.command()
@click.argument("extra", nargs=-1)
@click.option("--no-probe", is_flag=True, help="List only; do not talk to the ports.")
@json_option
def ports(extra: tuple[str, ...], no_probe: bool, as_json: bool) -> None:
    """List serial ports and what each looks like (camera, servo, unknown).

    Each port is probed: the servo controller's HELLO handshake, then GY-MCU90640
    frames at 460800, 115200 and 9600 baud. Extra paths (a pty, a symlink) can be
    given.

    \b
    Examples:
      todo rig ports
      todo rig ports /tmp/todo-rig-abc/camera --json
    """
    from thermal_odometry_cli.rig.ports import list_ports

    found = list_ports(list(extra), probe_ports=not no_probe)
    if as_json:
        echo_json([p.to_dict() for p in found])
        return
    if not found:
        click.echo("no serial ports found (is the rig plugged in? try `todo rig sim`)")
    for p in found:
        click.echo(f"{p.device}  {p.kind:7s}  {p.detail}  ({p.description})")


@rig.command()
@click.option("--camera", "camera_port", required=True, help="The camera's port.")
@click.option("--baud", type=int, default=None, help="Baud rate (default: detect).")
@click.option("--frames", type=FrameCount(), default=40, show_default=True, help="How many.")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Save them (.parquet; never overwrites; kept on a camera error or Ctrl-C).",
)
@json_option
@click.pass_context
def capture(
    ctx: click.Context,
    camera_port: str,
    baud: int | None,
    frames: int,
    out: Path | None,
    as_json: bool,
) -> None:
    """Read frames from the camera alone: fps, checksum errors, resyncs.

    With --out the frames are saved as one Parquet file in the dataset's row
    format (no labels: speed 0, no segment). They are written to disk as they
    arrive (in FILE.partial/ until the end), so a camera that stops answering
    (exit 1) or Ctrl-C (exit 130) keeps every frame received, and a kill loses
    at most the last second. An existing FILE is never overwritten.

    \b
    Examples:
      todo rig capture --camera /dev/ttyUSB0 --frames 80
      todo rig capture --camera /dev/ttyUSB0 --out still.parquet --json
    """
    from thermal_odometry_cli.dataset.capture import CaptureWriter
    from thermal_odometry_cli.rig.camera import CameraError
    from thermal_odometry_cli.rig.capture import CaptureConfig, CaptureReport
    from thermal_odometry_cli.rig.capture import capture as run_capture
    from thermal_odometry_cli.rig.sources import camera_for

    # Read here, not as the config's default, so that tests can shorten it.
    config = CaptureConfig(frames=frames, stall_timeout_s=CAPTURE_TIMEOUT_S)
    # Before the camera is opened: a file that is there already is refused at once.
    writer = CaptureWriter.create(out) if out is not None else None
    report: CaptureReport | None = None
    try:
        with contextlib.ExitStack() as stack:
            if writer is not None:
                stack.enter_context(writer)
            cam = camera_for(camera_port, baud)
            stack.enter_context(cam)
            report = run_capture(cam, config, writer)
    except KeyboardInterrupt:  # while opening or closing: the capture itself reports it
        _interrupted(ctx, writer, report.frames if report is not None else 0)
    except CameraError as e:
        if writer is None:
            raise
        raise click.ClickException(f"{e}; {_saved(writer)}") from None
    if report.interrupted:
        _interrupted(ctx, writer, report.frames)
    result = report.to_dict()
    if out is not None:
        result["out"] = str(out)
    if as_json:
        echo_json(result)
    else:
        click.echo(
            f"{result['frames']} frames from {camera_port} at {result['baud']} baud: "
            f"{result['fps']} fps, {report.bad_checksums} bad checksums, "
            f"{report.resyncs} resyncs, mean {result['mean_c']} degC"
            + (f"; saved to {out}" if out else "")
        )


def _interrupted(ctx: click.Context, writer: CaptureWriter | None, frames: int) -> NoReturn:
    """Say what a capture stopped by Ctrl-C received (and kept), and exit 130."""
    if writer is None:
        click.echo(f"Interrupted after {frames_text(frames)}.", err=True)
    else:
        click.echo(f"Interrupted: {_saved(writer)}", err=True)
    ctx.exit(EXIT_INTERRUPTED)


def _saved(writer: CaptureWriter) -> str:
    """What an interrupted capture kept, once it is closed: ``N frames saved to FILE``."""
    r = writer.close()
    if r.path is None:
        return f"no frame received, nothing written to {writer.out}"
    return f"{frames_text(r.frames)} saved to {r.path}"


@rig.command()
@click.option("--camera", "camera_port", required=True, help="The camera's port.")
@click.option("--servo", "servo_port", required=True, help="The servo controller's port.")
@json_option
def check(camera_port: str, servo_port: str, as_json: bool) -> None:
    """Check both devices: versions, one frame, one small move.

    \b
    Examples:
      todo rig check --camera /dev/ttyUSB0 --servo /dev/ttyACM0
    """
    from thermal_odometry_cli.rig.check import CheckConfig
    from thermal_odometry_cli.rig.check import check as run_check

    r = run_check(CheckConfig(camera=camera_port, servo=servo_port))
    if as_json:
        echo_json(r.to_dict())
    else:
        click.echo(
            f"camera: {r.camera}, "
            + (f"GY-MCU90640 at {r.baud} baud" if r.baud else "MLX90640 on I2C")
            + ", one frame: "
            f"mean {round(r.mean_c, 2)} degC, Ta {r.ta_c:g} degC"
        )
        click.echo(
            f"servo:  {r.servo}, todo servo firmware {r.firmware} "
            f"(protocol {r.protocol}), moved {r.moved_deg:.1f} deg and back"
        )


@rig.command()
@click.option(
    "--eeprom",
    "eeprom_file",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    required=True,
    help="The sensor's 832 EEPROM words (decimal, separated by commas, spaces or newlines).",
)
@click.option(
    "--frames",
    "frames_file",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    required=True,
    help="One or more raw frames of 834 words each: 768 pixels, 64 auxiliary words, the "
    "control register, the subpage number.",
)
@click.option(
    "--emissivity",
    type=FiniteFloat(min=0.01, max=1.0),
    default=1.0,
    show_default=True,
    help="The scene's emissivity.",
)
@click.option(
    "--tr",
    type=FiniteFloat(min=-40.0, max=300.0),
    default=None,
    help="Reflected temperature, degC [default: Ta - 8, the vendor's choice in open air].",
)
@json_option
def decode(
    eeprom_file: Path, frames_file: Path, emissivity: float, tr: float | None, as_json: bool
) -> None:
    """Compute Ta, Vdd and the 24x32 To of raw MLX90640 frames, offline.

    The Melexis calibration pipeline (docs/i2c.md) on words read off a bare
    sensor: for recomputing a recording's temperatures from its raw words, or
    for checking another sensor by hand. --json prints, per frame, `subpage`,
    `ta`, `vdd` and `to` (24 rows of 32, null for the other subpage's pixels).

    \b
    Examples:
      todo rig decode --eeprom eeprom.txt --frames frames.txt
      todo rig decode --eeprom eeprom.txt --frames frames.txt --emissivity 0.95 --json
    """
    import numpy as np

    from thermal_odometry_cli.rig import melexis

    cal = melexis.extract_parameters(melexis.load_words(eeprom_file, "EEPROM"))
    words = melexis.load_words(frames_file, "frames")
    if words.size == 0 or words.size % melexis.FRAME_WORDS:
        raise click.UsageError(
            f"{frames_file} holds {words.size} words: raw frames are {melexis.FRAME_WORDS} "
            "words each"
        )
    frames = words.reshape(-1, melexis.FRAME_WORDS)
    decoded = [melexis.object_temperature(f, cal, emissivity, tr) for f in frames]
    if as_json:
        echo_json(
            [
                {
                    "subpage": d.subpage,
                    "ta": round(d.ta, 4),
                    "vdd": round(d.vdd, 5),
                    "to": [[None if v != v else round(float(v), 3) for v in r] for r in d.to],
                }
                for d in decoded
            ]
        )
        return
    for i, d in enumerate(decoded):
        seen = d.to[~np.isnan(d.to)]
        click.echo(
            f"frame {i}: subpage {d.subpage}, Ta {d.ta:.2f} degC, Vdd {d.vdd:.3f} V, "
            f"To {seen.min():.2f} .. {seen.max():.2f} degC (mean {seen.mean():.2f}, "
            f"{seen.size} pixels)"
        )


@rig.command()
@click.option(
    "--env",
    "environment",
    type=click.Choice(list(ENVIRONMENTS)),
    default="garden",
    show_default=True,
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option(
    "--index",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Which acquisition of the environment the world is (as `todo simulate` numbers them).",
)
@click.option(
    "--speedup",
    type=FiniteFloat(min=0.01),
    default=1.0,
    show_default=True,
    help="Virtual seconds per real second.",
)
@click.option(
    "--dir",
    "directory",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where the camera and servo links go (default: a temporary directory).",
)
@click.option(
    "--for",
    "duration",
    type=FiniteFloat(min=0),
    default=None,
    help="Stop after this many real seconds (default: until Ctrl-C).",
)
@click.option(
    "--servo-firmware",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="Run this ELF of the controller's firmware (`todo rig firmware --build`) in simavr "
    "as the servo controller; the servo follows its pulses.",
)
@click.option(
    "--camera-kind",
    type=click.Choice(["gy", "i2c"]),
    default="gy",
    show_default=True,
    help="gy: a GY-MCU90640 on a pty; i2c: a bare MLX90640's registers on an emulated I2C "
    "bus, named i2c:PATH (its raw words go through the Melexis calibration pipeline).",
)
def sim(
    environment: str,
    seed: int,
    index: int,
    speedup: float,
    directory: Path | None,
    duration: float | None,
    servo_firmware: Path | None,
    camera_kind: str,
) -> None:
    """Run an emulated camera and servo controller on pseudo-terminals.

    Prints `camera: PATH` and `servo: PATH`, then runs until interrupted. Both
    speak the real bytes, fed by the simulator's physics, so `todo record`,
    `todo rig capture` and `todo rig check` work against them as against a rig.
    With --servo-firmware the controller is the real firmware, run instruction
    by instruction in simavr (docs/hardware.md).

    \b
    Examples:
      todo rig sim --env garden --seed 0 --speedup 4
      todo rig sim --servo-firmware firmware/todo_servo-uno.elf
      todo rig sim --camera-kind i2c   (camera: i2c:/tmp/todo-rig-.../camera)
      todo record --env garden --camera PATH --servo PATH   (in another shell)
    """
    from thermal_odometry_cli.sim.devices import EmulatedRig, RigWorld

    with EmulatedRig(
        RigWorld(environment, seed, index),
        speedup=speedup,
        directory=directory,
        servo_firmware=servo_firmware,
        camera_kind=camera_kind,
    ) as emu:
        click.echo(f"camera: {emu.camera_path}")
        click.echo(f"servo: {emu.servo_path}", nl=True)
        import sys

        sys.stdout.flush()
        signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
        try:
            end = None if duration is None else time.monotonic() + duration
            while end is None or time.monotonic() < end:
                time.sleep(0.1)
                if emu.failed:
                    raise click.ClickException("an emulated device failed; see the log above")
                if emu.firmware is not None and not emu.firmware.running:
                    raise click.ClickException("the firmware in simavr stopped; see the log above")
        except KeyboardInterrupt:
            pass


@rig.command()
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where the sketch, the build or the harness goes (default for --build and "
    "--flash: ./firmware; --harness: a cache under the temporary directory).",
)
@click.option("--build", is_flag=True, help="Compile the sketch with avr-gcc (arduino-mk).")
@click.option(
    "--flash",
    "flash_port",
    metavar="PORT",
    default=None,
    help="Upload the firmware (built first unless --hex) with avrdude, then check its HELLO.",
)
@click.option(
    "--board",
    type=click.Choice(list(BOARDS)),
    default="uno",
    show_default=True,
    help="The ATmega328P board: " + "; ".join(f"{k}: {b.what}" for k, b in BOARDS.items()) + ".",
)
@click.option(
    "--hex",
    "hex_file",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="With --flash: upload this .hex instead of building one.",
)
@click.option(
    "--upload-baud",
    type=click.IntRange(min=1200),
    default=None,
    help="With --flash: the bootloader's baud rate (default: the board's; 57600 for a Nano "
    "with the old bootloader).",
)
@click.option(
    "--harness",
    is_flag=True,
    help="Build the simavr harness that runs the firmware's ELF (`todo rig sim --servo-firmware`).",
)
@json_option
def firmware(
    out: Path | None,
    build: bool,
    flash_port: str | None,
    board: str,
    hex_file: Path | None,
    upload_baud: int | None,
    harness: bool,
    as_json: bool,
) -> None:
    """Write out, build, flash or emulate the servo controller's firmware.

    With --out only, writes the Arduino sketch (todo_servo/todo_servo.ino) for
    the Arduino IDE or arduino-cli. --build compiles it for the board with
    the Arduino AVR core (Debian/Ubuntu: apt-get install gcc-avr avr-libc
    arduino-core-avr arduino-mk) into todo_servo-BOARD.hex and .elf, and
    reports flash and RAM use. --flash PORT uploads through the board's
    bootloader with avrdude, refusing a port that answers as the camera, and
    says HELLO to the new firmware. --harness builds the simavr program that
    runs the ELF against the host (apt-get install simavr libsimavr-dev
    libelf-dev). See docs/hardware.md.

    \b
    Examples:
      todo rig firmware --out ./firmware
      todo rig firmware --build --board nano
      todo rig firmware --flash /dev/ttyACM0 --board uno
      todo rig sim --servo-firmware firmware/todo_servo-uno.elf
      todo rig sim --camera-kind i2c   (camera: i2c:/tmp/todo-rig-.../camera)
    """
    from thermal_odometry_cli.rig import avr

    if hex_file is not None and not flash_port:
        raise click.UsageError("--hex goes with --flash")
    if not (build or flash_port or harness):
        if out is None:
            raise click.UsageError(
                "give --out DIR to write the sketch, or --build, --flash or --harness"
            )
        from thermal_odometry_cli.rig.sketch import write_sketch

        click.echo(f"wrote {write_sketch(out)}")
        return
    result: dict[str, object] = {}
    if build or (flash_port and hex_file is None):
        b = avr.build_firmware(board, out or Path("firmware"))
        result["build"] = b.to_dict()
        hex_file = b.hex
        if not as_json:
            click.echo(
                f"built {b.hex} and {b.elf} for the {board}: flash {b.flash_bytes} of "
                f"{b.flash_max} bytes ({100 * b.flash_bytes / b.flash_max:.0f}%), RAM "
                f"{b.ram_bytes} of {b.ram_max} ({100 * b.ram_bytes / b.ram_max:.0f}%), "
                f"{len(b.warnings) or 'no'} warning{'s' if len(b.warnings) != 1 else ''}"
            )
            for w in b.warnings:
                click.echo(f"  {w}")
    if flash_port:
        assert hex_file is not None
        version = avr.flash_firmware(flash_port, hex_file, board, upload_baud)
        result["flash"] = {"port": flash_port, "hex": str(hex_file), "firmware": version}
        if not as_json:
            click.echo(f"flashed {hex_file} to {flash_port}: it answers HELLO, firmware {version}")
    if harness:
        exe = avr.build_harness(out)
        result["harness"] = str(exe)
        if not as_json:
            click.echo(f"built the simavr harness {exe}")
    if as_json:
        echo_json(result)


OTHER_ENVIRONMENT = "other:"  # --env other:NAME: an environment not among the paper's four


def _environment(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """Check ``--env``: one of the paper's four, or ``other:NAME`` for a new one."""
    from thermal_odometry_cli.dataset.environments import ENVIRONMENT_NAME_RE

    if value is None or value in ENVIRONMENTS:
        return value
    if value.startswith(OTHER_ENVIRONMENT):
        name = value[len(OTHER_ENVIRONMENT) :]
        if not ENVIRONMENT_NAME_RE.match(name):
            raise click.BadParameter(
                f"{value!r}: the NAME of other:NAME must start with a lowercase letter and hold "
                "only lowercase letters, digits and _ (e.g. other:attic)"
            )
        return value
    raise click.BadParameter(
        f"{value!r} is not one of {', '.join(ENVIRONMENTS)}; name a new environment as "
        "other:NAME (e.g. other:attic)"
    )


@click.command()
@click.option(
    "--env",
    "environment",
    required=True,
    metavar="[" + "|".join(ENVIRONMENTS) + "|other:NAME]",
    callback=_environment,
    help="Where the rig stands: one of the paper's four environments, or other:NAME for "
    "another one (NAME is added to the dataset's environments; its acquisitions are "
    "NAME-01, NAME-02, ...).",
)
@click.option(
    "--camera", "camera_port", default=None, help="The camera's port (default: the one found)."
)
@click.option(
    "--servo", "servo_port", default=None, help="The controller's port (default: the one found)."
)
@click.option(
    "--speeds", default="20:200:20", show_default=True, help="START:STOP:STEP or a list, deg/s."
)
@click.option(
    "--dwell",
    type=FiniteFloat(min=0),
    default=30.0,
    show_default=True,
    help="Seconds at each speed (at least one pass each way).",
)
@click.option(
    "--frames",
    type=FrameCount(),
    default=None,
    help="Record exactly this many frames instead (at 8 fps; enough to sweep every speed "
    "both ways).",
)
@lens_option
@click.option(
    "--baud", type=int, default=460800, show_default=True, help="Camera baud rate (0: detect)."
)
@data_option
@click.option(
    "--resume", is_flag=True, help="Continue this environment's last acquisition (new files)."
)
@quiet_option
@click.pass_context
def record(
    ctx: click.Context,
    environment: str,
    camera_port: str | None,
    servo_port: str | None,
    speeds: str,
    dwell: float,
    frames: int | None,
    lens: str,
    baud: int,
    data: Path,
    resume: bool,
    quiet: bool,
) -> None:
    """Record one acquisition: sweep through the speeds both ways, save labelled frames.

    Frames go through the crash-safe writer: Ctrl-C stops the servo first, then
    finishes the files (exit 130, the acquisition valid and resumable); a kill
    loses at most one second of frames; --resume continues. A camera that
    vanishes is reopened with backoff and the gap shows as dropped frames; a
    servo controller that stops answering stops the recording. Without
    --camera/--servo it uses the one port that answers like each device (see
    `todo rig ports`), and lists the ports when none or several do.

    \b
    Examples:
      todo record --env garden --camera /dev/ttyUSB0 --servo /dev/ttyACM0
      todo record --env lab --camera CAM --servo SERVO --speeds 20:100:20 --dwell 20
      todo record --env garden --camera CAM --servo SERVO --resume
      todo record --env other:attic --camera CAM --servo SERVO
    """
    from thermal_odometry_cli.dataset.schema import LENSES_DEG, SensorConfig
    from thermal_odometry_cli.rig.ports import find_rig
    from thermal_odometry_cli.rig.record import RecordConfig
    from thermal_odometry_cli.rig.record import record as run_record
    from thermal_odometry_cli.rig.sweep import SweepPlan, parse_speeds

    new_environment = environment.startswith(OTHER_ENVIRONMENT)
    environment = environment.removeprefix(OTHER_ENVIRONMENT)
    speeds_dps = parse_speeds(speeds)
    # The recorder records at the board's "8 Hz": 8 full frames/s, the dataset's default.
    sensor = SensorConfig(fov_deg=LENSES_DEG[lens])
    if frames is not None and not resume:
        need_s = SweepPlan(
            speeds_dps, 0.0, RecordConfig.limits_deg, RecordConfig.accel_dps2
        ).duration_s  # the shortest plan: two passes per speed (see SweepPlan.for_duration)
        need = math.ceil(need_s * sensor.fps)
        if frames < need:
            raise click.BadParameter(
                f"{frames} frames ({frames / sensor.fps:.1f} s at {sensor.fps:g} fps) are too "
                f"few to sweep {len(speeds_dps)} speeds both ways; it needs at least {need} "
                "frames (or fewer --speeds)",
                param_hint="'--frames'",
            )

    camera_port, servo_port = find_rig(camera_port, servo_port)

    if new_environment and not resume and environment not in ENVIRONMENTS:
        from thermal_odometry_cli.dataset.environments import add_environment

        add_environment(data, environment, sensor=sensor)
    config = RecordConfig(
        data=data,
        environment=environment,
        camera=camera_port,
        servo=servo_port,
        speeds_dps=speeds_dps,
        dwell_s=dwell,
        frames=frames,
        lens=lens,
        baud=baud or None,
        resume=resume,
    )
    r = run_record(config, show_progress=not is_quiet(ctx, quiet))
    click.echo(
        f"recorded {r.acquisition_id}: {r.frames} frames in {r.seconds:.1f} s, "
        f"{r.dropped} dropped, {r.bad_checksums} bad checksums, {r.resyncs} resyncs, "
        f"{r.reconnects} reconnects; "
        f"next: todo validate --data {shlex.quote(str(data))}"
    )
