"""Where a trained ``shift`` loses to the calibrated baseline on a held-out acquisition:
its measurement, its fusion or its gain (docs/results.md).

Run on demand (about 40 s on 2 idle cores with --every-frame; the run and the dataset from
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

With ``--every-frame``, the same estimates at every frame of the held-out acquisition
(labels from the angle track, accelerations and reversals included): the RMSE inside the
segments and over the transitions, the transitions' mean error times the sign of the
speed (negative: too slow), and the heading error after 60 s; and the model with its
pairs of frames weighed alike at inference (``pair_mean``, trained without it).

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
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from thermal_odometry_cli.dataset.reader import Frames, load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.windows import make_windows, track_speed
from thermal_odometry_cli.evaluation.baseline import window_speeds
from thermal_odometry_cli.evaluation.calibration import fit_gain
from thermal_odometry_cli.evaluation.metrics import window_heading_errors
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
    ap.add_argument(
        "--every-frame", action="store_true", help="also every frame: segments, transitions"
    )
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    model, scale = load_model(args.run / CHECKPOINT_FILE)
    if not isinstance(model, MotionShiftNet):
        raise SystemExit(f"{args.run} holds a {type(model).__name__}, not shift")
    model.eval()
    info = json.loads((args.run / "run.json").read_text())
    manifest = Manifest.read(args.data)
    s = manifest.sensor

    remap = equal_angle_remap(_declared_lens(manifest).lens(s.fov_deg))

    def estimates(
        windows: np.ndarray, pixels: np.ndarray | None, start: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The model's output and its displacements averaged alike (nominal deg/s), and
        the baseline through the declared lens where ``pixels`` are given."""
        x = torch.from_numpy(windows)
        x = (x - x.mean((1, 2, 3), keepdim=True)) / scale
        with torch.no_grad():
            out = torch.cat([model(x[i : i + BATCH]) for i in range(0, len(x), BATCH)])
            d = torch.cat(
                [model.displacements(x[i : i + BATCH])[0] for i in range(0, len(x), BATCH)]
            )
        base = (
            np.zeros(0)
            if pixels is None
            else window_speeds(pixels, start, 3, s.fov_deg[0], s.fps, True, remap)
        )
        return (
            200 * out.double().numpy(),
            d.mean((1, 2)).double().numpy() * model.gain0 * 200,
            base,
        )

    def read(frames: Frames, baseline: bool) -> tuple[np.ndarray, ...]:
        w = make_windows(frames, 3, 1)
        return (*estimates(w.x, frames.pixels if baseline else None, w.start), w.y.astype(float))

    held_out = load_frames(args.data, acquisitions=[args.held_out])
    out, disp, base, y = read(held_out, True)
    print(f"{args.held_out} ({len(y)} windows), run {args.run}")
    print("| estimate | gain | RMSE |\n|---|---|---|")
    print(f"| the model as trained | 1 | {np.sqrt(np.mean((out - y) ** 2)):.2f} |")
    best: dict[str, float] = {}
    for key, name, e in (
        ("out", "the model, at its best gain", out),
        ("disp", "its displacements averaged alike, at their best gain", disp),
        ("base", "the baseline through the declared lens, at its best gain", base),
    ):
        best[key], rmse = _best_gain(e, y)
        print(f"| {name} | {best[key]:.4f} | {rmse:.2f} |")
    if args.every_frame:
        _every_frame(held_out, args.held_out, s.fps, estimates, model, best)
    by_env: dict[str, list[float]] = defaultdict(list)
    outputs, labels, groups = [], [], []
    print("\nthe model's best gain on each training acquisition:")
    for i, acq in enumerate(info["train_acquisitions"]):
        o, _, _, label = read(load_frames(args.data, acquisitions=[acq]), False)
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


def _every_frame(
    frames: Frames,
    acq: str,
    fps: float,
    estimates: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]],
    model: MotionShiftNet,
    best: dict[str, float],
) -> None:
    """The table of ``--every-frame``: each estimate at every frame of ``acq``
    (``frames``); the averaged displacements and the baseline at the gains that fit its
    segment windows best (``best``)."""
    allw = make_windows(frames, 3, 1, segments=False)
    seg = make_windows(frames, 3, 1)
    inside = np.isin(allw.start, seg.start)
    truth = track_speed(frames, allw.start, 3, fps).astype(np.float64)
    out, disp, base = estimates(allw.x, frames.pixels, allw.start)
    model.pair_mean, kept = True, model.pair_mean
    alike = estimates(allw.x, None, allw.start)[0]
    model.pair_mean = kept
    print(f"\nevery frame of {acq} ({inside.sum()} in segments, {(~inside).sum()} in transitions)")
    print(
        "| estimate | segment windows (their labels) | in segments | over transitions "
        "| transitions: mean error x sign | heading 60 s (deg) |\n|---|---|---|---|---|---|"
    )
    angle = frames.angle_deg.astype(np.float64)
    at = np.searchsorted(allw.start, seg.start)
    for name, e in (
        ("the model as trained", out),
        ("the model, its pairs weighed alike at inference", alike),
        ("its displacements averaged alike, at their best gain", best["disp"] * disp),
        ("the baseline through the declared lens, at its best gain", best["base"] * base),
    ):
        err = e - truth
        tr = ~inside
        h = window_heading_errors(angle, 3, allw.start, e, fps, (60.0,))["60s"]
        print(
            f"| {name} | {np.sqrt(np.mean((e[at] - seg.y) ** 2)):.2f} "
            f"| {np.sqrt(np.mean(err[inside] ** 2)):.2f} "
            f"| {np.sqrt(np.mean(err[tr] ** 2)):.2f} "
            f"| {np.mean(err[tr] * np.sign(truth[tr])):+.2f} | {h:.1f} |"
        )


if __name__ == "__main__":
    main()
