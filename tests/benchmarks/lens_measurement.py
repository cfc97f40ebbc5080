"""How much of a measurement's error is the lens: ``shift``'s search, untrained, on one
acquisition's segment pairs, through no lens, through the declared lens's remap, and
through what each of ``shift``'s learned lenses can express (docs/training.md).

Run on demand (about 15 s on 2 cores):

    python -m tests.benchmarks.lens_measurement --data paper-real --acquisition garden-01

For every pair of consecutive frames in the acquisition's segments, each
measurement's displacement (the mean of the two subpages'), scaled by the one gain
that fits the labels best (so a scale error costs nothing), against the segment's
speed: the RMSE in deg/s, below and from 80 deg/s. The measurements:

- the baseline's phase correlation as it is and through the declared lens's remap
  (``todo baseline``; the remap is the calibrated baseline's);
- ``shift``'s own measurement, untrained (whole-pixel SSD and a parabola, every
  learned step at its start: the identity), on the
  subpage images as they are; through the declared lens's full remap; through its
  columns alone (each pixel's row kept); through its columns averaged over the rows
  (all that ``warp=1`` can express); through ``warp=2``'s five terms fitted by least
  squares to the remap (all that it can express).

The dataset must come from the simulator (its manifest records the drawn lens). The
numbers are simulated.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.windows import window_starts
from thermal_odometry_cli.evaluation.baseline import consecutive_shifts
from thermal_odometry_cli.evaluation.remap import (
    Remap,
    apply_remap,
    equal_angle_remap,
    remap_from_coordinates,
)
from thermal_odometry_cli.lens import Lens, pixel_directions, project
from thermal_odometry_cli.model.shift import MotionShiftNet

from .physics_results import _declared_lens

FAST_DPS = 80.0
BATCH = 512


def _fit(shift: np.ndarray, speed: np.ndarray) -> tuple[float, float, float]:
    """RMSE overall, below and from FAST_DPS, after the best single gain."""
    gain = float(shift @ speed / (shift @ shift))
    err = gain * shift - speed
    fast = np.abs(speed) >= FAST_DPS
    return tuple(float(np.sqrt(np.mean(e**2))) for e in (err, err[~fast], err[fast]))  # type: ignore[return-value]


def _sources(lens: Lens) -> tuple[np.ndarray, np.ndarray]:
    """(24, 32) columns and rows where ``lens`` images each equal-angle pixel."""
    x, y = project(lens, *pixel_directions(Lens("equal-angle", lens.hfov_deg, lens.vfov_deg)))
    return x, y


def _five_terms(lens: Lens) -> tuple[np.ndarray, np.ndarray]:
    """``warp=2``'s terms fitted to the remap of ``lens``: its (a1, a2, a3) and (b1, b2)."""
    x, y = _sources(lens)
    gy, gx = np.mgrid[0:24, 0:32].astype(np.float64)
    c, r = 15.5, 11.5
    t2, s2 = ((gx - c) / c) ** 2, ((gy - r) / r) ** 2
    cols = np.stack([(gx - c) * (t2 - 1), (gx - c) * (t2**2 - 1), (gx - c) * s2], -1)
    rows = np.stack([(gy - r) * t2, (gy - r) * s2], -1)
    a = np.linalg.lstsq(cols.reshape(-1, 3), (x - gx).ravel(), rcond=None)[0]
    b = np.linalg.lstsq(rows.reshape(-1, 2), (y - gy).ravel(), rcond=None)[0]
    return a, b


def _search(
    x: torch.Tensor,
    model: MotionShiftNet,
    lens: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> np.ndarray:
    """Each pair's displacement (px): the mean over subpages of the untrained model's own
    measurement (:meth:`MotionShiftNet.displacements`: its search, parabola and
    prefilter, the last the identity untrained), its subpage images read through
    ``lens`` in place of its learned lens (None: its own)."""
    if lens is not None:
        model.resample = lens  # type: ignore[assignment,method-assign]  # this instance
    try:
        with torch.no_grad():
            d = [model.displacements(x[i : i + BATCH])[0] for i in range(0, len(x), BATCH)]
    finally:
        model.__dict__.pop("resample", None)
    return torch.cat(d).mean((-1, -2)).double().numpy()


def _through(remap: Remap) -> Callable[[torch.Tensor], torch.Tensor]:
    def read(img: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(apply_remap(remap, img.double().numpy())).float()

    return read


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--acquisition", default="garden-01")
    args = ap.parse_args(argv)
    manifest = Manifest.read(args.data)
    lens = _declared_lens(manifest).lens(manifest.sensor.fov_deg)
    frames = load_frames(args.data, acquisitions=[args.acquisition], pixels="celsius")
    assert frames.pixels is not None
    firsts = window_starts(frames, 2)
    speed = frames.speed_dps[firsts].astype(np.float64)
    remap = equal_angle_remap(lens)
    x, _ = _sources(lens)
    gy = np.mgrid[0:24, 0:32][0].astype(np.float64)
    a, b = _five_terms(lens)
    model = MotionShiftNet(2, 1, manifest.sensor.reading_pattern)
    warp2 = MotionShiftNet(2, 1, manifest.sensor.reading_pattern, warp=2)
    with torch.no_grad():
        assert warp2.warp is not None and warp2.warp_rows is not None
        warp2.warp.copy_(torch.from_numpy(a[:2]))
        warp2.warp_rows.copy_(torch.from_numpy(np.array([a[2], *b])))
    pairs = torch.from_numpy(np.stack([frames.pixels[firsts], frames.pixels[firsts + 1]], 1))
    pairs = pairs - pairs.mean((1, 2, 3), keepdim=True)
    chess = manifest.sensor.reading_pattern == "chess"
    rows: dict[str, np.ndarray] = {
        "phase correlation, as it is": consecutive_shifts(frames.pixels, firsts, chess, None),
        "phase correlation, declared remap": consecutive_shifts(
            frames.pixels, firsts, chess, remap
        ),
        "search, as it is": _search(pairs, model),  # warp=0: no lens
        "search, declared remap": _search(pairs, model, _through(remap)),
        "search, its columns alone": _search(pairs, model, _through(remap_from_coordinates(x, gy))),
        "search, its columns alike by row (warp=1's reach)": _search(
            pairs, model, _through(remap_from_coordinates(np.broadcast_to(x.mean(0), x.shape), gy))
        ),
        "search, warp=2's five terms fitted": _search(pairs, warp2),
    }
    print(f"{args.acquisition}: {len(firsts)} segment pairs, lens {lens}")
    print(f"a1 a2 a3 = {np.round(a, 4)}, b1 b2 = {np.round(b, 4)}")
    print("| measurement | RMSE | below 80 deg/s | from 80 deg/s |\n|---|---|---|---|")
    for name, shift in rows.items():
        print("| {} | {:.2f} | {:.2f} | {:.2f} |".format(name, *_fit(shift, speed)))


if __name__ == "__main__":
    main()
