"""What a user of train, eval and sweep expects: --json, --fold all, estimates, clear refusals."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner, Result

from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, load_checkpoint
from thermal_odometry_cli.training.fit import Estimate, TrainConfig, train


def todo(*argv: str) -> Result:
    return CliRunner().invoke(cli, list(argv))


@pytest.fixture(scope="module")
def trained(tiny_with_folds: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Every fold of the tiny preset trained for one epoch at Nf=3, Nr=1 (through --json)."""
    runs = tmp_path_factory.mktemp("runs")
    r = todo("train", "--data", str(tiny_with_folds), "--runs", str(runs), "--epochs", "1",
             "--threads", "1", "--json")  # fmt: skip
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert [run["fold"] for run in out["runs"]] == [1, 2, 3]
    assert all(not run["skipped"] and run["epochs"] == 1 for run in out["runs"])
    assert out["runs"][0]["run_dir"] == str(runs / "nf3-nr1" / "fold-1")
    assert "about" in r.stderr and "timed on a few steps" in r.stderr
    return runs


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_eval_fold_all_prints_every_fold_and_the_median(
    tiny_with_folds: Path, trained: Path
) -> None:
    args = ("eval", "--fold", "all", "--data", str(tiny_with_folds), "--runs", str(trained))
    as_json = todo(*args, "--json", "--plots", str(trained / "plots"))
    assert as_json.exit_code == 0, as_json.output
    out = json.loads(as_json.stdout)
    assert [f["fold"] for f in out["folds"]] == [1, 2, 3]
    rmse = [f["rmse"] for f in out["folds"]]
    assert out["median"]["rmse"] == pytest.approx(statistics.median(rmse))
    base = [f["baseline"]["rmse"] for f in out["folds"]]
    assert out["median"]["baseline_rmse"] == pytest.approx(statistics.median(base))
    text = todo(*args, "--plots", str(trained / "plots"))
    assert text.exit_code == 0, text.output
    lines = text.stdout.strip().splitlines()
    assert lines[0].startswith("3 folds, cnn Nf=3 Nr=1")
    assert lines[1].split()[:6] == ["fold", "test", "RMSE", "MAE", "nMSE", "base"]
    assert [line.split()[1] for line in lines[2:5]] == ["garden-01", "garden-02", "garden-03"]
    assert lines[5].split()[0] == "median"
    assert float(lines[5].split()[1]) == pytest.approx(statistics.median(rmse), abs=0.006)


def test_eval_refuses_an_unknown_fold_and_fold_all_with_one_run(
    tiny_with_folds: Path, trained: Path
) -> None:
    data = ("--data", str(tiny_with_folds), "--runs", str(trained))
    r = todo("eval", "--fold", "99", *data)
    assert r.exit_code == 2  # a usage error, like --fold 0
    assert "Error: there is no fold 99; the dataset has folds 1..3" in r.output
    assert todo("eval", "--fold", "x", *data).exit_code == 2
    r = todo("eval", "--fold", "all", "--run", str(trained / "nf3-nr1" / "fold-1"), *data)
    assert r.exit_code == 2 and "each fold's own run" in r.output


def test_nf_1_is_refused_with_the_reason(tiny_with_folds: Path, tmp_path: Path) -> None:
    for argv in (
        ("train", "--nf", "1", "--data", str(tiny_with_folds), "--runs", str(tmp_path)),
        ("sweep", "--nf", "1-3", "--data", str(tiny_with_folds), "--runs", str(tmp_path)),
    ):
        r = todo(*argv)
        assert r.exit_code == 2, r.output
        assert "at least 2" in r.output and "a single frame holds none of that" in r.output
    assert not list(tmp_path.iterdir())


def test_sweep_ranges_backwards_or_repeated_get_their_own_messages(
    tiny_with_folds: Path, tmp_path: Path
) -> None:
    data = ("--data", str(tiny_with_folds), "--runs", str(tmp_path))
    r = todo("sweep", "--nf", "7-2", *data)
    assert r.exit_code == 2 and "'7-2' runs backwards: write it low to high, 2-7" in r.output
    r = todo("sweep", "--folds", "1,1", *data)
    assert r.exit_code == 2 and "'1,1' names 1 more than once" in r.output
    r = todo("sweep", "--nr", "1-9", *data)
    assert r.exit_code == 2 and "must be within 1..4" in r.output


