"""``todo eval`` and ``todo baseline``: predictions on a fold's held-out acquisition."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.reader import Frames, load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import Fold
from thermal_odometry_cli.dataset.split import fold as get_fold
from thermal_odometry_cli.dataset.windows import Windows, make_windows, track_speed
from thermal_odometry_cli.evaluation.bound import window_bounds
from thermal_odometry_cli.evaluation.calibration import ShiftCache
from thermal_odometry_cli.evaluation.estimators import load_estimators
from thermal_odometry_cli.evaluation.metrics import regression_metrics, window_heading_errors
from thermal_odometry_cli.evaluation.remap import DeclaredLens
from thermal_odometry_cli.evaluation.result import (
    BaselineResult,
    EvalResult,
    ModelResult,
    WithBaseline,
)
from thermal_odometry_cli.model.checkpoint import TrainingError, fingerprint
from thermal_odometry_cli.model.names import MODELS

HORIZONS_S = (1.0, 10.0, 60.0)
CALIBRATED_MODEL = "phase-correlation-calibrated"

log = logging.getLogger(__name__)


def _train_mean(data: Path, train: list[str], nf: int) -> float:
    f = load_frames(data, acquisitions=train, pixels="none")
    from thermal_odometry_cli.dataset.windows import window_starts

    return float(np.mean(f.speed_dps[window_starts(f, nf)]))


def _all_windows(frames: Frames, nf: int, nr: int) -> Windows:
    """Windows at every frame (segments or not), for odometry."""
    return make_windows(frames, nf, nr, segments=False)


def _every_frame(
    frames: Frames,
    nf: int,
    allw: Windows,
    speeds: np.ndarray,
    segment_starts: np.ndarray,
    fps: float,
) -> dict[str, Any]:
    """The errors at every frame's window against the angle track's speed
    (:func:`~thermal_odometry_cli.dataset.windows.track_speed`): over all of them, over
    those inside a constant-speed segment, and over the rest (accelerations, reversals)."""
    err = speeds - track_speed(frames, allw.start, nf, fps)
    inside = np.isin(allw.start, segment_starts)

    def rmse(sel: np.ndarray) -> float | None:
        return float(np.sqrt(np.mean(err[sel] ** 2))) if sel.any() else None

    return {
        "n_windows": len(err),
        "rmse": rmse(np.ones(len(err), bool)),
        "mae": float(np.mean(np.abs(err))) if len(err) else None,
        "rmse_in_segments": rmse(inside),
        "n_transitions": int((~inside).sum()),
        "rmse_transitions": rmse(~inside),
    }


def _heading(
    frames: Frames, nf: int, starts: np.ndarray, speeds: np.ndarray, fps: float
) -> dict[str, float]:
    """Rotational odometry over the test acquisition: ``speeds`` of the windows at
    ``starts`` (every frame: :func:`_all_windows`) against the servo's angle."""
    angle = frames.angle_deg.astype(np.float64)
    return window_heading_errors(angle, nf, starts, speeds, fps, HORIZONS_S)


def _metrics(
    data: Path,
    manifest: Manifest,
    f: Fold,
    nf: int,
    nr: int,
    params: int,
    model: str,
    y: np.ndarray,
    pred: np.ndarray,
    bound: np.ndarray | None = None,
) -> dict[str, Any]:
    """The fields of an :class:`EvalResult` for predictions ``pred`` of labels ``y`` on
    fold ``f``, less the heading errors; ``bound``: each window's Cramér-Rao bound."""
    s = manifest.sensor
    m = regression_metrics(
        y,
        pred,
        train_mean=_train_mean(data, list(f.train), nf),
        fov_x_deg=s.fov_deg[0],
        fps=s.fps,
        bound=bound,
    )
    return {
        "fold": f.fold,
        "test_acquisitions": tuple(f.test),
        "nf": nf,
        "nr": nr,
        "params": params,
        "model": model,
        **m,
        "per_speed": tuple(m["per_speed"]),
        "y": y,
        "pred": pred,
    }


