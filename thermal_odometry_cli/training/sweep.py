"""``todo sweep``: the paper's ablations over Nf and Nr, every fold, resumable, in parallel.

The runs are (Nf, Nr, fold) triples: by default the paper's two ablations,
Nf 2..7 at Nr 1 and Nr 1..3 at Nf 3, on every fold (48 trainings). Each is an
ordinary ``todo train`` run directory, so a finished run with the same recipe
and data is skipped and a half-finished one resumes. With ``jobs`` > 1, that
many runs go side by side, each in its own process with one torch thread; on
this project's 2-core machine that measured no faster than one run at a time
with both threads (docs/benchmarks.md), so the default is 1. The results
(``results.csv``, ``results.md``, two box plots) are recomputed from the run
directories every time.
"""

from __future__ import annotations

import csv
import statistics
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermal_odometry_cli.errors import ThermalOdometryError


class SweepError(ThermalOdometryError):
    """A sweep that cannot be described or run."""


def parse_range(text: str, lo: int, hi: int, what: str) -> list[int]:
    """``"2-7"``, ``"3"`` or ``"2,4,6"`` into a list within lo..hi.

    Example:
        >>> parse_range("2-4", 1, 10, "--nf"), parse_range("1,3", 1, 4, "--nr")
        ([2, 3, 4], [1, 3])
    """
    try:
        if "-" in text:
            a, b = (int(v) for v in text.split("-", 1))
            values = list(range(a, b + 1))
        else:
            values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SweepError(f"cannot read {what} {text!r}: use A-B, N or a list") from None
    if not values or any(not lo <= v <= hi for v in values):
        raise SweepError(f"{what} must be within {lo}..{hi}, got {text!r}")
    return values


@dataclass(frozen=True)
class SweepConfig:
    data: Path = Path("data")
    runs: Path = Path("runs")
    nf: tuple[int, ...] = (2, 3, 4, 5, 6, 7)
    nr: tuple[int, ...] = (1, 2, 3)
    folds: tuple[int, ...] | None = None  # None: every fold
    epochs: int = 40
    seed: int = 0
    jobs: int = 1

    def grid(self, all_folds: list[int]) -> list[tuple[int, int, int]]:
        """The paper's two ablations: every Nf at Nr=1, and every Nr at Nf=3."""
        folds = list(self.folds) if self.folds else all_folds
        pairs = [(nf, 1) for nf in self.nf] + [(3, nr) for nr in self.nr]
        seen: list[tuple[int, int]] = []
        for p in pairs:
            if p not in seen:
                seen.append(p)
        return [(nf, nr, k) for nf, nr in seen for k in folds]


def _one(args: tuple[Any, ...]) -> tuple[int, int, int, bool]:
    """Train one run: with all cores alone, or with one thread beside other workers."""
    data, runs, nf, nr, fold, epochs, seed, threads = args
    from thermal_odometry_cli.training.fit import TrainConfig, train

    r = train(
        TrainConfig(
            data=data,
            runs=runs,
            nf=nf,
            nr=nr,
            fold=fold,
            epochs=epochs,
            seed=seed,
            threads=threads,
            resume=True,
        )
    )
    return nf, nr, fold, r.skipped


def run_sweep(config: SweepConfig, *, show_progress: bool = False) -> list[tuple[int, int, int]]:
    """Train every run of the grid not yet finished; return the grid."""
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import read_folds
    from thermal_odometry_cli.progress import progress_bar

    folds = [f.fold for f in read_folds(Manifest.read(config.data))]
    grid = config.grid(folds)
    threads = 1 if config.jobs > 1 else None
    work = [
        (config.data, config.runs, nf, nr, k, config.epochs, config.seed, threads)
        for nf, nr, k in grid
    ]
    bar = progress_bar(total=len(work), desc="sweep", unit="run", enabled=show_progress)
    if config.jobs <= 1:
        for w in work:
            _one(w)
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=config.jobs) as pool:
            for fut in as_completed([pool.submit(_one, w) for w in work]):
                fut.result()
                bar.update(1)
    bar.close()
    return grid


