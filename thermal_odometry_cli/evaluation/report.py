"""Tables and plots of evaluation results (matplotlib imported only to plot)."""

from __future__ import annotations

from pathlib import Path

from thermal_odometry_cli.evaluation.result import EvalResult, WithBaseline


def format_result(r: EvalResult) -> str:
    """A result as a short text report with the per-speed table."""
    lines = [
        f"fold {r.fold} ({', '.join(r.test_acquisitions)}), {r.model}, "
        f"Nf={r.nf} Nr={r.nr}, {r.params} parameters, {r.n_windows} windows",
        f"  RMSE {r.rmse:.2f} deg/s   MAE {r.mae:.2f} deg/s   MSE {r.mse:.1f} (deg/s)^2   "
        f"normalised MSE {r.mse_normalized:.5f}",
        f"  RMSE {r.rmse_px:.3f} px/frame   predicting the training mean: RMSE "
        f"{r.rmse_mean_predictor:.2f} deg/s",
    ]
    if r.heading_rmse_deg:
        h = ", ".join(f"{k} {v:.1f} deg" for k, v in r.heading_rmse_deg.items())
        lines.append(f"  heading error (RMS) after {h}")
    lines.append("  |speed|  windows    RMSE     MAE    bias")
    for p in r.per_speed:
        lines.append(
            f"  {p['speed']:7.1f}  {p['n']:7d}  {p['rmse']:6.2f}  "
            f"{p['mae']:6.2f}  {p['bias']:+6.2f}"
        )
    return "\n".join(lines)


def format_with_baseline(both: WithBaseline) -> str:
    """:func:`format_result` of the model, then a line with the baseline beside it."""
    base = both.baseline
    h = ", ".join(f"{k} {v:.1f} deg" for k, v in base.heading_rmse_deg.items())
    return (
        f"{format_result(both.result)}\n"
        f"  beside it, the phase-correlation baseline on the same windows: RMSE "
        f"{base.rmse:.2f} deg/s, normalised MSE {base.mse_normalized:.5f}; "
        f"heading error after {h}"
    )


def _label(r: EvalResult) -> str:
    """A result's name in a legend, with its RMSE."""
    name = {"cnn": "CNN", "phase-correlation": "phase-correlation baseline"}.get(r.model, r.model)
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
