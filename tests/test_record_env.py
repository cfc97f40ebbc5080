"""`todo record --env`: the paper's four environments as choices, `other:NAME` for a new one,
and `--frames` errors that speak in frames."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.dataset.environments import add_environment
from thermal_odometry_cli.dataset.schema import ENVIRONMENTS, Manifest, SensorConfig
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.errors import DatasetError, DatasetMismatchError
from thermal_odometry_cli.sim.devices import EmulatedRig, RigWorld


def _record(*args: str) -> Result:
    return CliRunner().invoke(cli, ["record", "--camera", "/nope/c", "--servo", "/nope/s", *args])


@pytest.mark.parametrize(
    ("env", "message"),
    [
        (
            "gardn",
            "Invalid value for '--env': 'gardn' is not one of lab, dining, kitchen, garden; "
            "name a new environment as other:NAME (e.g. other:attic)",
        ),
        (
            "other:Attic",
            "Invalid value for '--env': 'other:Attic': the NAME of other:NAME must start with a "
            "lowercase letter and hold only lowercase letters, digits and _ (e.g. other:attic)",
        ),
        ("other:", "Invalid value for '--env': 'other:': the NAME of other:NAME must start"),
    ],
)
def test_record_refuses_an_environment_it_does_not_know(env: str, message: str) -> None:
    result = _record("--env", env)
    assert result.exit_code == 2
    assert message in result.output


def test_record_help_names_the_choices_and_the_way_to_name_another() -> None:
    result = CliRunner().invoke(cli, ["record", "--help"])
    assert "--env [lab|dining|kitchen|garden|other:NAME]" in result.output
    assert "other:NAME for" in result.output


@pytest.mark.parametrize(
    ("frames", "message"),
    [
        ("abc", "Invalid value for '--frames': 'abc' is not a whole number of frames."),
        ("1.5", "Invalid value for '--frames': '1.5' is not a whole number of frames."),
        ("0", "Invalid value for '--frames': 0 is too few frames (at least 1)."),
        (
            "10",
            "Invalid value for '--frames': 10 frames (1.2 s at 8 fps) are too few to sweep 10 "
            "speeds both ways; it needs at least 438 frames (or fewer --speeds)",
        ),
        (
            "437",
            "Invalid value for '--frames': 437 frames (54.6 s at 8 fps) are too few to sweep 10 "
            "speeds both ways; it needs at least 438 frames (or fewer --speeds)",
        ),
    ],
)
def test_record_frames_errors_speak_in_frames(frames: str, message: str) -> None:
    result = _record("--env", "garden", "--frames", frames)
    assert result.exit_code == 2
    assert message in result.output


def test_record_takes_enough_frames_to_the_ports() -> None:
    # 438 frames sweep the 10 default speeds: the next complaint is the missing servo.
    result = _record("--env", "garden", "--frames", "438")
    assert result.exit_code == 1
    assert result.output.startswith("Error: cannot open camera port /nope/c")


def test_record_into_a_new_environment(tmp_path: Path) -> None:
    root = tmp_path / "data"
    with EmulatedRig(RigWorld("lab", 0, 1), speedup=8) as rig:
        for _ in range(2):
            result = CliRunner().invoke(
                cli,
                [
                    "record",
                    "--env",
                    "other:attic",
                    "--camera",
                    rig.camera_path,
                    "--servo",
                    rig.servo_path,
                    "--speeds",
                    "120",
                    "--frames",
                    "40",
                    "--data",
                    str(root),
                    "--quiet",
                ],
            )
            assert result.exit_code == 0, result.output
    m = Manifest.read(root)
    assert m.environments == (*ENVIRONMENTS, "attic")
    assert [a.id for a in m.acquisitions] == ["attic-01", "attic-02"]
    assert validate_dataset(root).errors == []


def test_add_environment_appends_to_an_existing_dataset_and_nothing_else(
    dataset: Path,
) -> None:
    before = json.loads((dataset / "manifest.json").read_text())
    add_environment(dataset, "attic", sensor=SensorConfig(fov_deg=(110.0, 75.0)))
    add_environment(dataset, "attic", sensor=SensorConfig())  # already there: no change
    after = json.loads((dataset / "manifest.json").read_text())
    assert after.pop("environments") == [*before.pop("environments"), "attic"]
    assert after == before  # the sensor of an existing dataset is its own


def test_add_environment_starts_an_empty_dataset(tmp_path: Path) -> None:
    sensor = SensorConfig(fov_deg=(110.0, 75.0))
    add_environment(tmp_path / "new", "attic", sensor=sensor)
    m = Manifest.read(tmp_path / "new")
    assert (m.environments, m.sensor, m.acquisitions, m.simulated) == (
        (*ENVIRONMENTS, "attic"),
        sensor,
        (),
        False,
    )
    assert validate_dataset(tmp_path / "new").problems == []


def test_add_environment_refuses_bad_names_and_folders_that_are_not_datasets(
    tmp_path: Path,
) -> None:
    with pytest.raises(DatasetMismatchError, match="must start with a lowercase letter"):
        add_environment(tmp_path, "Attic", sensor=SensorConfig())
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match=r"is not empty and has no manifest\.json"):
        add_environment(tmp_path, "attic", sensor=SensorConfig())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
