"""Folds, windows, the CNN, the loss, training, evaluation and safe checkpoints."""

from __future__ import annotations

import contextlib
import json
import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from thermal_odometry_cli.dataset.reader import Frames, load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import make_folds, read_folds
from thermal_odometry_cli.dataset.windows import downsample, make_windows, window_starts
from thermal_odometry_cli.errors import DatasetError
from thermal_odometry_cli.evaluation.evaluate import evaluate_model
from thermal_odometry_cli.evaluation.metrics import heading_errors, window_heading_errors
from thermal_odometry_cli.model.checkpoint import (
    CHECKPOINT_FILE,
    RUN_FILE,
    TrainingError,
    load_checkpoint,
)
from thermal_odometry_cli.model.cnn import ThermalOdometryCNN, count_parameters, input_shape
from thermal_odometry_cli.model.loss import berhu
from thermal_odometry_cli.training import fit
from thermal_odometry_cli.training.fit import TrainConfig, denormals_flushed, train

# --- folds ------------------------------------------------------------------


@pytest.fixture
def tiny(tiny_with_folds: Path) -> Path:
    return tiny_with_folds


def test_folds_hold_out_one_garden_acquisition_each(tiny: Path) -> None:
    folds = read_folds(Manifest.read(tiny))
    assert [(f.fold, f.test) for f in folds] == [
        (1, ("garden-01",)),
        (2, ("garden-02",)),
        (3, ("garden-03",)),
    ]
    all_ids = {a.id for a in Manifest.read(tiny).acquisitions}
    for f in folds:
        assert not set(f.test) & set(f.train)
        assert set(f.test) | set(f.train) == all_ids
        assert len(f.train) == 5


def test_folds_need_two_acquisitions_of_the_test_environment(tiny: Path) -> None:
    with pytest.raises(DatasetError, match="--test-env lab has 1 acquisition"):
        make_folds(Manifest.read(tiny), "lab")
    with pytest.raises(DatasetError, match="--test-env attic has 0"):
        make_folds(Manifest.read(tiny), "attic")


# --- windows ----------------------------------------------------------------


def frames_of(seg: list[int], idx: list[int], acq: list[int]) -> Frames:
    n = len(seg)
    return Frames(
        pixels=np.zeros((n, 24, 32), np.float32),
        speed_dps=np.arange(n, dtype=np.float32),
        angle_deg=np.zeros(n, np.float32),
        segment_id=np.array(seg, np.int32),
        frame_index=np.array(idx, np.int64),
        timestamp_ns=np.arange(n, dtype=np.int64),
        sensor_temp_c=np.zeros(n, np.float32),
        acquisition=np.array(acq, np.int16),
        acquisition_ids=tuple(f"lab-{k + 1:02d}" for k in range(max(acq) + 1)),
        environments=("lab",) * (max(acq) + 1),
        offsets=np.array([0, n]),
        fps=8.0,
    )


@settings(max_examples=80, deadline=None)
@given(
    data=st.lists(
        st.tuples(st.integers(-1, 3), st.integers(1, 2), st.integers(0, 1)), min_size=1, max_size=60
    ),
    nf=st.integers(1, 5),
)
def test_windows_never_cross_a_boundary(data: list[tuple[int, int, int]], nf: int) -> None:
    seg = [s for s, _, _ in data]
    idx = list(np.cumsum([g for _, g, _ in data]))
    acq = sorted(a for _, _, a in data)
    f = frames_of(seg, idx, acq)
    starts = window_starts(f, nf)
    for s in starts:
        w = slice(s, s + nf)
        assert len(set(f.segment_id[w])) == 1 and f.segment_id[s] != -1
        assert len(set(f.acquisition[w])) == 1
        assert np.all(np.diff(f.frame_index[w]) == 1)
    # and every such run is found
    brute = [
        s
        for s in range(len(seg) - nf + 1)
        if len(set(seg[s : s + nf])) == 1
        and seg[s] != -1
        and len(set(acq[s : s + nf])) == 1
        and all(np.diff(idx[s : s + nf]) == 1)
    ]
    assert list(starts) == brute


