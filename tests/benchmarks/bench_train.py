"""Benchmark of training throughput: todo's loop against a plain DataLoader loop.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.bench_train [--windows 20000] [--epochs 2] [--repeats 3]

Both train the same CNN (Nf=3, Nr=1, batch 32, Adam, berHu) on the same
synthetic windows with all cores. The plain loop is what a first version would
write: a ``TensorDataset`` in a ``DataLoader(shuffle=True)`` and the default
Adam, channels-first. todo's loop (``training.fit.run_epoch``, the inner
loop of ``todo train``) slices batches out of one in-memory tensor with a
seeded permutation, uses fused Adam and channels_last; also measured with
``--precision bf16``. Medians of windows/s over ``--repeats``, measured in the
same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from thermal_odometry_cli.model.cnn import ThermalOdometryCNN
from thermal_odometry_cli.model.loss import berhu


def plain(x: torch.Tensor, y: torch.Tensor, epochs: int) -> float:
    torch.manual_seed(0)
    model = ThermalOdometryCNN(3, 1)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    loader = torch.utils.data.DataLoader(
        torch.utils.data.TensorDataset(x, y), batch_size=32, shuffle=True
    )
    t = time.perf_counter()
    for _ in range(epochs):
        for xb, yb in loader:
            opt.zero_grad()
            berhu(model(xb), yb).backward()  # type: ignore[no-untyped-call]
            opt.step()
    return epochs * len(y) / (time.perf_counter() - t)


def ours(x: torch.Tensor, y: torch.Tensor, epochs: int, bf16: bool = False) -> float:
    """``training.fit``'s own loop (``run_epoch``), as ``todo train`` runs it."""
    from thermal_odometry_cli.training.fit import make_optimizer, run_epoch

    torch.manual_seed(0)
    model = ThermalOdometryCNN(3, 1)
    opt = make_optimizer(model, 1e-3)
    gen = torch.Generator().manual_seed(0)
    xc = x.contiguous(memory_format=torch.channels_last)
    n = len(y)
    t = time.perf_counter()
    for _ in range(epochs):
        run_epoch(model, opt, xc, y, torch.randperm(n, generator=gen), 32, bf16=bf16)
    return epochs * n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=20000)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(os.cpu_count() or 1)
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.normal(0, 1, (args.windows, 3, 24, 32)).astype(np.float32))
    y = torch.from_numpy(rng.uniform(-1, 1, args.windows).astype(np.float32))
    a = [plain(x, y, args.epochs) for _ in range(args.repeats)]
    b = [ours(x, y, args.epochs) for _ in range(args.repeats)]
    c = [ours(x, y, args.epochs, bf16=True) for _ in range(args.repeats)]
    pa, pb, pc = statistics.median(a), statistics.median(b), statistics.median(c)
    print(f"plain DataLoader loop:    {pa:8.0f} windows/s (median of {args.repeats})")
    print(f"todo's loop, fp32:        {pb:8.0f} windows/s = {pb / pa:.2f}x")
    print(f"todo's loop, bf16 (opt-in): {pc:6.0f} windows/s = {pc / pa:.2f}x")
    print(f"{torch.get_num_threads()} threads, torch {torch.__version__}")


if __name__ == "__main__":
    main()
