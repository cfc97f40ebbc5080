"""The bare MLX90640 on I2C: the driver against the emulated sensor's registers, its
faults, the Linux i2c-dev path through smbus2's messages, and ``record``, ``rig
capture`` and ``rig decode`` from the command line."""

from __future__ import annotations

import json
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli as main
from thermal_odometry_cli.dataset.reader import load_frames, load_raw_words
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.rig import melexis
from thermal_odometry_cli.rig.camera import CameraError
from thermal_odometry_cli.rig.i2c import I2CError, LinuxI2C, parse_spec
from thermal_odometry_cli.rig.mlx_i2c import BARE_BOARD, MLX90640Camera, recompute_pixels
from thermal_odometry_cli.rig.record import RecordConfig, record
from thermal_odometry_cli.sim.devices import EmulatedRig, Faults, RigWorld
from thermal_odometry_cli.sim.i2c_sensor import (
    EmulatedMLX90640,
    I2CFaults,
    I2CSocketServer,
    vendor_eeprom,
)

VECTOR = Path(__file__).parent / "data" / "mlx90640"


def _scene(k: int, t: float) -> tuple[np.ndarray, float]:
    """Frame k: a pattern that moves with k, from -10 to 90 degC, Ta 30 degC."""
    r, c = np.mgrid[0:24, 0:32]
    return 40 + 50 * np.sin((c + 2 * k) / 5.0) * np.cos(r / 7.0), 30.0 + 0.01 * k


class Sensor:
    """An emulated sensor on a socket with a clock the test turns (1 s = 1 real s x speedup)."""

    def __init__(self, tmp: Path, faults: I2CFaults | None = None, speedup: float = 1.0) -> None:
        self.t0 = time.monotonic()
        self.speedup = speedup
        self.dev = EmulatedMLX90640(_scene, self.now, faults=faults)
        self.server = I2CSocketServer(self.dev, tmp / "camera")
        self.server.plug()
        self.url = f"i2c:{tmp / 'camera'}"

    def now(self) -> float:
        return (time.monotonic() - self.t0) * self.speedup

    def close(self) -> None:
        self.server.unplug()


@pytest.fixture
def sensor(tmp_path: Path):  # type: ignore[no-untyped-def]
    s = Sensor(tmp_path, speedup=4.0)
    yield s
    s.close()


def test_spec_parsing() -> None:
    assert parse_spec("i2c:1").bus == "1" and parse_spec("i2c:1").address == 0x33
    assert parse_spec("i2c:/dev/i2c-3:0x34").address == 0x34
    assert parse_spec("i2c:/tmp/x/camera").bus == "/tmp/x/camera"
    with pytest.raises(I2CError, match="outside"):
        parse_spec("i2c:1:0x90")
    with pytest.raises(I2CError, match="names no bus"):
        parse_spec("i2c:")


@pytest.mark.parametrize("refresh, chess", [(4.0, True), (16.0, False), (64.0, True)])
def test_frames_are_the_scene_within_the_quantisation(
    tmp_path: Path, refresh: float, chess: bool
) -> None:
    s = Sensor(tmp_path, speedup=1.0 if refresh > 16 else 4.0)
    try:
        with MLX90640Camera(s.url, refresh_hz=refresh, chess=chess) as cam:
            frames = cam.frames(4, timeout=3.0)
            assert s.dev.refresh_hz == refresh and s.dev.chess == chess
    finally:
        s.close()
    for f in frames:
        # Which frame of the scene it is: the one it matches (frames are 2 subpages long).
        errors = [np.abs(f.pixels / 100 - _scene(k, 0)[0]).max() for k in range(200)]
        k = int(np.argmin(errors))
        # One raw count is 0.1-0.4 degC at this sensor's gain: within half of it.
        assert errors[k] < 0.25, (k, errors[k])
        assert f.ta == pytest.approx((30.0 + 0.01 * k) * 100, abs=3)
        # At 64 Hz a subpage lasts 15.6 ms: a busy host may miss one (then says so).
        assert f.lost_before == 0 or refresh == 64.0


