"""`todo release` under interruption and damage: no half-written release under its final
name, a damaged archive reported as a problem, defaults said out loud, usage errors exit 2."""

from __future__ import annotations

import gzip
import json
import logging
import os
import re
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from tests.factories import write_dataset
from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.release.build import build_release
from thermal_odometry_cli.release.config import ReleaseConfig, ReleaseError, write_template
from thermal_odometry_cli.release.verify import verify_release

NAME = "thermal-odometry-1.0.0"
BUILD = ["release", "--data", "data", "--out", "rdist", "--version", "1.0.0"]


@pytest.fixture
def runner(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> CliRunner:
    """A runner in a directory holding ./data and the untouched release.toml template."""
    monkeypatch.chdir(tmp_path)
    write_dataset(Path("data"), {"lab": [40], "garden": [60, 50]})
    write_template(Path("release.toml"))
    return CliRunner()


def _interrupt_halfway_through_the_gzip_stream(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C while the archive is being compressed: half of it is on disk."""
    real_write = gzip.GzipFile.write

    def write_half_then_interrupt(self: gzip.GzipFile, data: Any) -> int:
        real_write(self, bytes(data)[: len(data) // 2])
        raise KeyboardInterrupt

    monkeypatch.setattr(gzip.GzipFile, "write", write_half_then_interrupt)


# --- an interrupted build ----------------------------------------------------


def test_ctrl_c_while_the_archive_is_written_leaves_no_final_name_and_the_command_runs_again(
    runner: CliRunner,
) -> None:
    with pytest.MonkeyPatch.context() as mp:
        _interrupt_halfway_through_the_gzip_stream(mp)
        result = runner.invoke(cli, BUILD)
    assert (result.exit_code, result.stderr) == (130, "Interrupted.\n")
    assert os.listdir("rdist") == []  # no final name, and no temporary either

    result = runner.invoke(cli, BUILD)
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith(f"built rdist/{NAME}\n")
    assert sorted(os.listdir("rdist")) == [NAME, f"{NAME}.tar.gz", f"{NAME}.tar.gz.sha256"]
    assert verify_release(Path(f"rdist/{NAME}.tar.gz")).ok


def test_an_interruption_between_the_moves_into_place_takes_back_what_was_moved(
    dataset: Path, tmp_path: Path
) -> None:
    config, out = write_template(tmp_path / "release.toml"), tmp_path / "out"
    real_replace, moved = os.replace, list[Path]()

    def replace_once_then_interrupt(src: Any, dst: Any) -> None:
        if moved:
            raise KeyboardInterrupt
        real_replace(src, dst)
        moved.append(Path(dst))

    with pytest.MonkeyPatch.context() as mp, pytest.raises(KeyboardInterrupt):
        mp.setattr(os, "replace", replace_once_then_interrupt)
        build_release(dataset, "1.0.0", config, out)
    assert moved == [out / NAME]  # the directory was in place when Ctrl-C came
    assert os.listdir(out) == []
    assert verify_release(build_release(dataset, "1.0.0", config, out).archive).ok


def test_leftovers_of_a_killed_build_are_removed_by_the_next_build_and_named(
    dataset: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    config, out = write_template(tmp_path / "release.toml"), tmp_path / "out"
    (out / f".{NAME}.building" / "data").mkdir(parents=True)
    (out / f".{NAME}.building" / "data" / "manifest.json").write_text("{")
    (out / f".{NAME}.tar.gz.building").write_bytes(b"\x1f\x8b\x08\x00half an archive")
    with caplog.at_level(logging.WARNING, logger="thermal_odometry_cli"):
        result = build_release(dataset, "1.0.0", config, out)
    assert sorted(os.listdir(out)) == [NAME, f"{NAME}.tar.gz", f"{NAME}.tar.gz.sha256"]
    assert verify_release(result.archive).ok
    assert [r.getMessage() for r in caplog.records] == [
        f"removed {out}/.{NAME}.building, left by a `todo release` that did not finish",
        f"removed {out}/.{NAME}.tar.gz.building, left by a `todo release` that did not finish",
    ]


def test_a_release_left_incomplete_by_an_older_todo_says_what_to_remove(
    dataset: Path, tmp_path: Path
) -> None:
    # what the reviewer found after Ctrl-C with the old build: the directory, a truncated
    # archive, no .sha256
    config, out = write_template(tmp_path / "release.toml"), tmp_path / "out"
    (out / NAME).mkdir(parents=True)
    (out / f"{NAME}.tar.gz").write_bytes(b"\x1f\x8b\x08\x00truncated")
    with pytest.raises(ReleaseError) as e:
        build_release(dataset, "1.0.0", config, out)
    assert str(e.value) == (
        f"{out}/{NAME} exists already, not overwriting: releases are immutable; the release "
        f"is incomplete (no {NAME}.tar.gz.sha256): if its build was interrupted, remove "
        f"{out}/{NAME} and {out}/{NAME}.tar.gz and build it again"
    )


def test_a_second_build_into_the_same_folder_is_refused_while_the_first_runs(
    dataset: Path, tmp_path: Path
) -> None:
    fcntl = pytest.importorskip("fcntl")  # POSIX: the folder's lock
    config, out = write_template(tmp_path / "release.toml"), tmp_path / "out"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running build holds it
        with pytest.raises(
            ReleaseError, match=f"^another `todo release` is writing to {out}; wait for it"
        ):
            build_release(dataset, "1.0.0", config, out)
    finally:
        os.close(fd)
    assert os.listdir(out) == []
    assert verify_release(build_release(dataset, "1.0.0", config, out).archive).ok


# --- a damaged archive -------------------------------------------------------


def _damage(good: bytes, how: str) -> bytes:
    mid = len(good) // 2
    return {
        "cut after 1000 bytes": good[:1000],
        "cut in half": good[:mid],
        "gzip trailer cut off": good[:-4],  # tarfile alone never reads that far
        "one byte flipped": good[:mid] + bytes([good[mid] ^ 0xFF]) + good[mid + 1 :],
        "not gzip at all": b"<html>404 Not Found</html>\n",
        "empty": b"",
    }[how]


@pytest.fixture
def good_archive(runner: CliRunner) -> Path:
    assert runner.invoke(cli, BUILD).exit_code == 0
    return Path(f"rdist/{NAME}.tar.gz")


@pytest.mark.parametrize(
    "how",
    [
        "cut after 1000 bytes",
        "cut in half",
        "gzip trailer cut off",
        "one byte flipped",
        "not gzip at all",
        "empty",
    ],
)
def test_a_damaged_archive_is_one_problem_saying_to_fetch_it_again(
    good_archive: Path, how: str
) -> None:
    bad = Path("bad.tar.gz")
    bad.write_bytes(_damage(good_archive.read_bytes(), how))
    report = verify_release(bad)
    assert not report.ok and report.files == 0
    [problem] = report.problems
    assert re.fullmatch(
        r"bad\.tar\.gz is a truncated or damaged \.tar\.gz \(.+\); download or build it again",
        problem,
    ), problem


def test_verify_of_a_truncated_download_says_so_in_text_and_json(
    runner: CliRunner, good_archive: Path
) -> None:
    Path("trunc.tar.gz").write_bytes(good_archive.read_bytes()[:1000])
    problem = (
        "trunc.tar.gz is a truncated or damaged .tar.gz (Compressed file ended before the "
        "end-of-stream marker was reached); download or build it again"
    )
    result = runner.invoke(cli, ["release", "verify", "trunc.tar.gz"])
    assert (result.exit_code, result.stdout, result.stderr) == (
        1,
        f"problem {problem}\n",
        "invalid: 1 problem(s) in trunc.tar.gz\n",
    )
    result = runner.invoke(cli, ["release", "verify", "trunc.tar.gz", "--json"])
    assert result.exit_code == 1
    assert json.loads(result.stdout) == {
        "path": "trunc.tar.gz",
        "ok": False,
        "files": 0,
        "problems": [problem],
    }


# --- defaults nobody chose ---------------------------------------------------

VERSION_WARNING = (
    'warning: release.toml: version is not set, so the release uses the default version = "0.1.0"'
    '; write version = "X.Y.Z" or give --version X.Y.Z'
)
LICENSE_WARNING = (
    "warning: release.toml: license is not set, so the release uses the default license = "
    '"CC-BY-4.0"; write license = "..." with the SPDX identifier of the licence you choose '
    '(license = "CC-BY-4.0" keeps this one)'
)


def test_an_empty_release_toml_warns_that_version_and_licence_are_the_defaults(
    runner: CliRunner,
) -> None:
    Path("release.toml").write_text("")
    result = runner.invoke(cli, ["release"])
    assert result.exit_code == 0, result.output
    assert result.stderr.splitlines()[:3] == [
        VERSION_WARNING,
        LICENSE_WARNING,
        'warning: release.toml: authors is not answered; write authors = ["Family, Given"], one '
        "entry per person or organisation; until then CITATION.cff and croissant.json name the "
        'author "Unknown"',
    ]
    assert result.stdout.startswith("built dist/thermal-odometry-0.1.0\n")
    # --version chooses the version: only the licence is left to the default
    result = runner.invoke(cli, ["release", "--version", "1.0.0", "--json"])
    assert result.exit_code == 0, result.output
    warnings = json.loads(result.stdout)["warnings"]
    assert [w for w in warnings if "is not set" in w] == [LICENSE_WARNING.removeprefix("warning: ")]


@pytest.mark.parametrize(
    ("toml", "version_given", "defaulted"),
    [
        ("", False, ["version", "license"]),
        ("", True, ["license"]),
        ('version = "0.1.0"\n', False, ["license"]),  # the default's value, but chosen
        ('license = "CC-BY-4.0"\n', False, ["version"]),
        ('version = "2.0.0"\nlicense = "CC0-1.0"\n', False, []),
    ],
)
def test_a_version_or_licence_is_defaulted_only_when_nothing_chose_it(
    tmp_path: Path, toml: str, version_given: bool, defaulted: list[str]
) -> None:
    path = tmp_path / "release.toml"
    path.write_text(toml)
    cfg = ReleaseConfig.read(path)
    assert cfg.defaulted(version_given=version_given) == defaulted
    assert [w.split()[1] for w in cfg.default_warnings(path, version_given=version_given)] == (
        defaulted
    )


def test_the_template_chooses_both_so_it_gives_no_default_warning(tmp_path: Path) -> None:
    path = write_template(tmp_path / "release.toml")
    assert ReleaseConfig.read(path).default_warnings(path) == []


def test_given_is_not_a_key_a_file_can_set(tmp_path: Path) -> None:
    path = tmp_path / "release.toml"
    path.write_text('given = ["version", "license"]\n')
    cfg = ReleaseConfig.read(path)
    assert cfg.defaulted() == ["version", "license"]
    assert cfg.warnings(path)[-1].startswith(f"{path}: unknown field 'given' is ignored; ")


# --- usage errors exit 2 -----------------------------------------------------


@pytest.mark.parametrize("version", ["1.0", "v1.0.0", "1.0.0-rc1", "", "١.٠.٠"])
def test_a_version_flag_that_is_not_x_y_z_is_a_usage_error(runner: CliRunner, version: str) -> None:
    Path("release.toml").unlink()  # the flag is checked first, before the config is read
    result = runner.invoke(cli, ["release", "--version", version])
    assert (result.exit_code, result.stdout, result.stderr) == (
        2,
        "",
        f"Error: --version must be X.Y.Z (e.g. 1.0.0), got {version!r}\n",
    )
    assert not Path("dist").exists()


def test_a_bad_version_in_release_toml_names_the_file_and_exits_1(runner: CliRunner) -> None:
    Path("release.toml").write_text('version = "1.0"\n')
    result = runner.invoke(cli, ["release"])
    assert (result.exit_code, result.stderr) == (
        1,
        "Error: release.toml: version must be X.Y.Z (e.g. 1.0.0), got '1.0'; correct it or "
        "give --version X.Y.Z\n",
    )


def test_verify_of_a_path_that_is_not_there_is_a_usage_error(runner: CliRunner) -> None:
    result = runner.invoke(cli, ["release", "verify", "dist/thermal-odometry-9.9.9.tar.gz"])
    assert (result.exit_code, result.stderr) == (
        2,
        "Error: no release at dist/thermal-odometry-9.9.9.tar.gz: give a NAME-X.Y.Z.tar.gz "
        "archive or a NAME-X.Y.Z directory (`todo release` builds both in dist/)\n",
    )
