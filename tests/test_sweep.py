"""`todo sweep`: the grid, resume, equality with a run trained alone, and its results."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from thermal_odometry_cli.evaluation.evaluate import evaluate_model
from thermal_odometry_cli.model.checkpoint import (
    CHECKPOINT_FILE,
    RUN_FILE,
    TrainingError,
    load_checkpoint,
    run_dir,
)
from thermal_odometry_cli.sweep import (
    RunDone,
    SweepConfig,
    SweepError,
    collect_results,
    parse_range,
    run_sweep,
    write_results,
)
from thermal_odometry_cli.training.fit import TrainConfig, train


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
    # A run removed is trained again.
    (run_dir(config.runs, 2, 1, 1) / RUN_FILE).unlink()
    (run_dir(config.runs, 2, 1, 1) / CHECKPOINT_FILE).unlink()
    run_sweep(config)
    assert (run_dir(config.runs, 2, 1, 1) / RUN_FILE).exists()


def test_a_half_finished_run_is_resumed_not_restarted(
    tiny: Path, tmp_path: Path, interrupt_after_first_epoch: Callable[[TrainConfig], None]
) -> None:
    one = dict(data=tiny, nf=3, nr=1, fold=2, epochs=2, threads=1)
    whole = train(TrainConfig(runs=tmp_path / "whole", **one))  # type: ignore[arg-type]
    half = TrainConfig(runs=tmp_path / "runs", **one)  # type: ignore[arg-type]
    interrupt_after_first_epoch(half)
    first_epoch = json.loads((half.run_dir / RUN_FILE).read_text())["epoch_seconds"]
    events: list[RunDone] = []
    config = SweepConfig(
        data=tiny, runs=tmp_path / "runs", nf=(3,), nr=(1,), folds=(2,), epochs=2, jobs=2
    )
    run_sweep(config, on_run=events.append)
    assert [(e.nf, e.nr, e.fold, e.skipped, e.done, e.total) for e in events] == [
        (3, 1, 2, False, 1, 1)
    ]
    assert events[0].seconds > 0 and events[0].eta == 0
    info = json.loads((half.run_dir / RUN_FILE).read_text())
    assert info["epochs_done"] == 2 and info["losses"] == whole.losses
    assert info["epoch_seconds"][:1] == first_epoch  # resumed: epoch 1 was not trained again
    a = load_checkpoint(whole.run_dir / CHECKPOINT_FILE)["model"]
    b = load_checkpoint(half.run_dir / CHECKPOINT_FILE)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def _table(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow  # Ray's start and its workers: one to three minutes of the 10-minute budget
def test_the_ray_backend_gives_the_local_results_table(
    tiny: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    interrupt_after_first_epoch: Callable[[TrainConfig], None],
) -> None:
    ray = pytest.importorskip("ray")
    common = dict(data=tiny, nf=(2, 3), nr=(1,), folds=(1,), epochs=2)
    local = SweepConfig(runs=tmp_path / "local", jobs=2, **common)  # type: ignore[arg-type]
    grid = run_sweep(local)
    write_results(collect_results(tiny, local.runs, grid), tmp_path / "local-out")
    on_ray = SweepConfig(runs=tmp_path / "ray", backend="ray", **common)  # type: ignore[arg-type]
    # one run left half-finished first: the Ray sweep must resume it, not restart it
    half = TrainConfig(data=tiny, runs=on_ray.runs, nf=2, nr=1, fold=1, epochs=2, threads=1)
    interrupt_after_first_epoch(half)
    first_epoch = json.loads((half.run_dir / RUN_FILE).read_text())["epoch_seconds"]
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        events: list[RunDone] = []
        assert run_sweep(on_ray, on_run=events.append) == grid
        assert sorted((e.nf, e.fold) for e in events) == [(2, 1), (3, 1)]
        assert not any(e.skipped for e in events)
        resumed = json.loads((half.run_dir / RUN_FILE).read_text())["epoch_seconds"]
        assert len(resumed) == 2 and resumed[:1] == first_epoch  # resumed, not restarted
        stamps = {p: p.stat().st_mtime_ns for p in on_ray.runs.rglob(RUN_FILE)}
        again: list[RunDone] = []
        run_sweep(on_ray, on_run=again.append)  # finished: nothing retrained on Ray either
        assert all(e.skipped for e in again) and len(again) == 2
        assert {p: p.stat().st_mtime_ns for p in on_ray.runs.rglob(RUN_FILE)} == stamps
    finally:
        ray.shutdown()
    write_results(collect_results(tiny, on_ray.runs, grid), tmp_path / "ray-out")
    # the same models, bit for bit (the resumed run included) ...
    for nf, nr, k in grid:
        a = load_checkpoint(run_dir(local.runs, nf, nr, k) / CHECKPOINT_FILE)["model"]
        b = load_checkpoint(run_dir(on_ray.runs, nf, nr, k) / CHECKPOINT_FILE)["model"]
        assert all(torch.equal(a[key], b[key]) for key in a), (nf, nr, k)
    # ... so the same results table (evaluated with whatever torch threads this
    # process has now: float sums may differ in the last digits)
    ray_table = _table(tmp_path / "ray-out" / "results.csv")
    local_table = _table(tmp_path / "local-out" / "results.csv")
    assert len(ray_table) == len(local_table) == 2
    for r, lo in zip(ray_table, local_table, strict=True):
        assert r.keys() == lo.keys()
        assert r.pop("model") == lo.pop("model") == "paper"
        for key in r:
            if "" in (r[key], lo[key]):  # `--edge`'s columns, empty without it
                assert r[key] == lo[key], key
                continue
            assert float(r[key]) == pytest.approx(float(lo[key]), rel=1e-6), key


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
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
        assert float(row["mse"]) == pytest.approx(direct.mse)
    md = written[1].read_text()
    assert md.splitlines()[2].startswith("| 3 | 1 | 2 |")


def test_the_sweep_command_reports_each_run_and_refuses_bad_options(
    tiny: Path, tmp_path: Path
) -> None:
    from click.testing import CliRunner

    from thermal_odometry_cli.cli import cli

    runs = tmp_path / "runs"
    args = ["sweep", "--data", str(tiny), "--runs", str(runs), "--nf", "3", "--nr", "1"]
    result = CliRunner().invoke(cli, [*args, "--folds", "1", "--epochs", "1", "--jobs", "2"])
    assert result.exit_code == 0, result.output
    assert result.stderr.startswith("[1/1] nf3-nr1 fold 1: trained in ")
    assert result.stdout.startswith("1 runs in ") and "results.csv" in result.stdout
    assert (runs / "sweep" / "results.md").exists()
    again = CliRunner().invoke(cli, [*args, "--folds", "1", "--epochs", "1", "--jobs", "2"])
    assert again.stderr == "[1/1] nf3-nr1 fold 1: already trained\n"
    bad = CliRunner().invoke(cli, [*args, "--address", "auto"])
    assert bad.exit_code == 1 and "--address is for --backend ray" in bad.stderr
    bad = CliRunner().invoke(cli, [*args, "--device", "tpu"])
    assert bad.exit_code == 2 and "'tpu' is not one of 'auto', 'cpu', 'cuda'" in bad.stderr


def test_the_ray_backend_without_ray_says_how_to_install_it(
    tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: import fails
    config = SweepConfig(data=tiny, runs=tmp_path, nf=(3,), nr=(1,), folds=(1,), backend="ray")
    with pytest.raises(SweepError, match=r"pip install 'thermal-odometry-cli\[ray\]'"):
        run_sweep(config)
    assert not any(tmp_path.iterdir())  # nothing trained


def test_a_failing_run_stops_the_sweep_before_the_runs_not_started(
    tiny: Path, tmp_path: Path
) -> None:
    runs = tmp_path / "runs"
    # another recipe (1 epoch) where the sweep's first run (2 epochs) goes: refused
    train(TrainConfig(data=tiny, runs=runs, nf=2, nr=1, fold=1, epochs=1, threads=1))
    config = SweepConfig(data=tiny, runs=runs, nf=(2, 3, 4), nr=(1,), folds=(1,), epochs=2, jobs=2)
    with pytest.raises(TrainingError, match="another recipe"):
        run_sweep(config)
    assert not run_dir(runs, 4, 1, 1).exists()  # never more runs submitted than workers


def test_a_ray_cluster_that_cannot_be_joined_is_a_clear_error(
    tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ray = pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert not ray.is_initialized()
    config = SweepConfig(
        data=tiny, runs=tmp_path, nf=(3,), nr=(1,), folds=(1,), backend="ray", address="auto"
    )
    with pytest.raises(SweepError, match=r"cannot start or join Ray \(auto\)"):
        run_sweep(config)
    assert not any(tmp_path.iterdir())


def test_sweep_edge_adds_int8_and_latency_and_plots_compute_against_precision(
    tiny_run: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    pytest.importorskip("onnxruntime")
    from thermal_odometry_cli.sweep import SweepRow, edge_columns

    runs = tiny_run.parents[1]  # RUNS/nf3-nr1/fold-1
    cnn = evaluate_model(tiny_with_folds, 1, tiny_run / CHECKPOINT_FILE)
    row = SweepRow(
        nf=3,
        nr=1,
        fold=1,
        params=cnn.params,
        n_windows=cnn.n_windows,
        mse=cnn.mse,
        rmse=cnn.rmse,
        mse_normalized=cnn.mse_normalized,
        # the baseline's columns as collect_results fills them (values given here)
        baseline_mse=4.0,
        baseline_rmse=2.0,
        baseline_mse_normalized=1e-4,
        baseline_calibrated_mse=2.25,
        baseline_calibrated_rmse=1.5,
        baseline_calibrated_mse_normalized=5e-5,
        baseline_gain=1.01,
        baseline_offset_positive=0.0,
        baseline_offset_negative=0.0,
        baseline_calibration_windows=100,
        macs=cnn.macs,
    )
    (edged,) = edge_columns(tiny_with_folds, runs, [row], repeats=20)
    assert edged.rmse_int8 == pytest.approx(cnn.rmse, abs=5.0)  # int8's tolerance (test_export)
    for ms in (
        edged.latency_ms_torch,
        edged.latency_ms_onnx_fp32,
        edged.latency_ms_onnx_int8,
        edged.latency_ms_baseline,
    ):
        assert ms is not None and 0 < ms < 125  # inside the frame period
    written = write_results([edged], tmp_path / "sweep")
    assert tmp_path / "sweep" / "precision-vs-compute.png" in written
    md = (tmp_path / "sweep" / "results.md").read_text()
    assert "| model | Nf | Nr | params | MACs | torch ms | ONNX fp32 ms | ONNX int8 ms " in md
    assert f"| paper | 3 | 1 | 381,393 | 1,184,720 | {edged.latency_ms_torch:.2f} |" in md
    assert "| phase correlation, calibrated | 3 | 1 | 0 | - |" in md
    with open(tmp_path / "sweep" / "results.csv") as f:
        got = next(csv.DictReader(f))
    assert float(got["rmse_int8"]) == pytest.approx(edged.rmse_int8)
