"""The Cramér-Rao bound on each window's speed, for simulated data.

For one window of Nf frames, ``mu(v)`` is the simulator's mean rendering of
those frames (same world, pose, lens, servo and clock draw; no temporal noise,
no rounding) with the camera turning at ``v`` through the window's middle: the
heading is the servo's own, plus ``(v - v0)(t - t_c)`` with ``v0`` the window's
label and ``t_c`` its middle. Its derivative is taken by central differences
(per frame: :func:`window_fisher`), and the Fisher information is

    J = sum over the window's pixels of (d mu / d v)^2 / sigma^2,

``sigma^2`` each pixel's noise variance (the sensor's temporal noise and the
rounding to 0.01 degC: :meth:`~thermal_odometry_cli.sim.sensor.Camera.pixel_noise_var`).
``1 / sqrt(J)`` (deg/s) bounds the RMSE of any unbiased estimator of the
speed from the window's full-resolution frames, even one that knew the scene;
an estimator that sees them averaged over Nr x Nr blocks has less to go on,
so the bound holds for it too. Pixels clipped at the sensor's range carry no
information (their mean is clipped before the difference).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.mlx90640 import PIXEL_MAX_C, PIXEL_MIN_C

# The central difference's half step. The world is tabulated every 0.25 deg and rendered
# through linear interpolation, so mu's slope jumps at the cells' edges: a step well inside
# a cell gives the slope itself (the bound moves 0.3% from 0.1 to 0.02 deg/s, 1% at 0.5
# on garden-01 of the realistic paper preset; 3% at 1 deg/s).
DELTA_DPS = 0.1


def window_fisher(
    mean_frames: Callable[[np.ndarray, Callable[[np.ndarray], np.ndarray]], np.ndarray],
    heading: Callable[[np.ndarray], np.ndarray],
    t_start: np.ndarray,
    t_mid: np.ndarray,
    noise_var: np.ndarray,
    delta: float = DELTA_DPS,
    period: float | None = None,
) -> np.ndarray:
    """(W,) the Fisher information (1 / (deg/s)^2) on the speed of each of W windows.

    Windows share frames, so the derivative is taken per frame, not per window: the
    speed's change ``dv (t - t_c)`` is ``dv (t - t_f) + dv (t_f - t_c)``, a change of
    rate about the frame's own middle ``t_f`` plus a turn of its heading by
    ``dv (t_f - t_c)``, so ``d mu / d v = d mu / d rate + (t_f - t_c) d mu / d heading``,
    each by central differences, four renderings per frame whatever Nf.

    Args:
        mean_frames: A camera's :meth:`~thermal_odometry_cli.sim.sensor.Camera.mean_frames`.
        heading: The camera's heading (deg) against time (s), as simulated.
        t_start: (W, nf) each window's frames' start times (s, the camera's clock).
        t_mid: (W,) the time the speed is changed about (the window's middle).
        noise_var: (24, 32) each pixel's noise variance (degC^2).
        delta: Half the central difference's step (deg/s; deg/s times the frame
            period for the heading).
        period: The frame period (s; default: the spacing of ``t_start``'s columns).
    """
    w, nf = t_start.shape
    frames_t, where = np.unique(t_start, return_inverse=True)
    if period is None:
        period = float(t_start[0, 1] - t_start[0, 0]) if nf > 1 else 0.125
    t_f = frames_t + period / 2
    shift = delta * period

    def render(rate: float, offset: float) -> np.ndarray:
        def turned(t: np.ndarray) -> np.ndarray:
            # frames' times come as [starts, starts + ts, starts + 2 ts]: each its frame's
            mid = np.tile(t_f, len(t) // len(t_f))
            return np.asarray(heading(t) + rate * (t - mid) + offset)

        return np.asarray(np.clip(mean_frames(frames_t, turned), PIXEL_MIN_C, PIXEL_MAX_C))

    d_rate = (render(delta, 0.0) - render(-delta, 0.0)) / (2 * delta)
    d_turn = (render(0.0, shift) - render(0.0, -shift)) / (2 * shift)
    idx = where.reshape(w, nf)
    lever = (t_f[idx] - t_mid[:, None])[..., None, None]  # (W, nf, 1, 1) s
    d = d_rate[idx] + lever * d_turn[idx]
    return np.asarray((d**2 / noise_var).sum(axis=(1, 2, 3)))


def simulated(manifest: Manifest) -> bool:
    """Whether the dataset was made by ``todo simulate`` (so its windows can be rendered)."""
    return bool((manifest.simulator or {}).get("preset"))


def acquisition_bounds(
    data: Path, manifest: Manifest, acquisition: str, frame_index: np.ndarray, nf: int
) -> np.ndarray:
    """(W,) the bound (deg/s) of each window of one simulated acquisition.

    Args:
        data: The dataset.
        manifest: Its manifest (simulated: :func:`simulated`).
        acquisition: The acquisition's id.
        frame_index: (W,) each window's first frame's number in the acquisition.
        nf: Frames per window.
    """
    from thermal_odometry_cli.sim.presets import AcquisitionSim, SimulateConfig

    record: Mapping[str, Any] = manifest.simulator or {}
    config = SimulateConfig.from_record(dict(record), data)
    a = next(a for a in manifest.acquisitions if a.id == acquisition)
    assert config.counts is not None
    sim = AcquisitionSim(config, a.environment, a.index, config.counts[a.environment][a.index - 1])
    period = sim.period_s
    k = frame_index[:, None] + np.arange(nf)[None, :]
    t_start = k * period
    t_mid = (frame_index + nf / 2) * period
    fisher = np.zeros(len(frame_index))
    for i in range(0, len(frame_index), 256):  # bounded memory
        sl = slice(i, i + 256)
        fisher[sl] = window_fisher(
            sim.camera.mean_frames,
            sim.trace.angle,
            t_start[sl],
            t_mid[sl],
            sim.camera.pixel_noise_var(),
            period=period,
        )
    with np.errstate(divide="ignore"):
        return np.asarray(1.0 / np.sqrt(fisher))


_CACHE: dict[tuple[str, str, int, bytes], np.ndarray] = {}  # the CNN and the baseline share


def _cached(data: Path, manifest: Manifest, name: str, idx: np.ndarray, nf: int) -> np.ndarray:
    shards = next(a for a in manifest.acquisitions if a.id == name).shards
    key = (
        str(Path(data).resolve()),
        name,
        nf,
        idx.tobytes() + str([s.sha256 for s in shards]).encode(),
    )
    if key not in _CACHE:
        if len(_CACHE) > 64:
            _CACHE.clear()
        _CACHE[key] = acquisition_bounds(data, manifest, name, idx, nf)
    return _CACHE[key]


def window_bounds(data: Path, frames: Any, starts: np.ndarray, nf: int) -> np.ndarray | None:
    """(N,) the bound (deg/s) of each window starting at row ``starts`` of ``frames``
    (:func:`~thermal_odometry_cli.dataset.reader.load_frames`), or None when the data
    was not simulated (a recording's scene is unknown: no bound)."""
    manifest = Manifest.read(data)
    if not simulated(manifest):
        return None
    out = np.full(len(starts), np.nan)
    acq = frames.acquisition[starts]
    for j, name in enumerate(frames.acquisition_ids):
        rows = np.flatnonzero(acq == j)
        if len(rows):
            idx = frames.frame_index[starts[rows]].astype(np.int64)
            out[rows] = _cached(data, manifest, name, idx, nf)
    return out
