"""``todo eval --fold all``: every fold's result side by side, and the median, like the paper."""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from thermal_odometry_cli.dataset.split import held_out_environment
from thermal_odometry_cli.evaluation.calibration import ShiftCache
from thermal_odometry_cli.evaluation.evaluate import (
    evaluate_with_baseline,
    write_plots_if_writable,
)
from thermal_odometry_cli.evaluation.remap import DeclaredLens
from thermal_odometry_cli.evaluation.report import model_name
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
            ``baseline_mse_normalized``, the calibrated baseline's
            (``baseline_calibrated_rmse``, ``baseline_calibrated_mse_normalized``,
            ``baseline_gain``; None where not calibrated) and each heading horizon
            (``heading_rmse_deg``): the median over folds; empty without folds.
        by_environment: The same medians over the folds that hold out each
            environment (one entry for the garden folds, one per environment
            for ``todo split --test-env all``'s), in the order of the folds.
    """

    folds: tuple[WithBaseline, ...]
    median: dict[str, Any]
    by_environment: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """``todo eval --fold all --json``: the model's Nf and Nr, the folds, the median,
        and the median per held-out environment."""
        head = {"nf": self.folds[0].result.nf, "nr": self.folds[0].result.nr} if self.folds else {}
        return {
            **head,
            "folds": [f.to_dict() for f in self.folds],
            "median": self.median,
            "median_by_environment": self.by_environment,
        }


def _medians(results: list[WithBaseline]) -> dict[str, Any]:
    median: dict[str, Any] = {
        c: statistics.median(getattr(r.result, c) for r in results) for c in COLUMNS
    }
    for c in ("rmse", "mse_normalized"):
        median[f"baseline_{c}"] = statistics.median(getattr(r.baseline, c) for r in results)
    both = [(r.baseline.calibrated, r.baseline.calibration) for r in results]
    calibrated = [(b, c) for b, c in both if b is not None and c is not None]
    whole = len(calibrated) == len(results)  # a median of some folds would mislead
    for c in ("rmse", "mse_normalized"):
        median[f"baseline_calibrated_{c}"] = (
            statistics.median(getattr(b, c) for b, _ in calibrated) if whole else None
        )
    median["baseline_gain"] = (
        statistics.median(cal.fit.gain for _, cal in calibrated) if whole else None
    )
    # the bound and each estimator's efficiency against it, on simulated data only
    if all(r.result.bound_rms is not None for r in results):
        median["bound_rms"] = statistics.median(r.result.bound_rms or 0.0 for r in results)
        for key, of in (
            ("efficiency", [r.result for r in results]),
            ("baseline_efficiency", [r.baseline for r in results]),
            ("baseline_calibrated_efficiency", [b for b, _ in calibrated] if whole else []),
        ):
            effs = [e.efficiency for e in of if e.efficiency is not None]
            median[key] = statistics.median(effs) if effs and len(effs) == len(results) else None
    horizons = results[0].result.heading_rmse_deg or {}
    median["heading_rmse_deg"] = {
        h: statistics.median(r.result.heading_rmse_deg[h] for r in results) for h in horizons
    }
    return median


def summarize_folds(results: list[WithBaseline]) -> FoldsSummary:
    """The per-fold rows and the median over folds of the CNN's and the baseline's metrics,
    over all of them and over those that hold out each environment.

    Args:
        results: one :func:`~.evaluate.evaluate_with_baseline` result per fold.

    Example:
        >>> from types import SimpleNamespace as R
        >>> r = lambda k, e, test: WithBaseline(R(fold=k, rmse=e, mae=e, mse_normalized=e,
        ...     heading_rmse_deg={}, test_acquisitions=(test,)),
        ...     R(rmse=1.0, mse_normalized=0.1, calibrated=None, calibration=None))
        >>> s = summarize_folds([r(1, 3.0, "lab-01"), r(2, 5.0, "garden-01"),
        ...     r(3, 10.0, "garden-02")])
        >>> s.median["rmse"], {e: m["rmse"] for e, m in s.by_environment.items()}
        (5.0, {'lab': 3.0, 'garden': 7.5})
    """
    if not results:
        return FoldsSummary((), {})
    per: dict[str, list[WithBaseline]] = {}
    for r in results:
        per.setdefault(held_out_environment(r.result.test_acquisitions), []).append(r)
    by_environment = {e: _medians(rs) for e, rs in per.items()}
    return FoldsSummary(tuple(results), _medians(results), by_environment)


def _flag(model: str) -> str:
    return "" if model == "paper" else f" --model {model}"


def evaluate_folds(
    data: Path,
    runs: Path | Sequence[Path],
    nf: int,
    nr: int,
    folds: list[int],
    plots: Path | None = None,
    *,
    lens: DeclaredLens | None = None,
    model: str = "paper",
) -> FoldsSummary:
    """Each fold's own run (``RUNS/nfN-nrR/fold-K``, ``RUNS/MODEL/nfN-nrR/fold-K`` for
    another ``model`` than the paper's) and the baseline, evaluated and
    summarised; with several ``runs`` directories, the ensemble of each fold's runs in
    them (the mean of their estimates); each fold's plots in ``plots`` (default: its
    (first) run directory); the baseline calibrated through ``lens`` (default
    equal-angle: the gain alone).

    Raises:
        TrainingError: a fold's run is missing, damaged, or trained on its test data.
        DatasetError: no folds, or no such fold.
    """
    every = [Path(runs)] if isinstance(runs, (str, Path)) else [Path(r) for r in runs]
    for where in every:
        if not where.is_dir():
            raise TrainingError(f"--runs {where} does not exist: train first (`todo train`)")
        missing = [
            k for k in folds if not (run_dir(where, nf, nr, k, model) / CHECKPOINT_FILE).exists()
        ]
        if missing:
            which = ", ".join(map(str, missing))
            parent = run_dir(where, nf, nr, missing[0], model).parent
            raise TrainingError(
                f"no run for fold(s) {which} in {parent}; "
                f"train them first (`todo train --nf {nf} --nr {nr}{_flag(model)} --fold K`, or "
                "without --fold "
                f"for every fold); {len(folds) - len(missing)} of {len(folds)} folds have a run"
            )
    results = []
    cache = ShiftCache.shared()  # the folds share their training acquisitions
    for k in folds:
        paths = [run_dir(where, nf, nr, k, model) / CHECKPOINT_FILE for where in every]
        both = evaluate_with_baseline(data, k, paths, plots, lens=lens, cache=cache)
        if plots is None:  # the first run's own directory, which may be read-only
            write_plots_if_writable(both, paths[0].parent)
        results.append(both)
    return summarize_folds(results)


def format_folds(summary: FoldsSummary) -> str:
    """The per-fold table with the median as its last row: the CNN, the baseline raw
    (``base RMSE``) and calibrated (``cal RMSE``, with its ``gain``). When the folds hold
    out several environments (``todo split --test-env all``), each one's median before it."""
    rows = summary.folds
    horizons = list(rows[0].result.heading_rmse_deg or {}) if rows else []
    several = summary.by_environment if len(summary.by_environment) > 1 else {}
    labels = [",".join(b.result.test_acquisitions) for b in rows] + [f"median {e}" for e in several]
    test_width = max([12, *(len(t) + 1 for t in labels)])
    head = f"{'fold':>4}  {'test':<{test_width}} {'RMSE':>7} {'MAE':>7} {'nMSE':>8}"
    head += f" {'base RMSE':>9} {'cal RMSE':>8} {'gain':>6}"
    head += "".join(f" {'head ' + h:>9}" for h in horizons)
    lines = [head]

    def number(v: float | None, width: int, digits: int) -> str:
        return f"{'-':>{width}}" if v is None else f"{v:{width}.{digits}f}"

    def line(
        fold: str,
        test: str,
        r: dict[str, Any],
        base: float,
        cal: float | None,
        gain: float | None,
        heading: dict[str, Any],
    ) -> str:
        text = (
            f"{fold:>4}  {test:<{test_width}} {r['rmse']:7.2f} {r['mae']:7.2f} "
            f"{r['mse_normalized']:8.5f} {base:9.2f} {number(cal, 8, 2)} {number(gain, 6, 3)}"
        )
        return text + "".join(f" {heading[h]:9.1f}" for h in horizons)

    for both in rows:
        r, b = both.result, both.baseline
        test = ",".join(r.test_acquisitions)
        numbers = {c: getattr(r, c) for c in COLUMNS}
        cal = None if b.calibrated is None else b.calibrated.rmse
        gain = None if b.calibration is None else b.calibration.fit.gain
        lines.append(line(str(r.fold), test, numbers, b.rmse, cal, gain, r.heading_rmse_deg))
    for e, m in [*several.items(), *([("", summary.median)] if rows else [])]:
        lines.append(
            line(
                "",
                f"median {e}".rstrip(),
                m,
                m["baseline_rmse"],
                m["baseline_calibrated_rmse"],
                m["baseline_gain"],
                m["heading_rmse_deg"],
            )
        )
    return "\n".join(lines)


def format_summary(summary: FoldsSummary) -> str:
    """``todo eval --fold all``: a line saying what was evaluated, then :func:`format_folds`."""
    if not summary.folds:
        return format_folds(summary)
    r0 = summary.folds[0].result
    return (
        f"{len(summary.folds)} folds, {model_name(r0)} Nf={r0.nf} Nr={r0.nr} beside the "
        "phase-correlation baseline, raw and calibrated on each fold's training acquisitions "
        "(deg/s; heading error in deg):\n" + format_folds(summary)
    )