def collect_results(
    data: Path, runs: Path, grid: list[tuple[int, int, int]]
) -> list[dict[str, Any]]:
    """One row per run, evaluated from its run directory, with the baseline beside it."""
    from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline, evaluate_model
    from thermal_odometry_cli.training.fit import CHECKPOINT_FILE, run_dir

    rows = []
    base_cache: dict[tuple[int, int], dict[str, Any]] = {}
    for nf, nr, k in grid:
        cnn = evaluate_model(data, k, run_dir(runs, nf, nr, k) / CHECKPOINT_FILE)
        key = (max(nf, 2), k)
        if key not in base_cache:
            base_cache[key] = evaluate_baseline(data, k, max(nf, 2), 1)
        b = base_cache[key]
        rows.append(
            {
                "nf": nf,
                "nr": nr,
                "fold": k,
                "params": cnn["params"],
                "n_windows": cnn["n_windows"],
                "mse": cnn["mse"],
                "rmse": cnn["rmse"],
                "mse_normalized": cnn["mse_normalized"],
                "baseline_mse": b["mse"],
                "baseline_rmse": b["rmse"],
                "baseline_mse_normalized": b["mse_normalized"],
            }
        )
    return rows


def _quartiles(v: list[float]) -> tuple[float, float, float]:
    if len(v) == 1:
        return v[0], v[0], v[0]
    q = statistics.quantiles(v, n=4, method="inclusive")
    return q[0], statistics.median(v), q[2]


def write_results(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """``results.csv``, ``results.md`` and the two box plots in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    configs = sorted({(r["nf"], r["nr"]) for r in rows})
    lines = [
        "| Nf | Nr | folds | MSE q1 | MSE median | MSE q3 | MSE spread | RMSE median (deg/s) "
        "| normalised MSE median | baseline RMSE median |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for nf, nr in configs:
        sel = [r for r in rows if (r["nf"], r["nr"]) == (nf, nr)]
        mse = [r["mse"] for r in sel]
        q1, med, q3 = _quartiles(mse)
        lines.append(
            f"| {nf} | {nr} | {len(sel)} | {q1:.1f} | {med:.1f} | {q3:.1f} | "
            f"{max(mse) - min(mse):.1f} | {statistics.median(r['rmse'] for r in sel):.2f} | "
            f"{statistics.median(r['mse_normalized'] for r in sel):.5f} | "
            f"{statistics.median(r['baseline_rmse'] for r in sel):.2f} |"
        )
    lines += [
        "",
        "| Nf | Nr | fold | MSE | RMSE | normalised MSE | baseline RMSE |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['nf']} | {r['nr']} | {r['fold']} | {r['mse']:.1f} | {r['rmse']:.2f} | "
        f"{r['mse_normalized']:.5f} | {r['baseline_rmse']:.2f} |"
        for r in rows
    ]
    md_path = out / "results.md"
    md_path.write_text("\n".join(lines) + "\n")
    return [csv_path, md_path, *_box_plots(rows, out)]


def _box_plots(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name, key, fixed, label in (
        ("nf", "nf", ("nr", 1), "Nf (Nr = 1)"),
        ("nr", "nr", ("nf", 3), "Nr (Nf = 3)"),
    ):
        sel = [r for r in rows if r[fixed[0]] == fixed[1]]
        values = sorted({r[key] for r in sel})
        if not values:
            continue
        data = [[r["mse"] for r in sel if r[key] == v] for v in values]
        fig, ax = plt.subplots(figsize=(5, 3.5), dpi=100)
        ax.boxplot(data, medianprops={"color": "red"})
        ax.set_xticks(range(1, len(values) + 1), [str(v) for v in values])
        base = statistics.median(r["baseline_mse"] for r in sel)
        ax.axhline(base, ls="--", color="gray", label=f"baseline median ({base:.1f})")
        ax.set_xlabel(label)
        ax.set_ylabel("test MSE ((deg/s)^2)")
        ax.set_title(f"{len(data[0])}-fold test MSE by {label} (simulated)", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / f"box-{name}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths
