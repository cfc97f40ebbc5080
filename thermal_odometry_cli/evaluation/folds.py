"""``todo eval --fold all``: every fold's result side by side, and the median, like the paper."""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermal_odometry_cli.evaluation.evaluate import (
    evaluate_with_baseline,
    write_plots_if_writable,
)
from thermal_odometry_cli.evaluation.result import WithBaseline
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, TrainingError, run_dir

# the numbers a per-fold table shows (the paper reports their spread over folds)
COLUMNS = ("rmse", "mae", "mse_normalized")


@dataclass(frozen=True)
class FoldsSummary:
    """Every fold's result beside the baseline's, and the median over folds.

    Attributes:
        folds: One result per fold, in fold order.
        median: ``rmse``, ``mae``, ``mse_normalized``, ``baseline_rmse``,
            ``baseline_mse_normalized`` and each heading horizon
            (``heading_rmse_deg``): the median over folds; empty without folds.
    """

    folds: tuple[WithBaseline, ...]
    median: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """``todo eval --fold all --json``: the model's Nf and Nr, the folds, the median."""
        head = {"nf": self.folds[0].result.nf, "nr": self.folds[0].result.nr} if self.folds else {}
        return {**head, "folds": [f.to_dict() for f in self.folds], "median": self.median}


def summarize_folds(results: list[WithBaseline]) -> FoldsSummary:
    """The per-fold rows and the median over folds of the CNN's and the baseline's metrics.

    Args:
        results: one :func:`~.evaluate.evaluate_with_baseline` result per fold.

    Example:
        >>> from types import SimpleNamespace as R
        >>> r = lambda k, e: WithBaseline(R(fold=k, rmse=e, mae=e, mse_normalized=e,
        ...     heading_rmse_deg={}), R(rmse=1.0, mse_normalized=0.1))
        >>> summarize_folds([r(1, 3.0), r(2, 5.0), r(3, 10.0)]).median["rmse"]
        5.0
    """
    if not results:
        return FoldsSummary((), {})
    median: dict[str, Any] = {
        c: statistics.median(getattr(r.result, c) for r in results) for c in COLUMNS
    }
    for c in ("rmse", "mse_normalized"):
        median[f"baseline_{c}"] = statistics.median(getattr(r.baseline, c) for r in results)
    horizons = results[0].result.heading_rmse_deg or {}
    median["heading_rmse_deg"] = {
        h: statistics.median(r.result.heading_rmse_deg[h] for r in results) for h in horizons
    }
    return FoldsSummary(tuple(results), median)


def evaluate_folds(
    data: Path, runs: Path, nf: int, nr: int, folds: list[int], plots: Path | None = None
) -> FoldsSummary:
    """Each fold's own run (``RUNS/nfN-nrR/fold-K``) and the baseline, evaluated and
    summarised; each fold's plots in ``plots`` (default: its run directory).

    Raises:
        TrainingError: a fold's run is missing, damaged, or trained on its test data.
        DatasetError: no folds, or no such fold.
    """
    if not Path(runs).is_dir():
        raise TrainingError(f"--runs {runs} does not exist: train first (`todo train`)")
    missing = [k for k in folds if not (run_dir(runs, nf, nr, k) / CHECKPOINT_FILE).exists()]
    if missing:
        which = ", ".join(map(str, missing))
        raise TrainingError(
            f"no run for fold(s) {which} in {run_dir(runs, nf, nr, missing[0]).parent}; "
            f"train them first (`todo train --nf {nf} --nr {nr} --fold K`, or without --fold "
            f"for every fold); {len(folds) - len(missing)} of {len(folds)} folds have a run"
        )
    results = []
    for k in folds:
        path = run_dir(runs, nf, nr, k) / CHECKPOINT_FILE
        both = evaluate_with_baseline(data, k, path, plots)
        if plots is None:  # the run's own directory, which may be read-only
            write_plots_if_writable(both, path.parent)
        results.append(both)
    return summarize_folds(results)


def format_folds(summary: FoldsSummary) -> str:
    """The per-fold table with the median as its last row."""
    rows = summary.folds
    horizons = list(rows[0].result.heading_rmse_deg or {}) if rows else []
    head = f"{'fold':>4}  {'test':<12} {'RMSE':>7} {'MAE':>7} {'nMSE':>8} {'base RMSE':>9}"
    head += "".join(f" {'head ' + h:>9}" for h in horizons)
    lines = [head]

    def line(fold: str, test: str, r: dict[str, Any], base: float, heading: dict[str, Any]) -> str:
        text = (
            f"{fold:>4}  {test:<12} {r['rmse']:7.2f} {r['mae']:7.2f} "
            f"{r['mse_normalized']:8.5f} {base:9.2f}"
        )
        return text + "".join(f" {heading[h]:9.1f}" for h in horizons)

    for both in rows:
        r = both.result
        test = ",".join(r.test_acquisitions)
        numbers = {c: getattr(r, c) for c in COLUMNS}
        lines.append(line(str(r.fold), test, numbers, both.baseline.rmse, r.heading_rmse_deg))
    m = summary.median
    if rows:
        lines.append(line("", "median", m, m["baseline_rmse"], m["heading_rmse_deg"]))
    return "\n".join(lines)


def format_summary(summary: FoldsSummary) -> str:
    """``todo eval --fold all``: a line saying what was evaluated, then :func:`format_folds`."""
    if not summary.folds:
        return format_folds(summary)
    r0 = summary.folds[0].result
    return (
        f"{len(summary.folds)} folds, {r0.model} Nf={r0.nf} Nr={r0.nr} beside the "
        "phase-correlation baseline (deg/s; heading error in deg):\n" + format_folds(summary)
    )
