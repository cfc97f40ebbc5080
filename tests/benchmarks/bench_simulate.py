"""Benchmark of ``todo simulate``: how much faster than real time the simulated rig runs.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.bench_simulate [--repeats 3]

Each preset is simulated ``--repeats`` times into a fresh directory; the median
wall time is compared with the recording time the frames stand for
(frames / 8 fps). Results go in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--presets", default="tiny,demo,paper")
    args = ap.parse_args()
    for preset in args.presets.split(","):
        times = []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as d:
                config = SimulateConfig(data=Path(d) / "data", preset=preset)
                t = time.perf_counter()
                m = simulate_dataset(config)
                times.append(time.perf_counter() - t)
        real = m.total_frames / m.sensor.fps
        med = statistics.median(times)
        print(
            f"{preset:6s} {m.total_frames:6d} frames = {real / 60:6.1f} min recorded: "
            f"median {med:6.2f} s (min {min(times):.2f}, max {max(times):.2f}) "
            f"= {real / med:6.0f}x real time"
        )


if __name__ == "__main__":
    main()