def test_nr_averaging_by_hand() -> None:
    x = np.arange(24 * 32, dtype=np.float32).reshape(24, 32)
    small = downsample(x, 2)
    assert small.shape == (12, 16)
    assert small[0, 0] == (0 + 1 + 32 + 33) / 4
    assert downsample(x, 3).shape == (8, 10)  # 32 = 3 x 10 + 2: the remainder is dropped
    assert downsample(x, 3)[7, 9] == x[21:24, 27:30].mean()
    assert downsample(x, 1) is x


def test_windows_stack_frames_as_channels(tiny: Path) -> None:
    f = load_frames(tiny, acquisitions=["lab-01"])
    w = make_windows(f, 3, 2)
    assert w.x.shape[1:] == (3, 12, 16)
    assert f.pixels is not None
    np.testing.assert_allclose(w.x[5, 2], downsample(f.pixels[w.start[5] + 2], 2))
    assert np.all(w.y == f.speed_dps[w.start])


# --- model and loss ---------------------------------------------------------


@pytest.mark.parametrize("nf", range(1, 11))
@pytest.mark.parametrize("nr", range(1, 5))
def test_model_shape_and_parameters(nf: int, nr: int) -> None:
    model = ThermalOdometryCNN(nf, nr)
    h, w = input_shape(nr)
    assert model(torch.zeros(4, nf, h, w)).shape == (4,)
    flat = 16 * (h // 2) * (w // 2)
    expected = (nf * 6 * 25 + 6) + (6 * 16 * 25 + 16) + (flat * 120 + 120) + (120 * 80 + 80) + 81
    assert count_parameters(model) == expected
    if (nf, nr) == (3, 1):
        assert expected == 381_393  # DESIGN.md section 5


def test_berhu_by_hand() -> None:
    pred = torch.tensor([0.0, 0.1, 1.0])
    target = torch.zeros(3)
    # c = 0.2 * 1.0 = 0.2: |0| and |0.1| are below c (L = |e|); 1.0 is above:
    # (1 + 0.04) / 0.4 = 2.6. Mean: (0 + 0.1 + 2.6) / 3 = 0.9.
    assert float(berhu(pred, target)) == pytest.approx(0.9)
    z = torch.zeros(3, requires_grad=True)
    zero = berhu(z, torch.zeros(3))  # c = 0: every error takes the |e| branch
    zero.backward()
    assert float(zero.detach()) == 0.0 and z.grad is not None and z.grad.tolist() == [0.0, 0.0, 0.0]
    p = torch.tensor([2.0, 0.0], requires_grad=True)
    berhu(p, torch.zeros(2)).backward()
    # c = 0.4 is detached: d/de of e^2 / (2c) at e = 2 is 2 / 0.4 = 5, halved by the mean.
    assert p.grad is not None and float(p.grad[0]) == pytest.approx(2.5)


# --- training and evaluation ------------------------------------------------


def test_short_training_learns_and_beats_predicting_zero(tiny: Path, tmp_path: Path) -> None:
    config = TrainConfig(data=tiny, runs=tmp_path, fold=1, epochs=4, threads=2)
    r = train(config)
    assert r.losses[-1] < r.losses[0]
    result = evaluate_model(tiny, 1, r.run_dir / CHECKPOINT_FILE)
    y = np.asarray(result.y, np.float64)
    zero_rmse = float(np.sqrt(np.mean(y**2)))
    assert result.rmse < zero_rmse
    assert result.params == 381_393 and result.fold == 1
    info = json.loads((r.run_dir / RUN_FILE).read_text())
    assert info["epochs_done"] == 4 and len(info["losses"]) == len(info["epoch_seconds"]) == 4
    assert info["test_acquisitions"] == ["garden-01"]


def test_the_same_seed_gives_the_same_checkpoint(tiny: Path, tmp_path: Path) -> None:
    a = train(TrainConfig(data=tiny, runs=tmp_path / "a", fold=2, epochs=1, threads=1))
    b = train(TrainConfig(data=tiny, runs=tmp_path / "b", fold=2, epochs=1, threads=1))
    ma = load_checkpoint(a.run_dir / CHECKPOINT_FILE)["model"]
    mb = load_checkpoint(b.run_dir / CHECKPOINT_FILE)["model"]
    assert all(torch.equal(ma[k], mb[k]) for k in ma)
    assert a.losses == b.losses


@pytest.mark.parametrize("augment", [False, True])
def test_an_interrupted_run_resumes_to_the_same_result(
    tiny: Path,
    tmp_path: Path,
    interrupt_after_first_epoch: Callable[[TrainConfig], None],
    augment: bool,
) -> None:
    recipe = {"data": tiny, "fold": 3, "epochs": 2, "threads": 1, "augment": augment}
    whole = train(TrainConfig(runs=tmp_path / "w", **recipe))  # type: ignore[arg-type]
    config = TrainConfig(runs=tmp_path / "r", **recipe)  # type: ignore[arg-type]
    interrupt_after_first_epoch(config)  # Ctrl-C right after the first epoch was saved
    with pytest.raises(TrainingError, match="holds a run already"):
        train(config)
    resumed = train(TrainConfig(runs=tmp_path / "r", resume=True, **recipe))  # type: ignore[arg-type]
    assert resumed.losses == whole.losses
    a = load_checkpoint(whole.run_dir / CHECKPOINT_FILE)["model"]
    b = load_checkpoint(resumed.run_dir / CHECKPOINT_FILE)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(TrainingError, match="another recipe"):
        train(TrainConfig(**{**recipe, "epochs": 3}, runs=tmp_path / "r", resume=True))  # type: ignore[arg-type]


def test_denormals_are_flushed_while_training_and_only_then() -> None:
    def denormal() -> float:
        return float(torch.tensor([1e-30]) * torch.tensor([1e-10]))  # 1e-40 in float32

    if not torch.set_flush_denormal(False):  # off, as in a fresh process
        pytest.skip("this CPU cannot flush denormals")
    assert denormal() != 0.0
    with denormals_flushed():
        assert denormal() == 0.0
    assert denormal() != 0.0


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_flushing_denormals_does_not_change_what_a_run_learns(
    tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    denormals: list[int] = []  # in Adam's first moments, after each step
    make_optimizer = fit.make_optimizer

    def counting(model: torch.nn.Module, lr: float) -> torch.optim.Optimizer:
        opt = make_optimizer(model, lr)

        def count(o: torch.optim.Optimizer, *_: object) -> None:
            m = [s["exp_avg"].abs() for s in o.state.values()]
            denormals.append(sum(int(((a > 0) & (a < torch.finfo(a.dtype).tiny)).sum()) for a in m))

        opt.register_step_post_hook(count)
        return opt  # type: ignore[no-any-return]

    monkeypatch.setattr(fit, "make_optimizer", counting)
    # batches of 4: enough Adam steps that the first moments of units that get no
    # gradient decay into the denormal range, as they do in a 40-epoch run
    one = dict(data=tiny, fold=2, epochs=2, batch_size=4, threads=1)
    flushed = train(TrainConfig(runs=tmp_path / "flushed", **one))  # type: ignore[arg-type]
    assert sum(denormals) == 0
    monkeypatch.setattr(fit, "denormals_flushed", contextlib.nullcontext)
    kept = train(TrainConfig(runs=tmp_path / "kept", **one))  # type: ignore[arg-type]
    assert sum(denormals) > 0  # so there was something to flush
    assert flushed.losses == kept.losses
    a = load_checkpoint(flushed.run_dir / CHECKPOINT_FILE)["model"]
    b = load_checkpoint(kept.run_dir / CHECKPOINT_FILE)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_asked_for_without_a_gpu_is_a_clear_error(tiny: Path, tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match=r"sees no CUDA GPU.*--device cpu or auto"):
        train(TrainConfig(data=tiny, runs=tmp_path, fold=1, epochs=1, device="cuda"))
    assert not (tmp_path / "nf3-nr1").exists()
    with pytest.raises(TrainingError, match="--device must be one of"):
        TrainConfig(device="tpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_training_on_cuda_matches_the_cpu_within_tolerance(tiny: Path, tmp_path: Path) -> None:
    one = dict(data=tiny, fold=1, epochs=2, threads=1)
    cpu = train(TrainConfig(runs=tmp_path / "cpu", device="cpu", **one))  # type: ignore[arg-type]
    gpu = train(TrainConfig(runs=tmp_path / "gpu", device="cuda", **one))  # type: ignore[arg-type]
    assert json.loads((gpu.run_dir / RUN_FILE).read_text())["device"] == "cuda"
    assert gpu.losses == pytest.approx(cpu.losses, rel=1e-3)
    a = evaluate_model(tiny, 1, cpu.run_dir / CHECKPOINT_FILE)
    b = evaluate_model(tiny, 1, gpu.run_dir / CHECKPOINT_FILE)
    assert b.rmse == pytest.approx(a.rmse, rel=1e-2)


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_bf16_is_its_own_recipe_and_fp32_runs_stay_the_same_run(tiny: Path, tmp_path: Path) -> None:
    fp32 = TrainConfig(data=tiny, runs=tmp_path, fold=1, epochs=2, threads=1)
    assert "precision" not in fp32.recipe() and "device" not in fp32.recipe()
    r = train(TrainConfig(data=tiny, runs=tmp_path, fold=1, epochs=2, threads=1, precision="bf16"))
    info = json.loads((r.run_dir / RUN_FILE).read_text())
    assert info["recipe"]["precision"] == "bf16" and info["device"] == "cpu"
    assert r.losses[-1] < r.losses[0]
    with pytest.raises(TrainingError, match="another recipe"):
        train(TrainConfig(data=tiny, runs=tmp_path, fold=1, epochs=2, threads=1, resume=True))


class _Evil:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        import os

        return (os.system, ("touch PWNED",))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_a_checkpoint_crafted_to_run_code_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"format": "todo-checkpoint", "model": _Evil()}, f)
    torch.save({"format": "todo-checkpoint", "x": _Evil()}, tmp_path / "evil2.pt")
    for path in (evil, tmp_path / "evil2.pt"):
        with pytest.raises(TrainingError, match=r"refusing .* could run code"):
            load_checkpoint(path)
    assert not (tmp_path / "PWNED").exists()


# --- the baseline ------------------------------------------------------------


def shifted_frames(shifts_px: list[float], seed: int = 0) -> np.ndarray:
    """Frames of one smooth random scene, each moved right by a known sub-pixel shift."""
    rng = np.random.default_rng(seed)
    x = np.arange(32)[None, :]
    y = np.arange(24)[:, None]
    k = rng.uniform(0.03, 0.12, (6, 1, 1))  # cycles per pixel: well below the subpages' Nyquist
    phase = rng.uniform(0, 2 * np.pi, (6, 24, 1))
    amp = rng.uniform(1, 3, (6, 1, 1))
    out = []
    for s in np.cumsum([0.0, *shifts_px]):
        out.append(25 + (amp * np.sin(2 * np.pi * k * (x - s) + phase + 0.1 * y)).sum(axis=0))
    return np.stack(out)


@pytest.mark.parametrize("nf", [2, 3, 4, 7])
def test_odometry_puts_each_window_speed_at_its_centre(nf: int) -> None:
    # a servo sweeping +-90 deg and reversing every 3 s, seen at 8 fps for 60 s
    fps = 8.0
    t = np.arange(480) / fps
    angle = 90.0 * np.sin(2 * np.pi * t / 6.0)
    starts = np.arange(len(t) - nf + 1)
    exact = (angle[starts + nf - 1] - angle[starts]) * fps / (nf - 1)  # a perfect estimator
    got = window_heading_errors(angle, nf, starts, exact, fps, (1.0,))["1s"]
    if nf == 2:  # a pair measures its interval exactly
        assert got < 1e-9
    # what is left is what a window's mean cannot see of the curvature: ~ (Nf - 1)^2
    assert got < 0.12 * (nf - 1) ** 2, got
    # the speed on the window's middle frame instead lags half a frame (a whole
    # frame at even Nf): degrees of error at every reversal
    every = np.zeros(len(t))
    every[starts + nf // 2] = exact
    lagged = heading_errors(every, angle, fps, (1.0,))["1s"]
    assert lagged > 4.0 and lagged > 1.9 * got, (lagged, got)


@pytest.mark.parametrize("shift", [1.45, -4.36, 8.73, 14.5])  # 20, -60, 120, 200 deg/s
def test_the_baseline_recovers_a_known_shift(shift: float) -> None:
    from thermal_odometry_cli.evaluation.baseline import baseline_speeds

    frames = shifted_frames([shift, shift])
    expected = shift * (55.0 / 32) * 8.0
    for chess in (False, True):
        est = float(baseline_speeds(frames[None], 55.0, 8.0, chess=chess)[0])
        assert abs(est - expected) < 0.15 * (55.0 / 32) * 8.0, (chess, est, expected)  # 0.15 px


def test_the_baseline_ignores_the_fixed_checkerboard() -> None:
    from thermal_odometry_cli.evaluation.baseline import baseline_speeds

    # A still scene seen through a strong fixed chess pattern: no motion at all.
    rng = np.random.default_rng(0)
    scene = rng.normal(25, 3, (24, 32))
    r, c = np.mgrid[0:24, 0:32]
    frame = scene + 2.0 * ((r + c) % 2)
    est = baseline_speeds(np.stack([frame, frame, frame])[None], 55.0, 8.0)
    assert abs(float(est[0])) < 0.5


def test_the_baseline_estimates_each_shared_pair_once_with_the_same_numbers(tiny: Path) -> None:
    from thermal_odometry_cli.evaluation.baseline import baseline_speeds, window_speeds

    frames = load_frames(tiny, acquisitions=["garden-01"], pixels="celsius")
    assert frames.pixels is not None
    w = make_windows(frames, 4, 1)
    direct = baseline_speeds(w.x, 55.0, 8.0)
    shared = window_speeds(frames.pixels, w.start, 4, 55.0, 8.0)
    assert np.array_equal(direct, shared)


# --- the commands ------------------------------------------------------------


@pytest.mark.slow  # opt-in (pytest -m slow); .ci/run runs it
def test_split_train_eval_baseline_and_demo_commands(tiny: Path, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from thermal_odometry_cli.cli import cli

    runner = CliRunner()
    result = runner.invoke(cli, ["split", "--data", str(tiny)])
    assert result.exit_code == 0
    assert result.output.splitlines()[0] == "fold 1: test garden-01; train 5 acquisitions"
    runs = str(tmp_path / "runs")
    result = runner.invoke(
        cli, ["train", "--data", str(tiny), "--runs", runs, "--fold", "2", "--epochs", "1", "-q"]
    )
    assert result.exit_code == 0, result.output
    assert result.output.startswith("fold 2: ")
    again = runner.invoke(
        cli, ["train", "--data", str(tiny), "--runs", runs, "--fold", "2", "--epochs", "1", "-q"]
    )
    assert "already trained" in again.output
    result = runner.invoke(
        cli, ["eval", "--fold", "2", "--data", str(tiny), "--runs", runs, "--json"]
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.output)
    for key in (
        "fold",
        "nf",
        "nr",
        "params",
        "n_windows",
        "mse",
        "rmse",
        "mae",
        "mse_normalized",
        "per_speed",
        "rmse_px",
        "rmse_mean_predictor",
        "heading_rmse_deg",
        "baseline",
    ):
        assert key in metrics
    assert metrics["mse"] == pytest.approx(metrics["rmse"] ** 2)
    assert metrics["mse_normalized"] == pytest.approx(metrics["mse"] / 200**2)
    # the baseline's odometry beside the CNN's, over the same horizons
    assert metrics["baseline"]["heading_rmse_deg"].keys() == metrics["heading_rmse_deg"].keys()
    assert (tmp_path / "runs/nf3-nr1/fold-2/eval-fold-2-pred-vs-true.png").exists()
    bad = runner.invoke(
        cli, ["eval", "--fold", "2", "--nf", "3", "--run", runs, "--data", str(tiny)]
    )
    assert bad.exit_code == 2
    result = runner.invoke(cli, ["baseline", "--fold", "1", "--data", str(tiny), "--json"])
    base = json.loads(result.output)
    assert base["params"] == 0 and set(base["heading_rmse_deg"]) >= {"1s", "10s"}
    result = runner.invoke(
        cli, ["demo", "--data", str(tiny), "--runs", str(tmp_path / "demo"), "--epochs", "1", "-q"]
    )
    assert result.exit_code == 0, result.output
    assert "5/5 evaluated (simulated data):" in result.output
    assert "phase-correlation" in result.output


def test_eval_refuses_a_run_on_acquisitions_it_trained_on(tiny: Path, tmp_path: Path) -> None:
    r = train(TrainConfig(data=tiny, runs=tmp_path, fold=1, epochs=1, threads=1))
    with pytest.raises(TrainingError, match="was trained on garden-02, which this fold holds out"):
        evaluate_model(tiny, 2, r.run_dir / CHECKPOINT_FILE)
    text = tmp_path / "notes.pt"
    text.write_text("hello")
    with pytest.raises(TrainingError, match="not a checkpoint"):
        load_checkpoint(text)
