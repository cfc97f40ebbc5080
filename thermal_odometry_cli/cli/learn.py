"""``todo split``, ``todo train``, ``todo eval``, ``todo demo``: learning and its evaluation."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from thermal_odometry_cli.cli.common import (
    F,
    FrameCount,
    data_option,
    echo_json,
    is_quiet,
    json_option,
    quiet_option,
)
from thermal_odometry_cli.lens import PROJECTIONS


def fold_option(f: Any) -> Any:
    """``--fold K``: which fold's held-out acquisition (eval, baseline)."""
    return click.option(
        "--fold",
        "fold_k",
        type=click.IntRange(min=1),
        required=True,
        help="Which fold's held-out acquisition.",
    )(f)


class WindowFrames(FrameCount):
    """``--nf``: frames per window, 2..10; 1 is refused with the reason."""

    name = "2..10"

    def __init__(self) -> None:
        super().__init__(minimum=2, maximum=10)

    def too_few(self, n: int) -> str:
        from thermal_odometry_cli.training.fit import NF_MIN_REASON

        return NF_MIN_REASON.removeprefix("--nf ")

    def too_many(self, n: int) -> str:
        return f"{n} frames is more than the 10 a window can hold."


NF = WindowFrames()


def _range(text: str, lo: int, hi: int, name: str) -> tuple[int, ...]:
    """A range option (``2-7``, ``3``, ``1,2``) read by the sweep, as a usage error."""
    from thermal_odometry_cli.sweep import SweepError, parse_range

    try:
        values = parse_range(text, 1 if name == "--nf" else lo, hi, name)
        if name == "--nf" and min(values) < NF.minimum:
            raise click.BadParameter(NF.too_few(min(values)), param_hint="'--nf'")
        return tuple(values)
    except SweepError as e:
        raise click.BadParameter(str(e).removeprefix(f"{name} "), param_hint=f"'{name}'") from None


