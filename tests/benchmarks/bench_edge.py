"""Benchmark for the edge: batch-1 latency per estimate in torch, ONNX Runtime fp32 and int8,
and the phase-correlation baseline; int8's error; `todo live`'s CPU use.

Run on demand (not part of the test suite; needs the `export` extra):

    python -m tests.benchmarks.bench_edge [--repeats 500] [--data DIR --fold K --run DIR ...]
        [--live-seconds 30] [--int8-choices]

Without --data/--run it simulates the ``tiny`` preset (seed 2), writes its garden
folds, and trains the paper's CNN (2 epochs) and ``corr`` (1 epoch) on fold 1.
Each run is exported to ONNX fp32 and int8 (``todo export``). Then:

1. **Latency.** For each estimator and each thread count (1, 2): ``--repeats``
   estimates of one full-resolution window, as ``todo live`` makes them
   (:class:`~thermal_odometry_cli.evaluation.estimators.Estimator` called on
   ``(1, nf, 24, 32)`` degC), the estimators alternating so that all see the same
   machine; median and 90th percentile, against the 125 ms frame period.
2. **Precision.** Each estimator's RMSE on fold K's held-out windows
   (``todo eval``'s numbers), and int8's RMS difference from fp32.
3. **`todo live`'s CPU** (with --live-seconds > 0): ``todo live --checkpoint
   INT8.onnx`` in its own process against ``todo rig sim`` in another, at 1x (8
   fps) and 4x; the live process's CPU time over its wall time.
4. With --int8-choices: int8's RMS difference from fp32 for each quantisation
   recipe tried (docs/live.md, "int8").

Results go in docs/benchmarks.md and docs/live.md.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from thermal_odometry_cli.dataset.reader import load_frames
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.dataset.split import fold as get_fold
from thermal_odometry_cli.dataset.split import write_folds
from thermal_odometry_cli.dataset.windows import make_windows
from thermal_odometry_cli.evaluation.estimators import (
    Estimator,
    baseline_estimator,
    load_estimator,
)
from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline, evaluate_model
from thermal_odometry_cli.model.onnx import ExportConfig, export_onnx
from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset
from thermal_odometry_cli.training.fit import TrainConfig, train


def _setup(tmp: Path) -> tuple[Path, int, list[Path]]:
    data = tmp / "tiny"
    simulate_dataset(SimulateConfig(data=data, preset="tiny", seed=2))
    write_folds(data)
    runs = [
        train(TrainConfig(data=data, runs=tmp / "runs", fold=1, epochs=2, threads=1)).run_dir,
        train(
            TrainConfig(data=data, runs=tmp / "runs", fold=1, epochs=1, model="corr", threads=1)
        ).run_dir,
    ]
    return data, 1, runs


def _latency(estimators: dict[str, Estimator], repeats: int, threads: int) -> dict[str, Any]:
    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {k: [] for k in estimators}
    windows = {
        k: (20 + 2 * rng.standard_normal((1, e.nf, 24, 32))).astype(np.float32)
        for k, e in estimators.items()
    }
    for k, e in estimators.items():
        for _ in range(20):
            e(windows[k])
    for _ in range(repeats):
        for k, e in estimators.items():
            t = time.perf_counter()
            e(windows[k])
            times[k].append(time.perf_counter() - t)
    out = {}
    for k, ts in times.items():
        ts.sort()
        out[k] = {"median_ms": statistics.median(ts) * 1e3, "p90_ms": ts[int(0.9 * len(ts))] * 1e3}
    return out


def _live_cpu(onnx_file: Path, speedup: float, seconds: float) -> dict[str, float]:
    """``todo live`` in its own process against ``todo rig sim`` in another: its CPU time
    over its wall time, and what its summary says."""
    todo = [sys.executable, "-m", "thermal_odometry_cli"]
    rig = Path(tempfile.mkdtemp(prefix="todo-rig-"))
    sim = subprocess.Popen(
        [
            *todo,
            "rig",
            "sim",
            "--dir",
            str(rig),
            "--speedup",
            str(speedup),
            "--for",
            str(seconds + 30),
        ],
        stdout=subprocess.DEVNULL,
    )
    try:
        for _ in range(200):
            if (rig / "camera").exists():
                break
            time.sleep(0.05)
        frames = int(seconds * 8 * speedup)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        out = subprocess.run(
            [
                *todo,
                "live",
                "--camera",
                str(rig / "camera"),
                "--checkpoint",
                str(onnx_file),
                "--frames",
                str(frames),
                "--json",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        sim.terminate()
        sim.wait()
        shutil.rmtree(rig, ignore_errors=True)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    summary = json.loads(out.stdout.splitlines()[-1])["summary"]
    return {
        "speedup": speedup,
        "frames": summary["frames"],
        "dropped": summary["dropped"],
        "fps": summary["fps"],
        "wall_s": wall,
        "cpu_fraction_of_one_core": cpu / wall,
        "latency_median_ms": summary["latency_ms"]["median"],
    }


def _int8_choices(run: Path, data: Path, fold: int, tmp: Path) -> dict[str, float]:
    """int8's RMS difference from fp32 on the held-out windows, per quantisation recipe."""
    import onnx
    from onnxruntime import quantization as q

    from thermal_odometry_cli.model.onnx import INPUT_NAME, OnnxModel, _windows

    fp = tmp / f"choices-{run.parent.parent.name}-{run.name}.onnx"
    fp.unlink(missing_ok=True)
    export_onnx(ExportConfig(run=run, out=fp, data=data))
    m = OnnxModel.load(fp)
    calib = _windows(data, m.train_acquisitions, m.nf, 512, seed=1)
    test = list(get_fold(Manifest.read(data), fold, data).test)
    chk = _windows(data, test, m.nf, 4000, seed=0)
    ref = m.predict(chk)
    convs = [n.name for n in onnx.load(str(fp)).graph.node if n.op_type == "Conv"]
    learned = ["Conv", "Relu", "MaxPool", "Gemm"]
    recipes: dict[str, dict[str, Any]] = {
        "Conv+Relu+MaxPool+Gemm, MinMax": {},
        "the same, first Conv float32 (MinMax)": {"nodes_to_exclude": convs[:1]},
        "the same, first Conv float32, Percentile": {
            "nodes_to_exclude": convs[:1],
            "calibrate_method": q.CalibrationMethod.Percentile,
        },
        "Conv+Relu+MaxPool+Gemm, Percentile": {"calibrate_method": q.CalibrationMethod.Percentile},
        "Conv+Relu+MaxPool+Gemm, Entropy": {"calibrate_method": q.CalibrationMethod.Entropy},
        "Conv alone (ReLU, pooling float32)": {"op_types_to_quantize": ["Conv"]},
        "Gemm+Relu alone": {"op_types_to_quantize": ["Gemm", "Relu"]},
        "first Conv float32, weights per tensor": {
            "nodes_to_exclude": convs[:1],
            "per_channel": False,
        },
    }

    class Reader(q.CalibrationDataReader):  # type: ignore[misc]
        def __init__(self) -> None:
            self.it = iter([{INPUT_NAME: calib[i : i + 64]} for i in range(0, len(calib), 64)])

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.it, None)

    out = {}
    for name, kw in recipes.items():
        args: dict[str, Any] = {
            "quant_format": q.QuantFormat.QDQ,
            "op_types_to_quantize": learned,
            "per_channel": True,
            "activation_type": q.QuantType.QInt8,
            "weight_type": q.QuantType.QInt8,
            "calibrate_method": q.CalibrationMethod.MinMax,
            **kw,
        }
        path = tmp / "choice.onnx"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            q.quantize_static(str(fp), str(path), Reader(), **args)
        p = OnnxModel.load(path).predict(chk)
        out[name] = float(np.sqrt(np.mean((p - ref) ** 2)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=500)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--fold", type=int, default=1)
    ap.add_argument("--run", type=Path, action="append", default=None)
    ap.add_argument("--live-seconds", type=float, default=30.0)
    ap.add_argument("--int8-choices", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="todo-edge-"))
    try:
        if args.data is None:
            data, fold, runs = _setup(tmp)
        else:
            data, fold, runs = args.data, args.fold, list(args.run or [])
        estimators: dict[str, Estimator] = {}
        files: dict[str, Path] = {}
        for run in runs:
            name = load_estimator(run).name
            for int8 in (False, True):
                out = tmp / f"{name}-{'int8' if int8 else 'fp32'}.onnx"
                export_onnx(ExportConfig(run=run, out=out, data=data, int8=int8))
                files[f"{name} onnx {'int8' if int8 else 'fp32'}"] = out
            estimators[f"{name} torch"] = load_estimator(run)
            for k, f in files.items():
                if k.startswith(name + " "):
                    estimators[k] = load_estimator(f, threads=1)
        fov = Manifest.read(data).sensor.fov_deg[0]
        estimators["phase correlation"] = baseline_estimator(3, fov, 8.0)
        report: dict[str, Any] = {"latency": {}, "precision": {}}
        for threads in (1, 2):
            for k, f in files.items():  # ONNX Runtime's own thread count
                estimators[k] = load_estimator(f, threads=threads)
            report["latency"][threads] = _latency(estimators, args.repeats, threads)
        torch.set_num_threads(1)
        for k, e in estimators.items():
            rmse = (
                evaluate_baseline(data, fold, 3, 1, calibrate=False).rmse
                if e.source is None
                else evaluate_model(data, fold, e.source).rmse
            )
            report["precision"][k] = {"rmse": rmse, "params": e.params, "macs": e.macs}
        test = get_fold(Manifest.read(data), fold, data).test
        frames = load_frames(data, acquisitions=list(test), pixels="celsius")
        x = make_windows(frames, 3, 1).x
        for run in runs:
            name = load_estimator(run).name
            fp32 = load_estimator(files[f"{name} onnx fp32"])(x)
            quantised = load_estimator(files[f"{name} onnx int8"])(x)
            report["precision"][f"{name} onnx int8"]["rms_diff_from_fp32"] = float(
                np.sqrt(np.mean((quantised - fp32) ** 2))
            )
        if args.live_seconds > 0:
            paper_int8 = next(v for k, v in files.items() if k.startswith("cnn onnx int8"))
            report["live"] = [_live_cpu(paper_int8, s, args.live_seconds) for s in (1.0, 4.0)]
        if args.int8_choices:
            report["int8_choices"] = {
                str(run): _int8_choices(run, data, fold, tmp)
                for run in runs
                if load_estimator(run).name == "cnn"
            }
        print(json.dumps(report, indent=2))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
