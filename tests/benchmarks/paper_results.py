"""The paper's 6-fold evaluation on the simulated `paper` preset: CNN and baseline per fold.

Run on demand (not part of the test suite; about 30 minutes on 2 cores):

    python -m tests.benchmarks.paper_results [--data paper-sim] [--runs paper-runs] [--threads 2]
        [--augment]

Simulates the `paper` preset into --data if it is not there, writes the garden
folds, trains Nf=3, Nr=1 for 40 epochs on every fold (skipping finished runs),
evaluates the CNN and the phase-correlation baseline on every fold, and
prints a markdown table for docs/results.md. ``--augment`` trains with
``todo train --augment`` (give it its own --runs). The numbers are simulated.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from thermal_odometry_cli.dataset.schema import MANIFEST_FILE
from thermal_odometry_cli.dataset.split import write_folds
from thermal_odometry_cli.evaluation.evaluate import evaluate_with_baseline
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE
from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset
from thermal_odometry_cli.training.fit import TrainConfig, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("paper-sim"))
    ap.add_argument("--runs", type=Path, default=Path("paper-runs"))
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--augment", action="store_true")
    args = ap.parse_args()
    if not (args.data / MANIFEST_FILE).exists():
        simulate_dataset(SimulateConfig(data=args.data, preset="paper"))
    folds = write_folds(args.data)
    rows = []
    for f in folds:
        r = train(
            TrainConfig(
                data=args.data,
                runs=args.runs,
                fold=f.fold,
                epochs=args.epochs,
                threads=args.threads,
                augment=args.augment,
                resume=True,
            )
        )
        cnn, base = evaluate_with_baseline(
            args.data, f.fold, r.run_dir / CHECKPOINT_FILE, r.run_dir
        )
        rows.append((f.fold, f.test[0], cnn, base))
    print(
        "| fold | held out | windows | CNN RMSE (deg/s) | CNN normalised MSE "
        "| baseline RMSE (deg/s) | baseline normalised MSE |"
    )
    print("|---|---|---|---|---|---|---|")
    for k, test, c, b in rows:
        print(
            f"| {k} | {test} | {c.n_windows} | {c.rmse:.2f} | {c.mse_normalized:.5f} | "
            f"{b.rmse:.2f} | {b.mse_normalized:.5f} |"
        )
    med = statistics.median
    print(
        f"| median | | | {med(c.rmse for *_, c, _ in rows):.2f} | "
        f"{med(c.mse_normalized for *_, c, _ in rows):.5f} | "
        f"{med(b.rmse for *_, b in rows):.2f} | "
        f"{med(b.mse_normalized for *_, b in rows):.5f} |"
    )


if __name__ == "__main__":
    main()
