"""Benchmark of sweep throughput: runs one by one with the plain loop, against `todo sweep`'s
ways (todo's loop one run at a time with all threads, or runs side by side in 1-thread
processes; each in fp32 and in the opt-in bf16).

Run on demand (not part of the test suite), on a quiet machine:

    python -m tests.benchmarks.bench_sweep [--windows 12000] [--runs 4]

Each run trains the CNN (Nf=3, Nr=1, batch 32) for one epoch on the same
synthetic windows. Baseline: the runs one after the other, each a plain
DataLoader loop with all cores. Then the same runs with todo's loop
(``training.fit.run_epoch``), one by one with all cores (``--jobs 1``), and
two at a time, each in its own process with one torch thread (``--jobs 2``),
in fp32 and with ``--precision bf16``. Reports seconds and the ratio to the
baseline, all measured in the same run.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch


def _data(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.normal(0, 1, (n, 3, 24, 32)).astype(np.float32))
    y = torch.from_numpy(rng.uniform(-1, 1, n).astype(np.float32))
    return x, y


def _ours_one_thread(args: tuple[int, bool]) -> float:
    from tests.benchmarks.bench_train import ours

    n, bf16 = args
    torch.set_num_threads(1)
    x, y = _data(n)
    return ours(x, y, 1, bf16=bf16)


def main() -> None:
    from tests.benchmarks.bench_train import ours, plain

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=12000)
    ap.add_argument("--runs", type=int, default=4)
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    torch.set_num_threads(cores)
    x, y = _data(args.windows)
    t = time.perf_counter()
    for _ in range(args.runs):
        plain(x, y, 1)
    serial = time.perf_counter() - t
    print(f"{args.runs} runs of {args.windows} windows x 1 epoch, {cores} cores")
    print(f"baseline: one by one, plain DataLoader loop, {cores} threads: {serial:6.1f} s")
    for bf16 in (False, True):
        name = "bf16" if bf16 else "fp32"
        torch.set_num_threads(cores)
        t = time.perf_counter()
        for _ in range(args.runs):
            ours(x, y, 1, bf16=bf16)
        one = time.perf_counter() - t
        t = time.perf_counter()
        with ProcessPoolExecutor(max_workers=cores) as pool:
            list(pool.map(_ours_one_thread, [(args.windows, bf16)] * args.runs))
        side = time.perf_counter() - t
        print(f"{name}, one by one, todo's loop (--jobs 1): {one:6.1f} s = {serial / one:.2f}x")
        print(
            f"{name}, {cores} processes x 1 thread (--jobs {cores}): {side:6.1f} s "
            f"= {serial / side:.2f}x"
        )


if __name__ == "__main__":
    main()
