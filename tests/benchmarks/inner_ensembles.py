"""Ensembles on the inner validation: each ``--inner-val`` run of one fold alone, and the mean
of every subset of two or more of them, on that fold's inner-validation acquisitions (its
training acquisitions held out of the fit; the fold's held-out acquisition is never read).

Run on demand (not part of the test suite):

    python -m tests.benchmarks.inner_ensembles --data paper-real \\
        runs-iv-warp2/shift/nf3-nr1/fold-13 runs-iv-w2rb3/shift/nf3-nr1/fold-13

For each inner acquisition and candidate: the RMSE (deg/s) on its segment windows, as
``todo train --inner-val`` reports it, and the heading error after 60 s over every frame;
then, for the garden and for the indoor acquisitions, the geometric mean over them of each
candidate's RMSE ratio to the first run's (docs/results.md's rule; over two folds, with as
many inner acquisitions each, the square root of the product of the two folds' means). The
runs must be of one fold, with the same inner acquisitions. With ``--refit-gain``, each
``shift`` run's gain is first refitted on its own inner training acquisitions
(:func:`~thermal_odometry_cli.training.gain.refit_gain`, as ``todo train --refit-gain``
does), and every candidate is compared with the first run as trained. The numbers are
simulated.
"""

from __future__ import annotations

import argparse
import itertools
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.windows import make_windows
from thermal_odometry_cli.evaluation.estimators import (
    Estimator,
    ensemble_estimator,
    load_estimator,
    predict,
)
from thermal_odometry_cli.evaluation.metrics import window_heading_errors
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, load_model, read_run_info
from thermal_odometry_cli.training.gain import refit_gain


def _refitted(run: Path, info: Any, inner: list[str], data: Path) -> Estimator:
    """The run's estimator with its gain refitted on its inner training acquisitions."""
    model, scale = load_model(run / CHECKPOINT_FILE)
    fit_on = [a for a in info["train_acquisitions"] if a not in inner]
    windows = (
        make_windows(load_frames(data, acquisitions=[a], pixels="celsius"), 3, 1) for a in fit_on
    )
    refit_gain(model, scale, ((w.x, w.y) for w in windows))
    return replace(load_estimator(run), _predict=lambda x: predict(model, scale, x))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("runs", type=Path, nargs="+", help="--inner-val run directories, one fold")
    ap.add_argument("--refit-gain", action="store_true", help="each run also refitted")
    args = ap.parse_args()
    infos = [read_run_info(r) for r in args.runs]
    inner = [(i or {}).get("inner_validation", {}).get("acquisitions") for i in infos]
    if not inner[0] or any(a != inner[0] for a in inner):
        raise SystemExit("give --inner-val runs of one fold, with the same inner acquisitions")
    test = {a for i in infos for a in (i or {}).get("test_acquisitions", [])}
    members = [load_estimator(r) for r in args.runs]
    if len(members) > 1:
        ensemble_estimator(members)  # refuses runs of other folds, data or windows
    names = [str(r) for r in args.runs]
    if args.refit_gain:  # the refitted runs as candidates of their own, after the runs
        pairs = zip(args.runs, infos, strict=True)
        members += [_refitted(r, info, inner[0], args.data) for r, info in pairs]
        names += [f"{r} refitted" for r in args.runs]
    # each candidate: the members it averages (one alone, or a subset: todo eval's mean)
    cands: dict[str, tuple[int, ...]] = {names[k]: (k,) for k in range(len(members))}
    for n in range(2, len(members) + 1):
        for sub in itertools.combinations(range(len(members)), n):
            cands["mean of " + " + ".join(names[k] for k in sub)] = sub
    fps = Manifest.read(args.data).sensor.fps
    rmse: dict[str, dict[str, float]] = {name: {} for name in cands}
    for acq in inner[0]:
        assert acq not in test  # an inner acquisition is a training one
        frames = load_frames(args.data, acquisitions=[acq], pixels="celsius")
        seg = make_windows(frames, 3, 1)
        every = make_windows(frames, 3, 1, segments=False)
        at = np.searchsorted(every.start, seg.start)
        angle = frames.angle_deg.astype(np.float64)
        alone = [m.predict_windows(every.x) for m in members]  # each member once
        for name, sub in cands.items():
            p = np.mean([alone[k] for k in sub], axis=0).astype(np.float64)
            r = float(np.sqrt(np.mean((p[at] - seg.y) ** 2)))
            h = window_heading_errors(angle, 3, every.start, p, fps, (60.0,))["60s"]
            rmse[name][acq] = r
            print(f"{acq} | {name} | RMSE {r:.2f} | heading 60 s {h:.1f}", flush=True)
    ref = rmse[names[0]]
    for env, indoor in (("garden", False), ("indoor", True)):
        group = [a for a in inner[0] if a.startswith("garden-") != indoor]
        if not group:
            continue
        for name in cands:
            g = math.exp(sum(math.log(rmse[name][a] / ref[a]) for a in group) / len(group))
            print(f"{env} ({len(group)}) | {name} | ratio to the first {g:.3f}")


if __name__ == "__main__":
    main()