def test_resume_with_another_recipe_says_what_differs(tiny_with_folds: Path, trained: Path) -> None:
    r = todo("train", "--fold", "1", "--epochs", "1", "--lr", "0.01", "--resume", "--threads", "1",
             "--data", str(tiny_with_folds), "--runs", str(trained))  # fmt: skip
    assert r.exit_code == 1
    assert "(lr: 0.001 in the run, 0.01 now)" in r.output


def test_more_threads_than_cores_is_warned(tiny_with_folds: Path, trained: Path) -> None:
    r = todo("train", "--fold", "1", "--epochs", "1", "--threads", "4096", "-q",
             "--data", str(tiny_with_folds), "--runs", str(trained))  # fmt: skip
    # the warning comes first; then the run, trained with other threads, is refused
    assert r.stderr.startswith("warning: --threads 4096 is more than the"), r.output
    assert "holds a run already" in r.stderr


def test_the_time_estimate_leaves_the_run_untouched(tiny_with_folds: Path, tmp_path: Path) -> None:
    seen: list[Estimate] = []
    cfg = {"data": tiny_with_folds, "fold": 2, "epochs": 2, "threads": 1, "augment": True}
    a = train(TrainConfig(runs=tmp_path / "a", **cfg), on_estimate=seen.append)  # type: ignore[arg-type]
    b = train(TrainConfig(runs=tmp_path / "b", **cfg))  # type: ignore[arg-type]
    assert len(seen) == 1 and seen[0].epochs == 2 and seen[0].windows == a.n_windows
    assert seen[0].seconds > 0
    assert a.losses == b.losses
    ma = load_checkpoint(a.run_dir / CHECKPOINT_FILE)["model"]
    mb = load_checkpoint(b.run_dir / CHECKPOINT_FILE)["model"]
    assert all(torch.equal(ma[k], mb[k]) for k in ma)


def test_sweep_json_is_one_object_with_the_results(tiny_with_folds: Path, tmp_path: Path) -> None:
    r = todo("sweep", "--nf", "2", "--nr", "1", "--folds", "1", "--epochs", "1", "--json",
             "--data", str(tiny_with_folds), "--runs", str(tmp_path))  # fmt: skip
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["runs"] == 2  # Nf 2 at Nr 1, and Nr 1 at Nf 3
    got = [(row["nf"], row["nr"], row["fold"]) for row in out["results"]]
    assert got == [(2, 1, 1), (3, 1, 1)]
    assert str(tmp_path / "sweep" / "results.csv") in out["written"]
    assert "the first run to train: about" in r.stderr


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_eval_calibrates_the_baseline_through_the_declared_lens(
    tiny_with_folds: Path, trained: Path
) -> None:
    data = ("--data", str(tiny_with_folds), "--runs", str(trained), "--json")
    plain = todo("eval", "--fold", "1", *data, "--plots", str(trained / "p1"))
    lensed = todo(
        "eval", "--fold", "1", *data, "--plots", str(trained / "p2"),
        "--lens", "rectilinear", "--lens-k1", "-0.1",
    )  # fmt: skip
    assert plain.exit_code == 0 and lensed.exit_code == 0, lensed.output
    a, b = (json.loads(r.stdout)["baseline"] for r in (plain, lensed))
    assert a["calibration"]["lens"]["projection"] == "equal-angle"
    assert b["calibration"]["lens"] == {**b["calibration"]["lens"], "projection": "rectilinear"}
    assert b["calibration"]["lens"]["k1"] == -0.1
    assert a["rmse"] == b["rmse"]  # the raw baseline does not depend on the declaration
    assert a["calibrated"]["rmse"] != b["calibrated"]["rmse"]
    folds = todo("eval", "--fold", "all", *data, "--lens", "rectilinear")
    assert folds.exit_code == 0, folds.output
    assert "--lens" in todo("sweep", "--help").output
