"""An ensemble of trained models: the mean of their estimates, in `todo eval` and the folds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.evaluation.estimators import (
    describe,
    ensemble_estimator,
    load_estimator,
    load_estimators,
)
from thermal_odometry_cli.evaluation.evaluate import evaluate_model
from thermal_odometry_cli.evaluation.folds import evaluate_folds, format_summary
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, TrainingError
from thermal_odometry_cli.training.fit import TrainConfig, train


@pytest.fixture(scope="module")
def other_seed(tiny_with_folds: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A second recipe on the tiny run's fold 1 (another seed, 1 epoch): its runs directory."""
    runs = tmp_path_factory.mktemp("seed-1")
    train(TrainConfig(data=tiny_with_folds, runs=runs, fold=1, epochs=1, seed=1, threads=1))
    return runs


def _run(runs: Path, fold: int = 1) -> Path:
    return runs / "nf3-nr1" / f"fold-{fold}"


def test_the_ensemble_is_the_mean_of_its_members_and_sums_their_cost(
    tiny_run: Path, other_seed: Path
) -> None:
    a, b = load_estimator(tiny_run), load_estimator(_run(other_seed))
    both = ensemble_estimator([a, b])
    x = np.random.default_rng(0).normal(25, 2, (7, 3, 24, 32)).astype(np.float32)
    pa, pb = a.predict_windows(x), b.predict_windows(x)
    assert not np.allclose(pa, pb)  # two models, or the mean proves nothing
    np.testing.assert_allclose(both.predict_windows(x), (pa + pb) / 2, rtol=1e-6, atol=1e-5)
    assert (both.params, both.macs) == (a.params + b.params, a.macs + b.macs)
    assert both.architecture == "paper+paper" and both.name == "cnn"
    assert both.train_acquisitions == a.train_acquisitions
    assert [m["source"] for m in describe(both)["members"]] == [str(a.source), str(b.source)]
    one = load_estimators([tiny_run])
    assert one.members == () and "members" not in describe(one)


