"""What refitting a ``shift`` run's gain as the baseline's is fitted is worth: each run's
RMSE as trained and after :func:`~thermal_odometry_cli.training.gain.refit_gain` (the gain
curve flat, one gain fitted by the baseline's robust least squares on the run's own
training acquisitions), alone and in ensembles; on held-out folds, the heading error
after 60 s over every frame too.

Run on demand (not part of the test suite):

    # held-out folds: each fold's runs in every --runs, and the mean of them all
    python -m tests.benchmarks.flat_gain --data paper-real --folds 13-18 \\
        --runs runs-w2rb3 --runs runs-sp
    # the inner validation: --inner-val runs of one fold, on their inner acquisitions
    python -m tests.benchmarks.flat_gain --data paper-real --inner \\
        runs-iv-warp2/shift/nf3-nr1/fold-13 runs-iv-sp/shift/nf3-nr1/fold-13

The fit uses a run's training acquisitions only (an ``--inner-val`` run's, less its inner
ones), so no evaluated window reaches it. RMSE (deg/s) on the segment windows; the
numbers are simulated.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tests.benchmarks.physics_results import _folds
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import fold as get_fold
from thermal_odometry_cli.dataset.windows import make_windows
from thermal_odometry_cli.evaluation.estimators import predict
from thermal_odometry_cli.evaluation.metrics import window_heading_errors
from thermal_odometry_cli.model.checkpoint import load_model, read_run_info, run_dir
from thermal_odometry_cli.model.shift import MotionShiftNet
from thermal_odometry_cli.training.gain import refit_gain


class _Windows:
    """Each acquisition's segment windows, loaded once."""

    def __init__(self, data: Path) -> None:
        self.data, self.cache = data, {}  # type: ignore[var-annotated]

    def __call__(self, acquisition: str) -> Any:
        if acquisition not in self.cache:
            frames = load_frames(self.data, acquisitions=[acquisition], pixels="celsius")
            self.cache[acquisition] = make_windows(frames, 3, 1)
        return self.cache[acquisition]

    def every(self, acquisition: str) -> tuple[Any, np.ndarray, np.ndarray]:
        """The acquisition's window at every frame, where its segment windows are among
        them, and its angle track (deg)."""
        frames = load_frames(self.data, acquisitions=[acquisition], pixels="celsius")
        every = make_windows(frames, 3, 1, segments=False)
        at = np.searchsorted(every.start, self(acquisition).start)
        return every, at, frames.angle_deg.astype(np.float64)


def _both(
    run: Path, fit_on: list[str], xs: dict[str, np.ndarray], windows: _Windows
) -> tuple[Any, ...]:
    """A run's speeds on each acquisition's windows ``xs``, as trained and refitted, and
    the gain."""
    model, scale = load_model(run / "checkpoint.pt")
    if not isinstance(model, MotionShiftNet):
        raise SystemExit(f"{run} is not a shift run")
    before = {a: predict(model, scale, x) for a, x in xs.items()}
    fit = refit_gain(model, scale, ((windows(a).x, windows(a).y) for a in fit_on))
    after = {a: predict(model, scale, x) for a, x in xs.items()}
    return before, after, fit.gain


def _heading(angle: np.ndarray, starts: np.ndarray, speeds: np.ndarray, fps: float) -> float:
    """The heading error (deg) after 60 s of the speeds of the windows at ``starts``; NaN
    for an acquisition shorter than 60 s."""
    errors = window_heading_errors(angle, 3, starts, speeds.astype(np.float64), fps, (60.0,))
    return errors.get("60s", float("nan"))


def _rmse(p: np.ndarray, y: np.ndarray) -> float:
    return float(np.sqrt(np.mean((p.astype(np.float64) - y) ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--runs", type=Path, action="append", default=[])
    ap.add_argument("--folds", default=None, help="e.g. 13-18")
    ap.add_argument("--inner", type=Path, nargs="+", default=[], help="--inner-val runs")
    args = ap.parse_args()
    torch.set_num_threads(1)
    windows = _Windows(args.data)
    if args.inner:
        print("| run | inner acquisition | as trained | refitted (gain) |")
        print("|---|---|---|---|")
        for run in args.inner:
            info = read_run_info(run) or {}
            inner = info.get("inner_validation", {}).get("acquisitions")
            if not inner:
                raise SystemExit(f"{run} is not an --inner-val run")
            fit_on = [a for a in info["train_acquisitions"] if a not in inner]
            before, after, gain = _both(run, fit_on, {a: windows(a).x for a in inner}, windows)
            for a in inner:
                y = windows(a).y
                print(
                    f"| {run} | {a} | {_rmse(before[a], y):.2f} | "
                    f"{_rmse(after[a], y):.2f} ({gain:.4f}) |",
                    flush=True,
                )
        return
    m = Manifest.read(args.data)
    listed = [int(f["fold"]) for f in (m.folds or {}).get("folds", [])]
    names = [str(r) for r in args.runs] + (["mean of them"] if len(args.runs) > 1 else [])
    fps = m.sensor.fps
    print(
        "| fold | held out | "
        + " | ".join(f"{n}: RMSE / heading 60 s, as trained; refitted" for n in names)
        + " |"
    )
    print("|---|---|" + "---|" * len(names))
    rows = []
    for k in _folds(args.folds, listed):
        f = get_fold(m, k, args.data)
        dirs = [run_dir(r, 3, 1, k, "shift") for r in args.runs]
        if not all((d / "checkpoint.pt").exists() for d in dirs):
            print(f"| {k} | {f.test[0]} | (not every run has this fold) |")
            continue
        test, y = f.test[0], windows(f.test[0]).y
        every, at, angle = windows.every(test)
        got = [_both(d, list(f.train), {test: every.x}, windows) for d in dirs]
        pairs = [(b[test], a[test]) for b, a, _ in got]
        if len(pairs) > 1:
            pairs.append(tuple(np.mean([p[i] for p in pairs], 0) for i in (0, 1)))
        start = every.start
        row = [
            (
                _rmse(b[at], y),
                _rmse(a[at], y),
                _heading(angle, start, b, fps),
                _heading(angle, start, a, fps),
            )
            for b, a in pairs
        ]
        rows.append(row)
        cells = " | ".join(f"{b:.2f} / {hb:.1f}; {a:.2f} / {ha:.1f}" for b, a, hb, ha in row)
        gains = ", ".join(f"{g:.4f}" for *_, g in got)
        print(f"| {k} | {test} | {cells} | (gains {gains})", flush=True)
    if rows:
        med = [
            "{:.2f} / {:.1f}; {:.2f} / {:.1f}".format(
                *(statistics.median(r[i][j] for r in rows) for j in (0, 2, 1, 3))
            )
            for i in range(len(names))
        ]
        print(f"| median | {len(rows)} folds | " + " | ".join(med) + " |")


if __name__ == "__main__":
    main()
