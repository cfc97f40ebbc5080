"""The servo firmware built by the real AVR toolchain and run, instruction by instruction,
in simavr against the host (``todo rig firmware --build/--harness``, ``todo rig sim
--servo-firmware``).

These need Debian's ``gcc-avr avr-libc arduino-core-avr arduino-mk simavr libsimavr-dev
libelf-dev`` (``.ci/run`` installs them and sets ``TODO_REQUIRE_AVR=1``, so that in CI a
missing toolchain fails instead of skipping).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import serial
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli as main
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.rig.avr import (
    ARDUINO_MK,
    FirmwareBuild,
    ToolchainError,
    avrdude_command,
    build_firmware,
    build_harness,
    flash_firmware,
)
from thermal_odometry_cli.rig.record import RecordConfig, record
from thermal_odometry_cli.rig.servo import ServoController, Status, format_line, parse_line
from thermal_odometry_cli.rig.sweep import (
    DEFAULT_SPEEDS,
    PHASE_CODES,
    SweepPlan,
    command,
    parse_speeds,
)
from thermal_odometry_cli.servo_spec import PULSE_US_AT_0, PULSE_US_AT_RANGE
from thermal_odometry_cli.sim.avr_servo import FirmwareServo
from thermal_odometry_cli.sim.devices import EmulatedRig, RigWorld

REPO = Path(__file__).resolve().parents[1]
HAVE = bool(
    shutil.which("avr-gcc")
    and ARDUINO_MK.exists()
    and Path("/usr/include/simavr/sim_avr.h").exists()
)
if not HAVE and os.environ.get("TODO_REQUIRE_AVR") == "1":
    raise RuntimeError("TODO_REQUIRE_AVR=1 but the AVR toolchain or libsimavr is missing")
pytestmark = pytest.mark.skipif(not HAVE, reason="needs the AVR toolchain and libsimavr")
SPEEDUP = 8.0  # AVR seconds per wall second; the sleeping firmware runs faster than this
TICK_US = 0.5  # Timer1 at 16 MHz / 8


@pytest.fixture(scope="module")
def builds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, FirmwareBuild]:
    out = tmp_path_factory.mktemp("firmware")
    return {board: build_firmware(board, out) for board in ("uno", "nano")}


@pytest.fixture(scope="module")
def harness() -> Path:
    return build_harness()


@pytest.fixture
def controller(builds: dict[str, FirmwareBuild], harness: Path, tmp_path: Path) -> FirmwareServo:
    with FirmwareServo(
        builds["uno"].elf, tmp_path / "servo", speedup=SPEEDUP, harness=harness
    ) as fw:
        yield fw  # type: ignore[misc]


def test_the_sketch_builds_for_uno_and_nano_without_warnings(
    builds: dict[str, FirmwareBuild],
) -> None:
    docs = (REPO / "docs/hardware.md").read_text()
    for board, b in builds.items():
        assert b.warnings == (), b.warnings
        assert b.elf.read_bytes()[:4] == b"\x7fELF" and b.hex.read_text().startswith(":")
        assert 0 < b.flash_bytes <= b.flash_max == 32768 - 512
        assert 0 < b.ram_bytes <= b.ram_max == 2048
        # docs/hardware.md records what the build takes
        assert f"| {board} | {b.flash_bytes} |" in docs and f"| {b.ram_bytes} |" in docs, board


def test_a_missing_toolchain_names_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(ToolchainError, match="apt-get install gcc-avr avr-libc arduino-core"):
        build_firmware("uno", tmp_path)
    with pytest.raises(ToolchainError, match="arduino-cli compile --fqbn arduino:avr:uno"):
        build_firmware("nano", tmp_path)
    hex_file = tmp_path / "x.hex"
    hex_file.write_text(":00000001FF\n")
    with pytest.raises(ToolchainError, match="apt-get install avrdude"):
        flash_firmware("/dev/null", hex_file)
    with pytest.raises(ToolchainError, match="--board must be one of uno, nano"):
        build_firmware("mega", tmp_path)


def test_avrdude_uploads_through_each_boards_bootloader() -> None:
    cmd = avrdude_command(Path("fw.hex"), "/dev/ttyACM0", "nano")
    port = ["-P", "/dev/ttyACM0", "-b", "115200"]
    assert cmd[:9] == ["avrdude", "-p", "atmega328p", "-c", "arduino", *port]
    assert cmd[-1] == "flash:w:fw.hex:i"
    assert avrdude_command(Path("fw.hex"), "p", "nano", 57600)[8] == "57600"  # old bootloader


def test_flash_refuses_a_port_that_answers_as_the_camera(
    builds: dict[str, FirmwareBuild],
) -> None:
    with (
        EmulatedRig(RigWorld("lab", 0, 1), speedup=4) as rig,
        pytest.raises(ToolchainError, match="answers as the GY-MCU90640 camera"),
    ):
        flash_firmware(rig.camera_path, builds["uno"].hex)


def test_flash_uploads_with_avrdude_and_the_uploaded_program_answers(
    builds: dict[str, FirmwareBuild], harness: Path, tmp_path: Path
) -> None:
    from tests.stk500_bootloader import EmulatedBootloader

    hex_file = builds["uno"].hex
    with EmulatedBootloader(tmp_path / "board", harness, tmp_path) as board:
        out = CliRunner().invoke(
            main,
            ["rig", "firmware", "--flash", str(tmp_path / "board"), "--hex", str(hex_file)],
        )
        assert out.exit_code == 0, out.output
        assert f"flashed {hex_file} to {tmp_path / 'board'}: it answers HELLO, firmware 1.1.0" in (
            out.output
        )
        # avrdude wrote every byte of the program, and nothing else
        program = (tmp_path / "uploaded.hex").read_text()
        assert _ihex_bytes(program) == _ihex_bytes(hex_file.read_text())
        assert max(board.written) < builds["uno"].flash_bytes + 128  # whole pages


def _ihex_bytes(text: str) -> bytes:
    """The data of an Intel HEX file from address 0 (data records only)."""
    out = bytearray()
    for line in text.split():
        rec = bytes.fromhex(line[1:])
        if rec[3] == 0:
            at = rec[1] << 8 | rec[2]
            out[len(out) :] = b"\xff" * max(0, at + rec[0] - len(out))
            out[at : at + rec[0]] = rec[4 : 4 + rec[0]]
    return bytes(out).rstrip(b"\xff")


def _exchange(port: str, payload: bytes, wait_s: float = 0.5) -> tuple[list[str], list[Status]]:
    """Write ``payload`` at once; the replies and the status lines of the next
    ``wait_s`` wall seconds (every line's checksum checked)."""
    with serial.Serial(port, 115200, timeout=0.05) as ser:
        time.sleep(0.05)
        ser.reset_input_buffer()
        while not ser.read(1).endswith(b"\n"):  # to the end of the line being sent
            pass
        ser.write(payload)
        raw = b""
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            raw += ser.read(4096)
    lines = [parse_line(ln) for ln in raw.split(b"\n")[:-1]]
    return [b for b in lines if not b.startswith("S ")], [
        Status.parse(b) for b in lines if b.startswith("S ")
    ]


def test_in_simavr_every_command_answers_as_documented(controller: FirmwareServo) -> None:
    port = str(controller.link)
    with ServoController(port, timeout=2) as s:
        assert s.info is not None
        assert (s.info.protocol, s.info.firmware, s.info.range_deg) == (1, "1.1.0", 180.0)
        assert s.info.max_speed_dps == 350.0
    line = format_line
    replies, status = _exchange(
        port,
        line("LIMITS 0 180 1500")
        + line("LIMITS 10")
        + line("LIMITS 100 50 1500")
        + line("RUN")
        + b"HELLO*00\n"
        + b"HELLO\n"
        + line("X" * 80)
        + line("WIGGLE"),
    )
    assert replies == [
        "OK LIMITS",
        "ERR bad arguments",
        "ERR limits",
        "ERR nothing planned",
        "ERR checksum",
        "ERR no checksum",
        "ERR line too long",
        "ERR unknown command",
    ]
    # The status line every 20 ms of the AVR's clock, none lost while the host sent
    ms = [st.ms for st in status]
    assert len(ms) > 10 and set(np.diff(ms)) == {20}
    # The queue holds 32 steps; a 33rd is refused (in two bursts under the 64-byte buffer)
    plans = [line(f"PLAN {20 + i} 1") for i in range(33)]
    replies = []
    for i in range(0, 33, 4):
        replies += _exchange(port, b"".join(plans[i : i + 4]), 0.2)[0]
    assert replies == [f"OK PLAN {n}" for n in range(1, 33)] + ["ERR plan"]
    replies, _ = _exchange(port, line("HOME") + line("QUERY"), 0.3)
    assert replies == ["OK HOME"]  # QUERY's answer is a status line


def test_in_simavr_the_paper_sweep_is_sweepplans_trapezoid_and_the_pulses_follow_it(
    controller: FirmwareServo,
) -> None:
    plan = SweepPlan(parse_speeds(DEFAULT_SPEEDS), dwell_s=0.0)  # 10 speeds, 2 passes each
    status: list[Status] = []
    with ServoController(str(controller.link), timeout=2) as s:
        s.limits(*plan.limits_deg, plan.accel_dps2)
        for v, n in plan.steps():
            s.plan(v, n)
        run_ms = s.run()
        end = time.monotonic() + 2 * (plan.duration_s + 1.0) / SPEEDUP + 5.0  # if simavr lags
        while time.monotonic() < end and (
            not status or status[-1].ms < run_ms + 1000 * (plan.duration_s + 0.5)
        ):
            status += s.poll()
            time.sleep(0.01)
    ms = np.array([st.ms for st in status])
    assert set(np.diff(ms)) == {20}, "a status line was lost or repeated"
    after = [st for st in status if st.ms > run_ms]
    t = np.array([(st.ms - run_ms) / 1000 for st in after])
    assert t[-1] > plan.duration_s
    c = command(plan, t)
    angle = np.array([st.angle_deg for st in after])
    assert np.abs(angle - c.angle_deg).max() < 0.1  # measured: 0.004 deg (the line's 0.01)
    assert np.abs(np.array([st.speed_dps for st in after]) - c.speed_dps).max() < 0.1
    # the phases agree, but for a line that falls on a phase boundary to within the
    # float arithmetic of the AVR (32 bits) and the host (64)
    edges = np.array([(p.t_start, p.t_cruise, p.t_decel, p.t_end) for p in plan.passes]).ravel()
    on_edge = np.abs(t[:, None] - edges[None, :]).min(1) < 1e-4
    phases = np.array([st.phase for st in after])
    want = np.array([PHASE_CODES[int(p)] for p in c.phase])
    assert (phases == want)[~on_edge].all() and on_edge.mean() < 0.01
    passes = np.array([st.pass_no for st in after])
    assert (passes == c.pass_no)[~on_edge].all()
    first = next(st for st in after if st.phase != "I")
    assert first.ms - run_ms == 500 and first.angle_deg == 0.0  # at rest 0.5 s, then off
    # Each status line's angle is the width of the pulse that began at its ms, to the
    # timer's tick: the line of period k (ms = 20 k) goes out as that period's pulse rises
    _, widths = controller.pulses()
    rises = controller.rises()
    period = np.round((rises - rises[0] % 0.02) / 0.02).astype(int)
    width_of = dict(zip(period.tolist(), widths.tolist(), strict=True))
    span = PULSE_US_AT_RANGE - PULSE_US_AT_0
    off = [
        abs(width_of[st.ms // 20] - (PULSE_US_AT_0 + st.angle_deg / 180 * span))
        for st in status
        if st.ms // 20 in width_of
    ]
    assert len(off) > 0.9 * len(status)
    assert max(off) <= TICK_US + 0.01 / 180 * span  # the line's 0.01 deg


def test_in_simavr_stop_comes_to_rest_within_the_stopping_distance(
    controller: FirmwareServo,
) -> None:
    status: list[Status] = []
    with ServoController(str(controller.link), timeout=2) as s:
        s.limits(0, 180, 1500)
        s.plan(200, 1)
        s.run()
        while not status or status[-1].speed_dps < 200:
            status += s.poll()
        s.stop()
        stop_at = status[-1]
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            status += s.poll()
        assert status[-1].phase == "I" and status[-1].speed_dps == 0.0
        rest = status[-1]
        # HOME from there: a 30 deg/s trapezoid to the low limit, at rest there
        s.home()
        end = time.monotonic() + (rest.angle_deg / 30 + 1.0) / SPEEDUP + 2.0
        homing: list[Status] = []
        while time.monotonic() < end and (not homing or homing[-1].angle_deg > 0):
            homing += s.poll()
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            homing += s.poll()
    distance = 200.0**2 / (2 * 1500)  # 13.3 deg
    # the host's STOP arrives within a few status lines of the one it saw
    assert stop_at.angle_deg < rest.angle_deg <= stop_at.angle_deg + distance + 200 * 0.1
    assert max(st.angle_deg for st in status) <= 180.0
    assert homing[-1].angle_deg == 0.0 and homing[-1].phase == "I"
    assert min(st.speed_dps for st in homing) == -30.0


def test_record_against_the_firmware_in_simavr_labels_what_its_pulses_turned(
    builds: dict[str, FirmwareBuild], harness: Path, tmp_path: Path
) -> None:
    speedup = 2.0  # the host's read latency, scaled by this, blurs the frames' timing
    with EmulatedRig(
        RigWorld("garden", 0, 1), speedup=speedup, servo_firmware=builds["uno"].elf
    ) as rig:
        assert rig.firmware is not None
        record(
            RecordConfig(
                data=tmp_path / "rec",
                environment="garden",
                camera=rig.camera_path,
                servo=rig.servo_path,
                speeds_dps=(60.0, 180.0),
                frames=120,
            )
        )
        assert validate_dataset(tmp_path / "rec").errors == []
        rec = load_frames(tmp_path / "rec", pixels="raw")
        assert rec.pixels is not None
        # each recorded frame is one the camera sent: the middle of its exposure
        mid = np.array([rig.exposure_of(p) for p in rec.pixels], dtype=np.float64)
        true = rig.firmware.heading(mid)
    # In the constant-speed segments the label is the servo's true angle at the middle of
    # the exposure, to within what the host's timing blurs: the labels lead it by the time
    # the recorder places frames late (its host's reads, times the speedup), the pulse's
    # width and the status line's 2.3 ms on the wire (docs/hardware.md gives the numbers)
    seg = rec.segment_id >= 0
    assert seg.mean() > 0.5
    lead = (rec.angle_deg - true)[seg] / rec.speed_dps[seg]
    assert abs(float(np.median(lead))) < 0.02, np.median(lead)
    assert (np.abs(lead) < 0.04).mean() > 0.8, np.sort(np.abs(lead))


def test_todo_rig_firmware_builds_and_rig_sim_runs_the_elf(tmp_path: Path, harness: Path) -> None:
    out = CliRunner().invoke(
        main, ["rig", "firmware", "--build", "--board", "uno", "--out", str(tmp_path), "--json"]
    )
    assert out.exit_code == 0, out.output
    import json

    d = json.loads(out.output)["build"]
    assert d["board"] == "uno" and d["warnings"] == [] and d["ram_max"] == 2048
    text = CliRunner().invoke(main, ["rig", "firmware", "--build", "--out", str(tmp_path)])
    assert "flash" in text.output and "no warnings" in text.output, text.output
    bad = CliRunner().invoke(main, ["rig", "firmware", "--hex", d["hex"]])
    assert bad.exit_code == 2 and "--hex goes with --flash" in bad.output
    sim = CliRunner().invoke(
        main,
        ["rig", "sim", "--servo-firmware", d["elf"], "--for", "1", "--dir", str(tmp_path / "r")],
    )
    assert sim.exit_code == 0, sim.output
    assert f"servo: {tmp_path / 'r' / 'servo'}" in sim.output


def test_the_handshake_waits_out_the_boards_reset_and_a_burst_fits_the_receive_buffer(
    builds: dict[str, FirmwareBuild], harness: Path, tmp_path: Path
) -> None:
    link = tmp_path / "servo"
    with FirmwareServo(
        builds["uno"].elf, link, speedup=1.0, harness=harness, reset_delay_s=1.2
    ) as fw:
        t = time.monotonic()
        with ServoController(str(link), timeout=1.0) as s:  # HELLO again until it answers
            assert s.info is not None and s.info.firmware == "1.1.0"
        assert time.monotonic() - t >= 1.0  # it was in its bootloader meanwhile
        assert fw.running
        # 7 commands at once (63 bytes, the AVR's receive buffer holds 64) while it
        # streams: every one answered, every line intact, no status line lost
        replies, status = _exchange(str(link), format_line("HELLO") * 7, 1.0)
        assert replies == ["TODO-SERVO 1 fw=1.1.0 range=180 max=350"] * 7
        assert set(np.diff([st.ms for st in status])) == {20}
