"""Where a trained ``shift`` loses to the calibrated baseline on a held-out acquisition:
its measurement, its fusion or its gain (docs/results.md).

Run on demand (about 3 minutes on 2 cores; the run and the dataset from
``tests.benchmarks.physics_results``):

    python -m tests.benchmarks.shift_decomposition --data paper-real \\
        --run runs-warp2/shift/nf3-nr1/fold-13 --held-out garden-01

On the held-out acquisition's segment windows (Nf=3), the RMSE (deg/s) of:

- the model as trained, and scaled by the one gain that fits the held-out labels
  best (what is left once the scale is right);
- its displacements averaged alike, at the nominal 55/32 deg a pixel x 8 fps, scaled
  likewise (its measurement without its learned fusion);
- the baseline through the declared lens, at the same best gain;
- the model's output refitted by the calibrated baseline's robust gain
  (``fit_gain``) on the run's training acquisitions, a real estimate.

And, on each of the run's training acquisitions, the model's best gain: how much the
scale that turns image motion into degrees differs between environments (parallax:
near things move more, ``1 + r / D``). A best gain uses the labels it is scored on, so
these numbers diagnose; they are not estimates. Simulated.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.windows import make_windows
from thermal_odometry_cli.evaluation.baseline import window_speeds
from thermal_odometry_cli.evaluation.calibration import fit_gain
from thermal_odometry_cli.evaluation.remap import equal_angle_remap
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, load_model
from thermal_odometry_cli.model.shift import MotionShiftNet

from .physics_results import _declared_lens

BATCH = 512


def _best_gain(estimate: np.ndarray, label: np.ndarray) -> tuple[float, float]:
    """The gain that fits ``label`` best, and the RMSE at it."""
    g = float(estimate @ label / (estimate @ estimate))
    return g, float(np.sqrt(np.mean((g * estimate - label) ** 2)))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--run", type=Path, required=True, help="a shift run's directory")
    ap.add_argument("--held-out", required=True, help="the run's held-out acquisition")
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    model, scale = load_model(args.run / CHECKPOINT_FILE)
    if not isinstance(model, MotionShiftNet):
        raise SystemExit(f"{args.run} holds a {type(model).__name__}, not shift")
    model.eval()
    info = json.loads((args.run / "run.json").read_text())
    manifest = Manifest.read(args.data)
    s = manifest.sensor

    def read(acq: str, baseline: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        frames = load_frames(args.data, acquisitions=[acq])
        w = make_windows(frames, 3, 1)
        x = torch.from_numpy(w.x)
        x = (x - x.mean((1, 2, 3), keepdim=True)) / scale
        with torch.no_grad():
            out = torch.cat([model(x[i : i + BATCH]) for i in range(0, len(x), BATCH)])
            d = torch.cat(
                [model.displacements(x[i : i + BATCH])[0] for i in range(0, len(x), BATCH)]
            )
        assert frames.pixels is not None
        remap = equal_angle_remap(_declared_lens(manifest).lens(s.fov_deg))
        base = (
            window_speeds(frames.pixels, w.start, 3, s.fov_deg[0], s.fps, True, remap)
            if baseline
            else np.zeros(0)
        )
        return (
            200 * out.double().numpy(),
            d.mean((1, 2)).double().numpy() * model.gain0 * 200,  # nominal deg/s
            base,
            w.y.astype(np.float64),
        )

    out, disp, base, y = read(args.held_out, True)
    print(f"{args.held_out} ({len(y)} windows), run {args.run}")
    print("| estimate | gain | RMSE |\n|---|---|---|")
    print(f"| the model as trained | 1 | {np.sqrt(np.mean((out - y) ** 2)):.2f} |")
    for name, e in (
        ("the model, at its best gain", out),
        ("its displacements averaged alike, at their best gain", disp),
        ("the baseline through the declared lens, at its best gain", base),
    ):
        g, rmse = _best_gain(e, y)
        print(f"| {name} | {g:.4f} | {rmse:.2f} |")
    by_env: dict[str, list[float]] = defaultdict(list)
    outputs, labels, groups = [], [], []
    print("\nthe model's best gain on each training acquisition:")
    for i, acq in enumerate(info["train_acquisitions"]):
        o, _, _, label = read(acq, False)
        g, _ = _best_gain(o, label)
        by_env[acq.rsplit("-", 1)[0]].append(g)
        outputs.append(o)
        labels.append(label)
        groups.append(np.full(len(o), i))
        print(f"  {acq}: {g:.4f}")
    fit = fit_gain(*(np.concatenate(v) for v in (outputs, labels, groups)))
    refit = np.sqrt(np.mean((fit.apply(out) - y) ** 2))
    print(
        f"the model refitted by the baseline's robust gain on its training acquisitions "
        f"(gain {fit.gain:.4f}, offsets {'kept' if fit.offsets_used else 'not kept'}): "
        f"{args.held_out} RMSE {refit:.2f}"
    )
    for env, gains in by_env.items():
        print(f"{env}: median {statistics.median(gains):.4f} ({min(gains):.4f}-{max(gains):.4f})")


if __name__ == "__main__":
    main()
