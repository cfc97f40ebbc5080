"""The hardware's facts have one home, and every library error one base.

``mlx90640.py`` (the camera) and ``servo_spec.py`` (the servo) hold what the
datasheets say; the dataset's schema, the rig and the simulator take it from
there, and refuse a setting the hardware does not have in the same words.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import thermal_odometry_cli
from thermal_odometry_cli.dataset.schema import SensorConfig
from thermal_odometry_cli.errors import (
    ManifestError,
    SensorError,
    SimulationError,
    ThermalOdometryError,
)
from thermal_odometry_cli.mlx90640 import (
    BAUD_RATES,
    LENSES_DEG,
    NOISE_RMS_C,
    REFRESH_RATES_HZ,
    fov_problem,
    frame_transfer_s,
    lens_problem,
    reading_pattern_problem,
    refresh_problem,
    subpage_mask,
)
from thermal_odometry_cli.rig.labels import Latency
from thermal_odometry_cli.servo_spec import ServoParams
from thermal_odometry_cli.sim.devices import EmulatedRig, RigWorld
from thermal_odometry_cli.sim.scene import build_world
from thermal_odometry_cli.sim.sensor import Camera, SensorParams

PACKAGE = Path(thermal_odometry_cli.__file__).resolve().parent


# --- the transfer time ---------------------------------------------------------


def test_the_transfer_time_is_the_old_expression_bit_for_bit() -> None:
    old = 1544 * 10 / 460800  # what rig/labels.py and sim/sensor.py wrote out
    assert frame_transfer_s(460800).hex() == old.hex()
    assert Latency().transfer_s.hex() == old.hex()
    assert SensorParams().transfer_s.hex() == old.hex()
    assert type(frame_transfer_s(460800)) is float


@pytest.mark.parametrize("baud", BAUD_RATES)
def test_the_baud_detection_wait_is_the_old_expression_bit_for_bit(baud: int) -> None:
    # rig/camera.py's detect_baud waited 2.5 * FRAME_BYTES * 10 / baud: the same
    # operations in the same order (2.5 * (1544 * 10 / 9600) differs in the last bit)
    assert frame_transfer_s(baud, frames=2.5).hex() == (2.5 * 1544 * 10 / baud).hex()


def test_a_frame_takes_33_5_ms_at_460800_baud() -> None:
    assert round(frame_transfer_s(460800) * 1000, 1) == 33.5
    assert round(frame_transfer_s(9600), 2) == 1.61


# --- the checks, in the same words from the dataset and the simulator ----------


def _message(build: Callable[..., object], **kw: object) -> str:
    with pytest.raises(ThermalOdometryError) as e:
        build(**kw)
    return str(e.value)


@pytest.mark.parametrize("refresh_hz", [10, 16.5, 3.0, "16"])
def test_the_refresh_check_reads_the_same_from_the_manifest_and_the_simulator(
    refresh_hz: object,
) -> None:
    problem = refresh_problem(refresh_hz)
    assert problem is not None
    assert problem.startswith(
        "refresh_hz must be one of (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0)"
    )
    assert _message(SensorConfig, refresh_hz=refresh_hz) == f"sensor: {problem}"
    assert _message(SensorParams, refresh_hz=refresh_hz) == problem


@pytest.mark.parametrize("pattern", ["tv", "Chess", ""])
def test_the_readout_check_reads_the_same_from_the_manifest_and_the_simulator(
    pattern: str,
) -> None:
    problem = reading_pattern_problem(pattern)
    assert problem == f"reading_pattern must be 'chess' or 'interleaved', got {pattern!r}"
    assert _message(SensorConfig, reading_pattern=pattern) == f"sensor: {problem}"
    assert _message(SensorParams, reading_pattern=pattern) == problem


@pytest.mark.parametrize("fov", [(0.0, 35.0), (55.0, 180.0), (55.0,), (math.nan, 35.0)])
def test_the_fov_check_is_the_hardware_modules(fov: tuple[float, ...]) -> None:
    problem = fov_problem(fov)
    assert problem == f"fov_deg must be two angles in (0, 180), got {fov!r}"
    assert _message(SensorConfig, fov_deg=fov) == f"sensor: {problem}"


def test_the_lens_check_is_the_hardware_modules() -> None:
    assert _message(SensorParams, lens="BAC") == lens_problem("BAC")
    assert lens_problem("BAC") == "lens must be one of ['BAA', 'BAB'], got 'BAC'"


@pytest.mark.parametrize("lens", sorted(LENSES_DEG))
def test_every_lens_and_refresh_rate_is_accepted_by_both(lens: str) -> None:
    assert lens_problem(lens) is None and fov_problem(LENSES_DEG[lens]) is None
    for hz in REFRESH_RATES_HZ:
        params = SensorParams(lens=lens, refresh_hz=hz)
        assert params.fov_deg == LENSES_DEG[lens]
        assert params.noise_rms_c == NOISE_RMS_C[lens][hz]
        assert (
            SensorConfig(fov_deg=params.fov_deg, refresh_hz=hz, fps=params.fps).fov_deg
            == (LENSES_DEG[lens])
        )


def test_the_simulators_sensor_errors_are_library_errors_and_value_errors() -> None:
    with pytest.raises(SensorError, match="noise_scale must be >= 0"):
        SensorParams(noise_scale=-1.0)
    assert issubclass(SensorError, ValueError)
    with pytest.raises(ManifestError):  # the manifest's own class, as before
        SensorConfig(refresh_hz=10)


def test_a_camera_refuses_sensor_settings_that_are_not_finite() -> None:
    world = build_world("lab", layout_seed=0, acquisition_seed=0)
    for name in ("noise_scale", "ta_leak", "latency_jitter_s"):
        for bad in (math.nan, math.inf):
            params = SensorParams(**{name: bad})  # type: ignore[arg-type]
            with pytest.raises(SensorError, match=rf"sensor\.{name} must be a finite number"):
                Camera(params, world, sensor_seed=0, noise_seed=0)


def test_the_emulated_rig_refuses_what_it_cannot_simulate() -> None:
    with pytest.raises(SimulationError, match="no model of 'attic'"):
        EmulatedRig(RigWorld("attic"))
    with pytest.raises(SimulationError, match="speedup must be > 0"):
        EmulatedRig(speedup=0.0)
    with pytest.raises(SimulationError, match="no model of environment 'attic'"):
        build_world("attic", layout_seed=0, acquisition_seed=0)


def test_the_subpages_are_the_datasheets() -> None:
    chess, rows = subpage_mask("chess"), subpage_mask("interleaved")
    assert chess.shape == rows.shape == (24, 32) and chess.dtype == rows.dtype == np.bool_
    assert chess.sum() == rows.sum() == 384
    assert not chess[0, 0] and chess[0, 1] and chess[1, 0]
    assert not rows[0].any() and rows[1].all()


def test_the_servos_defaults_are_the_ones_the_labeller_uses() -> None:
    servo = ServoParams()
    assert (servo.range_deg, servo.max_speed_dps, servo.bandwidth_hz, servo.update_hz) == (
        180.0,
        350.0,
        6.0,
        50.0,
    )
    assert Latency().lag_s == servo.lag_s and Latency().settle_s == servo.settle_s


# --- the layers --------------------------------------------------------------


def _package_imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return {m for m in found if m.startswith("thermal_odometry_cli")}


@pytest.mark.parametrize("module", ["mlx90640.py", "servo_spec.py"])
def test_the_hardware_modules_import_only_the_errors(module: str) -> None:
    assert _package_imports(PACKAGE / module) <= {"thermal_odometry_cli.errors"}


# The one module of those layers that runs the simulator: the Cramér-Rao bound renders a
# simulated dataset's windows again (it takes no fact from sim: its sensor range comes
# from mlx90640.py, and the noise it divides by is the simulated camera's own model).
RENDERS_THE_SIMULATOR = {"evaluation/bound.py"}


def test_no_layer_below_the_pipelines_takes_a_fact_from_the_simulator() -> None:
    offenders = [
        str(path.relative_to(PACKAGE))
        for sub in ("dataset", "rig", "model", "training", "evaluation")
        for path in sorted((PACKAGE / sub).rglob("*.py"))
        if any(
            m == "thermal_odometry_cli.sim" or m.startswith("thermal_odometry_cli.sim.")
            for m in _package_imports(path)
        )
    ]
    assert set(offenders) <= RENDERS_THE_SIMULATOR, offenders
    # and that one imports the simulator's renderer only, not a constant of it
    imports = _package_imports(PACKAGE / "evaluation" / "bound.py")
    assert {m for m in imports if m.startswith("thermal_odometry_cli.sim")} == {
        "thermal_odometry_cli.sim.presets"
    }


# --- one exception base ----------------------------------------------------------


def _modules() -> list[str]:
    """Every module of the package, by the files (``sim/`` is a namespace package, which
    ``pkgutil.walk_packages`` does not enter)."""
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__main__":
            continue  # importing it runs the command line
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(["thermal_odometry_cli", *parts]))
    return names


def _exception_classes() -> list[type[BaseException]]:
    found = []
    for name in _modules():
        module = importlib.import_module(name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == name and issubclass(cls, BaseException):
                found.append(cls)
    return found


def test_every_exception_the_package_defines_derives_from_the_one_base() -> None:
    classes = _exception_classes()
    names = {c.__name__ for c in classes}
    # the walk sees the package's errors wherever they are defined
    assert {"SensorError", "SimulationError", "CameraError", "ServoError"} <= names
    assert "SimulationInterrupted" in names
    strays = [
        f"{c.__module__}.{c.__qualname__}"
        for c in classes
        if not issubclass(c, KeyboardInterrupt)  # Ctrl-C handling: SimulationInterrupted
        and not issubclass(c, ThermalOdometryError)
    ]
    assert not strays
