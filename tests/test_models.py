"""``todo train --model``: the model zoo, the motion-aware ``corr`` model, what each costs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli as main
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, load_checkpoint, load_model
from thermal_odometry_cli.model.cnn import count_parameters, input_shape
from thermal_odometry_cli.model.corr import MotionCorrNet, fft_macs
from thermal_odometry_cli.model.zoo import MODELS, build_model, count_macs
from thermal_odometry_cli.training.fit import TrainConfig, train

# conv1 24*32*6*3*25 + conv2 12*16*16*6*25 + fc 3072*120 + 120*80 + 80*1, worked out by hand
PAPER_MACS_NF3_NR1 = 345_600 + 460_800 + 368_640 + 9_600 + 80


def test_the_paper_cnn_costs_the_macs_worked_out_by_hand() -> None:
    assert count_macs(build_model("paper", 3, 1)) == PAPER_MACS_NF3_NR1 == 1_184_720


def test_corr_costs_at_most_the_paper_cnn_at_nf3_nr1() -> None:
    m = build_model("corr", 3, 1)
    assert isinstance(m, MotionCorrNet)
    macs = count_macs(m)
    # by hand: the head (Linear layers, run for the window and its mirror) and the rest
    head = 2 * (m.n_inputs * 32 + 32 * 32 + 32)
    pairs, regions, k = 2, m.n_masks * m.row_bands, 33
    by_hand = (
        (pairs + pairs * m.n_masks) * 24 * fft_macs(64)  # the rows' FFTs
        + pairs * m.n_masks * 3 * 24 * k * 4  # the cross spectra, 3 vertical offsets
        + pairs * regions * 3 * (k * 6 + fft_macs(64) + 2 * 33)  # whitening, inverse, sharpness
    )
    assert macs == head + by_hand
    assert macs <= PAPER_MACS_NF3_NR1


def test_the_pair_head_reads_each_pair_alone_and_averages_them() -> None:
    """With ``pair_head`` the MLP reads one pair's surfaces at a time: a window is the mean
    of what its pairs read alone (so an acceleration, whose pairs moved by different
    amounts, reads as their mean), and it costs what the MLP costs per pair."""
    torch.manual_seed(4)
    m = build_model("corr", 3, 1, options={"pair_head": 1})
    assert isinstance(m, MotionCorrNet) and m.pair_head
    with torch.no_grad():
        for p in m.head.parameters():
            p.normal_()
        x = torch.randn(6, 3, 24, 32)
        c = m.surfaces(x)  # (B, 2 pairs, ...)
        alone = [m.read(c[:, i : i + 1]) for i in range(2)]
        assert not torch.allclose(alone[0], alone[1])
        assert torch.allclose(m.read(c), (alone[0] + alone[1]) / 2, atol=1e-6)
        assert torch.allclose(m(x.flip(m.mirror)), -m(x), atol=1e-5 * float(m(x).abs().max()))
    per_pair = m.n_regions * m.n_shifts
    assert m.n_inputs == per_pair
    joint = build_model("corr", 3, 1)
    assert isinstance(joint, MotionCorrNet) and joint.n_inputs == 2 * per_pair
    # the head runs for both pairs (and both mirrors): 2 x 2 x (in x 32 + 32 x 32 + 32)
    head = 4 * (per_pair * 32 + 32 * 32 + 32)
    assert count_macs(m) == m.extra_macs() + head <= PAPER_MACS_NF3_NR1


def test_fft_macs_counts_a_real_fft_as_half_a_complex_one() -> None:
    # 64 real points: a 32-point complex FFT, 16 * log2(32) = 80 complex multiplies (320 real),
    # plus 32 twiddles of the split (128 real)
    assert fft_macs(64) == 64 * 5 + 128


@pytest.mark.parametrize("name", list(MODELS))
@pytest.mark.parametrize(("nf", "nr"), [(2, 1), (3, 1), (7, 1), (3, 2), (3, 3), (5, 4)])
def test_every_model_maps_a_batch_of_windows_to_one_speed_each(name: str, nf: int, nr: int) -> None:
    torch.manual_seed(0)
    m = build_model(name, nf, nr)
    y = m(torch.randn(5, nf, *input_shape(nr)))
    assert y.shape == (5,)
    assert torch.isfinite(y).all()


@pytest.mark.parametrize("pattern", ["chess", "interleaved"])
@pytest.mark.parametrize(("nf", "nr"), [(3, 1), (2, 1), (4, 2), (3, 3)])
def test_corr_gives_the_negated_speed_for_the_mirrored_window_untrained(
    pattern: str, nf: int, nr: int
) -> None:
    torch.manual_seed(1)
    m = MotionCorrNet(nf, nr, pattern)
    with torch.no_grad():  # random weights, far from trained: the symmetry is by construction
        for p in m.head.parameters():
            p.normal_()
    x = torch.randn(8, nf, *input_shape(nr))
    y = m(x)
    mirrored = m(x.flip(m.mirror))
    assert y.abs().min() > 1e-3  # not trivially zero
    assert torch.allclose(mirrored, -y, atol=1e-5 * float(y.detach().abs().max()))


def test_corr_does_not_change_with_the_scene_contrast() -> None:
    torch.manual_seed(2)
    m = MotionCorrNet(3, 1)
    x = torch.randn(4, 3, 24, 32)
    assert torch.allclose(m(3.0 * x), m(x), atol=1e-6)
    assert torch.allclose(m(0.1 * x), m(x), atol=1e-6)


@pytest.mark.parametrize("shift", [-9, -3, 0, 4, 14])
def test_the_correlation_surface_peaks_at_the_shift_of_a_pure_shift(shift: int) -> None:
    """A scene moving ``shift`` px a frame to the right: every region's surface, at no
    vertical offset, is highest at lag ``-shift`` (lag l pairs x with x - l)."""
    rng = np.random.default_rng(3)
    wide = rng.normal(size=(24, 32 + 3 * 20))
    frames = np.stack([wide[:, 30 - t * shift : 62 - t * shift] for t in range(3)])
    m = MotionCorrNet(3, 1, bands=(1, 1))
    with torch.no_grad():
        c = m.surfaces(torch.from_numpy(frames[None]).float())  # (1, 2, masks, 1, 3, S)
    lags = np.arange(-m.max_shift, m.max_shift + 1)
    peaks = lags[c[0, :, :, 0, 1].argmax(-1).numpy()]
    assert (peaks == -shift).all(), peaks
    # and the peak is at no vertical offset
    assert (c[0, :, :, 0].amax(-1).argmax(-1) == 1).all()


@pytest.fixture(scope="module")
def corr_run(tiny_with_folds: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``corr`` trained 3 epochs on fold 1 of the tiny preset, with augmentation."""
    runs = tmp_path_factory.mktemp("corr-runs")
    r = train(
        TrainConfig(data=tiny_with_folds, runs=runs, fold=1, epochs=3, model="corr", augment=True)
    )
    return r.run_dir


