"""``todo sweep``: the paper's ablations over Nf and Nr, every fold, resumable, in parallel.

The runs are (Nf, Nr, fold) triples: by default the paper's two ablations,
Nf 2..7 at Nr 1 and Nr 1..3 at Nf 3, on every fold (48 trainings). Each is an
ordinary ``todo train`` run directory, so a finished run with the same recipe
and data is skipped and a half-finished one resumes. With ``jobs`` > 1, that
many runs go side by side, each in its own process with one torch thread; the
default, one run at a time with all threads, is ``todo train``'s recipe, so
a run ``todo train`` made with the same settings is reused (how fast each way
is: docs/benchmarks.md).

``backend="ray"`` sends the same runs to a Ray cluster as tasks (one CPU and
one torch thread each, plus one GPU with ``device="cuda"``); they write to the
same runs directory, which must be on storage every node sees at the same
path, and resume the same way. One thread per run is the recipe of
``jobs`` > 1, so a Ray sweep and a local ``jobs=2`` sweep train the same
models. Every run is then evaluated beside the baseline: the results
(``results.csv``, ``results.md``, two box plots) are recomputed from the run
directories every time. This module is above training and evaluation: it
uses both, and neither uses it.
"""

from __future__ import annotations

import csv
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

from thermal_odometry_cli.dataset.split import held_out_environment
from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.evaluation.calibration import ShiftCache
from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline, evaluate_model
from thermal_odometry_cli.evaluation.remap import DeclaredLens
from thermal_odometry_cli.evaluation.result import BaselineResult
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, run_dir
from thermal_odometry_cli.training.fit import Estimate, TrainConfig, train


class SweepError(ThermalOdometryError):
    """A sweep that cannot be described or run."""


BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class RunDone:
    """What :func:`run_sweep` reports after each run: which, whether it was already
    finished, and the sweep's progress."""

    nf: int
    nr: int
    fold: int
    skipped: bool
    done: int
    total: int
    elapsed: float
    eta: float | None  # seconds left, from the runs trained so far; None before the first
    seconds: float = 0.0  # this run's training time (0 when skipped)


def parse_range(text: str, lo: int, hi: int, what: str) -> list[int]:
    """``"2-7"``, ``"3"`` or ``"2,4,6"`` into a list within lo..hi.

    Example:
        >>> parse_range("2-4", 1, 10, "--nf"), parse_range("1,3", 1, 4, "--nr")
        ([2, 3, 4], [1, 3])

    Raises:
        SweepError: unreadable, empty, reversed (``7-2``), repeated (``1,1``) or
            outside lo..hi.
    """
    try:
        if "-" in text:
            a, b = (int(v) for v in text.split("-", 1))
            if a > b:
                raise SweepError(f"{what} {text!r} runs backwards: write it low to high, {b}-{a}")
            values = list(range(a, b + 1))
        else:
            values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SweepError(f"cannot read {what} {text!r}: use A-B, N or a list") from None
    if not values:
        raise SweepError(f"{what} {text!r} names no value: use A-B, N or a list")
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        twice = ", ".join(map(str, repeated))
        raise SweepError(f"{what} {text!r} names {twice} more than once: each value once")
    outside = [v for v in values if not lo <= v <= hi]
    if outside:
        raise SweepError(f"{what} must be within {lo}..{hi}, got {text!r}")
    return values


