"""What the held-out environment's own gain is worth: each estimator's gain (and offsets,
where they help) fitted on the fold's training acquisitions of the held-out acquisition's
environment alone, against the fit on every training acquisition.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.environment_gain --data paper-real --folds 13-18 \\
        --runs runs-warp2 --runs runs-w2rb3 [--model shift]

For each fold: the calibrated baseline (`todo baseline`'s fit, through the lens the
dataset was drawn with) fitted on every training acquisition and on those of the held-out
environment alone; and the trained model (the ensemble of the fold's runs in every
``--runs``) as trained and with a gain fitted the same way on that environment's training
acquisitions. RMSE (deg/s) on the held-out acquisition's segment windows, and the gains.
The fold's held-out acquisition reaches no fit. A scene's depth sets how fast its image
moves (parallax, docs/simulator.md), so one gain fitted on near indoor scenes and far
gardens together is right for neither; this measures by how much. The numbers are
simulated.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace
from pathlib import Path

import numpy as np

from tests.benchmarks.physics_results import _declared_lens, _folds
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import fold as get_fold
from thermal_odometry_cli.dataset.split import held_out_environment
from thermal_odometry_cli.dataset.windows import make_windows
from thermal_odometry_cli.evaluation.baseline import window_speeds
from thermal_odometry_cli.evaluation.calibration import ShiftCache, calibrate, fit_gain
from thermal_odometry_cli.evaluation.estimators import load_estimators
from thermal_odometry_cli.evaluation.remap import equal_angle_remap
from thermal_odometry_cli.model.checkpoint import run_dir


def _rmse(p: np.ndarray, y: np.ndarray) -> float:
    return float(np.sqrt(np.mean((p - y) ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--runs", type=Path, action="append", required=True)
    ap.add_argument("--model", default="shift")
    ap.add_argument("--folds", default=None, help="e.g. 13-18")
    args = ap.parse_args()
    m = Manifest.read(args.data)
    s = m.sensor
    lens = _declared_lens(m)
    remap = equal_angle_remap(lens.lens(s.fov_deg))
    cache = ShiftCache()
    chess = s.reading_pattern == "chess"
    rows = []
    print(
        "| fold | held out | baseline: all / own env (gain) | model: as trained / own env (gain) |"
    )
    print("|---|---|---|---|")
    listed = [int(f["fold"]) for f in (m.folds or {}).get("folds", [])]
    if not listed:
        raise SystemExit(f"{args.data} has no folds: run `todo split --test-env all` first")
    for k in _folds(args.folds, listed):
        f = get_fold(m, k, args.data)
        env = held_out_environment(f.test)
        own = replace(f, train=tuple(a for a in f.train if a.startswith(env + "-")))
        frames = load_frames(args.data, acquisitions=list(f.test), pixels="celsius")
        w = make_windows(frames, 3, 1)
        assert frames.pixels is not None
        raw = window_speeds(
            frames.pixels, w.start, 3, s.fov_deg[0], s.fps, chess=chess, remap=remap
        )
        every, mine = (calibrate(args.data, m, g, 3, lens, cache=cache) for g in (f, own))
        est = load_estimators([run_dir(r, 3, 1, k, args.model) for r in args.runs])
        pred, label, group = [], [], []
        for i, acq in enumerate(own.train):  # the fold's own-environment training windows
            tw = make_windows(load_frames(args.data, acquisitions=[acq], pixels="celsius"), 3, 1)
            pred.append(est.predict_windows(tw.x).astype(np.float64))
            label.append(tw.y.astype(np.float64))
            group.append(np.full(len(tw.y), i))
        fit = fit_gain(np.concatenate(pred), np.concatenate(label), np.concatenate(group))
        held = est.predict_windows(w.x).astype(np.float64)
        row = (
            _rmse(every.apply(raw), w.y),
            _rmse(mine.apply(raw), w.y),
            _rmse(held, w.y),
            _rmse(fit.apply(held), w.y),
        )
        rows.append(row)
        print(
            f"| {k} | {f.test[0]} | {row[0]:.2f} / {row[1]:.2f} ({every.fit.gain:.4f}, "
            f"{mine.fit.gain:.4f}) | {row[2]:.2f} / {row[3]:.2f} (1, {fit.gain:.4f}) |",
            flush=True,
        )
    med = [statistics.median(r[i] for r in rows) for i in range(4)]
    print(
        f"| median | {len(rows)} folds | {med[0]:.2f} / {med[1]:.2f} "
        f"| {med[2]:.2f} / {med[3]:.2f} |"
    )


if __name__ == "__main__":
    main()
