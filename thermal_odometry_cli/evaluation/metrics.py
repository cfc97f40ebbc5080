"""The metrics contract (DESIGN.md section 3), as pure functions of labels and predictions."""

from __future__ import annotations

from typing import Any

import numpy as np

NORMALISING_SPEED = 200.0


def regression_metrics(
    y_true: np.ndarray,
    y_pred: np.ndarray,
    *,
    train_mean: float,
    fov_x_deg: float,
    fps: float,
    cols: int = 32,
    bound: np.ndarray | None = None,
) -> dict[str, Any]:
    """Errors of speed predictions, in deg/s and in image pixels per frame.

    Args:
        y_true, y_pred: Labels and predictions, deg/s.
        train_mean: The mean training label (the trivial predictor's answer).
        fov_x_deg, fps, cols: To convert deg/s to pixels of image motion per frame.
        bound: Each window's Cramér-Rao bound (deg/s), where known (simulated data).

    Returns:
        ``n_windows``, ``mse`` ((deg/s)^2), ``rmse``, ``mae`` (deg/s),
        ``mse_normalized`` (MSE of speed / 200), ``rmse_px``,
        ``rmse_mean_predictor`` and ``per_speed`` (by |true speed|); with ``bound``,
        also ``bound_rms`` (the bounds' RMS) and ``efficiency`` (RMSE / bound RMS),
        overall and in each ``per_speed`` entry (``bound``, ``efficiency``).

    Example:
        >>> m = regression_metrics(np.array([20.0, -20.0]), np.array([22.0, -16.0]),
        ...                        train_mean=0.0, fov_x_deg=55.0, fps=8.0)
        >>> m["mse"], m["mae"], m["rmse_mean_predictor"]
        (10.0, 3.0, 20.0)
    """
    y_true = np.asarray(y_true, dtype=np.float64)
    y_pred = np.asarray(y_pred, dtype=np.float64)
    err = y_pred - y_true
    mse = float(np.mean(err**2)) if len(err) else float("nan")
    px_per_dps = cols / fov_x_deg / fps
    per_speed = []
    for v in np.unique(np.round(np.abs(y_true), 1)):
        m = np.round(np.abs(y_true), 1) == v
        e = err[m]
        per_speed.append(
            {
                "speed": float(v),
                "n": int(m.sum()),
                "rmse": float(np.sqrt(np.mean(e**2))),
                "mae": float(np.mean(np.abs(e))),
                "bias": float(np.mean(e * np.sign(y_true[m]))),
                **({} if bound is None else _efficiency(e, bound[m], "bound")),
            }
        )
    return {
        **({} if bound is None else _efficiency(err, bound, "bound_rms")),
        "n_windows": len(err),
        "mse": mse,
        "rmse": float(np.sqrt(mse)),
        "mae": float(np.mean(np.abs(err))) if len(err) else float("nan"),
        "mse_normalized": mse / NORMALISING_SPEED**2,
        "rmse_px": float(np.sqrt(mse)) * px_per_dps,
        "rmse_mean_predictor": float(np.sqrt(np.mean((y_true - train_mean) ** 2))),
        "per_speed": per_speed,
    }


def _efficiency(err: np.ndarray, bound: np.ndarray, name: str) -> dict[str, float]:
    """The bounds' RMS (as ``name``) and the RMSE over it (``efficiency``).

    Example:
        >>> _efficiency(np.array([3.0, -3.0]), np.array([1.0, 1.0]), "bound")
        {'bound': 1.0, 'efficiency': 3.0}
    """
    b = float(np.sqrt(np.mean(np.asarray(bound, np.float64) ** 2)))
    return {name: b, "efficiency": float(np.sqrt(np.mean(err**2))) / b}


def heading_errors(
    pred_dps: np.ndarray, true_angle_deg: np.ndarray, fps: float, horizons_s: tuple[float, ...]
) -> dict[str, float]:
    """Rotational odometry: integrate predicted speed, compare with the true angle change.

    For every start frame and each horizon T, the heading error is
    ``|sum(pred) / fps - (angle[t + T] - angle[t])|``; returns its RMS per horizon
    (keys ``"1s"``, ``"10s"``, ...). Frames must be consecutive.

    Example:
        >>> heading_errors(np.full(17, 10.0), np.arange(17) * 10.0 / 8, 8.0, (1.0,))
        {'1s': 0.0}
    """
    out = {}
    cum = np.concatenate([[0.0], np.cumsum(pred_dps) / fps])
    for h in horizons_s:
        k = round(h * fps)
        if len(true_angle_deg) <= k:
            continue
        est = cum[k : len(pred_dps) + 1] - cum[: len(pred_dps) + 1 - k]
        true = true_angle_deg[k:] - true_angle_deg[:-k]
        n = min(len(est), len(true))
        out[f"{h:g}s"] = float(np.sqrt(np.mean((est[:n] - true[:n]) ** 2)))
    return out


def window_heading_errors(
    angle_deg: np.ndarray,
    nf: int,
    starts: np.ndarray,
    speeds: np.ndarray,
    fps: float,
    horizons_s: tuple[float, ...],
) -> dict[str, float]:
    """:func:`heading_errors` for speeds estimated from windows of ``nf`` frames.

    A window starting at frame ``s`` measures the mean speed over frames ``s`` to
    ``s + nf - 1``, centred at ``s + (nf - 1) / 2``; the speed that carries the
    heading from frame ``i`` to ``i + 1`` is centred at ``i + 0.5``. So at even Nf
    a window gives the speed of the interval at its centre, and at odd Nf each
    interval takes the mean of the two windows centred half a frame either side.
    (Putting the speed on the window's middle frame instead lags half a frame,
    which costs degrees at every reversal.) Intervals no window covers (at a drop,
    and at the ends) count as still.

    Example:
        >>> angle = 50.0 * (np.arange(40) / 8.0) ** 2  # accelerating at 100 deg/s^2
        >>> starts = np.arange(39)
        >>> speeds = (angle[starts + 1] - angle[starts]) * 8.0  # exact 2-frame speeds
        >>> window_heading_errors(angle, 2, starts, speeds, 8.0, (1.0,))
        {'1s': 0.0}
    """
    pos = np.asarray(starts, np.float64) + (nf - 1) / 2 - 0.5  # interval index, maybe .5
    lo = np.floor(pos).astype(np.int64)
    frac = pos - lo
    n = len(angle_deg)
    total, weight = np.zeros(n), np.zeros(n)
    for at, w in ((lo, 1.0 - frac), (lo + 1, frac)):
        ok = (w > 0) & (at >= 0) & (at < n)
        np.add.at(total, at[ok], (w * speeds)[ok])
        np.add.at(weight, at[ok], w[ok])
    every = np.where(weight > 0, total / np.where(weight > 0, weight, 1.0), 0.0)
    return heading_errors(every, angle_deg, fps, horizons_s)
