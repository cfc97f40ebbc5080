"""``todo live`` and ``todo export``: odometry from the camera's stream, models for the edge."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import click

from thermal_odometry_cli.cli.common import (
    FiniteFloat,
    FrameCount,
    data_option,
    echo_json,
    is_quiet,
    json_option,
    lens_option,
    quiet_option,
)
from thermal_odometry_cli.cli.rig import OTHER_ENVIRONMENT, _environment
from thermal_odometry_cli.dataset.schema import ENVIRONMENTS


def _estimator(
    run: Path | None,
    checkpoint: Path | None,
    baseline: bool,
    nf: int,
    lens: str,
    threads: int,
) -> Any:
    """The estimator that the options name (exactly one of them)."""
    from thermal_odometry_cli.dataset.schema import LENSES_DEG
    from thermal_odometry_cli.evaluation.estimators import baseline_estimator, load_estimator
    from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE

    chosen = [o for o in (run, checkpoint) if o is not None] + ([True] if baseline else [])
    if len(chosen) != 1:
        raise click.UsageError("give one of --run, --checkpoint or --baseline")
    import torch

    torch.set_num_threads(threads)
    if baseline:
        return baseline_estimator(nf, LENSES_DEG[lens][0], 8.0)
    path = checkpoint if checkpoint is not None else Path(str(run)) / CHECKPOINT_FILE
    return load_estimator(path, threads=threads)


class _View:
    """The terminal view: one line refreshed in place on a TTY (at most 10 times a
    second), a line a second otherwise; nothing with --json or --quiet."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stdout.isatty()
        self.shown = 0.0
        self.width = shutil.get_terminal_size((100, 20)).columns

    def __call__(self, est: Any) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.shown < (0.1 if self.tty else 1.0):
            return
        self.shown = now
        speed = "   --   " if est.speed_dps is None else f"{est.speed_dps:+7.1f}"
        line = f"frame {est.index:6d}  speed {speed} deg/s  heading {est.heading_deg:+8.1f} deg"
        if est.angle_deg is not None:
            line += f"  servo {est.angle_deg:+8.1f}  error {est.heading_error_deg:+6.1f} deg"
        lat = "--" if est.latency_ms is None else f"{est.latency_ms:.1f}"
        line += f"  {est.fps:4.1f} fps  {est.dropped} dropped  {lat} ms"
        if self.tty:
            click.echo("\r" + line[: self.width - 1].ljust(self.width - 1), nl=False)
        else:
            click.echo(line)

    def close(self) -> None:
        if self.enabled and self.tty and self.shown:
            click.echo()


def _json_line(est: Any) -> None:
    from thermal_odometry_cli.cli.common import _finite

    click.echo(json.dumps(_finite(est.to_dict()), allow_nan=False))


