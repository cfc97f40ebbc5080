"""Benchmark of the models ``todo train --model`` builds: parameters, multiply-accumulates per
estimate, and CPU latency of one estimate (batch 1), against the 125 ms frame period.

Run on demand (not part of the test suite):

    python -m tests.benchmarks.bench_models [--repeats 2000] [--nf 3] [--nr 1]

For each model (and ``shift`` with each of its learned lenses, with ``warp=2`` in
three row bands or with ``subpage_pairs=1``, and the ensembles of ``warp=2`` with
each of those and of all three, as ``todo eval`` runs one: each member in turn, then
the mean) and each torch thread count (1, 2): ``--repeats`` single-window
forward passes under ``torch.inference_mode()`` after a warm-up, models
alternating so that both see the same machine; the median and the 90th
percentile. Results go in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from thermal_odometry_cli.model.cnn import count_parameters, input_shape
from thermal_odometry_cli.model.names import MODELS
from thermal_odometry_cli.model.zoo import build_model, count_macs


class _Mean(nn.Module):
    """Members' mean estimate, the way ``todo eval`` runs an ensemble (one after the
    other); its MACs are theirs."""

    def __init__(self, *members: nn.Module) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)
        self.nf, self.nr = members[0].nf, members[0].nr

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(x) for m in self.members]).mean(0)

    def extra_macs(self) -> int:
        return sum(int(getattr(m, "extra_macs", lambda: 0)()) for m in self.members)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2000)
    ap.add_argument("--nf", type=int, default=3)
    ap.add_argument("--nr", type=int, default=1)
    args = ap.parse_args()
    torch.manual_seed(0)
    models = {name: build_model(name, args.nf, args.nr).eval() for name in MODELS}
    # shift's learned lenses cost interpolations the default does not have; row bands, a
    # displacement per band (their squared differences are shared)
    for options in (
        {"warp": 1},
        {"warp": 2},
        {"warp": 2, "row_bands": 3},
        {"warp": 2, "subpage_pairs": 1},
    ):
        shifted = build_model("shift", args.nf, args.nr, options=options)
        models["shift " + " ".join(f"{k}={v}" for k, v in options.items())] = shifted.eval()
    w2, rb3 = models["shift warp=2"], models["shift warp=2 row_bands=3"]
    sp = models["shift warp=2 subpage_pairs=1"]
    models["ensemble warp=2 + row_bands=3"] = _Mean(w2, rb3).eval()
    models["ensemble warp=2 + subpage_pairs=1"] = _Mean(w2, sp).eval()
    models["ensemble of all three"] = _Mean(w2, rb3, sp).eval()
    x = torch.randn(1, args.nf, *input_shape(args.nr))
    for threads in (1, 2):
        torch.set_num_threads(threads)
        times: dict[str, list[float]] = {name: [] for name in models}
        with torch.inference_mode():
            for m in models.values():
                for _ in range(50):
                    m(x)
            for _ in range(args.repeats):
                for name, m in models.items():
                    t = time.perf_counter()
                    m(x)
                    times[name].append(time.perf_counter() - t)
        for name, m in models.items():
            ts = sorted(times[name])
            p90 = ts[int(0.9 * len(ts))]
            print(
                f"{name:12s} Nf={args.nf} Nr={args.nr} threads {threads}: "
                f"{count_parameters(m):,} params, {count_macs(m):,} MACs, batch-1 latency "
                f"median {statistics.median(ts) * 1e3:.3f} ms, p90 {p90 * 1e3:.3f} ms"
            )


if __name__ == "__main__":
    main()
