"""Robust least squares of a line through zero: the fit the calibrated baseline's gain
and a ``shift`` model's refitted gain share (numpy only, so every layer may use it)."""

from __future__ import annotations

import numpy as np

BISQUARE_C = 4.685  # Tukey's constant: 95% efficiency on Gaussian residuals
MAD_TO_SIGMA = 1.4826  # the median absolute deviation of a Gaussian, in sigmas


def design(e: np.ndarray, offsets: bool) -> np.ndarray:
    """The columns of the fit: ``e`` (and the offsets' indicators by its sign)."""
    if not offsets:
        return e[:, None]
    return np.stack([e, (e >= 0).astype(np.float64), (e < 0).astype(np.float64)], axis=1)


def solve(e: np.ndarray, y: np.ndarray, offsets: bool) -> tuple[np.ndarray, np.ndarray]:
    """Robust least squares ``y ~= g e`` (+ ``b+ [e >= 0] + b- [e < 0]``).

    Iteratively reweighted least squares with Tukey's bisquare weights, from the
    median of ``y / e`` and a scale fixed by the median absolute residual there:
    windows where phase correlation failed outright (a featureless wall, a
    periodic facade) get no weight instead of dragging the gain toward them.

    Returns:
        ``(params, weights)``: ``[g]`` or ``[g, b+, b-]``, and each window's final weight.
    """
    x = design(e, offsets)
    moving = np.abs(e) > 0
    params = np.zeros(x.shape[1])
    params[0] = float(np.median(y[moving] / e[moving])) if moving.any() else 0.0
    r = y - x @ params
    scale = MAD_TO_SIGMA * float(np.median(np.abs(r)))
    w = np.ones(len(e))
    if not scale > 0:  # most windows fit exactly: those alone
        w = (np.abs(r) <= 1e-12 * max(1.0, float(np.abs(y).max()))).astype(np.float64)
    for _ in range(100):
        if scale > 0:
            u = r / (BISQUARE_C * scale)
            w = np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)
        root = np.sqrt(w)
        new = np.linalg.lstsq(x * root[:, None], y * root, rcond=None)[0]
        done = bool(np.max(np.abs(new - params)) <= 1e-12 * max(1.0, float(np.abs(new).max())))
        params, r = new, y - x @ new
        if done:
            break
    return params, w