def test_corr_runs_live_under_their_model_and_record_it(corr_run: Path) -> None:
    assert corr_run.parts[-3:] == ("corr", "nf3-nr1", "fold-1")
    ckpt = load_checkpoint(corr_run / CHECKPOINT_FILE)
    assert ckpt["arch"] == {"name": "corr", "reading_pattern": "chess"}
    info = json.loads((corr_run / "run.json").read_text())
    assert info["recipe"]["model"] == "corr"
    model, _ = load_model(corr_run / CHECKPOINT_FILE)
    assert isinstance(model, MotionCorrNet)
    assert info["params"] == count_parameters(model)


def test_a_paper_checkpoint_carries_no_model_name(tiny_with_folds: Path, tmp_path: Path) -> None:
    r = train(TrainConfig(data=tiny_with_folds, runs=tmp_path, fold=1, epochs=1))
    assert "arch" not in load_checkpoint(r.run_dir / CHECKPOINT_FILE)
    assert "model" not in json.loads((r.run_dir / "run.json").read_text())["recipe"]
    assert r.run_dir == tmp_path / "nf3-nr1" / "fold-1"


def assert_beats_the_mean_and_mirrors(run: Path, data: Path, name: str) -> torch.nn.Module:
    """A run of model ``name`` on fold 1 of ``data``: evaluated, half the mean predictor's
    RMSE or better; its held-out windows mirrored with the label negated give the negated
    speeds. Returns the trained model."""
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.windows import make_windows
    from thermal_odometry_cli.evaluation.estimators import predict
    from thermal_odometry_cli.evaluation.evaluate import evaluate_model

    r = evaluate_model(data, 1, run / CHECKPOINT_FILE)
    assert r.architecture == name and r.macs == count_macs(build_model(name, 3, 1))
    assert r.rmse < 0.5 * r.rmse_mean_predictor, (r.rmse, r.rmse_mean_predictor)
    model, scale = load_model(run / CHECKPOINT_FILE)
    frames = load_frames(data, acquisitions=list(r.test_acquisitions))
    w = make_windows(frames, 3, 1)
    pred = predict(model, scale, w.x)
    mirrored = predict(model, scale, np.ascontiguousarray(np.flip(w.x, (-2, -1))))
    np.testing.assert_allclose(mirrored, -pred, atol=1e-3)
    return model


def test_corr_trained_on_tiny_beats_the_mean_and_mirrors(
    corr_run: Path, tiny_with_folds: Path
) -> None:
    assert isinstance(
        assert_beats_the_mean_and_mirrors(corr_run, tiny_with_folds, "corr"), MotionCorrNet
    )


def test_todo_train_and_eval_take_a_model(corr_run: Path, tiny_with_folds: Path) -> None:
    runs = corr_run.parents[2]
    out = CliRunner().invoke(
        main,
        [
            "eval",
            "--fold",
            "1",
            "--model",
            "corr",
            "--data",
            str(tiny_with_folds),
            "--runs",
            str(runs),
            "--plots",
            str(runs / "plots"),
            "--json",
        ],
    )
    assert out.exit_code == 0, out.output
    d = json.loads(out.output)
    assert (d["architecture"], d["macs"]) == ("corr", count_macs(build_model("corr", 3, 1)))
    bad = CliRunner().invoke(main, ["train", "--model", "resnet", "--data", str(tiny_with_folds)])
    assert bad.exit_code == 2 and "'resnet' is not one of 'paper', 'corr', 'shift'" in bad.output
    both = CliRunner().invoke(
        main,
        ["eval", "--fold", "1", "--model", "corr", "--run", str(corr_run), "--data", "x"],
    )
    assert both.exit_code == 2 and "knows its own model" in both.output


def test_model_options_parse_check_and_build() -> None:
    from thermal_odometry_cli.model.names import parse_model_options

    assert parse_model_options("corr", ["max_shift=24", "hidden=64"]) == {
        "max_shift": 24,
        "hidden": 64,
    }
    assert parse_model_options("corr", ["max-shift=16"]) == {}  # the default: one spelling
    for bad, why in [
        (["max_shift"], "NAME=INTEGER"),
        (["max_shift=2.5"], "NAME=INTEGER"),
        (["max_shift=40"], "must be in 2..31, got 40"),
        (["width=3"], "has no option 'width' (it takes: max_shift, hidden"),
    ]:
        with pytest.raises(ValueError, match=re.escape(why)):
            parse_model_options("corr", bad)
    with pytest.raises(ValueError, match="it takes: none"):
        parse_model_options("paper", ["hidden=8"])
    wide = build_model("corr", 3, 1, options={"max_shift": 24, "hidden": 8, "row_bands": 2})
    assert isinstance(wide, MotionCorrNet)
    assert (wide.max_shift, wide.row_bands, wide.head[0].out_features) == (24, 2, 8)
    half = build_model("corr", 3, 2, options={"max_shift": 24})
    assert isinstance(half, MotionCorrNet) and half.max_shift == 12  # full-resolution px / Nr
    # the wider surface costs more, and the count follows it
    assert count_macs(wide) != count_macs(build_model("corr", 3, 1))


