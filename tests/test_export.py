"""`todo export`: ONNX files that give torch's numbers, int8 within its tolerance, and
`todo eval` on them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from thermal_odometry_cli.cli import cli
from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import fold as get_fold
from thermal_odometry_cli.dataset.windows import make_windows
from thermal_odometry_cli.evaluation.estimators import load_estimator
from thermal_odometry_cli.evaluation.evaluate import evaluate_model
from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE, TrainingError
from thermal_odometry_cli.model.corr import MotionCorrNet
from thermal_odometry_cli.model.onnx import (
    FP32_TOLERANCE_DPS,
    ExportConfig,
    ExportError,
    OnnxModel,
    export_onnx,
)
from thermal_odometry_cli.training.fit import TrainConfig, train

pytest.importorskip("onnxruntime")

INT8_TOLERANCE_DPS = 5.0
"""int8's RMS difference from fp32 on the held-out windows, for this test's model
(measured 0.64 deg/s; 34 with the first convolution quantised too: docs/export.md)."""


@pytest.fixture(scope="module")
def paper_run(tiny_run: Path) -> Path:
    return tiny_run


@pytest.fixture(scope="module")
def exported(
    paper_run: Path, tiny_with_folds: Path, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    out = tmp_path_factory.mktemp("onnx") / "fold-1.onnx"
    export_onnx(ExportConfig(run=paper_run, out=out, data=tiny_with_folds))
    return out


def _held_out(data: Path, fold: int, nf: int) -> tuple[np.ndarray, np.ndarray]:
    f = get_fold(Manifest.read(data), fold, data)
    frames = load_frames(data, acquisitions=list(f.test), pixels="celsius")
    w = make_windows(frames, nf, 1)
    return w.x, w.y


def test_the_real_arithmetic_correlation_is_the_complex_one() -> None:
    torch.manual_seed(0)
    for nr in (1, 2):
        m = MotionCorrNet(3, nr).eval()
        x = torch.randn(4, 3, *(24 // nr, 32 // nr))
        with torch.no_grad():
            want, want_y = m.surfaces(x), m(x)
            m.real_arithmetic = True
            got, got_y = m.surfaces(x), m(x)
        assert torch.allclose(got, want, atol=1e-6), (got - want).abs().max()
        assert torch.allclose(got_y, want_y, atol=1e-6)


def test_onnx_fp32_gives_torchs_numbers_on_a_folds_windows(
    exported: Path, paper_run: Path, tiny_with_folds: Path
) -> None:
    x, _ = _held_out(tiny_with_folds, 1, 3)
    torch_speeds = load_estimator(paper_run)(x)
    onnx_speeds = OnnxModel.load(exported).predict(x)
    # 1e-5 of the model's output scale (speed / 200)
    assert np.abs(onnx_speeds - torch_speeds).max() <= FP32_TOLERANCE_DPS
    a = evaluate_model(tiny_with_folds, 1, paper_run / CHECKPOINT_FILE)
    b = evaluate_model(tiny_with_folds, 1, exported)
    assert b.model == "onnx-fp32" and b.params == a.params and b.macs == a.macs
    assert b.trained_on_this_data is True
    assert b.rmse == pytest.approx(a.rmse, abs=1e-3)
    assert b.heading_rmse_deg["10s"] == pytest.approx(a.heading_rmse_deg["10s"], abs=1e-2)


def test_the_file_says_what_it_takes_and_where_it_came_from(exported: Path) -> None:
    m = OnnxModel.load(exported)
    meta = m.metadata
    assert (m.nf, m.nr) == (3, 1)
    assert meta["precision"] == "fp32" and meta["model"] == "paper"
    assert json.loads(meta["fov_deg"]) == [55.0, 35.0] and meta["lens"] == "BAB"
    assert meta["reading_pattern"] == "chess" and meta["fps"] == "8.0"
    assert meta["software"].startswith("thermal-odometry-cli ")
    assert len(meta["data_fingerprint"]) == 64
    assert "garden-01" not in m.train_acquisitions and "garden-02" in m.train_acquisitions
    inputs = m.session.get_inputs()
    assert inputs[0].name == "frames" and inputs[0].shape[1:] == [3, 24, 32]


def test_int8_stays_within_its_tolerance_and_eval_reports_it(
    paper_run: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    out = tmp_path / "int8.onnx"
    r = export_onnx(ExportConfig(run=paper_run, out=out, data=tiny_with_folds, int8=True))
    assert r.metadata["precision"] == "int8"
    calib = json.loads(r.metadata["calibration"])
    assert "garden-01" not in calib["acquisitions"]  # fold 1's held-out acquisition
    assert calib["float32"] == ["normalisation", "/model/features/features.0/Conv"]
    x, _ = _held_out(tiny_with_folds, 1, 3)
    fp32 = load_estimator(paper_run)(x)
    int8 = OnnxModel.load(out).predict(x)
    assert 0 < np.sqrt(np.mean((int8 - fp32) ** 2)) < INT8_TOLERANCE_DPS
    result = evaluate_model(tiny_with_folds, 1, out)
    assert result.model == "onnx-int8" and np.isfinite(result.rmse)


@pytest.mark.parametrize(
    ("model", "options"), [("corr", {}), ("shift", {}), ("shift", {"warp": 2})]
)
def test_the_motion_models_export_and_give_torchs_numbers(
    model: str, options: dict[str, int], tiny_with_folds: Path, tmp_path: Path
) -> None:
    config = TrainConfig(
        data=tiny_with_folds,
        runs=tmp_path / "runs",
        fold=1,
        epochs=1,
        model=model,
        threads=1,
        model_options=options,
    )
    run = train(config).run_dir
    out = tmp_path / f"{model}.onnx"
    r = export_onnx(ExportConfig(run=run, out=out, data=tiny_with_folds))
    assert r.max_abs_diff_dps <= FP32_TOLERANCE_DPS
    x, _ = _held_out(tiny_with_folds, 1, 3)
    assert np.abs(OnnxModel.load(out).predict(x) - load_estimator(run)(x)).max() <= (
        FP32_TOLERANCE_DPS
    )


def test_eval_refuses_an_exported_model_on_a_fold_it_was_trained_on(
    exported: Path, tiny_with_folds: Path
) -> None:
    with pytest.raises(TrainingError, match="trained on garden-02, which this fold holds out"):
        evaluate_model(tiny_with_folds, 2, exported)


def test_export_never_overwrites_and_names_what_is_missing(
    exported: Path, paper_run: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    with pytest.raises(ExportError, match="exists already, not overwriting"):
        export_onnx(ExportConfig(run=paper_run, out=exported, data=tiny_with_folds))
    with pytest.raises(ExportError, match=r"must end in \.onnx"):
        ExportConfig(run=paper_run, out=tmp_path / "x.pt", data=tiny_with_folds)
    with pytest.raises(ExportError, match="not one `todo export` wrote"):
        import onnx

        model = onnx.load(str(exported))
        del model.metadata_props[:]
        bare = tmp_path / "bare.onnx"
        onnx.save(model, str(bare))
        OnnxModel.load(bare)


def test_todo_export_writes_the_file_and_never_overwrites(
    paper_run: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    out = tmp_path / "m.onnx"
    argv = ["export", str(paper_run), "--out", str(out), "--data", str(tiny_with_folds)]
    r = CliRunner().invoke(cli, argv)
    assert r.exit_code == 0, r.output
    assert r.output.startswith(f"wrote {out} (") and "fp32, paper Nf=3 Nr=1" in r.output
    again = CliRunner().invoke(cli, argv)
    assert again.exit_code == 1 and "exists already, not overwriting" in again.output


@pytest.mark.slow  # opt-in: the library test above evaluates an ONNX file; this is the CLI
def test_todo_eval_takes_an_onnx_file(
    exported: Path, tiny_with_folds: Path, tmp_path: Path
) -> None:
    ev = CliRunner().invoke(
        cli,
        [
            "eval",
            "--fold",
            "1",
            "--checkpoint",
            str(exported),
            "--data",
            str(tiny_with_folds),
            "--plots",
            str(tmp_path),
            "--json",
        ],
    )
    assert ev.exit_code == 0, ev.output
    got = json.loads(ev.stdout)
    assert got["model"] == "onnx-fp32" and got["nf"] == 3 and got["params"] == 381393
