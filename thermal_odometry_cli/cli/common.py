"""What every command shares: the error-translation point, options, output helpers.

Only modules under ``cli/`` import click. Library errors
(:class:`~thermal_odometry_cli.errors.ThermalOdometryError`) become a one-line
``Error: ...`` with exit status 1; so do the operating system's refusals
(``OSError``: a read-only folder, permission denied, a missing folder, a full
disk), which name the file and what to do. Bad flag combinations raise
``click.UsageError`` (exit 2); Ctrl-C exits 130; anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from thermal_odometry_cli.errors import ThermalOdometryError, UsageError

F = TypeVar("F", bound=Callable[..., Any])

EXIT_INTERRUPTED = 130


class TodoGroup(click.Group):
    """A click group that translates library errors for all commands below it."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except UsageError as e:  # a value the user gave: exit 2, like click's own
            raise click.UsageError(str(e)) from e
        except ThermalOdometryError as e:
            raise click.ClickException(str(e)) from e
        except OSError as e:
            if e.errno == errno.EPIPE:  # stdout closed by `| head`: click's own handling
                raise
            logging.getLogger("thermal_odometry_cli").debug("OSError", exc_info=True)
            raise click.ClickException(describe_os_error(e)) from e
        except KeyboardInterrupt:
            hint = _INTERRUPT_HINTS.get(ctx.invoked_subcommand or "")
            click.echo(f"Interrupted; {hint}." if hint else "Interrupted.", err=True)
            sys.exit(EXIT_INTERRUPTED)


# what Ctrl-C leaves behind, and how to go on, for the commands that keep work
_INTERRUPT_HINTS = {
    "train": "each run keeps its last finished epoch: the same command with --resume continues",
    "sweep": "finished runs are kept and the interrupted one resumes: run the same command again",
    "record": "the frames recorded are kept and the acquisition validates: the same command "
    "with --resume continues it",
    "demo": "run it again to go on (the dataset is reused, and the training resumes)",
}


_OS_HINTS = {
    errno.EROFS: "it is on a read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENOENT: "no such file or folder",
    errno.ENOTDIR: "a part of the path is not a folder",
    errno.EISDIR: "it is a folder, not a file",
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
}


def describe_os_error(e: OSError) -> str:
    """One line for an ``OSError``: the file, what went wrong, what to do.

    Example: ``OSError(errno.EROFS, "Read-only file system", "data/x")`` reads
    "cannot write data/x: it is on a read-only file system; write somewhere
    else (the command's --data, --runs, --out, --plots or --config) or make it
    writable".
    """
    what = _OS_HINTS.get(e.errno or 0, e.strerror or str(e))
    name = e.filename if e.filename is not None else None
    if e.errno in (errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOSPC, errno.EDQUOT):
        full = e.errno in (errno.ENOSPC, errno.EDQUOT)
        fix = (
            "free some space or write elsewhere"
            if full
            else "write somewhere else (the command's --data, --runs, --out, --plots or --config) "
            "or make it writable"
        )
        verb = "write" if full or e.errno == errno.EROFS else "use"
        return f"cannot {verb} {name}: {what}; {fix}" if name else f"{what}; {fix}"
    if e.errno in (errno.ENOENT, errno.ENOTDIR):
        return f"{name}: {what}; check the path (or create the folder first)"
    return f"{name}: {what}" if name else what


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


def data_or_log_option(f: F) -> F:
    """``--data DIR|FILE.parquet``: a dataset, or a capture or live log file."""
    return click.option(
        "--data",
        "data",
        type=click.Path(path_type=Path),
        default=Path("data"),
        show_default=True,
        help="Dataset directory, or a capture or live log (FILE.parquet, or its "
        "FILE.parquet.partial spool).",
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


def _finite(obj: Any) -> Any:
    """``obj`` with every NaN and infinity as None: JSON has neither."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def echo_json(obj: Any) -> None:
    """Print ``obj`` as one strict JSON document on stdout (NaN and infinity as null)."""
    click.echo(json.dumps(_finite(obj), indent=2, sort_keys=False, allow_nan=False))


def lens_option(f: F) -> F:
    """``--lens BAB|BAA``: the MLX90640's lens (55 x 35 or 110 x 75 deg)."""
    return click.option(
        "--lens",
        type=click.Choice(["BAB", "BAA"]),
        default="BAB",
        show_default=True,
        help="BAB: 55 x 35 deg; BAA: 110 x 75 deg.",
    )(f)


class FiniteFloat(click.FloatRange):
    """A float option that refuses ``inf`` and ``nan``, which ``click.FloatRange`` accepts.

    Takes ``click.FloatRange``'s bounds. ``--noise-scale inf`` is then a usage
    error (exit 2) naming the option, not a dataset of infinities.
    """

    name = "float"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        import math

        number = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return super().convert(number, param, ctx)


class FrameCount(click.types.IntParamType):
    """A number of frames (a whole number, ``minimum`` or more, at most ``maximum``),
    with errors in frames.

    ``click.IntRange`` says "'abc' is not a valid integer range"; this says
    "'abc' is not a whole number of frames". Subclasses word the bounds their own
    way (:meth:`too_few`, :meth:`too_many`).
    """

    name = "frames"

    def __init__(self, minimum: int = 1, maximum: int | None = None) -> None:
        self.minimum = minimum
        self.maximum = maximum

    def too_few(self, n: int) -> str:
        return f"{n} is too few frames (at least {self.minimum})."

    def too_many(self, n: int) -> str:
        return f"{n} is too many frames (at most {self.maximum})."

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> int:
        if isinstance(value, int) and not isinstance(value, bool):
            n = value
        else:
            try:
                n = int(str(value).strip())
            except ValueError:
                self.fail(f"{value!r} is not a whole number of frames.", param, ctx)
        if n < self.minimum:
            self.fail(self.too_few(n), param, ctx)
        if self.maximum is not None and n > self.maximum:
            self.fail(self.too_many(n), param, ctx)
        return n