def test_the_eeprom_is_read_checked_and_remembered(sensor: Sensor) -> None:
    with MLX90640Camera(sensor.url) as cam:
        assert cam.calibration is not None and cam.eeprom is not None
        assert cam.expected_sha256 == melexis.eeprom_sha256(
            melexis.load_words(VECTOR / "eeprom_832.txt", "")
        )
    with pytest.raises(CameraError, match=r"has EEPROM .* not the 0123456789ab"):
        MLX90640Camera(sensor.url, eeprom_sha256="0123456789ab" * 5).open()


def test_a_garbled_eeprom_read_is_refused(tmp_path: Path) -> None:
    s = Sensor(tmp_path, I2CFaults(corrupt_eeprom_reads=1))
    try:
        with pytest.raises(CameraError, match="read differently twice"):
            MLX90640Camera(s.url).open()
        with MLX90640Camera(s.url) as cam:  # the bus is clean again: it opens
            assert cam.frames(1)
    finally:
        s.close()


def test_a_corrupt_eeprom_is_refused(tmp_path: Path) -> None:
    s = Sensor(tmp_path, I2CFaults(eeprom_word=(48, 0)))  # the gain constant
    try:
        with pytest.raises(CameraError, match="cannot be a sensor's"):
            MLX90640Camera(s.url).open()
    finally:
        s.close()


def test_a_short_nack_is_retried_and_a_long_one_fails(tmp_path: Path) -> None:
    s = Sensor(tmp_path, I2CFaults(nack_at=0.3, nack_s=0.003))
    try:
        with MLX90640Camera(s.url) as cam:
            frames = cam.frames(6)
            assert len(frames) == 6
    finally:
        s.close()
    s = Sensor(tmp_path, I2CFaults(nack_at=0.3, nack_s=60.0))
    try:
        with MLX90640Camera(s.url) as cam, pytest.raises(CameraError, match="does not acknowledge"):
            cam.frames(20)
        assert cam.stats.nacks >= 3
    finally:
        s.close()


def test_a_stuck_data_ready_bit_is_an_error_not_repeated_frames(tmp_path: Path) -> None:
    s = Sensor(tmp_path, I2CFaults(stuck_ready_at=0.5), speedup=4.0)
    got: list[Any] = []
    try:
        with MLX90640Camera(s.url) as cam, pytest.raises(CameraError, match="stuck"):
            while True:
                got += cam.read(1.0)
    finally:
        s.close()
    pixels = [f.pixels.tobytes() for f in got]
    assert len(set(pixels)) == len(pixels)  # no frame built from frozen RAM twice


