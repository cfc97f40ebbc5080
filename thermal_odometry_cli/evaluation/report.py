"""Tables and plots of evaluation results (matplotlib imported only to plot)."""

from __future__ import annotations

from pathlib import Path

from thermal_odometry_cli.evaluation.calibration import Calibration
from thermal_odometry_cli.evaluation.result import (
    BaselineResult,
    EvalResult,
    ModelResult,
    WithBaseline,
)


def model_name(r: EvalResult) -> str:
    """What a report calls the estimator: ``cnn`` for a trained model, with its
    architecture where it is not the paper's (``cnn (shift)``, ``cnn (ensemble of
    shift+shift)``)."""
    arch = r.architecture if isinstance(r, ModelResult) else "paper"
    if arch == "paper":
        return r.model
    return f"{r.model} ({'ensemble of ' if '+' in arch else ''}{arch})"


def format_result(r: EvalResult) -> str:
    """A result as a short text report with the per-speed table."""
    head = (
        f"fold {r.fold} ({', '.join(r.test_acquisitions)}), {model_name(r)}, "
        f"Nf={r.nf} Nr={r.nr}, {r.params} parameters, {r.n_windows} windows"
    )
    return "\n".join([head, *_metric_lines(r)])


def _metric_lines(r: EvalResult) -> list[str]:
    """:func:`format_result` less its first line: the numbers and the per-speed table."""
    lines = [
        f"  RMSE {r.rmse:.2f} deg/s   MAE {r.mae:.2f} deg/s   MSE {r.mse:.1f} (deg/s)^2   "
        f"normalised MSE {r.mse_normalized:.5f}",
        f"  RMSE {r.rmse_px:.3f} px/frame   predicting the training mean: RMSE "
        f"{r.rmse_mean_predictor:.2f} deg/s",
    ]
    if r.heading_rmse_deg:
        h = ", ".join(f"{k} {v:.1f} deg" for k, v in r.heading_rmse_deg.items())
        lines.append(f"  heading error (RMS) after {h}")
    bound = r.bound_rms is not None
    if bound:
        lines.append(
            f"  Cramer-Rao bound (simulated scene known) RMS {r.bound_rms:.3f} deg/s: "
            f"efficiency (RMSE / bound) {r.efficiency:.1f}"
        )
    lines.append(
        "  |speed|  windows    RMSE     MAE    bias" + ("   bound    eff" if bound else "")
    )
    for p in r.per_speed:
        extra = f"  {p['bound']:6.3f}  {p['efficiency']:5.1f}" if bound else ""
        lines.append(
            f"  {p['speed']:7.1f}  {p['n']:7d}  {p['rmse']:6.2f}  "
            f"{p['mae']:6.2f}  {p['bias']:+6.2f}{extra}"
        )
    return lines


def describe_calibration(c: Calibration) -> str:
    """The calibration in one line: the lens, the gain, the offsets, what it was fitted on.

    Example:
        >>> from thermal_odometry_cli.evaluation.calibration import GainFit
        >>> from thermal_odometry_cli.lens import Lens
        >>> fit = GainFit(1.0123, -0.4, 0.3, True, 1.2, 1.1, n_outliers=96)
        >>> c = Calibration(Lens("rectilinear", 55.0, 35.0), fit, 1512, ("lab-01", "garden-02"),
        ...     3.0, 1.9)
        >>> print(describe_calibration(c))  # doctest: +NORMALIZE_WHITESPACE
        lens rectilinear (55 x 35 deg, k1 0, k2 0), gain 1.0123, offsets -0.40 deg/s where
        the estimate is >= 0 and +0.30 deg/s where it is < 0; fitted on 1512 windows of 2
        training acquisitions, 96 of them outliers given no weight (RMSE there
        3.00 -> 1.90 deg/s)
    """
    lens, f = c.lens, c.fit
    text = (
        f"lens {lens.projection} ({lens.hfov_deg:g} x {lens.vfov_deg:g} deg, "
        f"k1 {lens.k1:g}, k2 {lens.k2:g}), gain {f.gain:.4f}, "
    )
    if f.offsets_used:
        text += (
            f"offsets {f.offset_positive:+.2f} deg/s where the estimate is >= 0 and "
            f"{f.offset_negative:+.2f} deg/s where it is < 0"
        )
    elif f.cv_error_gain is None:
        text += "no offsets (one training acquisition: nothing to test them on)"
    else:
        text += (
            f"no offsets (they did not help: median error {f.cv_error_offsets:.2f} vs "
            f"{f.cv_error_gain:.2f} deg/s, each training acquisition predicted from the others)"
        )
    return text + (
        f"; fitted on {c.n_windows} windows of {len(c.train_acquisitions)} training "
        f"acquisitions, {f.n_outliers} of them outliers given no weight "
        f"(RMSE there {c.train_rmse_before:.2f} -> {c.train_rmse_after:.2f} deg/s)"
    )


