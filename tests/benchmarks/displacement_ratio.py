"""How far a ``shift`` run's search reads the motion, by speed: each pair's displacement
(px, the search's minimum refined by its parabola, before any learned gain) over the
nominal motion (the label's speed over the sensor's nominal pitch and rate), on one
acquisition's segment windows, with the images' means handled three ways.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.displacement_ratio --data paper-real \\
        --run runs-sp/shift/nf3-nr1/fold-14 --acquisition garden-02

The ways: ``image mean`` (each subpage image less its own mean, as ``subpage_pairs=1``
without ``zero_mean``), ``zero_mean`` (each shift's cost the variance of the difference
over the overlap) and ``none`` (the squared difference of the images as they are). The
run's learned lens, prefilter and pixel weights are used by all three; its parabola's
learned correction and its gain are not. A ratio that falls with speed is motion the
search reads short. The numbers are simulated.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.windows import Normalisation, make_windows
from thermal_odometry_cli.model.checkpoint import load_model
from thermal_odometry_cli.model.shift import NOMINAL_DEG_PER_PX, NOMINAL_FPS, MotionShiftNet

SPEEDS = (20, 40, 80, 120, 160, 200)


def _search(m: MotionShiftNet, img: torch.Tensor) -> torch.Tensor:
    """Each pair's and region's displacement (px): the costs' minimum and its parabola."""
    cost = m.costs(img)
    at = cost.argmin(-1).clamp(1, m.n_shifts - 2)
    y0, y1, y2 = cost.gather(-1, torch.stack([at - 1, at, at + 1], -1)).unbind(-1)
    bend = y0 - 2 * y1 + y2
    ok = torch.isfinite(bend) & (bend > 0)
    frac = torch.where(ok, 0.5 * (y0 - y2) / torch.where(ok, bend, 1.0), 0.0).clamp(-0.5, 0.5)
    return (at - m.max_shift).to(frac.dtype) + frac


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--run", type=Path, required=True, help="a shift run directory")
    ap.add_argument("--acquisition", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model, scale = load_model(args.run / "checkpoint.pt")
    if not isinstance(model, MotionShiftNet):
        raise SystemExit(f"{args.run} is not a shift run")
    frames = load_frames(args.data, acquisitions=[args.acquisition], pixels="celsius")
    w = make_windows(frames, model.nf, model.nr)
    x = torch.from_numpy(Normalisation(scale).apply(w.x))
    m = model
    pairs_per_s = NOMINAL_FPS * (2 if m.sub_pairs else 1)
    with torch.no_grad():
        img = m.prefilter(m.resample(m.subpage_images(x.float())))
        if m.sub_pairs:
            img = img.reshape(img.shape[0], -1, 1, m.h, m.w)
        kept = m.zero_mean
        ways = {}
        m.zero_mean = False
        if m.sub_pairs:
            ways["image mean"] = _search(m, img - img.mean((-2, -1), keepdim=True))
        ways["none"] = _search(m, img)
        m.zero_mean = True
        ways["zero_mean"] = _search(m, img)
        m.zero_mean = kept
    print(f"{args.run} on {args.acquisition}: displacement / nominal motion")
    print("| deg/s | windows | " + " | ".join(ways) + " |")
    print("|---|---|" + "---|" * len(ways))
    for v in SPEEDS:
        sel = np.abs(np.abs(w.y) - v) < 5
        if not sel.any():
            continue
        nominal = v / pairs_per_s / (NOMINAL_DEG_PER_PX * m.nr)
        sign = torch.from_numpy(np.sign(w.y[sel])).float()
        cells = [
            f"{float((d[torch.from_numpy(sel)].mean((-1, -2)) * sign).mean()) / nominal:.3f}"
            for d in ways.values()
        ]
        print(f"| {v} | {int(sel.sum())} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