def _check_run(
    source: Path,
    trained_on: list[str] | None,
    data_fingerprint: str | None,
    manifest: Manifest,
    test: list[str],
) -> bool | None:
    """Check a model against the data it is evaluated on (what its run.json, or its ONNX
    metadata, says it was trained on).

    Refuses a model trained on an acquisition this fold holds out. Returns whether
    the data under its training acquisitions is the data it was trained on (its
    fingerprint), and logs a warning when it is not; None for a bare checkpoint,
    which has nothing to check against.
    """
    if trained_on is None:
        return None
    leak = sorted(set(trained_on) & set(test))
    if leak:
        raise TrainingError(
            f"{source} was trained on {', '.join(leak)}, which this fold holds out; "
            "evaluate it on the fold it was trained for"
        )
    same = data_fingerprint == fingerprint(manifest, trained_on)
    if not same:
        log.warning(
            "%s was trained on other data than this dataset (its data fingerprint differs); "
            "these numbers do not describe this dataset's fold, unless you meant to test it "
            "on new data",
            source,
        )
    return same


def evaluate_model(data: Path, fold_k: int, checkpoint: Path | Sequence[Path]) -> ModelResult:
    """The metrics contract for a trained model on fold ``fold_k``'s test acquisition.

    Args:
        data: The dataset directory.
        fold_k: The fold.
        checkpoint: A checkpoint, or an ONNX file ``todo export`` wrote (run by ONNX
            Runtime: :func:`~.estimators.load_estimator`); several: their ensemble, the
            mean of their estimates (:func:`~.estimators.ensemble_estimator`).

    Raises:
        TrainingError: the checkpoint cannot be loaded, or its run trained on an
            acquisition this fold holds out, or several that are no ensemble.
        ExportError: the ONNX file cannot be loaded.
        DatasetError: no folds, or no such fold.
    """
    paths = [checkpoint] if isinstance(checkpoint, Path) else [Path(p) for p in checkpoint]
    est = load_estimators(paths)
    nf, nr = est.nf, est.nr
    manifest = Manifest.read(data)
    f = get_fold(manifest, fold_k, data)
    same = [
        _check_run(
            p.parent if p.suffix != ".onnx" else p,
            member.train_acquisitions,
            member.data_fingerprint,
            manifest,
            list(f.test),
        )
        for p, member in zip(paths, est.members or (est,), strict=True)
    ]
    same_data = None if None in same else all(same)
    frames = load_frames(data, acquisitions=list(f.test), pixels="celsius")
    w = make_windows(frames, nf, est.input_nr)
    pred = est.predict_windows(w.x)
    s = manifest.sensor
    bound = window_bounds(data, frames, w.start, nf)
    # a torch run of any model (named "cnn" for the paper's) fills the model's fields
    label = "cnn" if est.name == "cnn" or est.name in MODELS else est.name
    fields = _metrics(data, manifest, f, nf, nr, est.params, label, w.y, pred, bound)
    allw = _all_windows(frames, nf, est.input_nr)
    speeds = est.predict_windows(allw.x)
    return ModelResult(
        **fields,
        heading_rmse_deg=_heading(frames, nf, allw.start, speeds, s.fps),
        every_frame=_every_frame(frames, nf, allw, speeds, w.start, s.fps),
        trained_on_this_data=same_data,
        architecture=est.architecture,
        macs=est.macs,
    )


