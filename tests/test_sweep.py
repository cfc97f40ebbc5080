"""`todo sweep`: the grid, resume, equality with a run trained alone, and its results."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from thermal_odometry_cli.evaluation.evaluate import evaluate_model
from thermal_odometry_cli.training.fit import (
    CHECKPOINT_FILE,
    RUN_FILE,
    TrainConfig,
    load_checkpoint,
    run_dir,
    train,
)
from thermal_odometry_cli.training.sweep import (
    SweepConfig,
    SweepError,
    collect_results,
    parse_range,
    run_sweep,
    write_results,
)


@pytest.fixture
def tiny(tiny_with_folds: Path) -> Path:
    return tiny_with_folds


def test_the_default_grid_is_the_papers_two_ablations() -> None:
    grid = SweepConfig().grid([1, 2, 3, 4, 5, 6])
    assert len(grid) == 48  # (6 Nf + 3 Nr - the shared Nf=3, Nr=1) x 6 folds
    assert {(nf, nr) for nf, nr, _ in grid} == {(n, 1) for n in range(2, 8)} | {(3, 2), (3, 3)}
    with pytest.raises(SweepError, match=r"within 1\.\.10"):
        parse_range("0-3", 1, 10, "--nf")


def test_sweep_resumes_and_matches_runs_trained_alone(tiny: Path, tmp_path: Path) -> None:
    config = SweepConfig(
        data=tiny, runs=tmp_path / "runs", nf=(2, 3), nr=(1,), folds=(1,), epochs=1, jobs=2
    )
    grid = run_sweep(config)
    assert grid == [(2, 1, 1), (3, 1, 1)]
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").rglob(RUN_FILE)}
    run_sweep(config)  # everything finished: nothing is retrained
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").rglob(RUN_FILE)} == stamps
    # A run inside the sweep is the run trained alone with the same seed (jobs=2: one thread).
    alone = train(
        TrainConfig(data=tiny, runs=tmp_path / "alone", nf=3, nr=1, fold=1, epochs=1, threads=1)
    )
    a = load_checkpoint(alone.run_dir / CHECKPOINT_FILE)["model"]
    b = load_checkpoint(run_dir(config.runs, 3, 1, 1) / CHECKPOINT_FILE)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # A half-finished run is redone: remove the record of a finished epoch count.
    (run_dir(config.runs, 2, 1, 1) / RUN_FILE).unlink()
    (run_dir(config.runs, 2, 1, 1) / CHECKPOINT_FILE).unlink()
    run_sweep(config)
    assert (run_dir(config.runs, 2, 1, 1) / RUN_FILE).exists()


def test_results_are_recomputed_from_the_run_directories(tiny: Path, tmp_path: Path) -> None:
    config = SweepConfig(
        data=tiny, runs=tmp_path / "runs", nf=(3,), nr=(1, 2), folds=(1, 2), epochs=1, jobs=1
    )
    grid = run_sweep(config)
    rows = collect_results(tiny, config.runs, grid)
    written = write_results(rows, tmp_path / "out")
    assert [p.name for p in written] == ["results.csv", "results.md", "box-nf.png", "box-nr.png"]
    with open(written[0]) as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4
    for row in table:
        k, nf, nr = int(row["fold"]), int(row["nf"]), int(row["nr"])
        direct = evaluate_model(tiny, k, run_dir(config.runs, nf, nr, k) / CHECKPOINT_FILE)
        assert float(row["mse"]) == pytest.approx(direct["mse"])
    md = written[1].read_text()
    assert md.splitlines()[2].startswith("| 3 | 1 | 2 |")
