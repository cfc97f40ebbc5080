"""A ``shift`` model's gain, refitted as the classical baseline's is.

``shift`` learns a gain curve in ``|d|`` (docs/training.md) with the rest of it, by the
training loss. Most of its training windows are indoor, where the large errors are
failures of the search (a spurious minimum far from the true one), and the loss lowers
them by lowering the gain at large ``|d|``. Measured on the realistic paper preset
(``warp=2 subpage_pairs=1 zero_mean=1``, garden folds 13 and 14), the learned curve rises
to 1.04 at ``|d| = 0.4 max_shift`` and falls to 0.93-0.95 at ``max_shift``, while the
search's displacements over the nominal motion stay within 0.93-0.97 from 80 to 200
deg/s: a garden's fastest windows, whose displacements are right, read short
(docs/training.md). :func:`refit_gain` sets the curve flat and fits one gain to the
training windows by the baseline's robust least squares
(:func:`thermal_odometry_cli.robust.solve`, which
:func:`~thermal_odometry_cli.evaluation.calibration.fit_gain` uses: Tukey's bisquare, so a
failed window gets no weight instead of pulling the gain), on the same acquisitions the
model was trained on.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from thermal_odometry_cli.model.checkpoint import predict
from thermal_odometry_cli.model.shift import MotionShiftNet
from thermal_odometry_cli.robust import solve


class GainRefit(NamedTuple):
    """The refitted gain, and the windows the robust fit gave no weight."""

    gain: float
    n_outliers: int


def refit_gain(
    model: MotionShiftNet, scale: float, windows: Iterable[tuple[np.ndarray, np.ndarray]]
) -> GainRefit:
    """Set ``model``'s gain curve flat and its gain to the robust fit on ``windows``.

    Args:
        model: A trained ``shift`` model (changed in place: :meth:`MotionShiftNet.flatten_gain`).
        scale: Its normalisation scale (the checkpoint's).
        windows: Each acquisition's raw windows (N, nf, H, W) in degC and labels (N,)
            deg/s, one pair an acquisition.

    Returns:
        The fit of the labels on the flat model's speeds (the gain alone, no offsets):
        the factor the regions' gains were multiplied by.
    """
    model.flatten_gain(1.0)
    estimates, labels = [], []
    for x, y in windows:
        estimates.append(predict(model, scale, x).astype(np.float64))
        labels.append(np.asarray(y, np.float64))
    params, weights = solve(np.concatenate(estimates), np.concatenate(labels), False)
    fit = GainRefit(float(params[0]), int((weights == 0).sum()))
    model.flatten_gain(fit.gain)
    return fit
