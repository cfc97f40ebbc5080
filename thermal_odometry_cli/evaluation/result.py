"""What an evaluation returns: typed results, each with the ``--json`` it prints."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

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

    def to_dict(self) -> dict[str, Any]:
        """The result as ``todo baseline --json`` prints it (no arrays)."""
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
        }


@dataclass(frozen=True)
class ModelResult(EvalResult):
    """A trained model's :class:`EvalResult`, with what its run says about the data.

    Attributes:
        trained_on_this_data: Whether the run's training acquisitions are the data
            it was trained on (its data fingerprint); None for a bare checkpoint.
    """

    trained_on_this_data: bool | None

    def to_dict(self) -> dict[str, Any]:
        """The result as ``todo eval --json`` prints it, less the baseline."""
        return {**super().to_dict(), "trained_on_this_data": self.trained_on_this_data}


class WithBaseline(NamedTuple):
    """A model's result and the phase-correlation baseline's on the same windows."""

    result: ModelResult
    baseline: EvalResult

    def to_dict(self) -> dict[str, Any]:
        """``todo eval --json``: the model's result, the baseline's main numbers beside it."""
        base = self.baseline.to_dict()
        return {**self.result.to_dict(), "baseline": {k: base[k] for k in BASELINE_KEYS}}
