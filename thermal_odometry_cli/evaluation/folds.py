"""``todo eval --fold all``: every fold's result side by side, and the median, like the paper."""

from __future__ import annotations

import statistics
from typing import Any

# the numbers a per-fold table shows (the paper reports their spread over folds)
COLUMNS = ("rmse", "mae", "mse_normalized")


def summarize_folds(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The per-fold rows and the median over folds of the CNN's and the baseline's metrics.

    Args:
        results: one ``todo eval --json`` result per fold, each with its
            ``baseline`` beside it.

    Returns:
        ``{"folds": [...], "median": {...}}``: ``median`` holds ``rmse``,
        ``mae``, ``mse_normalized``, ``baseline_rmse``, ``baseline_mse_normalized``
        and each heading horizon (``heading_rmse_deg``).

    Example:
        >>> r = lambda k, e: {"fold": k, "rmse": e, "mae": e, "mse_normalized": e,
        ...     "heading_rmse_deg": {}, "baseline": {"rmse": 1.0, "mse_normalized": 0.1}}
        >>> summarize_folds([r(1, 3.0), r(2, 5.0), r(3, 10.0)])["median"]["rmse"]
        5.0
    """
    if not results:
        return {"folds": [], "median": {}}
    median: dict[str, Any] = {c: statistics.median(r[c] for r in results) for c in COLUMNS}
    for c in ("rmse", "mse_normalized"):
        median[f"baseline_{c}"] = statistics.median(r["baseline"][c] for r in results)
    horizons = results[0].get("heading_rmse_deg") or {}
    median["heading_rmse_deg"] = {
        h: statistics.median(r["heading_rmse_deg"][h] for r in results) for h in horizons
    }
    return {"folds": results, "median": median}


def format_folds(summary: dict[str, Any]) -> str:
    """The per-fold table with the median as its last row."""
    rows = summary["folds"]
    horizons = list((rows[0].get("heading_rmse_deg") or {}) if rows else [])
    head = f"{'fold':>4}  {'test':<12} {'RMSE':>7} {'MAE':>7} {'nMSE':>8} {'base RMSE':>9}"
    head += "".join(f" {'head ' + h:>9}" for h in horizons)
    lines = [head]

    def line(fold: str, test: str, r: dict[str, Any], base: float, heading: dict[str, Any]) -> str:
        text = (
            f"{fold:>4}  {test:<12} {r['rmse']:7.2f} {r['mae']:7.2f} "
            f"{r['mse_normalized']:8.5f} {base:9.2f}"
        )
        return text + "".join(f" {heading[h]:9.1f}" for h in horizons)

    for r in rows:
        test = ",".join(r["test_acquisitions"])
        lines.append(line(str(r["fold"]), test, r, r["baseline"]["rmse"], r["heading_rmse_deg"]))
    m = summary["median"]
    if rows:
        lines.append(line("", "median", m, m["baseline_rmse"], m["heading_rmse_deg"]))
    return "\n".join(lines)