def test_an_ensemble_of_two_folds_or_one_model_is_refused(
    tiny_run: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    fold2 = train(TrainConfig(data=tiny_with_folds, runs=tmp_path, fold=2, epochs=1, threads=1))
    with pytest.raises(TrainingError, match="same fold of the same dataset"):
        load_estimators([tiny_run, fold2.run_dir])
    with pytest.raises(TrainingError, match="at least two"):
        ensemble_estimator([load_estimator(tiny_run)])


def test_todo_eval_of_two_runs_evaluates_the_mean_of_their_estimates(
    tiny_with_folds: Path, tiny_run: Path, other_seed: Path, tmp_path: Path
) -> None:
    data = str(tiny_with_folds)
    members = [
        evaluate_model(tiny_with_folds, 1, r / CHECKPOINT_FILE)
        for r in (tiny_run, _run(other_seed))
    ]
    args = ["eval", "--fold", "1", "--data", data, "--plots", str(tmp_path), "--json"]
    r = CliRunner().invoke(cli, [*args, "--run", str(tiny_run), "--run", str(_run(other_seed))])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    pred = np.mean([m.pred for m in members], axis=0)
    rmse = float(np.sqrt(np.mean((pred - members[0].y) ** 2)))
    assert out["rmse"] == pytest.approx(rmse, rel=1e-4)
    assert all(out["rmse"] != pytest.approx(m.rmse, rel=1e-3) for m in members)
    assert out["architecture"] == "paper+paper"
    assert out["macs"] == sum(m.macs for m in members)
    text = CliRunner().invoke(
        cli, [*args[:-1], "--run", str(tiny_run), "--run", str(_run(other_seed))]
    )
    assert "cnn (ensemble of paper+paper)" in text.stdout


def test_the_folds_of_two_runs_directories_are_each_folds_ensemble(
    tiny_with_folds: Path, tiny_run: Path, other_seed: Path, tmp_path: Path
) -> None:
    runs = tiny_run.parent.parent
    summary = evaluate_folds(tiny_with_folds, [runs, other_seed], 3, 1, [1], tmp_path)
    ens = summary.folds[0].result
    alone = evaluate_model(
        tiny_with_folds, 1, [_run(runs) / CHECKPOINT_FILE, _run(other_seed) / CHECKPOINT_FILE]
    )
    assert ens.rmse == pytest.approx(alone.rmse) and ens.architecture == "paper+paper"
    assert format_summary(summary).startswith("1 folds, cnn (ensemble of paper+paper) Nf=3")
    with pytest.raises(TrainingError, match="no run for fold"):
        evaluate_folds(tiny_with_folds, [runs, other_seed], 3, 1, [1, 2], tmp_path)


def test_the_nested_choice_scores_every_subset_and_keeps_the_fewest_macs_within_1_percent() -> None:
    import math

    from tests.benchmarks.nested_choice import Candidate, candidates, choose

    y = {"garden-02": np.array([10.0, -10.0, 20.0, -20.0])}
    preds = {  # constant errors: a +1 (refitted +2), b -0.995 (refitted -1.5) deg/s
        ("a", False): {"garden-02": y["garden-02"] + 1.0},
        ("a", True): {"garden-02": y["garden-02"] + 2.0},
        ("b", False): {"garden-02": y["garden-02"] - 0.995},
        ("b", True): {"garden-02": y["garden-02"] - 1.5},
    }
    macs = {"a": 100, "b": 200}
    got = {c.name: c for c in candidates(preds, y, macs, max_macs=1000)}
    assert len(got) == 8  # a, b, each as trained or refitted, and the 4 pairs of them
    assert math.isclose(got["a refitted"].score, 2.0)
    assert math.isclose(got["mean of a refitted + b refitted"].score, 0.25)
    assert math.isclose(got["mean of a + b"].score, 0.0025) and got["mean of a + b"].macs == 300
    assert choose(list(got.values())).name == "mean of a + b"
    # over the limit the pairs are no candidates; a (1.0) is within 1% of b's 0.995,
    # and costs fewer MACs
    alone = candidates(preds, y, macs, max_macs=250)
    assert sorted(c.name for c in alone) == ["a", "a refitted", "b", "b refitted"]
    assert choose(alone).name == "a"
    # beyond the tolerance, the lower score wins whatever it costs
    far = [Candidate((("a", False),), 1.02, 100), Candidate((("b", False),), 1.0, 200)]
    assert choose(far).name == "b" and choose(far, tolerance=0.05).name == "a"


def test_the_nested_choice_refuses_an_unfinished_run_or_another_folds(tmp_path: Path) -> None:
    from tests.benchmarks.nested_choice import _check

    inner = ["garden-04", "lab-04"]
    done = {
        "epochs_done": 40,
        "recipe": {"epochs": 40},
        "inner_validation": {"acquisitions": inner},
        "test_acquisitions": ["garden-05"],
    }
    _check(tmp_path, done, inner, "garden-05", "fold 17's --inner-val run")
    with pytest.raises(SystemExit, match="not a finished run"):  # still training
        _check(tmp_path, {**done, "epochs_done": 12}, inner, "garden-05", "x")
    with pytest.raises(SystemExit, match="not a finished run"):  # no run.json at all
        _check(tmp_path, {}, inner, "garden-05", "x")
    with pytest.raises(SystemExit, match="not fold 17's held-out run"):  # an inner-val run
        _check(tmp_path, done, None, "garden-05", "fold 17's held-out run")
    held_out = {k: v for k, v in done.items() if k != "inner_validation"}
    _check(tmp_path, held_out, None, "garden-05", "fold 17's held-out run")
    with pytest.raises(SystemExit, match="not fold 16's held-out run"):  # another fold's
        _check(tmp_path, held_out, None, "garden-04", "fold 16's held-out run")