def test_a_model_option_is_part_of_the_recipe_and_of_the_checkpoint(
    tiny_with_folds: Path, tmp_path: Path
) -> None:
    args = ["train", "--model", "corr", "--epochs", "1", "--fold", "1", "--quiet"]
    args += ["--data", str(tiny_with_folds), "--runs", str(tmp_path), "--json"]
    out = CliRunner().invoke(main, [*args, "--model-option", "max_shift=20"])
    assert out.exit_code == 0, out.output
    run = tmp_path / "corr" / "nf3-nr1" / "fold-1"
    ckpt = load_checkpoint(run / CHECKPOINT_FILE)
    assert ckpt["arch"]["options"] == {"max_shift": 20}
    assert json.loads((run / "run.json").read_text())["recipe"]["model_options"] == {
        "max_shift": 20
    }
    model, _ = load_model(run / CHECKPOINT_FILE)
    assert isinstance(model, MotionCorrNet) and model.max_shift == 20
    # another setting is another recipe: refused into the same run directory
    again = CliRunner().invoke(main, [*args, "--resume", "--model-option", "max_shift=22"])
    assert again.exit_code != 0 and "recipe" in again.output, again.output
    bad = CliRunner().invoke(main, [*args, "--model-option", "depth=3"])
    assert bad.exit_code == 2 and "has no option 'depth'" in bad.output
    # a checkpoint whose options this todo does not know is refused clearly
    ckpt["arch"]["options"] = {"depth": 3}
    torch.save(ckpt, tmp_path / "odd.pt")
    from thermal_odometry_cli.model.checkpoint import TrainingError

    with pytest.raises(TrainingError, match=r"cannot build .*no option 'depth'"):
        load_model(tmp_path / "odd.pt")


