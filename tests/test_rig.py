"""The rig's codecs and drivers: bytes, the parser, and the devices on real ptys."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from thermal_odometry_cli.rig.camera import (
    FRAME_BYTES,
    HEADER,
    CameraError,
    FrameParser,
    GYCamera,
    baud_command,
    command,
    detect_baud,
    emissivity_command,
    encode_frames,
    refresh_command,
)
from thermal_odometry_cli.rig.servo import (
    MaestroServo,
    ProtocolError,
    ServoController,
    ServoError,
    Status,
    format_line,
    parse_line,
)
from thermal_odometry_cli.sim.devices import EmulatedRig, RigWorld

# --- the camera's bytes -----------------------------------------------------


def test_board_commands_are_the_manuals_bytes() -> None:
    assert [baud_command(b).hex(" ") for b in (9600, 115200, 460800)] == [
        "a5 15 01 bb",
        "a5 15 02 bc",
        "a5 15 03 bd",
    ]
    assert [refresh_command(h).hex(" ") for h in (0.5, 1, 2, 4, 8)] == [
        "a5 25 00 ca",
        "a5 25 01 cb",
        "a5 25 02 cc",
        "a5 25 03 cd",
        "a5 25 04 ce",
    ]
    assert command(0x35, 0x01).hex(" ") == "a5 35 01 db"
    assert command(0x35, 0x02).hex(" ") == "a5 35 02 dc"
    assert emissivity_command(0.95).hex(" ") == "a5 45 5f 49"
    assert command(0x55, 0x01).hex(" ") == "a5 55 01 fb"
    assert command(0x65, 0x01).hex(" ") == "a5 65 01 0b"
    with pytest.raises(CameraError, match="supports"):
        baud_command(57600)


frames_st = arrays(np.int16, (24, 32), elements=st.integers(-4000, 30000))
garbage_st = st.binary(max_size=3000).map(lambda b: b.replace(HEADER, b"\x00"))
header_like = st.sampled_from([b"\x5a\x5a", b"\x5a\x5a\x02", HEADER, b"\x5a\x5a\x02\x06\x00\x01"])


@st.composite
def streams(draw: st.DrawFn) -> tuple[list[bytes], list[np.ndarray]]:
    pieces: list[bytes] = []
    valid: list[np.ndarray] = []
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["frame", "garbage", "bad", "header"]))
        if kind == "frame":
            pix = draw(frames_st)
            pieces.append(encode_frames(pix[None], np.array([2500])))
            valid.append(pix)
        elif kind == "garbage":
            pieces.append(draw(garbage_st))
        elif kind == "header":
            pieces.append(draw(header_like))
        else:  # a frame with a wrong checksum
            b = bytearray(encode_frames(draw(frames_st)[None], np.array([2500])))
            b[-1] ^= 0xFF
            pieces.append(bytes(b))
    # Whatever comes last is followed by one more valid frame, so nothing is left half-read.
    pix = draw(frames_st)
    pieces.append(encode_frames(pix[None], np.array([2500])))
    valid.append(pix)
    return pieces, valid


@settings(max_examples=60, deadline=None)
@given(stream=streams(), cuts=st.lists(st.integers(1, 4000), max_size=20))
def test_parser_yields_exactly_the_valid_frames_in_order(
    stream: tuple[list[bytes], list[np.ndarray]], cuts: list[int]
) -> None:
    pieces, valid = stream
    data = b"".join(pieces)
    parser = FrameParser()
    got = []
    at = 0
    for c in [*cuts, len(data)]:  # arbitrary split reads
        got += parser.feed(data[at : at + c])
        at += c
        if at >= len(data):
            break
    got += parser.feed(data[at:])
    assert len(got) == len(valid)
    for f, pix in zip(got, valid, strict=True):
        np.testing.assert_array_equal(f.pixels, pix)
    assert parser.stats.frames == len(valid)


def test_parser_counts_bad_checksums_and_resyncs() -> None:
    good = encode_frames(np.ones((2, 24, 32), np.int16), np.array([1, 2]))
    bad = bytearray(good[:FRAME_BYTES])
    bad[100] ^= 1
    parser = FrameParser()
    frames = parser.feed(b"noise" + bytes(bad) + good)
    assert len(frames) == 2
    assert parser.stats.bad_checksums == 1 and parser.stats.resyncs >= 1


# --- the servo protocol -----------------------------------------------------


def test_lines_carry_an_xor_checksum() -> None:
    assert format_line("PLAN 100 2") == b"PLAN 100 2*10\n"
    assert parse_line(b"OK RUN 1125*4A\r\n") == "OK RUN 1125"
    with pytest.raises(ProtocolError, match="bad checksum"):
        parse_line(b"OK RUN 1125*4B")
    with pytest.raises(ProtocolError, match="without checksum"):
        parse_line(b"OK RUN")
    s = Status(1080, 12.34, -200.0, "C", 7)
    assert Status.parse(s.body()) == s


def test_maestro_compact_protocol_bytes() -> None:
    m = MaestroServo("loop://", channel=0, us_at_0=1500.0)
    assert m.target_bytes(0.0).hex(" ") == "84 00 70 2e"  # 1500 us = 6000 quarter-us
    assert m.speed_bytes(0.0).hex(" ") == "87 00 00 00"


# --- drivers against the emulated devices, on real ptys ---------------------


@pytest.fixture
def rig() -> EmulatedRig:
    with EmulatedRig(RigWorld("lab", 0, 1), speedup=4) as r:
        yield r  # type: ignore[misc]


def test_camera_driver_reads_frames_and_detects_the_baud(rig: EmulatedRig) -> None:
    assert detect_baud(rig.camera_path) == 460800
    # At the wrong baud only noise arrives.
    with (
        GYCamera(rig.camera_path, 115200) as cam,
        pytest.raises(CameraError, match=r"no valid frame .* at 115200 baud"),
    ):
        cam.frames(1, timeout=0.5)
    with GYCamera(rig.camera_path, None) as cam:
        frames = cam.frames(3)
    assert cam.baud == 460800 and len(frames) == 3
    assert 10 < frames[0].pixels.mean() / 100 < 40


def test_servo_driver_speaks_the_protocol(rig: EmulatedRig) -> None:
    with ServoController(rig.servo_path) as servo:
        assert servo.info is not None and servo.info.protocol == 1
        servo.limits(0, 90, 1500)
        assert servo.plan(60, 2) == 1
        assert servo.plan(120, 2) == 2
        start = servo.run()
        assert start % 125 == 0  # the emulator starts at a camera frame boundary
        with pytest.raises(ServoError, match="refused 'PLAN 900 1'"):
            servo.request("PLAN 900 1", "OK PLAN")
        seen = set()
        for _ in range(400):
            seen |= {(s.phase, s.speed_dps) for s in servo.poll() if s.phase == "C"}
            if len(seen) >= 4:
                break
            time.sleep(0.01)
        assert {v for _, v in seen} >= {60.0, -60.0}


def test_wrong_ports_say_what_is_wrong(rig: EmulatedRig) -> None:
    with pytest.raises(CameraError, match="cannot open camera port /nonexistent"):
        GYCamera("/nonexistent/tty", 460800).open()
    with pytest.raises(ServoError, match="no answer to HELLO from a servo controller"):
        ServoController(rig.camera_path, timeout=0.3).connect()
    with (
        GYCamera(rig.servo_path, 460800) as cam,
        pytest.raises(CameraError, match="no valid frame"),
    ):
        cam.frames(1, timeout=0.3)


def test_the_controller_answers_byte_for_byte(rig: EmulatedRig) -> None:
    import serial

    port = serial.serial_for_url(rig.servo_path, baudrate=115200, timeout=0.5)
    try:
        port.write(b"HELLO*42\n")
        replies = []
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and not any(r.startswith(b"TODO") for r in replies):
            replies.append(port.readline().strip())
        assert b"TODO-SERVO 1 fw=1.0.0-emulated range=180 max=350*60" in replies
        port.write(b"HELLO*43\n")  # a bad checksum
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            line = port.readline().strip()
            if not line.startswith(b"S "):
                break
        assert line == b"ERR checksum*68"
    finally:
        port.close()


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_record_without_ports_says_which_it_found(tmp_path: object) -> None:
    from click.testing import CliRunner

    from thermal_odometry_cli.cli import cli

    result = CliRunner().invoke(cli, ["record", "--env", "garden", "--camera", "/nope/cam"])
    assert result.exit_code == 1
    assert result.output.startswith("Error: no port answered like the servo; pass --servo PORT.")
    result = CliRunner().invoke(
        cli, ["record", "--env", "garden", "--camera", "/nope/cam", "--servo", "/nope/servo"]
    )
    assert result.exit_code == 1
    assert result.output.startswith("Error: cannot open camera port /nope/cam")
