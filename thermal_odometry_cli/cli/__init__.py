"""The ``todo`` command line: a thin click layer over the library.

Heavy libraries (torch, pandas, pyarrow, matplotlib) are imported inside the
commands that need them, so ``todo --help`` answers at once.
"""

from __future__ import annotations

import click

from thermal_odometry_cli import __version__
from thermal_odometry_cli.cli.common import TodoGroup, configure_logging
from thermal_odometry_cli.cli.dataset import info, repair, validate
from thermal_odometry_cli.cli.learn import baseline, demo, evaluate, split, sweep, train
from thermal_odometry_cli.cli.live import export, live
from thermal_odometry_cli.cli.release import release
from thermal_odometry_cli.cli.rig import record, rig
from thermal_odometry_cli.cli.simulate import simulate, view


@click.group(cls=TodoGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "-V", "--version", prog_name="todo")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or informational messages.")
@click.option("-v", "--verbose", count=True, help="More log messages (-vv for debug).")
@click.pass_context
def cli(ctx: click.Context, quiet: bool, verbose: int) -> None:
    """todo: rotational odometry from a 24x32 thermal camera on a servo.

    Record (or simulate) a labelled dataset of MLX90640 frames while a servo
    sweeps the camera through known speeds, check it, train the paper's CNN on
    it, and release it.

    \b
    Start here:
      todo demo                        simulate, train and evaluate, in minutes
      todo simulate --preset tiny      a small dataset from the simulated rig
      todo info --data ./data          what a dataset holds (like Table 1)
      todo validate --data ./data      check it; exit 1 lists each problem
      todo repair --data ./data        finish a dataset left by a crash
      todo view garden-01              look at an acquisition (GIF or PNG)

    Every command has --help with examples. Docs: docs/cli.md.
    """
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet
    configure_logging(quiet, verbose)


cli.add_command(info)
cli.add_command(validate)
cli.add_command(repair)
cli.add_command(simulate)
cli.add_command(view)
cli.add_command(rig)
cli.add_command(record)
cli.add_command(split)
cli.add_command(train)
cli.add_command(evaluate)
cli.add_command(baseline)
cli.add_command(demo)
cli.add_command(sweep)
cli.add_command(live)
cli.add_command(export)
cli.add_command(release)


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="todo")