def test_inner_validation_never_reads_a_frame_the_fold_holds_out(
    tiny_with_folds: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import thermal_odometry_cli.dataset.reader as reader
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.dataset.split import fold

    real = reader.load_frames
    asked: list[tuple[str, ...] | None] = []

    def spy(root: Path, *, acquisitions: object = None, **kw: object) -> object:
        asked.append(None if acquisitions is None else tuple(acquisitions))  # type: ignore[arg-type]
        return real(root, acquisitions=acquisitions, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(reader, "load_frames", spy)
    r = train(TrainConfig(data=tiny_with_folds, runs=tmp_path, fold=1, epochs=1, inner_val=True))
    f = fold(Manifest.read(tiny_with_folds), 1)
    assert asked and all(a is not None and not set(a) & set(f.test) for a in asked), asked
    info = json.loads((r.run_dir / "run.json").read_text())
    val = info["inner_validation"]["acquisitions"]
    assert val == ["garden-03"]  # the only environment with two training acquisitions
    assert sorted([*info["fit_acquisitions"], *val]) == sorted(f.train)
    assert not set(info["fit_acquisitions"]) & set(val)
    assert len(r.inner_val_rmse) == 1 and r.inner_val_rmse[0] > 0
    # by environment too: with garden the only one held out, the same number
    assert r.inner_val_rmse_by_env == {"garden": r.inner_val_rmse}
    assert info["inner_validation"]["rmse_by_environment"] == {"garden": r.inner_val_rmse}
    assert info["recipe"]["inner_val"] is True
    # a run that validated on another acquisition (before the split rotated) is neither
    # skipped as done nor resumed: its numbers answer another question
    from thermal_odometry_cli.training.fit import TrainingError

    info["inner_validation"]["acquisitions"] = ["garden-02"]
    (r.run_dir / "run.json").write_text(json.dumps(info))
    for resume in (False, True):
        cfg = TrainConfig(
            data=tiny_with_folds, runs=tmp_path, fold=1, epochs=1, inner_val=True, resume=resume
        )
        with pytest.raises(TrainingError, match="validated on garden-02, where --inner-val holds"):
            train(cfg)


def test_the_inner_validation_split_rotates_with_the_held_out_acquisition(tmp_path: Path) -> None:
    from tests.factories import write_dataset
    from thermal_odometry_cli.dataset.schema import Manifest
    from thermal_odometry_cli.training.fit import TrainingError, inner_validation_split

    write_dataset(tmp_path, {"lab": [10, 10, 10], "garden": [10, 10], "kitchen": [10]})
    m = Manifest.read(tmp_path)
    ids = ["lab-01", "lab-02", "lab-03", "garden-02", "kitchen-01"]
    fit, val = inner_validation_split(m, ids)
    assert (fit, val) == (["lab-01", "lab-02", "garden-02", "kitchen-01"], ["lab-03"])
    # a fold holding out lab-02 validates on lab-01, the lab acquisition just before it;
    # one holding out lab-01 on the last (cyclically); other environments keep the last
    write_dataset(tmp_path / "b", {"lab": [10] * 4, "garden": [10] * 3})
    m = Manifest.read(tmp_path / "b")
    every = [a.id for a in m.acquisitions]
    for held, inner in (("lab-02", "lab-01"), ("lab-01", "lab-04"), ("lab-04", "lab-03")):
        ids = [i for i in every if i != held]
        fit, val = inner_validation_split(m, ids, [held])
        assert val == sorted([inner, "garden-03"])
        assert sorted(fit + val) == sorted(ids) and held not in fit + val
    ids = [i for i in every if i != "garden-02"]
    assert inner_validation_split(m, ids, ["garden-02"])[1] == ["garden-01", "lab-04"]
    # an offset steps further back, cyclically, in the held-out one's environment only
    ids = [i for i in every if i != "lab-02"]
    for offset, inner in ((1, "lab-01"), (2, "lab-04"), (3, "lab-03")):
        fit, val = inner_validation_split(m, ids, ["lab-02"], offset)
        assert val == sorted([inner, "garden-03"]) and "lab-02" not in fit + val
    with pytest.raises(TrainingError, match="only 3 training acquisitions of lab"):
        inner_validation_split(m, ids, ["lab-02"], 4)
    from thermal_odometry_cli.training.fit import TrainConfig

    with pytest.raises(TrainingError, match="needs --inner-val"):
        TrainConfig(inner_val_offset=2)
    assert "inner_val_offset" not in TrainConfig(inner_val=True).recipe()
    assert TrainConfig(inner_val=True, inner_val_offset=2).recipe()["inner_val_offset"] == 2
    with pytest.raises(TrainingError, match="at least 2 training acquisitions"):
        inner_validation_split(m, ["lab-01", "garden-01"])


def test_every_frame_windows_never_cross_an_acquisition_and_follow_the_angle_track(
    tmp_path: Path,
) -> None:
    from tests.factories import write_dataset
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.windows import every_frame_windows, make_windows

    write_dataset(tmp_path, {"lab": [50, 40], "garden": [30]})
    frames = load_frames(tmp_path)
    w = every_frame_windows(frames, 3, 1, fps=8.0)
    # a window at every frame of each acquisition but its last two, none across one
    assert len(w.y) == (50 - 2) + (40 - 2) + (30 - 2)
    for j in range(3):
        assert (frames.acquisition[w.start + j] == w.acquisition).all()
        assert (frames.frame_index[w.start + j] == frames.frame_index[w.start] + j).all()
    angle = frames.angle_deg.astype(np.float64)
    np.testing.assert_allclose(w.y, (angle[w.start + 2] - angle[w.start]) * 8.0 / 2, rtol=1e-6)
    # the segments' windows are among them, with the segment's speed as their label there
    seg = make_windows(frames, 3, 1)
    assert set(seg.start) < set(w.start)


def test_every_frame_training_is_its_own_recipe_and_eval_reports_every_frame(
    tiny_with_folds: Path, tmp_path: Path
) -> None:
    from thermal_odometry_cli.evaluation.evaluate import evaluate_model

    r = train(TrainConfig(data=tiny_with_folds, runs=tmp_path, fold=1, epochs=1, every_frame=True))
    info = json.loads((r.run_dir / "run.json").read_text())
    assert info["recipe"]["every_frame"] is True
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.windows import make_windows

    trained_on = load_frames(tiny_with_folds, acquisitions=info["train_acquisitions"])
    assert r.n_windows > len(make_windows(trained_on, 3, 1).y)  # the paper's recipe's windows
    e = evaluate_model(tiny_with_folds, 1, r.run_dir / CHECKPOINT_FILE).to_dict()
    every = e["every_frame"]
    assert every["n_windows"] > e["n_windows"] and every["n_transitions"] > 0
    assert every["rmse_transitions"] is not None and every["rmse_in_segments"] is not None