@dataclass(frozen=True)
class SweepConfig:
    data: Path = Path("data")
    runs: Path = Path("runs")
    nf: tuple[int, ...] = (2, 3, 4, 5, 6, 7)
    nr: tuple[int, ...] = (1, 2, 3)
    folds: tuple[int, ...] | None = None  # None: every fold
    epochs: int = 40
    seed: int = 0
    jobs: int = 1
    device: str = "auto"
    precision: str = "fp32"
    augment: bool = False
    backend: str = "local"  # or "ray"
    address: str | None = None  # Ray: None starts a local instance (or uses RAY_ADDRESS)
    lens: tuple[str, float, float] = ("equal-angle", 0.0, 0.0)  # the calibrated baseline's
    model: str = "paper"  # todo train --model; another model's runs live under RUNS/MODEL
    edge: bool = False  # compute against precision: latencies and int8 (the `export` extra)

    @property
    def model_runs(self) -> Path:
        """Where this model's runs and its ``sweep`` folder live."""
        return self.runs if self.model == "paper" else self.runs / self.model

    def __post_init__(self) -> None:
        from thermal_odometry_cli.model.names import model_problem

        if model_problem(self.model):
            raise SweepError(str(model_problem(self.model)))
        if self.backend not in BACKENDS:
            raise SweepError(
                f"--backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}"
            )
        if self.address is not None and self.backend != "ray":
            raise SweepError("--address is for --backend ray")

    def grid(self, all_folds: list[int]) -> list[tuple[int, int, int]]:
        """The paper's two ablations: every Nf at Nr=1, and every Nr at Nf=3."""
        folds = list(self.folds) if self.folds else all_folds
        pairs = [(nf, 1) for nf in self.nf] + [(3, nr) for nr in self.nr]
        seen: list[tuple[int, int]] = []
        for p in pairs:
            if p not in seen:
                seen.append(p)
        return [(nf, nr, k) for nf, nr in seen for k in folds]


class Run(NamedTuple):
    """One run of the sweep: the :class:`~thermal_odometry_cli.training.fit.TrainConfig`
    fields it sets (picklable, for worker processes and Ray tasks)."""

    data: Path
    runs: Path
    nf: int
    nr: int
    fold: int
    epochs: int
    seed: int
    threads: int | None
    device: str
    precision: str
    augment: bool
    model: str


Result = tuple[int, int, int, bool, float]  # nf, nr, fold, skipped, seconds


def _one(run: Run, on_estimate: Callable[[Estimate], None] | None = None) -> Result:
    """Train one run: with all cores alone, or with one thread beside other workers."""
    r = train(TrainConfig(**run._asdict(), resume=True), on_estimate=on_estimate)
    return run.nf, run.nr, run.fold, r.skipped, r.seconds


