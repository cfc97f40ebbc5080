"""``todo info``, ``todo validate``, ``todo repair``: look at, check and fix a dataset."""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from thermal_odometry_cli.cli.common import (
    data_option,
    data_or_log_option,
    echo_json,
    is_quiet,
    json_option,
    quiet_option,
)


@click.command()
@data_option
@json_option
def info(data: Path, as_json: bool) -> None:
    """Summarise a dataset per environment, like the paper's Table 1.

    For each environment: acquisitions, frames, minutes of frames, the
    constant speeds covered (deg/s, with how many), and dropped frames. All
    numbers are computed from the frames on disk.

    \b
    Examples:
      todo info
      todo info --data ./paper-sim --json
    """
    from thermal_odometry_cli.dataset.info import format_table, summarize

    summary = summarize(data)
    if as_json:
        echo_json(summary.to_dict())
    else:
        click.echo(format_table(summary))


@click.command()
@data_or_log_option
@json_option
@click.option(
    "--strict", is_flag=True, help="Treat warnings (leftover files, frame drops) as errors."
)
@quiet_option
@click.pass_context
def validate(ctx: click.Context, data: Path, as_json: bool, strict: bool, quiet: bool) -> None:
    """Check a dataset: exit 0 when clean, 1 when anything is wrong.

    Checks the manifest (strict JSON: no NaN or infinity), every shard
    (present, sha256, readable, schema, frame counts), frame indices and
    timestamps (order, frame rate, drops), pixels (range -40..300 degC, more
    than 1% of an acquisition's pixels stuck on those rails, dead frames), the
    sensor temperature (-40..85 degC), labels (NaN, speed range, segments that
    disagree on speed), acquisition ids and environments, and that the folds
    name only acquisitions that exist. Each problem is listed with where it
    is. A folder that is not a dataset is an error (exit 1). A --data that is a
    `.parquet` file is checked as a capture (`todo rig capture --out`) or a
    live log (`todo live --log`).

    \b
    Examples:
      todo validate
      todo validate --data ./data --strict
      todo validate --json | jq .problems
    """
    from thermal_odometry_cli.dataset.capture import capture_path
    from thermal_odometry_cli.dataset.validate import validate_dataset

    if capture_path(data) is not None:
        ctx.exit(_validate_capture(data, as_json))
    report = validate_dataset(data, show_progress=not is_quiet(ctx, quiet))
    ok = report.ok(strict)
    if as_json:
        echo_json(report.to_dict(strict))
    else:
        for p in report.problems:
            click.echo(str(p))
        e, w = len(report.errors), len(report.warnings)
        what = f"{report.acquisitions} acquisitions, {report.frames} frames"
        if ok and not report.problems:
            click.echo(f"ok: {data} is valid ({what})")
        elif ok:
            click.echo(f"ok: {data} is valid ({what}), with {w} warning(s)")
        else:
            click.echo(f"invalid: {e} error(s), {w} warning(s) in {data} ({what})", err=True)
    ctx.exit(0 if ok else 1)


@click.command()
@data_or_log_option
@json_option
@quiet_option
@click.pass_context
def repair(ctx: click.Context, data: Path, as_json: bool, quiet: bool) -> None:
    """Finish a dataset left by a crash: keep every verified frame, rebuild the manifest.

    Partial files are trimmed back to the last complete, verified durable unit;
    parts are compacted into shards; the manifest is rebuilt from the shards
    (each carries its acquisition's header). Folds that name an acquisition it
    drops are removed: run `todo split` again. Like `mcap recover`, the exit
    status says what happened: 0 nothing lost, 3 frames were lost (it says how
    many), 1 it cannot repair (a folder that is not a dataset included; repair
    then creates nothing there). A --data that is a `.parquet` file (or its
    `.parquet.partial` spool) is a capture or a live log: its complete parts are
    joined into the file.

    \b
    Examples:
      todo repair
      todo repair --data ./data && todo validate --data ./data
    """
    from thermal_odometry_cli.dataset.capture import capture_path
    from thermal_odometry_cli.dataset.repair import repair_dataset

    if capture_path(data) is not None:
        ctx.exit(_repair_capture(ctx, data, as_json, quiet))
    report = repair_dataset(data)
    if as_json:
        echo_json(
            {
                "data": str(data),
                "lost_frames": report.lost_frames,
                "lost_files_of_unknown_size": report.lost_unknown,
                "acquisitions": report.acquisitions,
                "frames": report.frames,
                "has_manifest": report.has_manifest,
                "actions": report.actions,
            }
        )
    else:
        if not is_quiet(ctx, quiet):
            for line in report.actions:
                click.echo(line)
        what = f"{report.acquisitions} acquisitions, {report.frames} frames"
        lost = "nothing lost"
        if report.lost_anything:
            lost = f"{report.lost_frames} frame(s) lost"
            if report.lost_unknown:
                lost += f", and {report.lost_unknown} unreadable file(s) of unknown size"
        if not report.has_manifest:
            click.echo(
                f"cleaned up {data}: {lost}, and there is no dataset in it yet; "
                f"run `todo record --data {shlex.quote(str(data))}` or "
                f"`todo simulate --data {shlex.quote(str(data))}`"
            )
        elif report.lost_anything or report.actions:
            click.echo(f"repaired {data} ({what}): {lost}")
        else:
            click.echo(f"nothing to repair in {data} ({what})")
    ctx.exit(report.exit_code)


def _validate_capture(path: Path, as_json: bool) -> int:
    """``todo validate --data FILE.parquet``: a capture or a live log; its exit status."""
    from thermal_odometry_cli.dataset.capture import capture_path, check_capture, spool_dir

    out = capture_path(path)
    assert out is not None
    problems = check_capture(out)
    if not out.exists() and spool_dir(out).is_dir():
        problems = [
            f"{out} was interrupted: its frames are in {spool_dir(out)}; run "
            f"`todo repair --data {shlex.quote(str(out))}` to finish it"
        ]
    if as_json:
        echo_json({"data": str(out), "valid": not problems, "problems": problems})
    elif problems:
        for p in problems:
            click.echo(p)
        click.echo(f"invalid: {len(problems)} error(s) in {out}", err=True)
    else:
        click.echo(f"ok: {out} is valid")
    return 0 if not problems else 1


def _repair_capture(ctx: click.Context, path: Path, as_json: bool, quiet: bool) -> int:
    """``todo repair --data FILE.parquet``: finish an interrupted capture or live log."""
    from thermal_odometry_cli.dataset.capture import repair_capture

    r = repair_capture(path)
    code = 3 if r.lost_frames else 0
    if as_json:
        echo_json(
            {
                "data": str(r.path),
                "frames": r.frames,
                "lost_frames": r.lost_frames,
                "actions": list(r.actions),
            }
        )
        return code
    if not is_quiet(ctx, quiet):
        for line in r.actions:
            click.echo(line)
    lost = f"{r.lost_frames} frame(s) lost" if r.lost_frames else "nothing lost"
    verb = "repaired" if r.actions else "nothing to repair in"
    click.echo(f"{verb} {r.path} ({r.frames} frames): {lost}")
    return code