def test_the_i2c_dev_path_sends_the_sensors_transactions(sensor: Sensor, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """LinuxI2C through a stand-in for smbus2 that hands each combined transfer to the
    emulated sensor: the register address written, then the words read, big-endian."""
    dev = sensor.dev
    seen: list[tuple[str, int]] = []

    class Msg:
        def __init__(self, kind: str, addr: int, data: Any) -> None:
            self.kind, self.addr = kind, addr
            self.buf = bytes(data) if kind == "w" else bytearray(data)

        def __bytes__(self) -> bytes:
            return bytes(self.buf)

    class SMBus:
        def __init__(self, path: str) -> None:
            seen.append(("open", 0))
            self.path = path

        def i2c_rdwr(self, *msgs: Msg) -> None:
            w = msgs[0].buf
            reg = w[0] << 8 | w[1]
            if len(msgs) == 1:
                assert dev.write(msgs[0].addr, reg, w[2] << 8 | w[3])
                seen.append(("write", reg))
                return
            n = len(msgs[1].buf) // 2
            words = dev.read(msgs[1].addr, reg, n)
            if words is None:
                raise OSError(121, "Remote I/O error")
            msgs[1].buf[:] = words.astype(">u2").tobytes()
            seen.append(("read", reg))

        def close(self) -> None:
            pass

    fake = types.ModuleType("smbus2")
    fake.SMBus = SMBus  # type: ignore[attr-defined]
    fake.i2c_msg = types.SimpleNamespace(  # type: ignore[attr-defined]
        write=lambda a, d: Msg("w", a, d), read=lambda a, n: Msg("r", a, bytes(n))
    )
    monkeypatch.setitem(sys.modules, "smbus2", fake)
    bus = LinuxI2C("1", max_words=256)  # reads of the EEPROM and RAM in 4 pieces
    assert bus.path == "/dev/i2c-1"
    ee = bus.read_words(0x33, 0x2400, 832)
    np.testing.assert_array_equal(ee, dev.eeprom)
    bus.write_word(0x33, 0x800D, melexis.control_word(16.0))
    assert dev.refresh_hz == 16.0
    assert [r for k, r in seen if k == "read"] == [0x2400, 0x2500, 0x2600, 0x2700]
    from thermal_odometry_cli.rig.i2c import I2CNack

    with pytest.raises(I2CNack):
        bus.read_words(0x34, 0x8000, 1)  # nobody at 0x34


def test_record_from_the_bare_sensor_survives_it_vanishing(tmp_path: Path) -> None:
    # The sensor has no FIFO: a subpage not read before the next one ends is gone. At 4x
    # (15.6 ms of real time a subpage) the recorder's own pauses lost 1 frame in 5 on an
    # idle machine; at 2x a subpage lasts 31 ms, what a 32 Hz sensor gives a real host.
    faults = Faults(camera_unplug_at=10.0, camera_unplug_s=2.0)
    with EmulatedRig(RigWorld("kitchen", 0, 1), speedup=2, faults=faults, camera_kind="i2c") as rig:
        assert rig.camera_path.startswith("i2c:")
        result = record(
            RecordConfig(
                data=tmp_path,
                environment="kitchen",
                camera=rig.camera_path,
                servo=rig.servo_path,
                speeds_dps=(100.0, 200.0),
                frames=200,
            )
        )
    assert result.reconnects == 1
    report = validate_dataset(tmp_path)
    assert report.errors == []
    assert [p.code for p in report.warnings] == ["frame-drops"]
    f = load_frames(tmp_path, pixels="raw")
    # Frames stop while the sensor is gone (and while the driver backs off, in real
    # seconds: 2 virtual ones each at this speed-up). The sensor has no FIFO, so a host
    # that is late (catching up after the gap) loses subpages too: it says so (a gap),
    # it never makes a frame of two subpages that do not belong together.
    idx = f.frame_index
    longest = int(np.argmax(np.diff(idx)))
    assert idx[longest] < 10 * 8 < idx[longest + 1]
    before, after = idx[: longest + 1], idx[longest + 1 :]
    assert len(before) >= 0.9 * (before[-1] + 1)
    assert len(after) >= 0.6 * (200 - after[0])
    np.testing.assert_array_equal(f.pixels.reshape(len(f), -1).std(axis=1) > 0, True)

    # The raw words and the EEPROM are kept: the pixels recompute from them exactly.
    m = Manifest.read(tmp_path)
    assert m.sensor.board == BARE_BOARD and m.sensor.eeprom is not None
    assert m.sensor.eeprom == tuple(int(w) for w in vendor_eeprom())
    index, raw = load_raw_words(tmp_path, "kitchen-01")
    np.testing.assert_array_equal(index, f.frame_index)
    pixels, ta = recompute_pixels(raw, np.array(m.sensor.eeprom), m.sensor.emissivity)
    np.testing.assert_array_equal(pixels, f.pixels)
    np.testing.assert_allclose(ta / 100, f.sensor_temp_c, atol=1e-6)
    assert f.pixels is not None and np.ptp(f.pixels) > 100  # a scene, not a constant


def test_rig_capture_and_decode_from_the_command_line(tmp_path: Path) -> None:
    with EmulatedRig(RigWorld("garden", 0, 1), speedup=2, camera_kind="i2c") as rig:
        r = CliRunner().invoke(
            main, ["rig", "capture", "--camera", rig.camera_path, "--frames", "6", "--json"]
        )
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["frames"] == 6 and out["baud"] is None and 0 < out["mean_c"] < 60

    frames = tmp_path / "frames.txt"
    frames.write_text(
        (VECTOR / "frame0_834.txt").read_text() + "," + (VECTOR / "frame1_834.txt").read_text()
    )
    eeprom = str(VECTOR / "eeprom_832.txt")
    r = CliRunner().invoke(
        main, ["rig", "decode", "--eeprom", eeprom, "--frames", str(frames), "--json"]
    )
    assert r.exit_code == 0, r.output
    got = json.loads(r.output)
    assert [g["subpage"] for g in got] == [0, 1]
    expected = np.loadtxt(VECTOR / "expected_To_frame0.csv", delimiter=",")
    to = np.array([[np.nan if v is None else v for v in row] for row in got[0]["to"]])
    mine = ~np.isnan(to)
    assert mine.sum() == 384 and np.abs(to[mine] - expected[mine]).max() < 0.01
    r = CliRunner().invoke(main, ["rig", "decode", "--eeprom", eeprom, "--frames", eeprom])
    assert r.exit_code == 2 and "834 words each" in r.output


def test_raw_words_round_trip_through_a_shard_and_a_gy_dataset_has_none(tmp_path: Path) -> None:
    import pyarrow as pa

    from thermal_odometry_cli.dataset.reader import load_raw_words as load_raw
    from thermal_odometry_cli.dataset.schema import FrameBatch
    from thermal_odometry_cli.dataset.shards import (
        RAW_FIELD,
        batch_to_table,
        check_schema,
        table_to_batch,
    )
    from thermal_odometry_cli.errors import DatasetError
    from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset

    rng = np.random.default_rng(0)
    z = np.zeros(3)
    batch = FrameBatch(
        pixels=rng.integers(-100, 100, (3, 24, 32)).astype(np.int16),
        timestamp_ns=np.arange(3),
        sensor_temp=z,
        speed_dps=z,
        angle_deg=z,
        segment_id=z - 1,
        frame_index=np.arange(3),
        raw_words=rng.integers(0, 65536, (3, 2, 834)).astype(np.uint16),
    )
    table = batch_to_table(batch, "lab-01", "lab")
    assert check_schema(table.schema) == []
    back = table_to_batch(table)
    assert back.raw_words is not None
    np.testing.assert_array_equal(back.raw_words, batch.raw_words)
    wrong = table.schema.set(
        table.schema.get_field_index("raw_words"), RAW_FIELD.with_type(pa.list_(pa.int32(), 1668))
    )
    assert "column 'raw_words' is" in check_schema(wrong)[0]

    simulate_dataset(SimulateConfig(data=tmp_path, seed=0, counts={"lab": [480]}))
    assert "eeprom" not in Manifest.read(tmp_path).sensor.to_dict()  # as before bare sensors
    with pytest.raises(DatasetError, match="not recorded from a bare"):
        load_raw(tmp_path, "lab-01")


def test_live_and_rig_check_take_the_bare_sensor() -> None:
    from thermal_odometry_cli.rig.check import CheckConfig, check

    with EmulatedRig(RigWorld("lab", 0, 1), speedup=4, camera_kind="i2c") as rig:
        r = CliRunner().invoke(
            main, ["live", "--camera", rig.camera_path, "--baseline", "--frames", "12", "--json"]
        )
        result = check(CheckConfig(camera=rig.camera_path, servo=rig.servo_path))
    assert r.exit_code == 0, r.output
    lines = [json.loads(line) for line in r.stdout.splitlines()]
    assert lines[-1]["summary"]["frames"] == 12
    assert [x["speed_dps"] is None for x in lines[:3]] == [True, True, False]
    assert result.baud is None and 0 < result.mean_c < 60 and result.moved_deg > 25


def test_rig_sim_serves_the_bare_sensor(tmp_path: Path) -> None:
    import subprocess

    proc = subprocess.Popen(
        [sys.executable, "-m", "thermal_odometry_cli", "rig", "sim", "--camera-kind", "i2c",
         "--dir", str(tmp_path), "--for", "20", "--speedup", "4"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline().strip()
        assert line == f"camera: i2c:{tmp_path / 'camera'}"
        deadline = time.monotonic() + 10
        while not (tmp_path / "camera").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        with MLX90640Camera(line.removeprefix("camera: ")) as cam:
            assert len(cam.frames(3)) == 3
    finally:
        proc.terminate()
        proc.wait(timeout=10)
