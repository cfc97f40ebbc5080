"""Tables and plots of evaluation results (matplotlib imported only to plot)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def format_result(r: dict[str, Any]) -> str:
    """A metrics dict as a short text report with the per-speed table."""
    lines = [
        f"fold {r['fold']} ({', '.join(r['test_acquisitions'])}), {r['model']}, "
        f"Nf={r['nf']} Nr={r['nr']}, {r['params']} parameters, {r['n_windows']} windows",
        f"  RMSE {r['rmse']:.2f} deg/s   MAE {r['mae']:.2f} deg/s   MSE {r['mse']:.1f} (deg/s)^2   "
        f"normalised MSE {r['mse_normalized']:.5f}",
        f"  RMSE {r['rmse_px']:.3f} px/frame   predicting the training mean: RMSE "
        f"{r['rmse_mean_predictor']:.2f} deg/s",
    ]
    if r.get("heading_rmse_deg"):
        h = ", ".join(f"{k} {v:.1f} deg" for k, v in r["heading_rmse_deg"].items())
        lines.append(f"  heading error (RMS) after {h}")
    lines.append("  |speed|  windows    RMSE     MAE    bias")
    for p in r["per_speed"]:
        lines.append(
            f"  {p['speed']:7.1f}  {p['n']:7d}  {p['rmse']:6.2f}  "
            f"{p['mae']:6.2f}  {p['bias']:+6.2f}"
        )
    return "\n".join(lines)


def plot_result(r: dict[str, Any], out_dir: Path, name: str) -> list[Path]:
    """Predicted vs true speed, and error by speed, as PNGs in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out_dir.mkdir(parents=True, exist_ok=True)
    y, pred = np.array(r["_plot"]["y"]), np.array(r["_plot"]["pred"])
    paths = []
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=100)
    ax.scatter(y, pred, s=4, alpha=0.4)
    lim = max(200.0, float(np.abs(np.r_[y, pred]).max(initial=0)))
    ax.plot([-lim, lim], [-lim, lim], "r-", lw=1)
    ax.set_xlabel("true speed (deg/s)")
    ax.set_ylabel("predicted speed (deg/s)")
    ax.set_title(f"fold {r['fold']}, {r['model']}: RMSE {r['rmse']:.1f} deg/s", fontsize=9)
    paths.append(out_dir / f"{name}-pred-vs-true.png")
    fig.tight_layout()
    fig.savefig(paths[-1])
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    sp = [p["speed"] for p in r["per_speed"]]
    ax.bar(sp, [p["rmse"] for p in r["per_speed"]], width=8)
    ax.set_xlabel("|speed| (deg/s)")
    ax.set_ylabel("RMSE (deg/s)")
    ax.set_title(f"fold {r['fold']}, {r['model']}: error by speed", fontsize=9)
    paths.append(out_dir / f"{name}-error-by-speed.png")
    fig.tight_layout()
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths
