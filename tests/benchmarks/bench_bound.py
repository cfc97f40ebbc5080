"""Benchmark of the Cramér-Rao bound (evaluation/bound.py): how long the bound of a fold takes.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.bench_bound [--data paper-real] [--repeats 3] [--nf 3]

Simulates the ``paper`` preset (realistic physics) into --data if it is not
there, then times the bound of every window of each garden acquisition (one
fold's held-out windows) ``--repeats`` times, each from a fresh cache, and
prints the median per fold beside the windows it covers; the target is under
a minute per fold. Results go in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import MANIFEST_FILE, Manifest
from thermal_odometry_cli.dataset.windows import window_starts
from thermal_odometry_cli.evaluation import bound
from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("paper-real"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--nf", type=int, default=3)
    args = ap.parse_args()
    if not (args.data / MANIFEST_FILE).exists():
        simulate_dataset(SimulateConfig(data=args.data, preset="paper", physics="realistic"))
    m = Manifest.read(args.data)
    for a in (a for a in m.acquisitions if a.environment == "garden"):
        frames = load_frames(args.data, acquisitions=[a.id], pixels="none")
        starts = window_starts(frames, args.nf)
        times = []
        for _ in range(args.repeats):
            bound._CACHE.clear()
            t = time.perf_counter()
            b = bound.window_bounds(args.data, frames, starts, args.nf)
            times.append(time.perf_counter() - t)
        assert b is not None
        print(
            f"{a.id} ({m.physics}): {len(starts)} windows of {args.nf} frames, bound RMS "
            f"{float(np.sqrt(np.mean(b**2))):.3f} deg/s, median {statistics.median(times):.2f} s "
            f"(min {min(times):.2f}, max {max(times):.2f}) = "
            f"{statistics.median(times) / len(starts) * 1e3:.2f} ms a window"
        )


if __name__ == "__main__":
    main()