@click.command()
@click.option("--camera", "camera_port", required=True, help="The camera's port.")
@click.option(
    "--run",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    default=None,
    help="A run directory (RUNS/nfN-nrR/fold-K): its model, in torch.",
)
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="A checkpoint, or an ONNX file from `todo export` (run by ONNX Runtime).",
)
@click.option("--baseline", is_flag=True, help="The phase-correlation baseline (raw), not a model.")
@click.option(
    "--nf",
    type=click.IntRange(2, 10),
    default=3,
    show_default=True,
    help="With --baseline: frames per window (a model knows its own).",
)
@click.option(
    "--servo",
    "servo_port",
    default=None,
    help="The servo controller's port: sweep as `todo record` does, record the session into "
    "--data, and show the heading error against the servo's angle.",
)
@click.option(
    "--log",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write every frame with its estimate to this .parquet file (crash-safe; "
    "`todo repair --data FILE` finishes one a kill left).",
)
@click.option(
    "--frames",
    type=FrameCount(),
    default=None,
    help="Stop after this many frames (default: Ctrl-C; with --servo, the sweep's end).",
)
@click.option(
    "--env",
    "environment",
    default="garden",
    show_default=True,
    metavar="[" + "|".join(ENVIRONMENTS) + "|other:NAME]",
    callback=_environment,
    help="With --servo: the environment the session is recorded as.",
)
@click.option(
    "--speeds",
    default="20:200:20",
    show_default=True,
    help="With --servo: the sweep, START:STOP:STEP or a list, deg/s.",
)
@click.option(
    "--dwell",
    type=FiniteFloat(min=0),
    default=30.0,
    show_default=True,
    help="With --servo: seconds at each speed.",
)
@lens_option
@click.option(
    "--baud", type=int, default=460800, show_default=True, help="Camera baud rate (0: detect)."
)
@click.option(
    "--threads",
    type=click.IntRange(1, 64),
    default=1,
    show_default=True,
    help="CPU threads for the estimator (1 gives the lowest batch-1 latency on small CPUs).",
)
@data_option
@json_option
@quiet_option
@click.pass_context
def live(
    ctx: click.Context,
    camera_port: str,
    run: Path | None,
    checkpoint: Path | None,
    baseline: bool,
    nf: int,
    servo_port: str | None,
    log: Path | None,
    frames: int | None,
    environment: str,
    speeds: str,
    dwell: float,
    lens: str,
    baud: int,
    threads: int,
    data: Path,
    as_json: bool,
    quiet: bool,
) -> None:
    """Rotational odometry live from the camera: the speed at every frame, and the heading.

    Keeps the last Nf frames of the GY-MCU90640's stream and estimates the speed
    at every frame with a trained model (--run, --checkpoint; an exported .onnx
    runs in ONNX Runtime) or the phase-correlation baseline (--baseline), and
    integrates the heading as `todo eval` does. The view shows the speed, the
    heading, the frame rate, the dropped frames and each estimate's compute time,
    refreshed in place. With --servo the session is also a recording: the servo
    sweeps as in `todo record`, the frames are labelled and recorded into --data,
    and the view adds the servo's angle and the heading's error. --json prints one
    JSON object per frame (and a last one, {"summary": ...}). Ctrl-C ends the
    session: a summary is printed and nothing written is lost. Works against
    `todo rig sim` as against a real camera.

    \b
    Examples:
      todo live --camera /dev/ttyUSB0 --run runs/nf3-nr1/fold-1
      todo live --camera CAM --checkpoint fold-1-int8.onnx --log flight.parquet
      todo live --camera CAM --servo SERVO --run runs/nf3-nr1/fold-1 --frames 480
      todo live --camera CAM --baseline --json | jq .heading_deg
    """
    from thermal_odometry_cli.live import LiveConfig, run_live
    from thermal_odometry_cli.rig.sweep import parse_speeds

    est = _estimator(run, checkpoint, baseline, nf, lens, threads)
    name = environment.removeprefix(OTHER_ENVIRONMENT)
    if servo_port and environment.startswith(OTHER_ENVIRONMENT) and name not in ENVIRONMENTS:
        from thermal_odometry_cli.dataset.environments import add_environment
        from thermal_odometry_cli.dataset.schema import LENSES_DEG, SensorConfig

        add_environment(data, name, sensor=SensorConfig(fov_deg=LENSES_DEG[lens]))
    config = LiveConfig(
        camera=camera_port,
        servo=servo_port,
        baud=baud or None,
        frames=frames,
        log=log,
        data=data,
        environment=name,
        speeds_dps=parse_speeds(speeds),
        dwell_s=dwell,
        lens=lens,
    )
    quiet = is_quiet(ctx, quiet)
    view = _View(enabled=not as_json and not quiet)
    try:
        summary = run_live(
            config,
            est,
            on_estimate=_json_line if as_json else view,
            show_progress=False,
        )
    finally:
        view.close()
    if as_json:
        from thermal_odometry_cli.cli.common import _finite

        click.echo(json.dumps({"summary": _finite(summary.to_dict())}, allow_nan=False))
        return
    click.echo(_format_summary(summary))


def _format_summary(s: Any) -> str:
    lat = s.latency_ms
    lines = [
        f"{s.frames} frames in {s.seconds:.1f} s ({s.fps:.2f} fps), {s.estimates} estimates, "
        f"{s.dropped} dropped",
        f"  estimator: {s.estimator['estimator']} ({s.estimator['architecture']}, "
        f"Nf={s.estimator['nf']}, Nr={s.estimator['nr']})",
    ]
    if lat["median"] is not None:
        lines.append(
            f"  latency per estimate: median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms, "
            f"max {lat['max']:.2f} ms"
        )
    lines.append(f"  heading: {s.heading_deg:+.1f} deg")
    if s.final_heading_error_deg is not None:
        lines.append(f"  heading error at the last frame: {s.final_heading_error_deg:+.2f} deg")
    if s.heading_rmse_deg:
        parts = ", ".join(f"{k} {v:.2f}" for k, v in s.heading_rmse_deg.items())
        lines.append(f"  heading error RMS (deg) after {parts}")
    if s.acquisition_id:
        lines.append(f"  recorded as {s.acquisition_id}")
    if s.log:
        lines.append(f"  log: {s.log}")
    return "\n".join(lines)


@click.command()
@click.argument("run", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["onnx"]),
    default="onnx",
    show_default=True,
    help="The file format.",
)
@click.option(
    "--int8",
    is_flag=True,
    help="Quantise the learned layers to int8, calibrated on the run's training windows.",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The file to write (default: RUN/model.onnx, or RUN/model-int8.onnx).",
)
@click.option(
    "--calibration-windows",
    type=click.IntRange(min=1),
    default=512,
    show_default=True,
    help="With --int8: how many training windows calibrate the ranges.",
)
@data_option
@json_option
def export(
    run: Path,
    fmt: str,
    int8: bool,
    out: Path | None,
    calibration_windows: int,
    data: Path,
    as_json: bool,
) -> None:
    """Export a trained run for the edge: one ONNX file that takes raw degC frames.

    The graph holds the whole estimator: the Nr averaging, the normalisation and
    the model, so a runtime needs only the frames, (batch, Nf, 24, 32) float32
    degC, and gives the speed in deg/s. Its metadata records Nf, Nr, the lens,
    the readout, the package version, the data fingerprint and the training
    acquisitions. The export is checked against torch on the run's training
    windows before it is kept. --int8 quantises the convolutions, the fully
    connected layers and what runs between them with ONNX Runtime's static
    quantisation, calibrated on the run's training windows only (from --data,
    the dataset it was trained on). Needs the `export` extra (onnx, onnxruntime).
    `todo eval --checkpoint FILE.onnx` and `todo live --checkpoint FILE.onnx` run it.

    \b
    Examples:
      todo export runs/nf3-nr1/fold-1
      todo export runs/nf3-nr1/fold-1 --int8 --out fold-1-int8.onnx
      todo eval --fold 1 --checkpoint fold-1-int8.onnx
    """
    from thermal_odometry_cli.model.onnx import ExportConfig, export_onnx

    del fmt  # one format today
    target = out or run / ("model-int8.onnx" if int8 else "model.onnx")
    result = export_onnx(
        ExportConfig(
            run=run, out=target, data=data, int8=int8, calibration_windows=calibration_windows
        )
    )
    if as_json:
        echo_json(
            {
                "path": str(result.path),
                "bytes": result.bytes,
                "precision": result.metadata["precision"],
                "max_abs_diff_dps": result.max_abs_diff_dps,
                "check_windows": result.check_windows,
                "metadata": result.metadata,
            }
        )
        return
    m = result.metadata
    click.echo(
        f"wrote {result.path} ({result.bytes / 1024:.0f} KiB, {m['precision']}, {m['model']} "
        f"Nf={m['nf']} Nr={m['nr']}, {int(m['params']):,} params, {int(m['macs']):,} MACs)"
    )
    what = "int8 against fp32 torch" if int8 else "against torch"
    click.echo(
        f"  checked {what} on {result.check_windows} training windows: "
        f"max |difference| {result.max_abs_diff_dps:.3g} deg/s"
    )
