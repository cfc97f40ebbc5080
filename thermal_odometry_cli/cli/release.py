"""``todo release``, ``todo release init``, ``todo release verify``: the open dataset."""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from thermal_odometry_cli.cli.common import TodoGroup, data_option, echo_json, is_quiet, json_option

DEFAULT_DATA, DEFAULT_CONFIG = Path("data"), Path("release.toml")

config_option = click.option(
    "--config",
    type=click.Path(dir_okay=False, path_type=Path),
    default=DEFAULT_CONFIG,
    show_default=True,
    help="The curator's answers (`todo release init` writes a template).",
)


@click.group(cls=TodoGroup, invoke_without_command=True)
@click.option("--version", "version", default=None, help="X.Y.Z (default: release.toml's).")
@data_option
@config_option
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("dist"),
    show_default=True,
)
@json_option
@click.pass_context
def release(
    ctx: click.Context, version: str | None, data: Path, config: Path, out: Path, as_json: bool
) -> None:
    """Package the dataset for release: card, datasheet, Croissant, checksums, archive.

    Validates the dataset first (refusing an invalid one), then builds
    OUT/NAME-X.Y.Z/ (the data, a Hugging Face dataset card, a datasheet with
    every fact the data can answer, croissant.json, CITATION.cff, LICENSE,
    SHA256SUMS) and OUT/NAME-X.Y.Z.tar.gz, byte-identical when rebuilt from
    the same inputs (SOURCE_DATE_EPOCH, or the data's last acquisition, fixes
    the time). A version is never overwritten, and an interrupted build
    leaves nothing under the release's names. Each question release.toml
    leaves unanswered, and a version or licence it leaves at the default, is
    a warning on stderr; --json prints what was written as one object.

    \b
    Examples:
      todo release init
      todo release --version 1.0.0
      todo release --json
      todo release verify dist/thermal-odometry-1.0.0.tar.gz
    """
    if ctx.invoked_subcommand is not None:
        return
    from thermal_odometry_cli.release.build import build_release

    result = build_release(data, version, config, out)
    if not is_quiet(ctx):
        for w in result.warnings:
            click.echo(f"warning: {w}", err=True)
    if as_json:
        echo_json(result.to_dict())
        return
    click.echo(f"built {result.directory}")
    click.echo(f"archive {result.archive} sha256 {result.sha256}")
    click.echo(f"next: todo release verify {shlex.quote(str(result.archive))}")


@release.command()
@data_option
@config_option
@json_option
def init(data: Path, config: Path, as_json: bool) -> None:
    """Write a release.toml template: the questions only the curator can answer.

    Title, authors, contact, licence (CC-BY-4.0 by default), description,
    funding, ethics and consent, intended and out-of-scope uses, maintenance:
    each field commented with the question it answers. Refuses to overwrite.

    \b
    Examples:
      todo release init
      todo release init --config my-release.toml
      todo release init --json
    """
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.release.config import ReleaseConfig, write_template

    Manifest.read(data)  # a clear error when there is no dataset to release
    written = write_template(config)
    if as_json:
        unanswered = ReleaseConfig.read(written).unanswered()
        echo_json({"config": str(written), "unanswered": unanswered})
        return
    command = ["todo", "release"]
    if data != DEFAULT_DATA:
        command += ["--data", str(data)]
    if config != DEFAULT_CONFIG:
        command += ["--config", str(config)]
    click.echo(f"wrote {written}: answer its questions, then `{shlex.join(command)}`")


@release.command()
@click.argument("path", type=click.Path(path_type=Path))
@json_option
@click.pass_context
def verify(ctx: click.Context, path: Path, as_json: bool) -> None:
    """Check a release archive or directory: exit 0 only when everything holds.

    Extracts safely (refusing absolute paths, '..', links and devices),
    checks every sha256, checks that the card, the datasheet, croissant.json
    and the manifest agree on files and counts, and validates the data. A
    truncated or damaged archive is reported as a problem (exit 1).

    \b
    Examples:
      todo release verify dist/thermal-odometry-1.0.0.tar.gz
      todo release verify dist/thermal-odometry-1.0.0
      todo release verify dist/thermal-odometry-1.0.0.tar.gz --json
    """
    from thermal_odometry_cli.release.verify import verify_release

    report = verify_release(path)
    if as_json:
        echo_json(report.to_dict())
        ctx.exit(0 if report.ok else 1)
    for p in report.problems:
        click.echo(f"problem {p}")
    if report.ok:
        click.echo(f"ok: {path} verifies ({report.files} files)")
    else:
        click.echo(f"invalid: {len(report.problems)} problem(s) in {path}", err=True)
    ctx.exit(0 if report.ok else 1)
