"""What an evaluation returns: typed results, each with the ``--json`` it prints."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from thermal_odometry_cli.evaluation.calibration import Calibration

# what ``todo eval --json`` shows of the baseline beside the model's result
BASELINE_KEYS = (
    "model",
    "n_windows",
    "mse",
    "rmse",
    "mae",
    "mse_normalized",
    "rmse_px",
    "heading_rmse_deg",
)

# what ``todo baseline --json`` shows of the calibrated baseline (the rest is the raw's)
CALIBRATED_KEYS = (
    *BASELINE_KEYS[:-1],
    "rmse_mean_predictor",
    "per_speed",
    "heading_rmse_deg",
)


@dataclass(frozen=True)
class EvalResult:
    """One estimator's predictions on a fold's held-out windows, and their metrics.

    Attributes:
        fold, test_acquisitions: The fold and the acquisitions it holds out.
        nf, nr: The windows (the CNN's Nf and Nr; the baseline's windows are the same).
        params: Model parameters (0 for the baseline).
        model: ``cnn`` or ``phase-correlation``.
        n_windows, mse, rmse, mae, mse_normalized, rmse_px, rmse_mean_predictor:
            The metrics contract (DESIGN.md section 3), from
            :func:`~thermal_odometry_cli.evaluation.metrics.regression_metrics`.
        per_speed: Its errors by |speed|: ``speed``, ``n``, ``rmse``, ``mae``, ``bias``.
        heading_rmse_deg: The odometry's heading error (RMS, deg) by horizon (``"1s"``...).
        y, pred: The windows' labels and predictions (deg/s), for the plots.
        bound_rms: On simulated data, the RMS over the windows of each window's
            Cramér-Rao bound (deg/s; :mod:`~thermal_odometry_cli.evaluation.bound`);
            None on recorded data, whose scene is unknown.
        efficiency: ``rmse / bound_rms`` (1 is the bound; None without a bound).
        every_frame: The errors of the window at every frame of the held-out
            acquisition (the odometry's) against the angle track's speed: ``n_windows``,
            ``rmse``, ``mae``, ``rmse_in_segments``, ``n_transitions`` and
            ``rmse_transitions`` (the windows outside a constant-speed segment:
            accelerations and reversals); None where not computed.
    """

    fold: int
    test_acquisitions: tuple[str, ...]
    nf: int
    nr: int
    params: int
    model: str
    n_windows: int
    mse: float
    rmse: float
    mae: float
    mse_normalized: float
    rmse_px: float
    rmse_mean_predictor: float
    per_speed: tuple[dict[str, Any], ...]
    heading_rmse_deg: dict[str, float]
    y: np.ndarray = field(repr=False, compare=False)
    pred: np.ndarray = field(repr=False, compare=False)
    bound_rms: float | None = field(default=None, kw_only=True)
    efficiency: float | None = field(default=None, kw_only=True)
    every_frame: dict[str, Any] | None = field(default=None, kw_only=True)

    def to_dict(self) -> dict[str, Any]:
        """The result as ``todo baseline --json`` prints it (no arrays); ``bound_rms`` and
        ``efficiency`` only on simulated data (absent, not zero, on a recording)."""
        bound = (
            {"bound_rms": self.bound_rms, "efficiency": self.efficiency}
            if self.bound_rms is not None
            else {}
        )
        return {
            "fold": self.fold,
            "test_acquisitions": list(self.test_acquisitions),
            "nf": self.nf,
            "nr": self.nr,
            "params": self.params,
            "model": self.model,
            "n_windows": self.n_windows,
            "mse": self.mse,
            "rmse": self.rmse,
            "mae": self.mae,
            "mse_normalized": self.mse_normalized,
            "rmse_px": self.rmse_px,
            "rmse_mean_predictor": self.rmse_mean_predictor,
            "per_speed": [dict(p) for p in self.per_speed],
            "heading_rmse_deg": dict(self.heading_rmse_deg),
            **bound,
            **({"every_frame": dict(self.every_frame)} if self.every_frame is not None else {}),
        }


@dataclass(frozen=True)
class ModelResult(EvalResult):
    """A trained model's :class:`EvalResult`, with what its run says about the data.

    Attributes:
        trained_on_this_data: Whether the run's training acquisitions are the data
            it was trained on (its data fingerprint); None for a bare checkpoint.
        architecture: Which model (``todo train --model``: ``paper``, ``corr``).
        macs: Its multiply-accumulates per estimate
            (:func:`~thermal_odometry_cli.model.zoo.count_macs`).
    """

    trained_on_this_data: bool | None
    architecture: str = "paper"
    macs: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The result as ``todo eval --json`` prints it, less the baseline."""
        return {
            **super().to_dict(),
            "architecture": self.architecture,
            "macs": self.macs,
            "trained_on_this_data": self.trained_on_this_data,
        }


@dataclass(frozen=True)
class BaselineResult(EvalResult):
    """The phase-correlation baseline's :class:`EvalResult`, raw, with the same baseline
    calibrated beside it.

    Its own metrics are the raw baseline's: the frames as they are, pixels
    converted by the nominal ``hfov / 32`` and fps, no gain.

    Attributes:
        calibration: The lens remap and the gain fitted on the fold's training
            acquisitions; None when not calibrated (``todo demo``).
        calibrated: The calibrated baseline's result on the same windows; None
            when not calibrated.
    """

    calibration: Calibration | None = None
    calibrated: EvalResult | None = None

    def to_dict(self) -> dict[str, Any]:
        """``todo baseline --json``: the raw result, then ``calibration`` and ``calibrated``
        (the calibrated baseline's metrics)."""
        out = super().to_dict()
        out["calibration"] = None if self.calibration is None else self.calibration.to_dict()
        out["calibrated"] = None if self.calibrated is None else _metrics_only(self.calibrated)
        return out


def _metrics_only(r: EvalResult) -> dict[str, Any]:
    """What differs between a raw and a calibrated baseline on the same fold and windows."""
    d = r.to_dict()
    return {k: d[k] for k in (*CALIBRATED_KEYS, "efficiency", "every_frame") if k in d}


class WithBaseline(NamedTuple):
    """A model's result and the phase-correlation baseline's on the same windows."""

    result: ModelResult
    baseline: BaselineResult

    def to_dict(self) -> dict[str, Any]:
        """``todo eval --json``: the model's result, the baseline's main numbers beside it,
        raw and (``baseline.calibrated``, with ``baseline.calibration``) calibrated."""
        base = self.baseline.to_dict()
        keys = (*BASELINE_KEYS, "efficiency", "every_frame")
        shown = {k: base[k] for k in keys if k in base}
        cal = base.get("calibrated")
        shown["calibrated"] = None if cal is None else {k: cal[k] for k in keys if k in cal}
        shown["calibration"] = base.get("calibration")
        return {**self.result.to_dict(), "baseline": shown}
