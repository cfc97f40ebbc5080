"""The baseline calibrated like the CNN: a lens remap and a gain fitted on the training folds.

The CNN learns every scale factor between image motion and its labels from the
labels themselves: the lens's projection, the parallax of an optical centre
off the servo's axis (a gain of about ``1 + r/D``), the servo's pulse-to-angle
scale, the frame clock. Phase correlation knows none of them: it converts
pixels to deg/s by the nominal ``hfov / 32`` and fps. A careful engineer
deploying it would calibrate it too, so the classical baseline gets the same
chance, and no more:

- the lens remap (:mod:`~thermal_odometry_cli.evaluation.remap`) through the
  lens model the user declares, which undoes the projection's non-uniform
  pitch;
- one gain ``g``, fitted by least squares on the training windows,
  ``label ~= g * estimate``, which absorbs what is left of every scale factor;
  robust least squares (Tukey's bisquare), since phase correlation fails
  outright on some indoor windows (a featureless wall) and plain least squares
  lets those few drag the gain: on the tiny preset it fitted 0.967 where the
  textured garden wants 0.995, and made the garden folds worse;
- and an offset per sign of the estimate, ``label ~= g * estimate + b_sign``
  (a bias that differs by direction: backlash, a tilted mount), kept only
  where it helps: where it lowers the error on training acquisitions it was not
  fitted on (leave one training acquisition out).

The fit reads the fold's training acquisitions only, the same Nf windows the
CNN trains on (:func:`~thermal_odometry_cli.dataset.windows.window_starts`), and
refuses a fold that lists a held-out acquisition among them.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.reader import Frames, load_frames
from thermal_odometry_cli.dataset.schema import ACQUISITIONS_DIR, Manifest
from thermal_odometry_cli.dataset.split import Fold
from thermal_odometry_cli.dataset.windows import window_starts
from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.evaluation.baseline import _to_speed, consecutive_shifts
from thermal_odometry_cli.evaluation.remap import DeclaredLens, equal_angle_remap
from thermal_odometry_cli.lens import Lens
from thermal_odometry_cli.robust import design, solve

# the offsets are kept when they bring the leave-one-acquisition-out error below this
# fraction of the gain's alone: two more parameters must earn their place
OFFSETS_MUST_REACH = 0.99


class CalibrationError(ThermalOdometryError):
    """The baseline cannot be calibrated on this fold."""


class LeakedFoldError(CalibrationError):
    """A fold lists an acquisition it holds out among its training acquisitions."""


@dataclass(frozen=True)
class GainFit:
    """``label ~= gain * estimate`` (+ ``offset_positive`` where the estimate is >= 0,
    ``offset_negative`` where it is < 0, when ``offsets_used``).

    Attributes:
        gain: The gain.
        offset_positive, offset_negative: The offsets by the estimate's sign
            (deg/s); 0 when not used.
        offsets_used: Whether the offsets were kept: they lowered the
            leave-one-acquisition-out median absolute error by at least 1%.
        cv_error_gain, cv_error_offsets: That error (deg/s) with the gain alone
            and with the offsets; None with fewer than 2 acquisitions (the
            offsets are then not tried).
        n_outliers: Windows the fit gave no weight (phase correlation failed
            on them outright: residuals beyond ``4.685`` robust sigmas).
    """

    gain: float
    offset_positive: float = 0.0
    offset_negative: float = 0.0
    offsets_used: bool = False
    cv_error_gain: float | None = None
    cv_error_offsets: float | None = None
    n_outliers: int = 0

    def apply(self, estimate: np.ndarray) -> np.ndarray:
        """The calibrated speeds (deg/s) of raw ``estimate`` (deg/s)."""
        e = np.asarray(estimate, np.float64)
        if not self.offsets_used:
            return np.asarray(self.gain * e)
        return np.asarray(
            self.gain * e + np.where(e >= 0, self.offset_positive, self.offset_negative)
        )


def _predict(params: np.ndarray, e: np.ndarray) -> np.ndarray:
    return np.asarray(design(e, len(params) > 1) @ params)


def fit_gain(estimate: np.ndarray, label: np.ndarray, group: np.ndarray) -> GainFit:
    """Fit the gain, and the offsets by sign where they help, by robust least squares.

    The offsets are kept when leaving each group (acquisition) out in turn,
    fitting on the others and predicting it, gives a median absolute error at
    least 1% smaller with them than with the gain alone
    (:data:`OFFSETS_MUST_REACH`).

    Args:
        estimate: (N,) raw speed estimates (deg/s).
        label: (N,) the labels (deg/s).
        group: (N,) which acquisition each window belongs to.

    Raises:
        CalibrationError: no windows, or every estimate is 0 (nothing to scale).

    Example:
        >>> e = np.tile([10.0, 20.0, -10.0, -20.0], 3)  # three acquisitions alike
        >>> acq = np.repeat([0, 1, 2], 4)
        >>> fit = fit_gain(e, 1.1 * e, acq)  # every estimate 10% short
        >>> round(fit.gain, 12), fit.offsets_used
        (1.1, False)
        >>> y = e + np.where(e > 0, 3.0, -2.0)  # 3 deg/s more one way, 2 the other
        >>> fit = fit_gain(e, y, acq)
        >>> fit.offsets_used, [round(v, 9) for v in (fit.gain, fit.offset_positive)]
        (True, [1.0, 3.0])
        >>> round(fit.offset_negative, 9)
        -2.0
        >>> y = 1.1 * e
        >>> y[[0, 5]] = 0.0  # phase correlation failed on two windows: no weight
        >>> fit = fit_gain(e, y, acq)
        >>> round(fit.gain, 9), fit.n_outliers
        (1.1, 2)
    """
    e = np.asarray(estimate, np.float64)
    y = np.asarray(label, np.float64)
    group = np.asarray(group)
    if len(e) == 0:
        raise CalibrationError("no training windows to fit the baseline's gain on")
    if not np.any(e != 0):
        raise CalibrationError(
            "the baseline estimated no motion on any training window: there is no gain to fit"
        )
    groups = np.unique(group)
    if len(groups) < 2:
        params, w = solve(e, y, False)
        return GainFit(float(params[0]), n_outliers=int((w == 0).sum()))
    errors: dict[bool, list[np.ndarray]] = {False: [], True: []}
    for g in groups:
        out = group == g
        for offsets, got in errors.items():
            params, _ = solve(e[~out], y[~out], offsets)
            got.append(np.abs(_predict(params, e[out]) - y[out]))
    cv_gain, cv_offsets = (float(np.median(np.concatenate(errors[k]))) for k in (False, True))
    use = cv_offsets < OFFSETS_MUST_REACH * cv_gain
    params, w = solve(e, y, use)
    bp, bn = (float(params[1]), float(params[2])) if use else (0.0, 0.0)
    return GainFit(float(params[0]), bp, bn, use, cv_gain, cv_offsets, int((w == 0).sum()))


@dataclass(frozen=True)
class Calibration:
    """The baseline's calibration on a fold's training acquisitions.

    Attributes:
        lens: The declared lens with the dataset's field of view (the remap).
        fit: The gain (and offsets).
        n_windows: Training windows the fit used.
        train_acquisitions: The acquisitions they came from (the fold's training set).
        train_rmse_before: RMSE (deg/s) on those windows, remapped, before the gain.
        train_rmse_after: The same after the gain (and offsets).
    """

    lens: Lens
    fit: GainFit
    n_windows: int
    train_acquisitions: tuple[str, ...]
    train_rmse_before: float
    train_rmse_after: float

    def apply(self, estimate: np.ndarray) -> np.ndarray:
        """Calibrated speeds (deg/s) from remapped estimates (deg/s)."""
        return self.fit.apply(estimate)

    def to_dict(self) -> dict[str, Any]:
        """The calibration as ``--json`` shows it."""
        f = self.fit
        return {
            "lens": {
                "projection": self.lens.projection,
                "hfov_deg": self.lens.hfov_deg,
                "vfov_deg": self.lens.vfov_deg,
                "k1": self.lens.k1,
                "k2": self.lens.k2,
            },
            "gain": f.gain,
            "offsets_used": f.offsets_used,
            "offset_positive": f.offset_positive,
            "offset_negative": f.offset_negative,
            "cv_median_abs_error": (
                None
                if f.cv_error_gain is None
                else {"gain": f.cv_error_gain, "gain_and_offsets": f.cv_error_offsets}
            ),
            "n_windows": self.n_windows,
            "n_outliers": f.n_outliers,
            "train_acquisitions": list(self.train_acquisitions),
            "train_rmse_before": self.train_rmse_before,
            "train_rmse_after": self.train_rmse_after,
        }


@dataclass(frozen=True)
class AcquisitionShifts:
    """One acquisition's shifts between consecutive frames of its segments.

    Attributes:
        frames: Its frames, without pixels (labels, segments, indices).
        firsts: The rows whose pair (row, row + 1) lies in one segment.
        shifts: (len(firsts),) the pairs' shifts (px).
    """

    frames: Frames = field(repr=False)
    firsts: np.ndarray = field(repr=False)
    shifts: np.ndarray = field(repr=False)


class ShiftCache:
    """Pair shifts by acquisition and lens, shared by every fold and Nf of an evaluation.

    A pair's shift does not depend on the fold or on Nf, and every fold trains on
    nearly every acquisition: ``todo eval --fold all`` and ``todo sweep`` estimate
    each acquisition once instead of once per fold and Nf. An entry is keyed by the
    acquisition's files (names, sizes, modification times), so a changed, repaired or
    re-simulated acquisition is estimated again; :meth:`shared` is the process's own,
    which keeps the last ``limit`` acquisitions across evaluations.
    """

    _shared: ShiftCache | None = None

    def __init__(self, limit: int | None = None) -> None:
        self._store: dict[tuple[object, ...], AcquisitionShifts] = {}
        self.limit = limit

    @classmethod
    def shared(cls) -> ShiftCache:
        """The process-wide cache (64 acquisitions)."""
        if cls._shared is None:
            cls._shared = cls(limit=64)
        return cls._shared

    @staticmethod
    def _key(data: Path, acquisition: str, lens: Lens, chess: bool) -> tuple[object, ...]:
        folder = Path(data).resolve() / ACQUISITIONS_DIR / acquisition
        files = []
        for f in sorted(folder.rglob("*")) if folder.is_dir() else []:
            with contextlib.suppress(OSError):
                st = f.stat()
                if f.is_file():
                    files.append((str(f.relative_to(folder)), st.st_size, st.st_mtime_ns))
        return (str(folder), lens, chess, tuple(files))

    def get(
        self, data: Path, acquisition: str, lens: Lens, chess: bool
    ) -> AcquisitionShifts | None:
        return self._store.get(self._key(data, acquisition, lens, chess))

    def put(
        self, data: Path, acquisition: str, lens: Lens, chess: bool, shifts: AcquisitionShifts
    ) -> None:
        self._store[self._key(data, acquisition, lens, chess)] = shifts
        while self.limit is not None and len(self._store) > self.limit:
            del self._store[next(iter(self._store))]  # the oldest


def acquisition_shifts(
    data: Path, acquisition: str, lens: Lens, chess: bool, cache: ShiftCache | None = None
) -> AcquisitionShifts:
    """The shifts between consecutive frames of every segment of ``acquisition``, its
    frames resampled to equal angles through ``lens``.

    Raises:
        DatasetError: the acquisition cannot be read.
    """
    if cache is not None:
        hit = cache.get(data, acquisition, lens, chess)
        if hit is not None:
            return hit
    remap = equal_angle_remap(lens)
    frames = load_frames(data, acquisitions=[acquisition], pixels="celsius")
    assert frames.pixels is not None  # loaded as celsius
    firsts = window_starts(frames, 2)
    shifts = consecutive_shifts(frames.pixels, firsts, chess, None if remap.identity else remap)
    out = AcquisitionShifts(replace(frames, pixels=None), firsts, shifts)
    if cache is not None:
        cache.put(data, acquisition, lens, chess, out)
    return out


def _check_fold(f: Fold) -> None:
    """Refuse a fold that would let a held-out acquisition reach the fit."""
    leaked = [a for a in dict.fromkeys(f.test) if a in set(f.train)]
    if leaked:
        raise LeakedFoldError(
            f"fold {f.fold} holds {', '.join(leaked)} out for testing and lists it among its "
            "training acquisitions: the baseline's gain would be fitted on the frames it is "
            "tested on; run `todo split` to write the folds again"
        )
    if not f.train:
        raise CalibrationError(f"fold {f.fold} has no training acquisition to calibrate on")


def calibrate(
    data: Path,
    manifest: Manifest,
    f: Fold,
    nf: int,
    lens: DeclaredLens,
    *,
    cache: ShiftCache | None = None,
    show_progress: bool = False,
) -> Calibration:
    """Fit the baseline's gain on fold ``f``'s training windows at ``nf`` frames.

    Reads fold ``f``'s training acquisitions only, one at a time, never its
    held-out ones.

    Args:
        data: The dataset directory.
        manifest: Its manifest (the sensor's field of view, frame rate, readout).
        f: The fold.
        nf: Frames per window (at least 2).
        lens: The declared lens (with the sensor's field of view).
        cache: Pair shifts already estimated (see :class:`ShiftCache`).
        show_progress: A bar over the training acquisitions.

    Raises:
        LeakedFoldError: the fold lists a held-out acquisition among its training ones.
        CalibrationError: no training windows, or no motion seen on any.
        BaselineLensError: the declared lens cannot be built or cannot image the grid.
        DatasetError: an acquisition cannot be read.
    """
    from thermal_odometry_cli.progress import progress

    _check_fold(f)
    s = manifest.sensor
    model = lens.lens(s.fov_deg)
    chess = s.reading_pattern == "chess"
    estimates, labels, groups = [], [], []
    for i, acq in enumerate(
        progress(f.train, desc=f"calibrate fold {f.fold}", unit="acq", enabled=show_progress)
    ):
        got = acquisition_shifts(data, acq, model, chess, cache)
        starts = window_starts(got.frames, nf)
        rows = starts[:, None] + np.arange(nf - 1)[None, :]
        per_window = got.shifts[np.searchsorted(got.firsts, rows)].mean(axis=1)
        estimates.append(_to_speed(per_window, s.fov_deg[0], s.fps))
        labels.append(got.frames.speed_dps[starts].astype(np.float64))
        groups.append(np.full(len(starts), i))
    e, y, g = (np.concatenate(v) if v else np.zeros(0) for v in (estimates, labels, groups))
    if len(e) == 0:
        raise CalibrationError(
            f"fold {f.fold}'s training acquisitions have no windows of {nf} frames to "
            "calibrate the baseline on"
        )
    fit = fit_gain(e, y, g)
    return Calibration(
        lens=model,
        fit=fit,
        n_windows=len(e),
        train_acquisitions=tuple(f.train),
        train_rmse_before=float(np.sqrt(np.mean((e - y) ** 2))),
        train_rmse_after=float(np.sqrt(np.mean((fit.apply(e) - y) ** 2))),
    )
