"""What every command shares: the error-translation point, options, output helpers.

Only modules under ``cli/`` import click. Library errors
(:class:`~thermal_odometry_cli.errors.ThermalOdometryError`) become a one-line
``Error: ...`` with exit status 1; bad flag combinations raise
``click.UsageError`` (exit 2); Ctrl-C exits 130; anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from thermal_odometry_cli.errors import ThermalOdometryError

F = TypeVar("F", bound=Callable[..., Any])

EXIT_INTERRUPTED = 130


class TodoGroup(click.Group):
    """A click group that translates library errors for all commands below it."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except ThermalOdometryError as e:
            raise click.ClickException(str(e)) from e
        except KeyboardInterrupt:
            click.echo("Interrupted.", err=True)
            sys.exit(EXIT_INTERRUPTED)


class _EchoHandler(logging.Handler):
    """Log records to the current stderr (so CliRunner captures them too)."""

    def emit(self, record: logging.LogRecord) -> None:
        click.echo(f"{record.levelname.lower()}: {record.getMessage()}", err=True)


def configure_logging(quiet: bool, verbose: int) -> None:
    """Configure the package's logger; only the CLI does this, never the library."""
    logger = logging.getLogger("thermal_odometry_cli")
    for h in list(logger.handlers):
        if isinstance(h, _EchoHandler):
            logger.removeHandler(h)
    logger.addHandler(_EchoHandler())
    logger.propagate = False
    if quiet:
        logger.setLevel(logging.ERROR)
    else:
        logger.setLevel(
            logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING
        )


def is_quiet(ctx: click.Context, local: bool = False) -> bool:
    """True if ``--quiet`` was given to the command or to ``todo`` itself."""
    obj = ctx.find_root().obj or {}
    return bool(local or obj.get("quiet"))


def data_option(f: F) -> F:
    """``--data DIR``: the dataset directory (default ./data)."""
    return click.option(
        "--data",
        "data",
        type=click.Path(file_okay=False, path_type=Path),
        default=Path("data"),
        show_default=True,
        help="Dataset directory.",
    )(f)


def json_option(f: F) -> F:
    """``--json``: print one JSON object on stdout instead of text."""
    return click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")(
        f
    )


def quiet_option(f: F) -> F:
    """``--quiet``: no progress bars and no informational messages."""
    return click.option(
        "-q", "--quiet", "quiet", is_flag=True, help="No progress bars or informational messages."
    )(f)


def echo_json(obj: Any) -> None:
    """Print ``obj`` as one JSON document on stdout."""
    click.echo(json.dumps(obj, indent=2, sort_keys=False))


def lens_option(f: F) -> F:
    """``--lens BAB|BAA``: the MLX90640's lens (55 x 35 or 110 x 75 deg)."""
    return click.option(
        "--lens",
        type=click.Choice(["BAB", "BAA"]),
        default="BAB",
        show_default=True,
        help="BAB: 55 x 35 deg; BAA: 110 x 75 deg.",
    )(f)
