"""Benchmark of training throughput: todo's loop against a plain DataLoader loop.

Run on demand (not part of the test suite), on a quiet machine:

    python -m tests.benchmarks.bench_train [--data DIR] [--epochs 3] [--repeats 3]

Every loop trains the paper's CNN (Nf=3, Nr=1, batch 32, Adam, berHu) for
``--epochs`` epochs on the same windows: fold 1's training windows of the
simulated ``paper`` preset (simulated into a temporary directory unless
``--data`` names a dataset with folds), 26,591 of them. Each measurement runs
in a fresh process with all cores, so that no loop inherits another's thread
pool or floating-point mode; the loops take turns, and each is reported as
the median over ``--repeats`` of windows/s over all its epochs.

- ``plain``: what a first version would write: a ``TensorDataset`` in a
  ``DataLoader(shuffle=True)``, the default Adam, channels-first.
- ``todo``: ``todo train``'s loop (``training.fit.run_epoch``): batches
  sliced from one in-memory tensor by a seeded permutation, fused Adam,
  channels_last, denormals flushed (``training.fit.denormals_flushed``).
- ``todo-denormals``: the same with denormals kept, to show what flushing
  them is worth.
- ``todo-bf16``: ``todo``, under bf16 autocast (``--precision bf16``; opt-in).
- ``todo-augment``: ``todo`` with ``--augment`` (``training.augment``; opt-in),
  to show what augmentation costs.

``--loops`` picks some of them (``plain`` is always run: it is the baseline).

More than one epoch matters: denormals appear as training goes on, so the
first epoch is faster than the rest for every loop that keeps them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

LOOPS = ("plain", "todo", "todo-denormals", "todo-bf16", "todo-augment")


def plain(x: torch.Tensor, y: torch.Tensor, epochs: int) -> list[float]:
    """The plain loop; seconds per epoch."""
    from thermal_odometry_cli.model.cnn import ThermalOdometryCNN
    from thermal_odometry_cli.model.loss import berhu

    torch.manual_seed(0)
    model = ThermalOdometryCNN(3, 1)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    loader = torch.utils.data.DataLoader(
        torch.utils.data.TensorDataset(x, y), batch_size=32, shuffle=True
    )
    seconds = []
    for _ in range(epochs):
        t = time.perf_counter()
        for xb, yb in loader:
            opt.zero_grad()
            berhu(model(xb), yb).backward()  # type: ignore[no-untyped-call]
            opt.step()
        seconds.append(time.perf_counter() - t)
    return seconds


def ours(
    x: torch.Tensor, y: torch.Tensor, epochs: int, *, bf16: bool = False, augment: bool = False
) -> list[float]:
    """``todo train``'s loop (``run_epoch``); seconds per epoch."""
    from thermal_odometry_cli.model.cnn import ThermalOdometryCNN
    from thermal_odometry_cli.training.augment import Augmenter
    from thermal_odometry_cli.training.fit import make_optimizer, run_epoch

    torch.manual_seed(0)
    model = ThermalOdometryCNN(3, 1)
    opt = make_optimizer(model, 1e-3)
    gen = torch.Generator().manual_seed(0)
    xc = x.contiguous(memory_format=torch.channels_last)
    aug = Augmenter(y) if augment else None
    seconds = []
    for _ in range(epochs):
        t = time.perf_counter()
        perm = torch.randperm(len(y), generator=gen)
        plan = (aug, aug.plan(len(y), gen)) if aug is not None else None
        run_epoch(model, opt, xc, y, perm, 32, bf16=bf16, augment=plan)
        seconds.append(time.perf_counter() - t)
    return seconds


