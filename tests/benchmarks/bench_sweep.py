"""Benchmark of sweep throughput: runs one by one with the plain loop, against `todo sweep`'s
ways (todo's loop one run at a time with all threads, or runs side by side in 1-thread
processes; each in fp32 and in the opt-in bf16).

Run on demand (not part of the test suite), on a quiet machine:

    python -m tests.benchmarks.bench_sweep [--data DIR] [--runs 4] [--epochs 3] [--repeats 3]

Each run trains the CNN (Nf=3, Nr=1, batch 32) for ``--epochs`` epochs on
fold 1's training windows of the simulated ``paper`` preset (26,591
windows; see ``bench_train``), each in a fresh process. Baseline: the runs
one after the other, each a plain DataLoader loop with all cores. Then the
same runs with todo's loop (``training.fit.run_epoch``, denormals flushed):
one by one with all cores (``--jobs 1``), and as many at a time as there are
cores, each process with one torch thread (``--jobs N``), in fp32 and with
``--precision bf16``. Each way is timed twice: the wall time from the first
process's start to the last one's end (start-up and loading the windows
included, as in a sweep), and the training time alone (from the first run's
start of training to the last run's end, per group of runs side by side).
Medians over ``--repeats``; the ways take turns, all in the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

from tests.benchmarks.bench_train import paper_windows, result, run_worker

# (name, loop, runs side by side)
WAYS = (
    ("plain loop, one by one (baseline)", "plain", 1),
    ("fp32, one by one (--jobs 1)", "todo", 1),
    ("fp32, side by side, 1 thread each (--jobs {cores})", "todo", 0),
    ("bf16, one by one (--jobs 1 --precision bf16)", "todo-bf16", 1),
    ("bf16, side by side (--jobs {cores} --precision bf16)", "todo-bf16", 0),
)


def sweep_seconds(
    loop: str, windows: Path, runs: int, epochs: int, parallel: int
) -> tuple[float, float]:
    """Wall time of ``runs`` runs, ``parallel`` at a time (1: one by one with all cores),
    and the part of it spent training (from the first start of training to the last end,
    per group of runs side by side)."""
    cores = os.cpu_count() or 1
    threads = cores if parallel == 1 else 1
    t = time.perf_counter()
    training = 0.0
    left = runs
    while left:
        procs = [run_worker(loop, windows, epochs, threads) for _ in range(min(parallel, left))]
        spans = [result(p)["train_span"] for p in procs]
        training += max(float(s[1]) for s in spans) - min(float(s[0]) for s in spans)  # type: ignore[index]
        left -= len(procs)
    return time.perf_counter() - t, training


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="a dataset with folds")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    times: dict[str, list[float]] = {name: [] for name, _, _ in WAYS}
    training: dict[str, list[float]] = {name: [] for name, _, _ in WAYS}
    with paper_windows(args.data) as windows:
        for r in range(args.repeats):
            for name, loop, parallel in WAYS:
                s, tr = sweep_seconds(loop, windows, args.runs, args.epochs, parallel or cores)
                times[name].append(s)
                training[name].append(tr)
                print(
                    f"repeat {r + 1} {name.format(cores=cores)}: {s:.1f} s, "
                    f"{tr:.1f} s of it training",
                    file=sys.stderr,
                )
    print(f"{args.runs} runs x {args.epochs} epochs, {cores} cores, median of {args.repeats}:\n")
    print("| how | wall s | against the baseline | training s | against the baseline |")
    print("|---|---|---|---|---|")
    base = statistics.median(times[WAYS[0][0]])
    base_tr = statistics.median(training[WAYS[0][0]])
    for name, _, _ in WAYS:
        s, tr = statistics.median(times[name]), statistics.median(training[name])
        print(
            f"| {name.format(cores=cores)} | {s:.1f} | {base / s:.2f}x "
            f"| {tr:.1f} | {base_tr / tr:.2f}x |"
        )


if __name__ == "__main__":
    main()
