"""``todo train``: the paper's recipe, one run directory per fold.

Adam (lr 1e-3), batch 32, 40 epochs, the reverse Huber loss, target speed /
200, a fixed seed; how the loop is built and why: docs/training.md. The run
directory's files are read and written by :mod:`thermal_odometry_cli.model.checkpoint`.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from thermal_odometry_cli import __version__
from thermal_odometry_cli.dataset.schema import AcquisitionRecord, Manifest
from thermal_odometry_cli.model.checkpoint import (
    CHECKPOINT_FILE,
    RUN_FILE,
    TrainingError,
    fingerprint,
    load_checkpoint,
    read_run_info,
    run_dir,
    save_checkpoint,
    write_run_info,
)
from thermal_odometry_cli.training.augment import Augmenter

log = logging.getLogger(__name__)

NF_MIN_REASON = (
    "--nf must be at least 2: the speed is read from how the scene moves between "
    "frames, and a single frame holds none of that (only its motion blur); the "
    "phase-correlation baseline beside every evaluation needs two frames too"
)
DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("fp32", "bf16")
# Recipe keys added after the first runs were made: left out of the recipe while
# at their default, so a run made before they existed is still the same run.
_LATER_KEYS: dict[str, Any] = {
    "precision": "fp32",
    "augment": False,
    "model": "paper",
    "inner_val": False,
    "inner_val_offset": 1,
    "every_frame": False,
    "model_options": {},
    "refit_gain": False,
}


@dataclass(frozen=True)
class TrainConfig:
    """One training run (one fold).

    Attributes:
        data: Dataset directory (with folds: ``todo split``).
        runs: Where run directories go.
        nf: Frames per window (1..10).
        nr: Resolution factor (1..4).
        fold: Which fold (1..N).
        epochs, batch_size, lr, seed: The recipe.
        threads: Torch threads (default: the machine's cores).
        device: ``auto`` (CUDA when present), ``cpu`` or ``cuda``. Not part of
            the recipe: a run finished on one device is not redone on another.
        precision: ``fp32`` (the paper's) or ``bf16`` (autocast; part of the recipe).
        augment: Physically valid augmentation (:mod:`.augment`; not the
            paper's, part of the recipe).
        resume: Continue an interrupted run instead of refusing it.
        model: Which model (:data:`~thermal_odometry_cli.model.zoo.MODELS`; the paper's
            CNN, ``paper``, by default; part of the recipe and of the run directory).
        model_options: The model's architecture settings other than its defaults
            (:data:`~thermal_odometry_cli.model.names.MODEL_OPTIONS`, e.g.
            ``{"max_shift": 24}``; part of the recipe, recorded in the checkpoint).
        inner_val: Hold out, from the fold's training acquisitions, one of every
            environment that has several (the one just before the fold's held-out
            acquisition in its environment, the last elsewhere:
            :func:`inner_validation_split`), train
            on the others, and record the RMSE on the held-out ones after every epoch:
            the number to choose hyperparameters by, which never sees the fold's
            test acquisitions (part of the recipe).
        inner_val_offset: With ``inner_val``, which training acquisition of the fold's
            own environment is held out: the ``n``-th before its held-out one, counted
            cyclically (1, the default: the one just before). Inner runs with offsets 1
            and 2 validate on two different acquisitions of that environment, so a
            choice can be scored on both (part of the recipe).
        every_frame: Train on a window at every frame, accelerations and reversals
            included, labelled from the servo's angle track
            (:func:`~thermal_odometry_cli.dataset.windows.every_frame_windows`)
            instead of the segments' windows and speeds (part of the recipe).
        refit_gain: After the last epoch, a ``shift`` model's learned gain curve set
            flat and its gain fitted by the calibrated baseline's robust least squares
            on the segment windows of the acquisitions it was trained on
            (:func:`.gain.refit_gain`; part of the recipe). With ``inner_val``, the
            inner validation's RMSE is recorded again after it.
    """

    data: Path = Path("data")
    runs: Path = Path("runs")
    nf: int = 3
    nr: int = 1
    fold: int = 1
    epochs: int = 40
    batch_size: int = 32
    lr: float = 1e-3
    seed: int = 0
    threads: int | None = None
    device: str = "auto"
    precision: str = "fp32"
    augment: bool = False
    resume: bool = False
    model: str = "paper"
    inner_val: bool = False
    inner_val_offset: int = 1
    every_frame: bool = False
    model_options: dict[str, int] = field(default_factory=dict)
    refit_gain: bool = False

    def __post_init__(self) -> None:
        from thermal_odometry_cli.dataset.windows import check_nf_nr
        from thermal_odometry_cli.model.names import model_problem, options_problem

        problem = model_problem(self.model) or options_problem(self.model, self.model_options)
        if problem:
            raise TrainingError(problem)

        if self.refit_gain and self.model != "shift":
            raise TrainingError(
                f"--refit-gain refits the gain curve of --model shift; --model {self.model} "
                "has none"
            )
        if self.inner_val_offset < 1 or (self.inner_val_offset > 1 and not self.inner_val):
            raise TrainingError("--inner-val-offset must be >= 1 and needs --inner-val")
        check_nf_nr(self.nf, self.nr)
        if self.nf < 2:
            raise TrainingError(NF_MIN_REASON)
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0 or self.fold < 1:
            raise TrainingError("--epochs, --batch-size, --fold must be >= 1 and --lr > 0")
        if self.device not in DEVICES:
            raise TrainingError(
                f"--device must be one of {', '.join(DEVICES)}, got {self.device!r}"
            )
        if self.precision not in PRECISIONS:
            raise TrainingError(
                f"--precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            )

    @property
    def run_dir(self) -> Path:
        return run_dir(self.runs, self.nf, self.nr, self.fold, self.model)

    def recipe(self) -> dict[str, Any]:
        """What makes two runs the same run (paths, device and resume left out)."""
        return {
            k: v
            for k, v in asdict(self).items()
            if k not in ("data", "runs", "device", "resume") and _LATER_KEYS.get(k, object()) != v
        }


def describe_difference(info: dict[str, Any], recipe: dict[str, Any], fp: str) -> str:
    """What differs between a run's ``run.json`` and a new recipe and data fingerprint.

    Example: ``"epochs: 40 in the run, 10 now; lr: 0.001 in the run, 0.01 now"``.
    """
    old = info.get("recipe") or {}
    diffs = [
        f"{k}: {old.get(k, 'unset')} in the run, {recipe.get(k, 'unset')} now"
        for k in sorted(set(old) | set(recipe))
        if old.get(k) != recipe.get(k)
    ]
    if info.get("data_fingerprint") != fp:
        diffs.append(f"the data differs from {info.get('data', 'the data it was trained on')}")
    return "; ".join(diffs) or "nothing recorded differs"


@dataclass
class RunResult:
    """One finished run: where it is, its losses, and whether it was trained now."""

    run_dir: Path
    epochs_done: int
    losses: list[float] = field(default_factory=list)
    n_windows: int = 0
    params: int = 0
    seconds: float = 0.0
    skipped: bool = False
    fold: int = field(kw_only=True)
    inner_val_rmse: list[float] = field(default_factory=list, kw_only=True)
    inner_val_rmse_by_env: dict[str, list[float]] = field(default_factory=dict, kw_only=True)
    gain_refit: dict[str, Any] = field(default_factory=dict, kw_only=True)

    def to_dict(self) -> dict[str, Any]:
        """One run of ``todo train --json`` (no seconds for a run finished before)."""
        return {
            "fold": self.fold,
            "run_dir": str(self.run_dir),
            "skipped": self.skipped,
            "epochs": self.epochs_done,
            "windows": self.n_windows,
            "params": self.params,
            "loss_first": self.losses[0],
            "loss_last": self.losses[-1],
            "seconds": None if self.skipped else round(self.seconds, 3),
            **({"inner_val_rmse": self.inner_val_rmse} if self.inner_val_rmse else {}),
            **(
                {"inner_val_rmse_by_environment": self.inner_val_rmse_by_env}
                if self.inner_val_rmse_by_env
                else {}
            ),
            **({"gain_refit": self.gain_refit} if self.gain_refit else {}),
        }


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cuda`` without one is an error.

    Raises:
        TrainingError: ``cuda`` asked for and none is visible.
    """
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise TrainingError(
            f"--device cuda: torch {torch.__version__} sees no CUDA GPU "
            f"(built for CUDA {torch.version.cuda or 'none: a CPU-only build'}); "
            "use --device cpu or auto"
        )
    return device


def set_threads(threads: int | None) -> int:
    import torch

    n = threads or os.cpu_count() or 1
    torch.set_num_threads(n)
    return n


@contextmanager
def denormals_flushed() -> Iterator[None]:
    """Treat float32 denormals as zero on the CPU (FTZ/DAZ) inside the block.

    Training makes denormals, which the CPU handles slowly and which are too
    small to move a weight (docs/training.md; the numbers: docs/benchmarks.md).
    The mode is per thread: it covers this thread and torch's worker threads
    started inside the block; it is turned off again on this thread on the way out.
    """
    import torch

    on = torch.set_flush_denormal(True)  # False where the CPU cannot
    try:
        yield
    finally:
        if on:
            torch.set_flush_denormal(False)


def inner_validation_split(
    manifest: Manifest, train_ids: list[str], held_out: Sequence[str] = (), offset: int = 1
) -> tuple[list[str], list[str]]:
    """``(fit, validation)``: the training acquisitions split by acquisition for choosing
    hyperparameters. In every environment with at least two among ``train_ids``, one is
    held out for validation: in the environment of the fold's own held-out acquisition
    (``held_out``), the training one just before it by index, counted cyclically (the
    last when the fold holds out the first), or with ``offset`` n the n-th before it;
    elsewhere the last. The folds of one environment thus validate on different
    acquisitions, and a selection made over several folds, or over several offsets of
    one fold, sees several. Fit is the rest. Both come from ``train_ids`` alone
    (``held_out`` gives only environments and indices, no frames), so nothing the fold
    holds out can reach them.

    Raises:
        TrainingError: no environment has two training acquisitions (nothing to hold
            out), or ``offset`` exceeds the training acquisitions of the fold's own.
    """
    by_env: dict[str, list[AcquisitionRecord]] = {}
    for a in manifest.acquisitions:
        if a.id in train_ids:
            by_env.setdefault(a.environment, []).append(a)
    held = {a.environment: a.index for a in manifest.acquisitions if a.id in held_out}

    def pick(env: str, accs: list[AcquisitionRecord]) -> str:
        if env not in held:
            return max(accs, key=lambda a: a.index).id
        # newest first, those before the held-out one, then (cyclically) those after it
        order = sorted(accs, key=lambda a: (a.index > held[env], -a.index))
        if offset > len(order):
            raise TrainingError(
                f"--inner-val-offset {offset}: the fold has only {len(order)} training "
                f"acquisitions of {env}"
            )
        return order[offset - 1].id

    val = sorted(pick(env, accs) for env, accs in by_env.items() if len(accs) > 1)
    if not val:
        raise TrainingError(
            "--inner-val needs an environment with at least 2 training acquisitions "
            "(one is held out for validation); this fold has none"
        )
    return [i for i in train_ids if i not in val], val


def prepare(config: TrainConfig, train_ids: list[str]) -> tuple[Any, Any, Any]:
    """The training windows (normalised), their labels and the normalisation."""
    from thermal_odometry_cli.dataset.windows import Normalisation

    w = _windows(config, train_ids)
    if len(w.y) == 0:
        raise TrainingError(f"fold {config.fold} has no training windows at Nf={config.nf}")
    norm = Normalisation.fit(w.x)
    return norm.apply(w.x), w.y, norm


def train(
    config: TrainConfig,
    *,
    show_progress: bool = False,
    on_estimate: Callable[[Estimate], None] | None = None,
) -> RunResult:
    """Train one fold (or finish an interrupted run with ``resume``).

    ``on_estimate`` is called once before the first epoch with how long the
    epochs left will take, timed on a few steps of a copy of the model (the run
    itself is untouched: same weights with or without it).

    Raises:
        TrainingError: the run exists (without ``resume``), or was made with
            another recipe or other data.
        DatasetError: no folds, or no such fold.
    """
    import torch

    from thermal_odometry_cli.dataset.split import fold
    from thermal_odometry_cli.model.cnn import TARGET_SCALE, count_parameters
    from thermal_odometry_cli.model.zoo import arch, build_model
    from thermal_odometry_cli.progress import progress_bar

    out = config.run_dir
    device = torch.device(resolve_device(config.device))  # before any work: fail fast
    manifest = Manifest.read(config.data)
    split = fold(manifest, config.fold, config.data)
    train_ids, test_ids = list(split.train), list(split.test)
    # the fingerprint needs only the manifest: a finished run is skipped without
    # loading a frame
    fp = fingerprint(manifest, train_ids)
    fit_ids, val_ids = (
        inner_validation_split(manifest, train_ids, test_ids, config.inner_val_offset)
        if config.inner_val
        else (train_ids, [])
    )
    state: dict[str, Any] | None = None
    losses: list[float] = []
    epoch_seconds: list[float] = []  # wall time of each epoch (timing, not part of the run)
    info = read_run_info(out)
    has_checkpoint = (out / CHECKPOINT_FILE).exists()
    if info is None and has_checkpoint:
        raise TrainingError(
            f"{out} holds a {CHECKPOINT_FILE} but no {RUN_FILE}, so what made it is unknown; "
            f"not overwriting it: move it away or train into another --runs"
        )
    if info is not None and not has_checkpoint:
        raise TrainingError(
            f"{out} holds a {RUN_FILE} but its {CHECKPOINT_FILE} is missing: the run cannot be "
            f"used or resumed; remove {out} to train it again"
        )
    if info is not None:
        held = info.get("inner_validation", {}).get("acquisitions", val_ids)
        if config.inner_val and held != val_ids:  # another offset, or an older split
            asked = "--inner-val" + (
                f" --inner-val-offset {config.inner_val_offset}"
                if config.inner_val_offset != 1
                else ""
            )
            raise TrainingError(
                f"{out} validated on {', '.join(held)}, where {asked} holds out "
                f"{', '.join(val_ids)} (another offset, or a split from before it rotated); "
                f"cannot skip or resume it: train into another --runs"
            )
        same = info.get("recipe") == config.recipe() and info.get("data_fingerprint") == fp
        refitted = not config.refit_gain or "gain_refit" in info  # the last step done
        if info.get("epochs_done") == config.epochs and same and refitted:
            return RunResult(
                out,
                config.epochs,
                info["losses"],
                info["n_windows"],
                info["params"],
                skipped=True,
                fold=config.fold,
                inner_val_rmse=list(info.get("inner_validation", {}).get("rmse", [])),
                inner_val_rmse_by_env=dict(
                    info.get("inner_validation", {}).get("rmse_by_environment", {})
                ),
                gain_refit=_refit_record(info),
            )
        if not config.resume:
            raise TrainingError(
                f"{out} holds a run already, not overwriting (use --resume to continue it, "
                "or another --runs)"
            )
        if not same:
            raise TrainingError(
                f"{out} was trained with another recipe or on other data "
                f"({describe_difference(info, config.recipe(), fp)}); cannot resume it: "
                "train it with its own settings, or into another --runs"
            )
        state = load_checkpoint(out / CHECKPOINT_FILE)
        losses = list(info["losses"])
        epoch_seconds = list(info.get("epoch_seconds", []))

    x_np, y_np, norm = prepare(config, fit_ids)
    val = _validation_windows(config, val_ids, norm) if val_ids else None
    val_rmse: list[float] = list((info or {}).get("inner_validation", {}).get("rmse", []))
    val_by_env: dict[str, list[float]] = {
        k: list(v)
        for k, v in (info or {}).get("inner_validation", {}).get("rmse_by_environment", {}).items()
    }
    # before torch starts its worker threads, so that they inherit the mode
    with denormals_flushed():
        threads = set_threads(config.threads)
        if device.type == "cuda":
            torch.backends.cudnn.deterministic = True
            torch.backends.cudnn.benchmark = False
        torch.manual_seed(config.seed)
        pattern = manifest.sensor.reading_pattern
        model = build_model(config.model, config.nf, config.nr, pattern, config.model_options).to(
            device
        )
        opt = make_optimizer(model, config.lr)
        gen = torch.Generator().manual_seed(config.seed)
        start_epoch = 0
        if state is not None:
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            gen.set_state(state["generator"])
            start_epoch = int(state["epoch"])
        x = torch.from_numpy(x_np).to(device).contiguous(memory_format=torch.channels_last)
        y = torch.from_numpy(y_np / TARGET_SCALE).to(device)
        bf16 = config.precision == "bf16"
        n = len(y)
        aug = Augmenter(y, manifest.sensor.reading_pattern) if config.augment else None
        out.mkdir(parents=True, exist_ok=True)
        bar = progress_bar(
            total=config.epochs,
            desc=f"train fold {config.fold}",
            unit="epoch",
            enabled=show_progress,
        )
        bar.update(start_epoch)
        run_info = {
            "software": f"thermal-odometry-cli {__version__}",
            "torch": torch.__version__,
            "recipe": config.recipe(),
            "data": str(config.data),
            "data_fingerprint": fp,
            "train_acquisitions": train_ids,
            "test_acquisitions": test_ids,
            **({"fit_acquisitions": fit_ids} if val_ids else {}),
            "normalisation": {"per_window_mean_removed": True, "scale": norm.scale},
            "n_windows": n,
            "params": count_parameters(model),
            **(
                {"arch": arch(config.model, pattern, config.model_options)}
                if config.model != "paper"
                else {}
            ),
            "threads": threads,
            "device": device.type,
        }
        if val is not None and val_rmse:  # resumed: the epochs' record so far
            run_info["inner_validation"] = {
                "acquisitions": val_ids,
                "rmse": val_rmse,
                "rmse_by_environment": val_by_env,
            }
        if on_estimate is not None and start_epoch < config.epochs:
            per_step = time_steps(model, config.lr, x, y, config.batch_size, bf16=bf16, aug=aug)
            steps = -(-n // config.batch_size) * (config.epochs - start_epoch)
            on_estimate(Estimate(config.fold, config.epochs - start_epoch, n, per_step * steps))
        t0 = time.perf_counter()
        model.train()
        for epoch in range(start_epoch, config.epochs):
            t_epoch = time.perf_counter()
            perm = torch.randperm(n, generator=gen)
            plan = (aug, aug.plan(n, gen)) if aug is not None else None
            losses.append(
                run_epoch(model, opt, x, y, perm, config.batch_size, bf16=bf16, augment=plan)
            )
            if not math.isfinite(losses[-1]):  # diverged: keep the last finite epoch on disk
                raise TrainingError(
                    f"fold {config.fold}: the loss became {losses[-1]} in epoch {epoch + 1} "
                    f"(training diverged); lower --lr (it is {config.lr:g}); the run keeps "
                    f"its last finite epoch ({epoch})"
                )
            epoch_seconds.append(round(time.perf_counter() - t_epoch, 3))
            bar.update(1)
            bar.set_postfix_str(f"loss {losses[-1]:.5f}")
            if val is not None:
                overall, by_env = _rmse(model, *val)
                val_rmse.append(overall)
                for env, r in by_env.items():
                    val_by_env.setdefault(env, []).append(r)
                run_info["inner_validation"] = {
                    "acquisitions": val_ids,
                    "rmse": val_rmse,
                    "rmse_by_environment": val_by_env,
                }
                bar.set_postfix_str(f"loss {losses[-1]:.5f}, inner val {val_rmse[-1]:.2f} deg/s")
            _save(out, model, opt, gen, epoch + 1, losses, epoch_seconds, run_info)
        bar.close()
        if config.refit_gain:
            _refit(config, fit_ids, model, norm.scale, val, run_info)
            _save(out, model, opt, gen, config.epochs, losses, epoch_seconds, run_info)
        return RunResult(
            out,
            config.epochs,
            losses,
            n,
            count_parameters(model),
            time.perf_counter() - t0,
            fold=config.fold,
            inner_val_rmse=val_rmse,
            inner_val_rmse_by_env=val_by_env,
            gain_refit=_refit_record(run_info),
        )


def _refit_record(info: dict[str, Any]) -> dict[str, Any]:
    """``refit_gain``'s gain, and the inner validation's RMSE after it where there is one
    (empty without ``refit_gain``)."""
    if "gain_refit" not in info:
        return {}
    after = info.get("inner_validation", {}).get("refitted", {})
    return {"gain": info["gain_refit"]["gain"], **({"inner_val": after} if after else {})}


def _refit(
    config: TrainConfig,
    fit_ids: list[str],
    model: Any,
    scale: float,
    val: tuple[Any, Any, Any] | None,
    run_info: dict[str, Any],
) -> None:
    """``refit_gain``: the gain refitted on each training acquisition's segment windows
    (on the CPU), recorded in ``run_info`` with the inner validation's RMSE after it."""
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.windows import make_windows
    from thermal_odometry_cli.training.gain import refit_gain

    device = next(model.parameters()).device
    model.cpu().eval()

    def windows() -> Iterator[tuple[Any, Any]]:
        for a in fit_ids:
            w = make_windows(
                load_frames(config.data, acquisitions=[a], pixels="celsius"), config.nf, config.nr
            )
            yield w.x, w.y

    fit = refit_gain(model, scale, windows())
    model.to(device)
    run_info["gain_refit"] = {
        "gain": fit.gain,
        "n_outliers": fit.n_outliers,
        "acquisitions": list(fit_ids),
    }
    if val is not None:
        overall, by_env = _rmse(model, *val)
        run_info["inner_validation"]["refitted"] = {"rmse": overall, "rmse_by_environment": by_env}


def _windows(config: TrainConfig, ids: list[str]) -> Any:
    """The windows of acquisitions ``ids``: the segments' (the paper's), or with
    ``every_frame`` one at every frame, labelled from the angle track."""
    return _windows_and_envs(config, ids)[0]


def _windows_and_envs(config: TrainConfig, ids: list[str]) -> tuple[Any, Any]:
    """:func:`_windows`, and the environment of each window's acquisition."""
    import numpy as np

    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.windows import every_frame_windows, make_windows

    frames = load_frames(config.data, acquisitions=ids, pixels="celsius")
    if config.every_frame:
        fps = Manifest.read(config.data).sensor.fps
        w = every_frame_windows(frames, config.nf, config.nr, fps)
    else:
        w = make_windows(frames, config.nf, config.nr)
    return w, np.asarray(frames.environments)[w.acquisition]


def _validation_windows(config: TrainConfig, val_ids: list[str], norm: Any) -> tuple[Any, Any, Any]:
    """The inner validation windows (normalised as the training windows), their labels
    and each one's environment."""
    w, envs = _windows_and_envs(config, val_ids)
    return norm.apply(w.x), w.y, envs


def _rmse(
    model: Any, x: Any, y: Any, groups: Any = None, batch: int = 1024
) -> tuple[float, dict[str, float]]:
    """The model's RMSE (deg/s) on normalised windows ``x``, overall and by ``groups``
    (e.g. each window's environment); leaves it in training mode."""
    import numpy as np
    import torch

    from thermal_odometry_cli.model.cnn import TARGET_SCALE

    device = next(model.parameters()).device
    model.eval()
    with torch.no_grad():
        pred = np.concatenate(
            [
                model(torch.from_numpy(x[i : i + batch]).to(device)).float().cpu().numpy()
                for i in range(0, len(x), batch)
            ]
        )
    model.train()
    sq = (pred * TARGET_SCALE - y) ** 2
    by = (
        {}
        if groups is None
        else {
            str(g): float(np.sqrt(np.mean(sq[groups == g]))) for g in sorted(set(groups.tolist()))
        }
    )
    return float(np.sqrt(np.mean(sq))), by


@dataclass(frozen=True)
class Estimate:
    """How long a run's epochs left will take, from a few timed steps."""

    fold: int
    epochs: int
    windows: int
    seconds: float


def time_steps(
    model: Any,
    lr: float,
    x: Any,
    y: Any,
    batch_size: int,
    *,
    bf16: bool = False,
    aug: Augmenter | None = None,
    warmup: int = 3,
    steps: int = 12,
) -> float:
    """Seconds per optimisation step, timed on a copy of ``model`` with its own
    optimizer and generator: the real run's weights, optimizer and draws are untouched."""
    import copy

    import torch

    twin = copy.deepcopy(model)
    twin.train()
    opt = make_optimizer(twin, lr)
    k = min(len(y), batch_size * (warmup + steps))
    perm = torch.arange(k)
    gen = torch.Generator().manual_seed(0)
    plan = (aug, aug.plan(len(y), gen)) if aug is not None else None
    run_epoch(twin, opt, x, y, perm[: batch_size * warmup], batch_size, bf16=bf16, augment=plan)
    timed = perm[batch_size * warmup :]
    if len(timed) == 0:
        timed = perm
    t = time.perf_counter()
    run_epoch(twin, opt, x, y, timed, batch_size, bf16=bf16, augment=plan)
    return (time.perf_counter() - t) / -(-len(timed) // batch_size)


def make_optimizer(model: Any, lr: float) -> Any:
    """Adam, fused where this torch can (one kernel for all parameters)."""
    import torch

    try:
        return torch.optim.Adam(model.parameters(), lr=lr, fused=True)
    except (RuntimeError, TypeError):  # fused Adam needs a recent torch on CPU
        return torch.optim.Adam(model.parameters(), lr=lr)


def run_epoch(
    model: Any,
    opt: Any,
    x: Any,
    y: Any,
    perm: Any,
    batch_size: int,
    *,
    bf16: bool = False,
    augment: tuple[Augmenter, dict[str, Any]] | None = None,
) -> float:
    """One epoch in ``perm``'s order; the mean berHu loss over the windows.

    The whole inner loop of training: batches are slices of one in-memory
    tensor (``x`` channels_last, on the model's device), no per-sample Python
    work, and the loss is summed on the device in float64 (no host sync per step).
    ``augment``: an :class:`~.augment.Augmenter` and its plan for this epoch.
    """
    import torch

    from thermal_odometry_cli.model.loss import berhu

    device = x.device
    perm = perm.to(device)
    total = torch.zeros((), dtype=torch.float64, device=device)
    for i in range(0, len(perm), batch_size):
        idx = perm[i : i + batch_size]
        opt.zero_grad(set_to_none=True)
        if augment is None:
            xb, yb = x[idx], y[idx]
        else:
            xb, yb = augment[0].apply(x, y, idx, augment[1])
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            pred = model(xb)
        loss = berhu(pred.float(), yb)
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
        total += loss.detach().double() * len(idx)
    return float(total) / len(perm)


def _save(
    out: Path,
    model: Any,
    opt: Any,
    gen: Any,
    epoch: int,
    losses: list[float],
    epoch_seconds: list[float],
    run_info: dict[str, Any],
) -> None:
    """Write the checkpoint, then ``run.json`` (which says the epoch is done), atomically."""
    save_checkpoint(
        out,
        nf=run_info["recipe"]["nf"],
        nr=run_info["recipe"]["nr"],
        norm_scale=run_info["normalisation"]["scale"],
        epoch=epoch,
        model=model.state_dict(),
        optimizer=opt.state_dict(),
        generator=gen.get_state(),
        arch=run_info.get("arch"),
    )
    info = {
        **run_info,
        "epochs_done": epoch,
        "losses": losses,
        "epoch_seconds": epoch_seconds,
    }
    write_run_info(out, info)