def _duration(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``2.1 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _warn_threads(threads: int | None) -> None:
    import os

    cores = os.cpu_count() or 1
    if threads is not None and threads > cores:
        click.echo(
            f"warning: --threads {threads} is more than the {cores} cores here; the threads "
            "will share the cores and training will be slower, not faster",
            err=True,
        )


def _runs_option(default: Path, help: str) -> Callable[[F], F]:
    """``--runs DIR`` with its default (``./runs``; the demo keeps its own)."""
    return click.option(
        "--runs",
        type=click.Path(file_okay=False, path_type=Path),
        default=default,
        show_default=True,
        help=help,
    )


runs_option = _runs_option(Path("runs"), "Directory of training runs.")


def augment_option(f: Any) -> Any:
    return click.option(
        "--augment",
        is_flag=True,
        help="Physically valid augmentation: windows of one speed mixed, windows mirrored "
        "with the label negated (not the paper's recipe; docs/training.md).",
    )(f)


def model_option(f: Any) -> Any:
    """``--model NAME`` (train, eval, sweep): which model; the paper's CNN by default."""
    from thermal_odometry_cli.model.names import DEFAULT_MODEL, MODELS

    return click.option(
        "--model",
        type=click.Choice(list(MODELS)),
        default=DEFAULT_MODEL,
        show_default=True,
        help="Which model: "
        + "; ".join(f"{name}: {what}" for name, what in MODELS.items())
        + ". Runs of a model other than paper live under RUNS/NAME/.",
    )(f)


def model_options_option(f: Any) -> Any:
    """``--model-option NAME=VALUE`` (train): the model's architecture settings."""
    from thermal_odometry_cli.model.names import options_help

    return click.option(
        "--model-option",
        "model_options",
        multiple=True,
        metavar="NAME=VALUE",
        help="An architecture setting of --model, repeatable; part of the recipe and kept "
        "in the checkpoint, so eval needs none. " + options_help() + ".",
    )(f)


def device_options(f: Any) -> Any:
    """``--device`` and ``--precision`` (train, sweep)."""
    f = click.option(
        "--precision",
        type=click.Choice(["fp32", "bf16"]),
        default="fp32",
        show_default=True,
        help="fp32 is the paper's; bf16 autocast is faster on CPUs with AMX and on GPUs, "
        "but not the same numerics (docs/sweep.md).",
    )(f)
    return click.option(
        "--device",
        type=click.Choice(["auto", "cpu", "cuda"]),
        default="auto",
        show_default=True,
        help="Where to train; auto is CUDA when torch sees a GPU.",
    )(f)


class HeldOutEnvironment(click.Choice[str]):
    """``--test-env``: one of the paper's four environments or ``all``; the name of
    another environment the dataset holds (``todo record --env other:NAME``) too."""

    def __init__(self) -> None:
        from thermal_odometry_cli.dataset.schema import ENVIRONMENTS
        from thermal_odometry_cli.dataset.split import ALL

        super().__init__([*ENVIRONMENTS, ALL])

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "[" + "|".join(map(str, self.choices)) + "|NAME]"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        from thermal_odometry_cli.dataset.environments import ENVIRONMENT_NAME_RE

        if (
            isinstance(value, str)
            and value not in self.choices
            and ENVIRONMENT_NAME_RE.match(value)
        ):
            return value  # another environment: make_folds says if the dataset has none of it
        return super().convert(value, param, ctx)


def baseline_lens_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--lens``, ``--lens-k1``, ``--lens-k2``: the lens the calibrated baseline remaps
    through (baseline, eval, sweep)."""
    f = click.option("--lens-k2", type=float, default=0.0, show_default=True, help="Its k2.")(f)
    f = click.option(
        "--lens-k1",
        type=float,
        default=0.0,
        show_default=True,
        help="The lens's radial distortion k1 (< 0 barrel, > 0 pincushion).",
    )(f)
    return click.option(
        "--lens",
        "lens",
        type=click.Choice(PROJECTIONS),
        default="equal-angle",
        show_default=True,
        help="The camera's lens projection: the calibrated baseline resamples each image "
        "to equal angles through it (equal-angle: no remap). The field of view is the "
        "dataset's.",
    )(f)


@click.command()
@data_option
@click.option(
    "--test-env",
    type=HeldOutEnvironment(),
    default="garden",
    show_default=True,
    help="What the folds hold out: each acquisition of one environment in turn (garden: "
    "the paper's 6 folds), or 'all': each acquisition of every environment in turn (18 "
    "folds on the paper preset). NAME: another environment of the dataset.",
)
@json_option
def split(data: Path, test_env: str, as_json: bool) -> None:
    """Write the evaluation folds into the dataset: fold k holds out acquisition k.

    Fold k holds out acquisition k of the test environment and trains on every
    other acquisition of every environment (the paper's 6-fold garden
    protocol); one environment needs at least 2 acquisitions. With
    --test-env all there is one fold per acquisition of every environment,
    numbered lab, dining, kitchen, garden (then any other environment), each
    by index: on the paper preset folds 1-4 hold out lab-01..04, 5-8 dining,
    9-12 kitchen and 13-18 garden-01..06; an environment with a single
    acquisition gets one fold, which trains on the other environments. No
    acquisition is ever on both sides. The last line says how many folds hold
    out each environment.

    \b
    Examples:
      todo split
      todo split --data ./paper-sim --test-env kitchen
      todo split --data ./paper-sim --test-env all
    """
    from thermal_odometry_cli.dataset.split import overview, write_folds

    folds = write_folds(data, test_env)
    if as_json:
        echo_json([f.to_dict() for f in folds])
        return
    for f in folds:
        click.echo(f"fold {f.fold}: test {', '.join(f.test)}; train {len(f.train)} acquisitions")
    summary = overview(folds, test_env)
    click.echo(f"{summary.count} folds: {summary.counts()}")


def _folds(data: Path, fold: str) -> list[int]:
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import fold as get_fold
    from thermal_odometry_cli.dataset.split import read_folds

    if fold == "all":
        return [f.fold for f in read_folds(Manifest.read(data), data)]
    try:
        k = int(fold)
    except ValueError:
        raise click.BadParameter(
            f"must be a fold number or 'all', got {fold!r}", param_hint="'--fold'"
        ) from None
    if k < 1:
        raise click.BadParameter(f"folds are numbered from 1, got {k}", param_hint="'--fold'")
    get_fold(Manifest.read(data), k, data)  # there is no fold k: say so, and which there are
    return [k]


@click.command()
@click.option(
    "--nf",
    type=NF,
    default=3,
    show_default=True,
    help="Frames per window (2..10).",
)
@click.option(
    "--nr", type=click.IntRange(1, 4), default=1, show_default=True, help="Resolution factor."
)
@click.option("--fold", default="all", show_default=True, help="A fold number, or 'all'.")
@click.option("--epochs", type=click.IntRange(min=1), default=40, show_default=True)
@click.option("--batch-size", type=click.IntRange(min=1), default=32, show_default=True)
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=1e-3, show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=None,
    help="Torch threads (default: all cores).",
)
@model_option
@model_options_option
@augment_option
@click.option(
    "--inner-val",
    is_flag=True,
    help="Hold out a training acquisition of every environment (in the fold's own, the one "
    "just before its test acquisition; elsewhere the last), train on the rest "
    "and report the RMSE on them after every epoch: how to choose hyperparameters without "
    "the fold's test data (train into another --runs).",
)
@click.option(
    "--inner-val-offset",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="With --inner-val, hold out the N-th training acquisition before the test one in "
    "its environment (cyclically): runs with 1 and 2 validate on two of them.",
)
@click.option(
    "--every-frame",
    is_flag=True,
    help="Train on a window at every frame, accelerations and reversals included, "
    "labelled from the servo's angle track (not the paper's recipe).",
)
@click.option(
    "--refit-gain",
    is_flag=True,
    help="--model shift: after the last epoch, set its learned gain curve flat and fit one "
    "gain to the training windows by the calibrated baseline's robust least squares (the "
    "curve, fitted mostly on indoor failures, reads fast gardens short; docs/training.md).",
)
@device_options
@click.option("--resume", is_flag=True, help="Continue interrupted runs.")
@data_option
@runs_option
@json_option
@quiet_option
@click.pass_context
def train(
    ctx: click.Context,
    nf: int,
    nr: int,
    fold: str,
    epochs: int,
    batch_size: int,
    lr: float,
    seed: int,
    threads: int | None,
    model: str,
    model_options: tuple[str, ...],
    augment: bool,
    inner_val: bool,
    inner_val_offset: int,
    every_frame: bool,
    refit_gain: bool,
    device: str,
    precision: str,
    resume: bool,
    data: Path,
    runs: Path,
    as_json: bool,
    quiet: bool,
) -> None:
    """Train the paper's CNN (or another --model) on Nf frames at resolution Nr, one run per fold.

    The paper's recipe by default: Adam, lr 1e-3, batch 32, 40 epochs, the
    reverse Huber loss, a fixed seed (deterministic on CPU). Each fold's run
    directory (RUNS/nfN-nrR/fold-K) holds the checkpoint, the config, the
    normalisation, a fingerprint of the data, the per-epoch losses and the
    package version. Needs folds (`todo split`). --augment adds physically
    valid augmentation, which is not the paper's recipe. Before each run's
    first epoch a line says how long it will take (timed on a few steps):
    on 2 idle cores the paper's recipe takes about 2.2 min per fold of the
    simulated paper preset, 13-14 min for all 6 (docs/benchmarks.md).
    --model corr trains the motion-aware cost-volume model instead, into
    RUNS/corr/nfN-nrR/fold-K (docs/training.md). --inner-val holds out a
    training acquisition of every environment and reports the RMSE on them
    after each epoch, to choose hyperparameters by (never the test fold).
    --every-frame trains on a window at every frame, accelerations and
    reversals included, labelled from the servo's angle track.

    \b
    Examples:
      todo train --nf 3 --nr 1
      todo train --nf 3 --nr 1 --fold 1 --json
      todo train --model corr --augment --fold 13
      todo train --model corr --inner-val --fold 1 --runs runs-select
      todo train --model corr --model-option max_shift=24 --fold 13 --runs runs-wide
      todo train --model shift --augment --fold 13
      todo train --model shift --model-option warp=2 --inner-val --fold 13 --runs runs-lens
      todo train --nf 3 --nr 1 --augment --runs runs-augmented
      todo train --nf 5 --nr 2 --fold 4 --epochs 10
      todo train --nf 3 --nr 1 --resume
      todo train --fold 1 --device cuda
    """
    from thermal_odometry_cli.model.names import parse_model_options
    from thermal_odometry_cli.progress import note
    from thermal_odometry_cli.training.fit import Estimate, TrainConfig
    from thermal_odometry_cli.training.fit import train as run_train

    try:
        options = parse_model_options(model, model_options)
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="'--model-option'") from None
    _warn_threads(threads)
    show = not is_quiet(ctx, quiet)

    def estimate(e: Estimate) -> None:
        if show:
            note(
                f"fold {e.fold}: {e.epochs} epochs of {e.windows} windows, about "
                f"{_duration(e.seconds)} (timed on a few steps)"
            )

    done = []
    for k in _folds(data, fold):
        config = TrainConfig(
            data=data,
            runs=runs,
            nf=nf,
            nr=nr,
            fold=k,
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            seed=seed,
            threads=threads,
            device=device,
            precision=precision,
            augment=augment,
            resume=resume,
            model=model,
            model_options=options,
            inner_val=inner_val,
            inner_val_offset=inner_val_offset,
            every_frame=every_frame,
            refit_gain=refit_gain,
        )
        r = run_train(config, show_progress=show, on_estimate=estimate)
        done.append(r.to_dict())
        if as_json:
            continue
        if r.skipped:
            click.echo(f"fold {k}: already trained in {r.run_dir} (same recipe and data)")
        else:
            click.echo(
                f"fold {k}: {r.n_windows} windows, {r.params} parameters, "
                f"loss {r.losses[0]:.5f} -> {r.losses[-1]:.5f} in {r.seconds:.1f} s -> {r.run_dir}"
            )
        if r.inner_val_rmse:
            best = min(range(len(r.inner_val_rmse)), key=r.inner_val_rmse.__getitem__)
            click.echo(
                f"  inner validation RMSE {r.inner_val_rmse[-1]:.2f} deg/s after the last "
                f"epoch, {r.inner_val_rmse[best]:.2f} after epoch {best + 1} (the lowest)"
            )
            if r.inner_val_rmse_by_env:
                click.echo(
                    "  by environment, after the last epoch: "
                    + ", ".join(f"{e} {v[-1]:.2f}" for e, v in r.inner_val_rmse_by_env.items())
                )
        if r.gain_refit:
            line = f"  gain refitted: x{r.gain_refit['gain']:.4f}, the gain curve flat"
            after = r.gain_refit.get("inner_val")
            if after:
                by_env = ", ".join(f"{e} {v:.2f}" for e, v in after["rmse_by_environment"].items())
                line += f"; inner validation RMSE after it {after['rmse']:.2f} deg/s ({by_env})"
            click.echo(line)
    if as_json:
        echo_json({"nf": nf, "nr": nr, "model": model, "data": str(data), "runs": done})


@click.command(name="eval")
@click.option(
    "--fold",
    "fold",
    required=True,
    help="Which fold's held-out acquisition: a number, or 'all' (every fold's own run, "
    "a table and the median over folds, like the paper).",
)
@click.option(
    "--nf",
    type=NF,
    default=None,
    help="With --nr: the run trained at Nf, Nr (default 3, 1).",
)
@click.option("--nr", type=click.IntRange(1, 4), default=None)
@click.option(
    "--run",
    "run",
    type=click.Path(file_okay=False, path_type=Path),
    multiple=True,
    help="A run directory. Several: their ensemble, the mean of their estimates.",
)
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False, path_type=Path),
    multiple=True,
    help="A checkpoint file, or an ONNX file from `todo export` (run by ONNX Runtime). "
    "Several: their ensemble.",
)
@click.option(
    "--plots",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where to write the plots (default: the run directory).",
)
@model_option
@baseline_lens_options
@data_option
@click.option(
    "--runs",
    type=click.Path(file_okay=False, path_type=Path),
    multiple=True,
    default=[Path("runs")],
    show_default=True,
    help="Directory of training runs. Several (one per recipe, each trained with "
    "`todo train --runs DIR`): each fold's ensemble of their runs, the mean of their "
    "estimates.",
)
@json_option
def evaluate(
    fold: str,
    nf: int | None,
    nr: int | None,
    run: tuple[Path, ...],
    checkpoint: tuple[Path, ...],
    plots: Path | None,
    model: str,
    lens: str,
    lens_k1: float,
    lens_k2: float,
    data: Path,
    runs: tuple[Path, ...],
    as_json: bool,
) -> None:
    """Evaluate a trained CNN on fold K's held-out acquisition (or on every fold).

    Reports the metrics contract (MSE, RMSE, MAE in deg/s, normalised MSE,
    RMSE in pixels per frame, the mean predictor's RMSE, errors by speed) and
    the rotational odometry heading error after 1 s, 10 s and 60 s, with the
    phase-correlation baseline on the same windows beside it, raw and
    calibrated on the fold's training acquisitions (`todo baseline`); writes two plots
    (predicted vs true speed, error by speed). With --fold all: each fold's
    own run (RUNS/nfN-nrR/fold-K), a table of the folds and their median
    (with folds from `todo split --test-env all`, each held-out environment's
    median too). Warns when the run was trained on other data than --data.

    Several --run, --checkpoint or --runs: an ensemble, each window's speed
    the mean of the models' estimates (runs of the same fold, each trained on
    its own recipe); its parameters and MACs are their sums (docs/training.md).

    \b
    Examples:
      todo eval --fold 4
      todo eval --fold all --nf 3 --nr 1
      todo eval --fold 2 --nf 5 --nr 2 --json
      todo eval --fold 1 --checkpoint runs/nf3-nr1/fold-1/checkpoint.pt
      todo eval --fold 1 --checkpoint fold-1-int8.onnx   (`todo export`)
      todo eval --fold all --lens rectilinear --lens-k1 -0.07
      todo eval --fold all --model shift --runs runs-warp2 --runs runs-bands
    """
    from thermal_odometry_cli.evaluation.evaluate import (
        evaluate_with_baseline,
        write_plots_if_writable,
    )
    from thermal_odometry_cli.evaluation.folds import evaluate_folds, format_summary
    from thermal_odometry_cli.evaluation.remap import DeclaredLens
    from thermal_odometry_cli.evaluation.report import format_with_baseline
    from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, run_dir

    chosen = [o for o in (run, checkpoint) if o]
    if len(chosen) > 1 or (chosen and (nf is not None or nr is not None)):
        raise click.UsageError("give one of --nf/--nr, --run or --checkpoint")
    if chosen and model != "paper":
        raise click.UsageError(
            "--model picks the run under --runs; a --run or --checkpoint knows its own model"
        )
    if fold == "all" and chosen:
        raise click.UsageError(
            "--fold all evaluates each fold's own run: give --nf/--nr (and --runs), "
            "not --run or --checkpoint, which hold one fold's model"
        )
    folds = _folds(data, fold)
    declared = DeclaredLens(lens, lens_k1, lens_k2)
    if fold == "all":
        summary = evaluate_folds(
            data, runs, nf or 3, nr or 1, folds, plots, lens=declared, model=model
        )
        if as_json:
            echo_json(summary.to_dict())
        else:
            click.echo(format_summary(summary))
        return
    (k,) = folds
    dirs = run or tuple(run_dir(r, nf or 3, nr or 1, k, model) for r in runs)
    paths = list(checkpoint) or [d / CHECKPOINT_FILE for d in dirs]
    both = evaluate_with_baseline(data, k, paths, plots, lens=declared)  # --plots: writable
    where = plots
    if plots is None and write_plots_if_writable(both, paths[0].parent):  # may be read-only
        where = paths[0].parent
    if as_json:
        echo_json(both.to_dict())
        return
    click.echo(format_with_baseline(both))
    if where is not None:
        click.echo(f"  plots: {where}/eval-fold-{k}-*.png")


@click.command()
@fold_option
@click.option(
    "--nf",
    type=NF,
    default=3,
    show_default=True,
    help="Frames per window (the CNN's windows).",
)
@click.option(
    "--nr",
    type=click.IntRange(1, 4),
    default=1,
    show_default=True,
    help="The CNN's Nr (the windows are the same; the baseline uses full resolution).",
)
@baseline_lens_options
@data_option
@json_option
@quiet_option
@click.pass_context
def baseline(
    ctx: click.Context,
    fold_k: int,
    nf: int,
    nr: int,
    lens: str,
    lens_k1: float,
    lens_k2: float,
    data: Path,
    as_json: bool,
    quiet: bool,
) -> None:
    """The classical estimator: sub-pixel phase correlation, raw and calibrated.

    On exactly the windows the CNN is evaluated on, every consecutive pair of
    frames is phase-correlated subpage against subpage (the chess pattern sits
    fixed on the sensor), the shift converted to deg/s by the lens's field of
    view and the frame rate; same metrics as `todo eval`. Then the same,
    calibrated as the CNN is by its labels: each subpage image resampled to
    equal angles through --lens, and a gain (and an offset per direction,
    where it helps) fitted by least squares on the fold's training windows
    only; the calibration (gain, offsets, windows used) is reported with it.

    \b
    Examples:
      todo baseline --fold 4
      todo baseline --fold 1 --nf 5 --json
      todo baseline --fold 2 --lens rectilinear --lens-k1 -0.05
    """
    from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline
    from thermal_odometry_cli.evaluation.remap import DeclaredLens
    from thermal_odometry_cli.evaluation.report import format_baseline

    declared = DeclaredLens(lens, lens_k1, lens_k2)
    show = not is_quiet(ctx, quiet)
    result = evaluate_baseline(data, fold_k, nf, nr, lens=declared, show_progress=show)
    if as_json:
        echo_json(result.to_dict())
    else:
        click.echo(format_baseline(result))


@click.command()
@click.option(
    "--data",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("demo"),
    show_default=True,
    help="Where the demo dataset goes (made if missing).",
)
@_runs_option(
    Path("demo-runs"), "Where the demo's training run goes (apart from `todo train`'s ./runs)."
)
@click.option("--epochs", type=click.IntRange(min=1), default=20, show_default=True)
@quiet_option
@click.pass_context
def demo(ctx: click.Context, data: Path, runs: Path, epochs: int, quiet: bool) -> None:
    """Simulate a small dataset, validate, split, train fold 1, evaluate, print the tables.

    Everything runs on the simulated rig (the `demo` preset: 9 acquisitions of
    1,200 frames). About 35 s on 2 idle cores at the default 20 epochs
    (measured: 23 s; docs/benchmarks.md); several times that while other work
    shares the cores. The numbers describe the simulator, not a real camera.

    \b
    Examples:
      todo demo
      todo demo --data ./demo --epochs 20
    """
    from thermal_odometry_cli.demo import DemoConfig, DemoStep, run_demo
    from thermal_odometry_cli.evaluation.report import format_result

    config = DemoConfig(data=data, runs=runs, epochs=epochs)
    click.echo(config.describe())

    def step(s: DemoStep) -> None:
        click.echo(str(s))

    r = run_demo(config, show_progress=not is_quiet(ctx, quiet), on_step=step)
    click.echo(format_result(r.evaluation.result))
    click.echo(format_result(r.evaluation.baseline))
    click.echo(f"done in {r.seconds:.0f} s; plots in {r.run.run_dir}")


@click.command()
@click.option(
    "--nf", "nf", default="2-7", show_default=True, help="Nf values at Nr=1 (A-B or a list)."
)
@click.option(
    "--nr", "nr", default="1-3", show_default=True, help="Nr values at Nf=3 (A-B or a list)."
)
@click.option(
    "--folds", default="all", show_default=True, help="'all' or a list of folds, e.g. 1,2."
)
@click.option("--epochs", type=click.IntRange(min=1), default=40, show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Runs side by side, one thread each (1: one run at a time, all threads).",
)
@model_option
@augment_option
@device_options
@click.option(
    "--backend",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="ray: every run a Ray task (pip install 'thermal-odometry-cli[ray]').",
)
@click.option(
    "--address",
    default=None,
    help="Ray cluster to join (e.g. ray://head:10001 or auto); default: RAY_ADDRESS, "
    "else a local Ray instance.",
)
@click.option(
    "--edge",
    is_flag=True,
    help="Compute against precision: export every run to int8 and evaluate it, time each "
    "configuration in torch, ONNX Runtime fp32 and int8 and the baseline; a table in "
    "results.md and precision-vs-compute.png (the `export` extra).",
)
@baseline_lens_options
@data_option
@runs_option
@json_option
@quiet_option
@click.pass_context
def sweep(
    ctx: click.Context,
    nf: str,
    nr: str,
    folds: str,
    epochs: int,
    seed: int,
    jobs: int,
    model: str,
    augment: bool,
    device: str,
    precision: str,
    backend: str,
    address: str | None,
    edge: bool,
    lens: str,
    lens_k1: float,
    lens_k2: float,
    data: Path,
    runs: Path,
    as_json: bool,
    quiet: bool,
) -> None:
    """The paper's ablations: Nf at Nr=1 and Nr at Nf=3, every fold; table and box plots.

    By default Nf 2..7 at Nr 1 and Nr 1..3 at Nf 3 on every fold: 48
    trainings. Finished runs (same recipe and data) are skipped and
    interrupted ones resumed, so a sweep continues where it stopped. Writes
    RUNS/sweep/results.csv, results.md (per run, and per configuration: MSE
    quartiles and spread, median RMSE and normalised MSE, the baseline
    beside them) and box-nf.png, box-nr.png. A line per finished run says
    how long is left. With --backend ray the runs are Ray tasks writing to the
    same RUNS (which every node must see at the same path; docs/sweep.md).
    Every fold is every fold `todo split` wrote: 18 with --test-env all on
    the paper preset (144 trainings), and results.md then also has a table
    per held-out environment. --model corr sweeps the motion-aware model
    instead; its runs and results go under RUNS/corr/ (results.csv has
    each run's model and multiply-accumulates per estimate). --edge adds
    compute against precision: each run exported to int8 and evaluated, each
    configuration's batch-1 latency in torch, ONNX Runtime fp32 and int8 beside
    the baseline's, a table in results.md and precision-vs-compute.png.

    \b
    Examples:
      todo sweep
      todo sweep --model corr --augment
      todo sweep --nf 2-4 --nr 1 --edge
      todo sweep --nf 2-4 --nr 1 --folds 1,2 --epochs 10 --jobs 2
      todo sweep --backend ray --address auto --data /shared/paper --runs /shared/runs
    """
    from thermal_odometry_cli.progress import note
    from thermal_odometry_cli.sweep import RunDone, SweepConfig, run_and_evaluate

    config = SweepConfig(
        data=data,
        runs=runs,
        nf=_range(nf, 2, 10, "--nf"),
        nr=_range(nr, 1, 4, "--nr"),
        folds=None if folds == "all" else _range(folds, 1, 99, "--folds"),
        epochs=epochs,
        seed=seed,
        jobs=jobs,
        device=device,
        precision=precision,
        augment=augment,
        model=model,
        backend=backend,
        address=address,
        lens=(lens, lens_k1, lens_k2),
        edge=edge,
    )
    show = not is_quiet(ctx, quiet)

    def report(r: RunDone) -> None:
        if not show:
            return
        what = "already trained" if r.skipped else f"trained in {r.seconds / 60:.1f} min"
        left = ""
        if r.eta is not None and r.done < r.total:
            left = f"{r.eta / 60:.0f} min" if r.eta >= 60 else f"{r.eta:.0f} s"
            left = f"; about {left} left"
        note(f"[{r.done}/{r.total}] nf{r.nf}-nr{r.nr} fold {r.fold}: {what}{left}")

    def estimate(seconds: float, left: int) -> None:
        if show:
            note(
                f"the first run to train: about {_duration(seconds)} (timed on a few steps); "
                f"{left} runs left, so roughly {_duration(seconds * left)} in all "
                "(Nf and Nr change each run's cost; finished runs are skipped)"
            )

    done = run_and_evaluate(config, show_progress=show, on_run=report, on_estimate=estimate)
    if as_json:
        echo_json(done.to_dict())
        return
    written = ", ".join(map(str, done.written))
    click.echo(f"{len(done.grid)} runs in {done.seconds:.0f} s; wrote {written}")
