"""Training windows: Nf consecutive frames of one constant-speed segment, averaged Nr x Nr.

A window never straddles a segment, an acquisition or a frame drop; its label
is the segment's speed. :func:`every_frame_windows` makes a window at every
frame instead (accelerations and reversals included), never across an
acquisition or a drop, labelled from the servo's angle track. Everything is
vectorised: no per-window Python work.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from thermal_odometry_cli.dataset.reader import Frames
from thermal_odometry_cli.dataset.schema import NO_SEGMENT
from thermal_odometry_cli.errors import ThermalOdometryError

NF_RANGE = range(1, 11)
NR_RANGE = range(1, 5)


class WindowError(ThermalOdometryError):
    """Windows that cannot be made as asked."""


def check_nf_nr(nf: int, nr: int) -> None:
    if nf not in NF_RANGE:
        raise WindowError(f"--nf must be 1..10, got {nf}")
    if nr not in NR_RANGE:
        raise WindowError(f"--nr must be 1..4, got {nr}")


def window_starts(
    frames: Frames, nf: int, rows: np.ndarray | None = None, *, segments: bool = True
) -> np.ndarray:
    """Rows where a valid window of ``nf`` frames starts (within ``rows``, default all).

    Valid: all ``nf`` frames in one acquisition, one segment (not -1), with
    consecutive frame indices. ``segments=False``: any frames, segments or not,
    still in one acquisition with consecutive indices (:func:`every_frame_windows`).
    """
    n = len(frames)
    idx, acq = frames.frame_index, frames.acquisition
    seg = frames.segment_id if segments else np.zeros(n, np.int64)
    ok = seg != NO_SEGMENT
    if rows is not None:
        keep = np.zeros(n, bool)
        keep[rows] = True
        ok &= keep
    if nf == 1:
        return np.flatnonzero(ok)
    link = ok[:-1] & ok[1:] & (seg[:-1] == seg[1:]) & (acq[:-1] == acq[1:]) & (np.diff(idx) == 1)
    csum = np.concatenate([[0], np.cumsum(link)])
    starts = np.arange(n - nf + 1)
    full = csum[starts + nf - 1] - csum[starts] == nf - 1
    return np.asarray(starts[full])


def downsample(pixels: np.ndarray, nr: int) -> np.ndarray:
    """Average (..., 24, 32) frames over nr x nr blocks, dropping the remainder.

    Example:
        >>> x = np.arange(24 * 32, dtype=np.float32).reshape(24, 32)
        >>> downsample(x, 3).shape, float(downsample(x, 3)[0, 0]) == float(x[:3, :3].mean())
        ((8, 10), True)
    """
    if nr == 1:
        return pixels
    h, w = pixels.shape[-2] // nr * nr, pixels.shape[-1] // nr * nr
    p = pixels[..., :h, :w]
    shape = (*p.shape[:-2], h // nr, nr, w // nr, nr)
    return np.asarray(p.reshape(shape).mean(axis=(-3, -1), dtype=np.float32))


@dataclass
class Windows:
    """Stacked windows.

    Attributes:
        x: (N, nf, H, W) float32 degC, not normalised.
        y: (N,) float32 labels (deg/s).
        start: (N,) row of each window's first frame in the source ``Frames``.
        acquisition: (N,) index into the source's ``acquisition_ids``.
    """

    x: np.ndarray
    y: np.ndarray
    start: np.ndarray
    acquisition: np.ndarray


def track_speed(frames: Frames, starts: np.ndarray, nf: int, fps: float) -> np.ndarray:
    """(N,) float32: each window's mean speed from the servo's angle track, ``(angle at its
    last frame - angle at its first) / ((nf - 1) / fps)`` (deg/s), the speed that carries
    the heading across it (what odometry integrates).

    Example:
        >>> from types import SimpleNamespace
        >>> f = SimpleNamespace(angle_deg=np.array([0.0, 1.0, 3.0, 6.0]))
        >>> track_speed(f, np.array([0, 1]), 3, 8.0).tolist()
        [12.0, 20.0]
    """
    a = frames.angle_deg.astype(np.float64)
    return np.asarray((a[starts + nf - 1] - a[starts]) * fps / max(nf - 1, 1), np.float32)


def every_frame_windows(frames: Frames, nf: int, nr: int, fps: float) -> Windows:
    """A window at every frame (segments or not: accelerations and reversals too), never
    across an acquisition or a drop, labelled by :func:`track_speed`."""
    w = make_windows(frames, nf, nr, segments=False)
    return Windows(w.x, track_speed(frames, w.start, nf, fps), w.start, w.acquisition)


def make_windows(
    frames: Frames,
    nf: int,
    nr: int,
    rows: np.ndarray | None = None,
    *,
    segments: bool = True,
) -> Windows:
    """All valid windows of ``frames`` (restricted to ``rows``); ``segments=False``: a
    window at every frame (:func:`window_starts`), still labelled by the frame's segment
    speed (:func:`every_frame_windows` labels them from the angle track)."""
    check_nf_nr(nf, nr)
    if frames.pixels is None:
        raise WindowError("windows need pixels: load the frames with pixels='celsius'")
    starts = window_starts(frames, nf, rows, segments=segments)
    small = downsample(frames.pixels, nr)
    x = (
        np.stack([small[starts + j] for j in range(nf)], axis=1)
        if len(starts)
        else np.zeros((0, nf, *small.shape[1:]), np.float32)
    )
    return Windows(
        x=np.ascontiguousarray(x, dtype=np.float32),
        y=frames.speed_dps[starts].astype(np.float32),
        start=starts,
        acquisition=frames.acquisition[starts],
    )


@dataclass(frozen=True)
class Normalisation:
    """Per-window mean removed, then divided by ``scale`` (the training windows' std)."""

    scale: float

    @classmethod
    def fit(cls, x: np.ndarray) -> Normalisation:
        centred = x - x.mean(axis=(1, 2, 3), keepdims=True)
        return cls(scale=float(centred.std()) or 1.0)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(
            (x - x.mean(axis=(1, 2, 3), keepdims=True)) / self.scale, dtype=np.float32
        )