def evaluate_baseline(
    data: Path,
    fold_k: int,
    nf: int = 3,
    nr: int = 1,
    *,
    lens: DeclaredLens | None = None,
    calibrate: bool = True,
    cache: ShiftCache | None = None,
    show_progress: bool = False,
) -> BaselineResult:
    """The metrics contract for the phase-correlation baseline on the same windows as the
    CNN at (nf, nr), raw and calibrated; the baseline itself works on the windows'
    full-resolution frames.

    Args:
        data: The dataset directory.
        fold_k: The fold; its held-out acquisition is evaluated.
        nf, nr: The CNN's windows (the baseline needs at least 2 frames).
        lens: The lens the calibrated baseline resamples through (default
            ``equal-angle``: no remap); the raw baseline never resamples.
        calibrate: Fit the gain on the fold's training acquisitions and report
            the calibrated baseline beside the raw one (False: raw only).
        cache: Pair shifts of training acquisitions already estimated, shared
            between folds and Nf (:class:`~.calibration.ShiftCache`).
        show_progress: A bar over the training acquisitions while calibrating.

    Raises:
        DatasetError: no folds, no such fold, or a fold that holds an acquisition
            on both sides.
        CalibrationError: the gain cannot be fitted (a leaked fold, no windows).
        BaselineLensError: the declared lens cannot be built for the dataset.
    """
    from thermal_odometry_cli.evaluation.baseline import window_speeds
    from thermal_odometry_cli.evaluation.calibration import calibrate as fit_calibration
    from thermal_odometry_cli.evaluation.remap import equal_angle_remap

    lens = lens or DeclaredLens()
    manifest = Manifest.read(data)
    f = get_fold(manifest, fold_k, data)
    s = manifest.sensor
    # the declared lens is checked before any frame is read
    remap = equal_angle_remap(lens.lens(s.fov_deg)) if calibrate else None
    frames = load_frames(data, acquisitions=list(f.test), pixels="celsius")
    n = max(nf, 2)
    w = make_windows(frames, n, 1)
    assert frames.pixels is not None  # loaded as celsius
    # every frame's window once (for odometry); the segments' windows are among them,
    # and a pair's shift does not depend on the batch it is estimated in
    allw = _all_windows(frames, n, 1)
    chess = s.reading_pattern == "chess"
    every = window_speeds(frames.pixels, allw.start, n, s.fov_deg[0], s.fps, chess=chess)
    at = np.searchsorted(allw.start, w.start)
    pred = every[at]
    bound = window_bounds(data, frames, w.start, n)
    fields = _metrics(data, manifest, f, nf, nr, 0, "phase-correlation", w.y, pred, bound)
    heading = _heading(frames, n, allw.start, every, s.fps)
    fields["every_frame"] = _every_frame(frames, n, allw, every, w.start, s.fps)
    if remap is None:
        return BaselineResult(**fields, heading_rmse_deg=heading)
    c = fit_calibration(data, manifest, f, n, lens, cache=cache, show_progress=show_progress)
    if not remap.identity:
        every = window_speeds(
            frames.pixels, allw.start, n, s.fov_deg[0], s.fps, chess=chess, remap=remap
        )
    every = c.apply(every)
    cal = _metrics(data, manifest, f, nf, nr, 0, CALIBRATED_MODEL, w.y, every[at], bound)
    calibrated = EvalResult(
        **cal,
        heading_rmse_deg=_heading(frames, n, allw.start, every, s.fps),
        every_frame=_every_frame(frames, n, allw, every, w.start, s.fps),
    )
    return BaselineResult(**fields, heading_rmse_deg=heading, calibration=c, calibrated=calibrated)


def evaluate_with_baseline(
    data: Path,
    fold_k: int,
    checkpoint: Path | Sequence[Path],
    plots: Path | None,
    *,
    lens: DeclaredLens | None = None,
    calibrate: bool = True,
    cache: ShiftCache | None = None,
) -> WithBaseline:
    """The CNN's (or an ensemble's: several ``checkpoint``) and the baseline's metrics on
    fold ``fold_k``, their plots in ``plots``
    (None: no plots; :func:`write_plots` draws them later); ``lens``, ``calibrate`` and
    ``cache`` as :func:`evaluate_baseline` takes them."""
    result = evaluate_model(data, fold_k, checkpoint)
    base = evaluate_baseline(
        data, fold_k, result.nf, result.nr, lens=lens, calibrate=calibrate, cache=cache
    )
    both = WithBaseline(result, base)
    if plots is not None:
        write_plots(both, plots)
    return both


def write_plots(both: WithBaseline, out: Path) -> None:
    """``eval-fold-K-pred-vs-true.png`` and ``eval-fold-K-error-by-speed.png`` in ``out``,
    the baseline beside the CNN.

    Raises:
        OSError: ``out`` cannot be written.
    """
    from thermal_odometry_cli.evaluation.report import plot_result

    plot_result(both.result, out, f"eval-fold-{both.result.fold}", baseline=both.baseline)


def write_plots_if_writable(both: WithBaseline, out: Path) -> bool:
    """:func:`write_plots` into a folder that may be read-only (a run's own directory,
    shared or archived): a warning instead of an error, since the metrics do not
    need the plots. Returns whether they were written."""
    try:
        write_plots(both, out)
    except OSError as e:
        where = e.filename or out
        log.warning("no plots: cannot write %s (%s); pass --plots DIR for them", where, e.strerror)
        return False
    return True