def worker(loop: str, windows: Path, epochs: int, threads: int) -> dict[str, object]:
    """One loop in this (fresh) process: what ``--worker`` prints as JSON."""
    from thermal_odometry_cli.training.fit import denormals_flushed

    flush = loop not in ("plain", "todo-denormals")
    with denormals_flushed() if flush else contextlib.nullcontext():
        # as in todo train: threads set inside the block, so torch's worker
        # threads (started by set_num_threads) inherit the mode
        torch.set_num_threads(threads)
        with np.load(windows) as f:
            x, y = torch.from_numpy(f["x"]), torch.from_numpy(f["y"])
        start = time.time()
        if loop == "plain":
            seconds = plain(x, y, epochs)
        else:
            seconds = ours(x, y, epochs, bf16=loop == "todo-bf16", augment=loop == "todo-augment")
    return {
        "loop": loop,
        "windows": len(y),
        "threads": threads,
        "epoch_seconds": seconds,
        "train_span": [start, time.time()],  # wall clock, to line up processes side by side
    }


def run_worker(loop: str, windows: Path, epochs: int, threads: int) -> subprocess.Popen[str]:
    """Start one loop in a fresh process (read its result with ``result``)."""
    cmd = [sys.executable, "-m", "tests.benchmarks.bench_train", "--worker", loop]
    cmd += ["--windows-file", str(windows), "--epochs", str(epochs), "--threads", str(threads)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)


def result(proc: subprocess.Popen[str]) -> dict[str, object]:
    out, _ = proc.communicate()
    if proc.returncode:
        raise SystemExit(f"benchmark worker failed ({proc.returncode})")
    return json.loads(out.splitlines()[-1])  # type: ignore[no-any-return]


@contextlib.contextmanager
def paper_windows(data: Path | None) -> Iterator[Path]:
    """Fold 1's training windows (Nf=3, Nr=1) of the ``paper`` preset, as an .npz file."""
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import fold, write_folds
    from thermal_odometry_cli.model.cnn import TARGET_SCALE
    from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset
    from thermal_odometry_cli.training.fit import TrainConfig, prepare

    with tempfile.TemporaryDirectory() as tmp:
        if data is None:
            data = Path(tmp) / "paper"
            print("simulating the paper preset ...", file=sys.stderr)
            simulate_dataset(SimulateConfig(data=data, preset="paper"))
            write_folds(data)
        split = fold(Manifest.read(data), 1)
        x, y, _ = prepare(TrainConfig(data=data, fold=1), list(split.train))
        path = Path(tmp) / "windows.npz"
        np.savez(path, x=x, y=(y / TARGET_SCALE).astype(np.float32))
        yield path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="a dataset with folds")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--loops", default=",".join(LOOPS), help="comma-separated, of " + ", ".join(LOOPS)
    )
    ap.add_argument("--worker", choices=LOOPS, help=argparse.SUPPRESS)
    ap.add_argument("--windows-file", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.windows_file, args.epochs, args.threads)))
        return
    loops = ["plain"] + [loop for loop in args.loops.split(",") if loop != "plain"]
    if unknown := set(loops) - set(LOOPS):
        ap.error(f"unknown loops: {', '.join(sorted(unknown))}")
    rates: dict[str, list[float]] = {loop: [] for loop in loops}
    with paper_windows(args.data) as windows:
        for r in range(args.repeats):
            for loop in loops:
                res = result(run_worker(loop, windows, args.epochs, args.threads))
                secs = res["epoch_seconds"]
                assert isinstance(secs, list)
                rates[loop].append(args.epochs * int(str(res["windows"])) / sum(secs))
                print(
                    f"repeat {r + 1} {loop:15s} {rates[loop][-1]:7.0f} windows/s; epochs "
                    + " ".join(f"{s:.2f}" for s in secs)
                    + " s",
                    file=sys.stderr,
                )
    base = statistics.median(rates["plain"])
    print(f"| loop | windows/s (median of {args.repeats}) | against plain |")
    print("|---|---|---|")
    for loop in loops:
        m = statistics.median(rates[loop])
        print(f"| {loop} | {m:,.0f} | {m / base:.2f}x |")
    print(f"{args.threads} threads, {args.epochs} epochs, torch {torch.__version__}")


if __name__ == "__main__":
    main()
