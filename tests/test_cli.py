"""The command line: exact output for small cases, exit codes, help and docs coverage."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from tests.factories import write_dataset
from thermal_odometry_cli import __version__
from thermal_odometry_cli.cli import cli

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def runner(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> CliRunner:
    """A runner in a directory holding ./data (lab-01: 40, garden-01: 60, garden-02: 50)."""
    monkeypatch.chdir(tmp_path)
    write_dataset(Path("data"), {"lab": [40], "garden": [60, 50]})
    return CliRunner()


def test_info_prints_a_table_1_like_summary(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["info"])
    assert result.exit_code == 0, result.output
    assert result.output == (
        "data: recorded data\n"
        "MLX90640 on GY-MCU90640, 55x35 deg lens, 16 Hz refresh, 8 fps, chess readout\n"
        "\n"
        "environment  acquisitions  frames  minutes  speeds deg/s  drops\n"
        "laboratory              1      40      0.1    20..40 (2)      0\n"
        "garden                  2     110      0.2    20..60 (3)      0\n"
        "-----------  ------------  ------  -------  ------------  -----\n"
        "total                   3     150      0.3    20..60 (3)      0\n"
    )


def test_info_json_is_one_object(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["info", "--json"])
    data = json.loads(result.output)
    assert (data["acquisitions"], data["frames"], data["drops"]) == (3, 150, 0)
    assert [(e["environment"], e["frames"], e["speeds_dps"]) for e in data["environments"]] == [
        ("lab", 40, [20.0, 40.0]),
        ("garden", 110, [20.0, 40.0, 60.0]),
    ]


def test_validate_a_clean_dataset(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["validate"])
    assert (result.exit_code, result.output) == (
        0,
        "ok: data is valid (3 acquisitions, 150 frames)\n",
    )


def test_validate_lists_each_problem_and_exits_1(runner: CliRunner) -> None:
    Path("data/acquisitions/lab-01/shard-0000.parquet").unlink()
    Path("data/acquisitions/garden-01/stray.txt").write_text("x")
    result = runner.invoke(cli, ["validate"])
    assert result.exit_code == 1
    assert result.stdout == (
        "error   acquisitions/lab-01/shard-0000.parquet: listed in the manifest but missing "
        "[missing-shard]\n"
        "warning acquisitions/garden-01/stray.txt: file not listed in the manifest "
        "[unlisted-file]\n"
    )
    assert (
        result.stderr == "invalid: 1 error(s), 1 warning(s) in data (3 acquisitions, 150 frames)\n"
    )


def test_validate_strict_fails_on_warnings(runner: CliRunner) -> None:
    Path("data/acquisitions/garden-01/stray.txt").write_text("x")
    assert runner.invoke(cli, ["validate"]).exit_code == 0
    result = runner.invoke(cli, ["validate", "--strict", "--json"])
    assert result.exit_code == 1
    report = json.loads(result.stdout)
    assert (report["ok"], report["errors"], report["warnings"]) == (False, 0, 1)
    assert report["problems"][0]["code"] == "unlisted-file"


def test_repair_nothing_to_do(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["repair"])
    assert (result.exit_code, result.output) == (
        0,
        "nothing to repair in data (3 acquisitions, 150 frames)\n",
    )


def test_repair_exits_3_and_says_how_many_frames_were_lost(runner: CliRunner) -> None:
    Path("data/acquisitions/lab-01/shard-0000.parquet").unlink()
    result = runner.invoke(cli, ["repair"])
    assert result.exit_code == 3
    assert result.output == (
        "acquisitions/lab-01/shard-0000.parquet is missing: 40 frames lost\n"
        "removed lab-01 from the manifest: it holds no frames\n"
        "removed empty acquisitions/lab-01\n"
        "repaired data (2 acquisitions, 110 frames): 40 frame(s) lost\n"
    )
    assert runner.invoke(cli, ["validate"]).exit_code == 0


def test_repair_exits_0_when_it_fixed_without_loss(runner: CliRunner) -> None:
    Path("data/manifest.json").unlink()
    result = runner.invoke(cli, ["repair", "--quiet"])
    assert (result.exit_code, result.output) == (
        0,
        "repaired data (3 acquisitions, 150 frames): nothing lost\n",
    )


def test_repair_exits_1_when_it_cannot(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["repair", "--data", "nowhere"])
    assert (result.exit_code, result.output) == (
        1,
        "Error: cannot repair nowhere: no such directory\n",
    )


def test_user_errors_are_one_line_without_traceback(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["info", "--data", "nowhere"])
    assert result.exit_code == 1
    assert result.output == (
        "Error: no dataset at nowhere: the directory does not exist (pass --data DIR, "
        "or create one with `todo simulate` or `todo record`)\n"
    )
    assert "Traceback" not in result.output


def test_bad_flags_exit_2(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["info", "--bogus"])
    assert result.exit_code == 2
    assert "No such option '--bogus'" in result.output


def test_version() -> None:
    result = CliRunner().invoke(cli, ["--version"])
    assert result.output == f"todo, version {__version__}\n"


def all_commands(
    group: click.Group = cli, prefix: str = "todo"
) -> Iterator[tuple[str, click.Command]]:
    for name, cmd in sorted(group.commands.items()):
        yield f"{prefix} {name}", cmd
        if isinstance(cmd, click.Group):
            yield from all_commands(cmd, f"{prefix} {name}")


@pytest.mark.parametrize(("name", "cmd"), list(all_commands()))
def test_every_command_has_help_an_example_and_a_docs_section(
    name: str, cmd: click.Command
) -> None:
    assert cmd.help and len(cmd.help) > 40, f"{name} has no real help text"
    assert "Example" in cmd.help and name in cmd.help, f"{name}'s help shows no example"
    docs = (REPO / "docs/cli.md").read_text()
    assert re.search(rf"^## `{re.escape(name)}`", docs, re.M), f"docs/cli.md has no '## `{name}`'"


def test_help_does_not_import_heavy_libraries() -> None:
    code = (
        "import sys\n"
        "from thermal_odometry_cli.cli import cli\n"
        "try:\n"
        "    cli(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = [m for m in ('torch', 'pandas', 'matplotlib', 'pyarrow') if m in sys.modules]\n"
        "print(heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_python_m_runs_the_cli() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "thermal_odometry_cli", "--version"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout == f"todo, version {__version__}\n"
