"""``todo simulate`` and ``todo view``: make a dataset with the simulated rig, and look at it."""

from __future__ import annotations

import time
from pathlib import Path

import click

from thermal_odometry_cli.cli.common import data_option, is_quiet, lens_option, quiet_option

PRESET_NAMES = ("paper", "demo", "tiny")


@click.command()
@click.option(
    "--preset",
    type=click.Choice(PRESET_NAMES),
    default="demo",
    show_default=True,
    help="paper: the paper's Table 1 (51,561 frames); demo: for `todo demo`; tiny: for tests.",
)
@click.option(
    "--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Fixes everything."
)
@data_option
@click.option(
    "--speeds",
    default="20:200:20",
    show_default=True,
    help="Speed schedule: START:STOP:STEP or a list (deg/s).",
)
@lens_option
@click.option(
    "--noise-scale",
    type=click.FloatRange(min=0),
    default=1.0,
    show_default=True,
    help="Multiply the datasheet's temporal noise (0: noise off).",
)
@quiet_option
@click.pass_context
def simulate(
    ctx: click.Context,
    preset: str,
    seed: int,
    data: Path,
    speeds: str,
    lens: str,
    noise_scale: float,
    quiet: bool,
) -> None:
    """Generate a whole dataset from the simulated rig.

    The simulated rig is a physical model: thermal worlds of the four
    environments, an MLX90640 (footprint, chess readout, motion blur,
    datasheet noise, Ta drift) behind the GY-MCU90640's byte format, and a
    servo following the sweep plan at 50 Hz. Same seed, same bytes.

    Simulated data is not a measurement of a real camera: the manifest says
    `simulated: true` and records every parameter.

    \b
    Examples:
      todo simulate --preset tiny --data ./tiny
      todo simulate --preset paper --seed 1 --data ./paper-sim
    """
    from thermal_odometry_cli.rig.sweep import parse_speeds
    from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset
    from thermal_odometry_cli.sim.sensor import SensorParams

    config = SimulateConfig(
        data=data,
        preset=preset,
        seed=seed,
        speeds_dps=parse_speeds(speeds),
        sensor=SensorParams(lens=lens, noise_scale=noise_scale),
    )
    t = time.perf_counter()
    manifest = simulate_dataset(config, show_progress=not is_quiet(ctx, quiet))
    dt = time.perf_counter() - t
    minutes = manifest.total_frames / manifest.sensor.fps / 60
    click.echo(
        f"simulated {len(manifest.acquisitions)} acquisitions, {manifest.total_frames} frames "
        f"({minutes:.1f} min at {manifest.sensor.fps:g} fps) into {data} in {dt:.1f} s "
        f"(preset {preset}, seed {seed})"
    )
    if not is_quiet(ctx, quiet):
        click.echo(f"next: todo info --data {data}")


@click.command()
@click.argument("acquisition")
@data_option
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="A .gif (animated) or .png (mosaic). Default: ACQUISITION.gif.",
)
@click.option(
    "--start", type=click.IntRange(min=0), default=0, show_default=True, help="First frame (row)."
)
@click.option(
    "--frames", type=click.IntRange(min=1), default=160, show_default=True, help="How many frames."
)
def view(acquisition: str, data: Path, out: Path | None, start: int, frames: int) -> None:
    """Look at an acquisition: an animated GIF or a PNG mosaic with a degC scale.

    Every frame is labelled with its speed and whether it is in a
    constant-speed segment.

    \b
    Examples:
      todo view garden-01
      todo view garden-01 --out garden.png --start 400 --frames 96
    """
    from thermal_odometry_cli.viz import view_acquisition

    out = out or Path(f"{acquisition}.gif")
    r = view_acquisition(data, acquisition, out, start=start, frames=frames)
    click.echo(
        f"wrote {r.out}: {r.frames} frames ({r.first_index}..{r.last_index}), "
        f"colour scale {r.vmin_c:.1f}..{r.vmax_c:.1f} degC"
    )