def run_sweep(
    config: SweepConfig,
    *,
    show_progress: bool = False,
    on_run: Callable[[RunDone], None] | None = None,
    on_estimate: Callable[[float, int], None] | None = None,
) -> list[tuple[int, int, int]]:
    """Train every run of the grid not yet finished; return the grid.

    Args:
        config: The sweep.
        show_progress: A bar over the runs, with the time left.
        on_run: Called after each run (finished now or before) with a :class:`RunDone`.
        on_estimate: Called once, before the first run that trains starts its
            epochs, with that run's estimated seconds (a few timed steps) and how
            many runs are left, it included (one run at a time on the local
            backend only: parallel runs and Ray tasks time themselves elsewhere).

    Raises:
        SweepError: Ray asked for and not installed, or a run failed (its error named).
    """
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import read_folds
    from thermal_odometry_cli.progress import progress_bar

    TrainConfig(device=config.device, precision=config.precision)  # checks both, before any run
    folds = [f.fold for f in read_folds(Manifest.read(config.data), config.data)]
    grid = config.grid(folds)
    on_ray = config.backend == "ray"
    threads = 1 if config.jobs > 1 or on_ray else None
    # absolute paths: a Ray worker may start in another directory
    data, runs = Path(config.data).absolute(), Path(config.runs).absolute()
    recipe = (
        config.epochs,
        config.seed,
        threads,
        config.device,
        config.precision,
        config.augment,
        config.model,
    )
    work = [Run(data, runs, nf, nr, k, *recipe) for nf, nr, k in grid]
    bar = progress_bar(total=len(work), desc="sweep", unit="run", enabled=show_progress)
    t0 = time.perf_counter()
    trained: list[float] = []  # training seconds of each run trained (not skipped)
    n_done = 0

    def done(result: Result, parallel: int) -> None:
        """After each run, in the order they finish; ``parallel`` runs go at a time."""
        nonlocal n_done
        nf, nr, k, skipped, seconds = result
        n_done += 1
        now = time.perf_counter() - t0
        if not skipped:
            trained.append(seconds)
        left = len(work) - n_done
        # the mean run so far, for the runs left, ``parallel`` at a time (an
        # overestimate where some of them are finished already and will be skipped)
        eta = sum(trained) / len(trained) * -(-left // parallel) if trained else None
        bar.update(1)
        if eta is not None:
            bar.set_postfix_str(f"about {eta / 60:.0f} min left")
        if on_run is not None:
            on_run(RunDone(nf, nr, k, skipped, n_done, len(work), now, eta, seconds))

    try:
        if on_ray:
            _run_on_ray(config, work, done)
        elif config.jobs <= 1:
            for i, run in enumerate(work):
                hook = None
                if on_estimate is not None and not trained:

                    def hook(e: Estimate, left: int = len(work) - i) -> None:
                        assert on_estimate is not None
                        on_estimate(e.seconds, left)

                done(_one(run, hook), 1)
        else:
            _run_in_processes(config.jobs, work, done)
    finally:
        bar.close()
    return grid


def _run_in_processes(jobs: int, work: list[Run], done: Callable[[Result, int], None]) -> None:
    """The runs in ``jobs`` worker processes, never more than ``jobs`` submitted at once: a
    pool queues work ahead, and a queued run could not be cancelled on Ctrl-C."""
    queue = list(reversed(work))
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        running = {pool.submit(_one, queue.pop()) for _ in range(min(jobs, len(queue)))}
        while running:
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                done(fut.result(), jobs)  # a run's error (or its Ctrl-C) ends the sweep here
                if queue:
                    running.add(pool.submit(_one, queue.pop()))


def _run_on_ray(
    config: SweepConfig,
    work: list[Run],
    done: Callable[[Result, int], None],
) -> None:
    """The runs as Ray tasks, one CPU (and one GPU with ``--device cuda``) each."""
    try:
        import ray
    except ImportError:
        raise SweepError(
            "--backend ray needs Ray: pip install 'thermal-odometry-cli[ray]'"
        ) from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=config.address, include_dashboard=False, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = config.address or "RAY_ADDRESS or a local instance"
            raise SweepError(f"cannot start or join Ray ({where}): {e}") from None
    try:
        resources = ray.cluster_resources()
        cluster_gpus = int(resources.get("GPU", 0))
        # auto is decided here, for the whole cluster: a task that asks for no GPU
        # must not take one Ray does not count
        device = config.device if config.device != "auto" else "cuda" if cluster_gpus else "cpu"
        if device == "cuda" and not cluster_gpus:
            raise SweepError("--device cuda: the Ray cluster has no GPU")
        gpus = 1 if device == "cuda" else 0
        task = ray.remote(num_cpus=1, num_gpus=gpus)(_one)
        parallel = max(1, cluster_gpus if gpus else int(resources.get("CPU", 1)))
        pending = {task.remote(run._replace(device=device)): run for run in work}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    run = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as e:
                        cause = getattr(e, "cause", None) or e
                        raise SweepError(
                            f"run nf{run.nf}-nr{run.nr} fold {run.fold} failed on Ray: {cause}"
                        ) from None
                    done(result, parallel)
        except BaseException:
            for ref in pending:
                ray.cancel(ref)
            raise
    finally:
        if started:
            ray.shutdown()


@dataclass(frozen=True)
class SweepRow:
    """One run of a sweep, evaluated: a row of ``results.csv``."""

    nf: int
    nr: int
    fold: int
    params: int
    n_windows: int
    mse: float
    rmse: float
    mse_normalized: float
    baseline_mse: float
    baseline_rmse: float
    baseline_mse_normalized: float
    # the baseline calibrated on the fold's training acquisitions (lens remap and gain)
    baseline_calibrated_mse: float
    baseline_calibrated_rmse: float
    baseline_calibrated_mse_normalized: float
    baseline_gain: float
    baseline_offset_positive: float
    baseline_offset_negative: float
    baseline_calibration_windows: int
    model: str = "paper"
    macs: int = 0  # the model's multiply-accumulates per estimate
    # `todo sweep --edge` (:func:`edge_columns`): the run exported to int8 and evaluated,
    # and the configuration's batch-1 latencies on this CPU, one thread (ms, median)
    rmse_int8: float | None = None
    latency_ms_torch: float | None = None
    latency_ms_onnx_fp32: float | None = None
    latency_ms_onnx_int8: float | None = None
    latency_ms_baseline: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The row, its keys the columns of ``results.csv``, in order."""
        return asdict(self)


EDGE_REPEATS = 200


def batch1_latency_ms(estimator: Any, repeats: int = EDGE_REPEATS) -> float:
    """The median time of one estimate of one full-resolution window (ms), on one torch
    thread, after a warm-up (:class:`~.evaluation.estimators.Estimator`)."""
    import numpy as np
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        x = (20 + 2 * np.random.default_rng(0).standard_normal((1, estimator.nf, 24, 32))).astype(
            np.float32
        )
        for _ in range(10):
            estimator(x)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            estimator(x)
            times.append(time.perf_counter() - t)
    finally:
        torch.set_num_threads(threads)
    return statistics.median(times) * 1e3


def edge_columns(
    data: Path, runs: Path, rows: list[SweepRow], *, repeats: int = EDGE_REPEATS
) -> list[SweepRow]:
    """``rows`` with what ``todo sweep --edge`` adds: every run exported to int8
    (``todo export --int8``, calibrated on its own training windows) and evaluated on
    its fold (``rmse_int8``), and each configuration's batch-1 latency in torch, ONNX
    Runtime fp32 and int8 (one of its runs: the latency does not depend on the
    weights), and the baseline's on the same windows.

    Raises:
        ExportError: onnx or onnxruntime are not installed (the ``export`` extra).
    """
    import tempfile

    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.evaluation.estimators import baseline_estimator, load_estimator
    from thermal_odometry_cli.model.onnx import ExportConfig, export_onnx, require_module

    require_module("onnx")
    require_module("onnxruntime")
    s = Manifest.read(data).sensor
    latency: dict[tuple[str, int, int], tuple[float, float, float]] = {}
    baseline: dict[int, float] = {}
    out = []
    with tempfile.TemporaryDirectory(prefix="todo-sweep-edge-") as tmp:
        for r in rows:
            run = run_dir(runs, r.nf, r.nr, r.fold, r.model)
            int8 = Path(tmp) / f"{r.model}-nf{r.nf}-nr{r.nr}-fold-{r.fold}-int8.onnx"
            export_onnx(ExportConfig(run=run, out=int8, data=data, int8=True))
            rmse_int8 = evaluate_model(data, r.fold, int8).rmse
            key = (r.model, r.nf, r.nr)
            if key not in latency:
                fp32 = int8.with_name(int8.name.replace("-int8", "-fp32"))
                export_onnx(ExportConfig(run=run, out=fp32, data=data))
                latency[key] = (
                    batch1_latency_ms(load_estimator(run), repeats),
                    batch1_latency_ms(load_estimator(fp32, threads=1), repeats),
                    batch1_latency_ms(load_estimator(int8, threads=1), repeats),
                )
            n = max(r.nf, 2)
            if n not in baseline:
                est = baseline_estimator(n, s.fov_deg[0], s.fps, s.reading_pattern == "chess")
                baseline[n] = batch1_latency_ms(est, max(repeats // 10, 5))
            t, f, q = latency[key]
            out.append(
                replace(
                    r,
                    rmse_int8=rmse_int8,
                    latency_ms_torch=t,
                    latency_ms_onnx_fp32=f,
                    latency_ms_onnx_int8=q,
                    latency_ms_baseline=baseline[n],
                )
            )
    return out


def collect_results(
    data: Path,
    runs: Path,
    grid: list[tuple[int, int, int]],
    lens: DeclaredLens | None = None,
    model: str = "paper",
) -> list[SweepRow]:
    """One row per run of ``model``, evaluated from its run directory, with the baseline
    beside it, raw and calibrated on the fold's training acquisitions through ``lens``
    (default ``equal-angle``: the gain alone).

    Raises:
        TrainingError: a run is missing or damaged.
        CalibrationError: the baseline cannot be calibrated on a fold.
    """
    rows = []
    base_cache: dict[tuple[int, int], BaselineResult] = {}
    shifts = ShiftCache.shared()  # every fold and Nf calibrates on nearly the same ones
    for nf, nr, k in grid:
        cnn = evaluate_model(data, k, run_dir(runs, nf, nr, k, model) / CHECKPOINT_FILE)
        key = (max(nf, 2), k)
        if key not in base_cache:
            base_cache[key] = evaluate_baseline(data, k, max(nf, 2), 1, lens=lens, cache=shifts)
        b = base_cache[key]
        cal, c = b.calibrated, b.calibration
        assert cal is not None and c is not None  # calibrated: the default
        rows.append(
            SweepRow(
                nf=nf,
                nr=nr,
                fold=k,
                params=cnn.params,
                n_windows=cnn.n_windows,
                mse=cnn.mse,
                rmse=cnn.rmse,
                mse_normalized=cnn.mse_normalized,
                baseline_mse=b.mse,
                baseline_rmse=b.rmse,
                baseline_mse_normalized=b.mse_normalized,
                baseline_calibrated_mse=cal.mse,
                baseline_calibrated_rmse=cal.rmse,
                baseline_calibrated_mse_normalized=cal.mse_normalized,
                baseline_gain=c.fit.gain,
                baseline_offset_positive=c.fit.offset_positive,
                baseline_offset_negative=c.fit.offset_negative,
                baseline_calibration_windows=c.n_windows,
                model=model,
                macs=cnn.macs,
            )
        )
    return rows


def _quartiles(v: list[float]) -> tuple[float, float, float]:
    if len(v) == 1:
        return v[0], v[0], v[0]
    q = statistics.quantiles(v, n=4, method="inclusive")
    return q[0], statistics.median(v), q[2]


def write_results(
    results: list[SweepRow], out: Path, held_out: Mapping[int, Sequence[str]] | None = None
) -> list[Path]:
    """``results.csv``, ``results.md`` and the two box plots in ``out``.

    Args:
        results: The evaluated runs.
        out: The folder (created when missing).
        held_out: Fold number -> the acquisitions it holds out. When the runs'
            folds hold out more than one environment (``todo split --test-env
            all``), ``results.md`` also gets a table per configuration and
            held-out environment, naming each environment's folds, and its
            per-run table names each run's held-out acquisition.
    """
    rows = [r.to_dict() for r in results]
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    configs = sorted({(r["nf"], r["nr"]) for r in rows})
    lines = [
        "| Nf | Nr | folds | MSE q1 | MSE median | MSE q3 | MSE spread | RMSE median (deg/s) "
        "| normalised MSE median | baseline RMSE median | calibrated baseline RMSE median |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for nf, nr in configs:
        sel = [r for r in rows if (r["nf"], r["nr"]) == (nf, nr)]
        mse = [r["mse"] for r in sel]
        q1, med, q3 = _quartiles(mse)
        lines.append(
            f"| {nf} | {nr} | {len(sel)} | {q1:.1f} | {med:.1f} | {q3:.1f} | "
            f"{max(mse) - min(mse):.1f} | {statistics.median(r['rmse'] for r in sel):.2f} | "
            f"{statistics.median(r['mse_normalized'] for r in sel):.5f} | "
            f"{statistics.median(r['baseline_rmse'] for r in sel):.2f} | "
            f"{statistics.median(r['baseline_calibrated_rmse'] for r in sel):.2f} |"
        )
    held = {k: tuple(ids) for k, ids in (held_out or {}).items()}
    env = {k: held_out_environment(ids) for k, ids in held.items()}
    if len({env.get(r["fold"], "?") for r in rows}) > 1:
        lines += _environment_table(rows, configs, env)
        lines += [
            "",
            "| Nf | Nr | fold | held out | MSE | RMSE | normalised MSE | baseline RMSE "
            "| calibrated baseline RMSE | baseline gain |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['nf']} | {r['nr']} | {r['fold']} | {', '.join(held.get(r['fold'], ('?',)))} | "
            f"{r['mse']:.1f} | {r['rmse']:.2f} | {r['mse_normalized']:.5f} | "
            f"{r['baseline_rmse']:.2f} | {r['baseline_calibrated_rmse']:.2f} | "
            f"{r['baseline_gain']:.4f} |"
            for r in rows
        ]
    else:  # the folds of one environment (the paper's garden folds): as ever
        lines += [
            "",
            "| Nf | Nr | fold | MSE | RMSE | normalised MSE | baseline RMSE "
            "| calibrated baseline RMSE | baseline gain |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['nf']} | {r['nr']} | {r['fold']} | {r['mse']:.1f} | {r['rmse']:.2f} | "
            f"{r['mse_normalized']:.5f} | {r['baseline_rmse']:.2f} | "
            f"{r['baseline_calibrated_rmse']:.2f} | {r['baseline_gain']:.4f} |"
            for r in rows
        ]
    plots = _box_plots(rows, out)
    if any(r["latency_ms_onnx_int8"] is not None for r in rows):
        lines += _compute_table(rows, configs)
        plots.append(_compute_plot(rows, configs, out))
    md_path = out / "results.md"
    md_path.write_text("\n".join(lines) + "\n")
    return [csv_path, md_path, *plots]


def _compute_table(rows: list[dict[str, Any]], configs: list[tuple[int, int]]) -> list[str]:
    """``results.md``'s compute against precision (``todo sweep --edge``): per
    configuration, its cost and its median RMSE in fp32 and int8, the baseline last."""
    lines = [
        "",
        "Compute against precision (batch-1 latency per estimate on this CPU, one thread, "
        "median ms; RMSE medians over folds, deg/s):",
        "",
        "| model | Nf | Nr | params | MACs | torch ms | ONNX fp32 ms | ONNX int8 ms "
        "| RMSE median | int8 RMSE median |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for nf, nr in configs:
        sel = [r for r in rows if (r["nf"], r["nr"]) == (nf, nr)]
        r0 = sel[0]
        lines.append(
            f"| {r0['model']} | {nf} | {nr} | {r0['params']:,} | {r0['macs']:,} | "
            f"{r0['latency_ms_torch']:.2f} | {r0['latency_ms_onnx_fp32']:.2f} | "
            f"{r0['latency_ms_onnx_int8']:.2f} | "
            f"{statistics.median(r['rmse'] for r in sel):.2f} | "
            f"{statistics.median(r['rmse_int8'] for r in sel):.2f} |"
        )
    for n in sorted({max(nf, 2) for nf, _ in configs}):
        sel = [r for r in rows if max(r["nf"], 2) == n]
        lines.append(
            f"| phase correlation, calibrated | {n} | 1 | 0 | - | "
            f"{sel[0]['latency_ms_baseline']:.2f} (numpy) | - | - | "
            f"{statistics.median(r['baseline_calibrated_rmse'] for r in sel):.2f} | - |"
        )
    return lines


def _compute_plot(rows: list[dict[str, Any]], configs: list[tuple[int, int]], out: Path) -> Path:
    """``precision-vs-compute.png``: median RMSE against MACs per estimate (a point per
    configuration, fp32 and int8) and against the batch-1 latency, the calibrated
    baseline's latency and error marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for nf, nr in configs:
        sel = [r for r in rows if (r["nf"], r["nr"]) == (nf, nr)]
        macs = sel[0]["macs"]
        fp32 = statistics.median(r["rmse"] for r in sel)
        int8 = statistics.median(r["rmse_int8"] for r in sel)
        label = f"Nf{nf} Nr{nr}"
        left.scatter([macs], [fp32], color="C0")
        left.scatter([macs], [int8], facecolors="none", edgecolors="C1")
        left.annotate(label, (macs, fp32), fontsize=7, xytext=(3, 3), textcoords="offset points")
        right.scatter([sel[0]["latency_ms_onnx_fp32"]], [fp32], color="C0")
        right.scatter([sel[0]["latency_ms_onnx_int8"]], [int8], facecolors="none", edgecolors="C1")
        right.annotate(
            label,
            (sel[0]["latency_ms_onnx_fp32"], fp32),
            fontsize=7,
            xytext=(3, 3),
            textcoords="offset points",
        )
    base = statistics.median(r["baseline_calibrated_rmse"] for r in rows)
    left.axhline(base, color="C2", linestyle="--", label="calibrated baseline")
    right.scatter(
        [statistics.median(r["latency_ms_baseline"] for r in rows)],
        [base],
        marker="*",
        s=150,
        color="C2",
        label="calibrated baseline (numpy)",
    )
    left.scatter([], [], color="C0", label="model, fp32")
    left.scatter([], [], facecolors="none", edgecolors="C1", label="model, int8 (ONNX)")
    left.set_xscale("log")
    left.set_xlabel("multiply-accumulates per estimate")
    right.set_xscale("log")
    right.set_xlabel("batch-1 latency per estimate, one thread (ms, ONNX Runtime)")
    for ax in (left, right):
        ax.set_ylabel("median RMSE over folds (deg/s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Compute against precision (simulated data)")
    fig.tight_layout()
    path = out / "precision-vs-compute.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _environment_table(
    rows: list[dict[str, Any]], configs: list[tuple[int, int]], env: Mapping[int, str]
) -> list[str]:
    """``results.md``'s table per configuration and held-out environment."""
    lines = [
        "",
        "| Nf | Nr | held out | folds | MSE median | RMSE median (deg/s) "
        "| normalised MSE median | baseline RMSE median | calibrated baseline RMSE median |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for nf, nr in configs:
        per: dict[str, list[dict[str, Any]]] = {}
        for r in sorted((r for r in rows if (r["nf"], r["nr"]) == (nf, nr)), key=_fold):
            per.setdefault(env.get(r["fold"], "?"), []).append(r)
        for e, sel in per.items():
            folds = ", ".join(str(r["fold"]) for r in sel)
            lines.append(
                f"| {nf} | {nr} | {e} | {folds} | "
                f"{statistics.median(r['mse'] for r in sel):.1f} | "
                f"{statistics.median(r['rmse'] for r in sel):.2f} | "
                f"{statistics.median(r['mse_normalized'] for r in sel):.5f} | "
                f"{statistics.median(r['baseline_rmse'] for r in sel):.2f} | "
                f"{statistics.median(r['baseline_calibrated_rmse'] for r in sel):.2f} |"
            )
    return lines


def _fold(row: dict[str, Any]) -> int:
    return int(row["fold"])


def _box_plots(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name, key, fixed, label in (
        ("nf", "nf", ("nr", 1), "Nf (Nr = 1)"),
        ("nr", "nr", ("nf", 3), "Nr (Nf = 3)"),
    ):
        sel = [r for r in rows if r[fixed[0]] == fixed[1]]
        values = sorted({r[key] for r in sel})
        if not values:
            continue
        data = [[r["mse"] for r in sel if r[key] == v] for v in values]
        fig, ax = plt.subplots(figsize=(5, 3.5), dpi=100)
        ax.boxplot(data, medianprops={"color": "red"})
        ax.set_xticks(range(1, len(values) + 1), [str(v) for v in values])
        base = statistics.median(r["baseline_mse"] for r in sel)
        ax.axhline(base, ls="--", color="gray", label=f"baseline median ({base:.1f})")
        ax.set_xlabel(label)
        ax.set_ylabel("test MSE ((deg/s)^2)")
        ax.set_title(f"{len(data[0])}-fold test MSE by {label} (simulated)", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / f"box-{name}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


@dataclass(frozen=True)
class SweepReport:
    """What :func:`run_and_evaluate` did: the grid, the rows, the files written."""

    grid: list[tuple[int, int, int]]
    rows: list[SweepRow]
    written: list[Path]
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        """``todo sweep --json``."""
        return {
            "runs": len(self.grid),
            "seconds": round(self.seconds, 1),
            "written": [str(p) for p in self.written],
            "results": [r.to_dict() for r in self.rows],
        }


def run_and_evaluate(
    config: SweepConfig,
    *,
    show_progress: bool = False,
    on_run: Callable[[RunDone], None] | None = None,
    on_estimate: Callable[[float, int], None] | None = None,
) -> SweepReport:
    """``todo sweep``: :func:`run_sweep`, then every run evaluated beside the baseline
    (:func:`collect_results`) and the results written to ``RUNS/sweep``
    (:func:`write_results`).

    Raises:
        SweepError: as :func:`run_sweep`.
        TrainingError: a run cannot be trained, resumed or evaluated.
    """
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import read_folds

    t0 = time.perf_counter()
    grid = run_sweep(config, show_progress=show_progress, on_run=on_run, on_estimate=on_estimate)
    rows = collect_results(config.data, config.runs, grid, DeclaredLens(*config.lens), config.model)
    if config.edge:
        rows = edge_columns(config.data, config.runs, rows)
    held_out = {f.fold: f.test for f in read_folds(Manifest.read(config.data), config.data)}
    written = write_results(rows, config.model_runs / "sweep", held_out)
    return SweepReport(grid, rows, written, time.perf_counter() - t0)
