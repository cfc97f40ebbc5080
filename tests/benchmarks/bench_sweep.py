"""Benchmark of sweep throughput: runs one by one with the plain loop, against `todo sweep`'s
way (todo's loop, runs side by side in 1-thread processes).

Run on demand (not part of the test suite), on a quiet machine:

    python -m tests.benchmarks.bench_sweep [--windows 12000] [--runs 4]

Each run trains the CNN (Nf=3, Nr=1, batch 32) for one epoch on the same
synthetic windows. Baseline: the runs one after the other, each a plain
DataLoader loop with all cores. Then the same runs with todo's loop, one by
one with all cores (``--jobs 1``), and two at a time, each in its own process
with one torch thread (``--jobs 2``). Reports runs per
minute and the ratio, measured in the same run.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch


def _data(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.normal(0, 1, (n, 3, 24, 32)).astype(np.float32))
    y = torch.from_numpy(rng.uniform(-1, 1, n).astype(np.float32))
    return x, y


def _ours_one_thread(n: int) -> float:
    from tests.benchmarks.bench_train import ours

    torch.set_num_threads(1)
    x, y = _data(n)
    return ours(x, y, 1)


def main() -> None:
    from tests.benchmarks.bench_train import plain

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=12000)
    ap.add_argument("--runs", type=int, default=4)
    args = ap.parse_args()
    torch.set_num_threads(2)
    x, y = _data(args.windows)
    t = time.perf_counter()
    for _ in range(args.runs):
        plain(x, y, 1)
    serial = time.perf_counter() - t
    from tests.benchmarks.bench_train import ours

    t = time.perf_counter()
    for _ in range(args.runs):
        ours(x, y, 1)
    ours_serial = time.perf_counter() - t
    t = time.perf_counter()
    with ProcessPoolExecutor(max_workers=2) as pool:
        list(pool.map(_ours_one_thread, [args.windows] * args.runs))
    parallel = time.perf_counter() - t
    print(f"{args.runs} runs of {args.windows} windows x 1 epoch")
    print(f"one by one, plain DataLoader loop, 2 threads: {serial:6.1f} s")
    print(
        f"one by one, todo's loop, 2 threads (--jobs 1): {ours_serial:6.1f} s "
        f"= {serial / ours_serial:.2f}x"
    )
    print(
        f"2 processes x 1 thread, todo's loop (--jobs 2): {parallel:6.1f} s "
        f"= {serial / parallel:.2f}x"
    )


if __name__ == "__main__":
    main()