def format_baseline(r: BaselineResult) -> str:
    """``todo baseline``: :func:`format_result` of the raw baseline, then the calibrated
    baseline's calibration and numbers (when calibrated)."""
    text = format_result(r)
    if r.calibration is None or r.calibrated is None:
        return text
    return "\n".join(
        [
            text,
            f"calibrated on fold {r.fold}'s training acquisitions only: "
            + describe_calibration(r.calibration),
            *_metric_lines(r.calibrated),
        ]
    )


def format_with_baseline(both: WithBaseline) -> str:
    """:func:`format_result` of the model, then a line with the baseline beside it, and
    one with the calibrated baseline."""
    base = both.baseline
    text = f"{format_result(both.result)}\n" + _beside("the phase-correlation baseline", base)
    cal, c = base.calibrated, base.calibration
    if cal is None or c is None:
        return text
    f = c.fit
    offsets = (
        f", offsets {f.offset_positive:+.2f}/{f.offset_negative:+.2f} deg/s"
        if f.offsets_used
        else ", no offsets"
    )
    what = (
        f"the baseline calibrated ({c.lens.projection} lens, gain {f.gain:.4f}{offsets}, fitted on "
        f"{c.n_windows} training windows)"
    )
    return f"{text}\n" + _beside(what, cal)


def _beside(what: str, r: EvalResult) -> str:
    h = ", ".join(f"{k} {v:.1f} deg" for k, v in r.heading_rmse_deg.items())
    return (
        f"  beside it, {what} on the same windows: RMSE "
        f"{r.rmse:.2f} deg/s, normalised MSE {r.mse_normalized:.5f}; "
        f"heading error after {h}"
    )


def _label(r: EvalResult) -> str:
    """A result's name in a legend, with its RMSE."""
    name = {
        "cnn": "CNN",
        "phase-correlation": "phase-correlation baseline",
        "phase-correlation-calibrated": "calibrated baseline",
    }.get(r.model, r.model)
    return f"{name} (RMSE {r.rmse:.1f} deg/s)"


def plot_result(
    r: EvalResult, out_dir: Path, name: str, baseline: EvalResult | None = None
) -> list[Path]:
    """Predicted vs true speed, and error by speed, as PNGs in ``out_dir``.

    Args:
        r: a result of :func:`~thermal_odometry_cli.evaluation.evaluate.evaluate_model`
            (its ``y`` and ``pred`` are drawn).
        out_dir: where the PNGs go (created if missing).
        name: the PNGs' file-name prefix.
        baseline: the baseline's result on the same windows, drawn beside ``r``.

    Returns:
        The paths written: ``NAME-pred-vs-true.png``, ``NAME-error-by-speed.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out_dir.mkdir(parents=True, exist_ok=True)
    shown = [r] if baseline is None else [r, baseline]
    colours = ("tab:blue", "tab:orange")
    what = f"fold {r.fold}, Nf={r.nf} Nr={r.nr}"
    paths = []
    fig, ax = plt.subplots(figsize=(5.0, 5.0), dpi=100)
    lim = 200.0
    for res, colour, marker in zip(shown, colours, ("o", "^"), strict=False):
        y, pred = np.asarray(res.y, np.float64), np.asarray(res.pred, np.float64)
        lim = max(lim, float(np.abs(np.r_[y, pred]).max(initial=0)))
        ax.scatter(y, pred, s=14, alpha=0.5, c=colour, marker=marker, lw=0, label=_label(res))
    # thin and dashed, under the points: a baseline on it must stay visible
    ax.plot([-lim, lim], [-lim, lim], "--", c="0.4", lw=0.8, zorder=0, label="true speed")
    ax.set_xlabel("true speed (deg/s)")
    ax.set_ylabel("predicted speed (deg/s)")
    ax.set_title(f"{what}: predicted vs true speed", fontsize=9)
    ax.legend(loc="upper left", fontsize=8, markerscale=2)
    paths.append(out_dir / f"{name}-pred-vs-true.png")
    fig.tight_layout()
    fig.savefig(paths[-1])
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5.5, 3.4), dpi=100)
    speeds = sorted({p["speed"] for res in shown for p in res.per_speed})
    step = float(np.diff(speeds).min()) if len(speeds) > 1 else 20.0
    width = 0.8 * step / len(shown)
    for i, (res, colour) in enumerate(zip(shown, colours, strict=False)):
        offset = (i - (len(shown) - 1) / 2) * width  # side by side around each speed
        sp = [p["speed"] + offset for p in res.per_speed]
        rmse = [p["rmse"] for p in res.per_speed]
        ax.bar(sp, rmse, width=width, color=colour, label=_label(res))
    ax.set_xticks(speeds)
    ax.tick_params(axis="x", labelsize=8)
    ax.set_xlabel("|speed| (deg/s)")
    ax.set_ylabel("RMSE (deg/s)")
    ax.set_title(f"{what}: error by speed", fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    paths.append(out_dir / f"{name}-error-by-speed.png")
    fig.tight_layout()
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths
