"""Trained models as ONNX files for the edge: exported, quantised to int8, loaded and run.

The exported graph is the whole estimator, the normalisation folded in: it takes
raw windows, ``(B, nf, 24, 32)`` float32 degC at full resolution (as the camera
sends them), averages each frame over Nr x Nr blocks (the remainder dropped, as
:func:`~thermal_odometry_cli.dataset.windows.downsample` does), removes each
window's mean, divides by the run's scale, runs the model and gives the speed in
deg/s, ``(B,)``. So a runtime on a rover needs the frames and the file, nothing of
this package. The file's metadata (``metadata_props``, keys ``todo.*``) says what
the graph expects and where it came from: Nf, Nr, the lens and readout it was
trained for, the package version, the data fingerprint and the training
acquisitions (so ``todo eval`` refuses a fold the model was trained on).

``--int8`` quantises the learned layers and what runs between them (``Conv``,
``Relu``, ``MaxPool``, ``Gemm``) with ONNX Runtime's static quantisation (QDQ,
int8 weights per channel, int8 activations, ranges at the 99.999th percentile)
calibrated on windows of the run's own training acquisitions only. Three things stay float32: the
normalisation; the first convolution, whose input is the frames themselves (a
thermal scene spans -35 to 140 degC where its texture, what motion is measured
from, is a few tenths of a degree: 8 bits over that range leave about three
levels per standard deviation of the scene); and the correlation of ``corr`` (its
DFT products: a phase correlation's spectra in 8 bits lose the sub-pixel peak it
exists for). What each choice cost, measured, is in docs/export.md.

Exporting needs ``onnx``; running and quantising need ``onnxruntime`` (the
``export`` extra: ``pip install 'thermal-odometry-cli[export]'``). The core
install stays without them; every entry point here says what to install.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli import __version__
from thermal_odometry_cli.errors import ThermalOdometryError

ONNX_SUFFIX = ".onnx"
OPSET = 17
INPUT_NAME = "frames"
OUTPUT_NAME = "speed_dps"
META_PREFIX = "todo."
INSTALL_HINT = "pip install 'thermal-odometry-cli[export]' (onnx and onnxruntime)"
INT8_OPS = ("Conv", "Relu", "MaxPool", "Gemm")
CALIBRATION_WINDOWS = 512


class ExportError(ThermalOdometryError):
    """A model that cannot be exported, quantised or loaded as ONNX."""


def require_module(module: str) -> Any:
    """Import ``module`` or fail with what to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ExportError(f"ONNX needs {module}, which is not installed: {INSTALL_HINT}") from None


def raw_frames_model(model: Any, scale: float) -> Any:
    """A torch module that takes raw ``(B, nf, 24, 32)`` degC windows and gives deg/s:
    ``model`` (a trained model, its normalisation ``scale``) with the Nr averaging, the
    normalisation and the output scale folded in; the graph that is exported."""
    import torch
    from torch import nn

    from thermal_odometry_cli.model.cnn import TARGET_SCALE

    class RawFrames(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model
            self.nf, self.nr = int(model.nf), int(model.nr)
            self.scale = float(scale)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            if self.nr > 1:  # kernel = stride: the remainder rows and columns are dropped
                x = nn.functional.avg_pool2d(x, self.nr, self.nr)
            x = x - x.mean(dim=(1, 2, 3), keepdim=True)
            out: torch.Tensor = self.model(x / self.scale) * TARGET_SCALE
            return out

    return RawFrames().eval()


@dataclass(frozen=True)
class ExportConfig:
    """What ``todo export`` writes.

    Attributes:
        run: The run directory (its ``checkpoint.pt`` and ``run.json``).
        out: The ONNX file to write (refused if it exists).
        data: The dataset the run was trained on: its sensor goes into the metadata,
            and ``int8`` calibrates on its training acquisitions.
        int8: Quantise the learned layers to int8.
        calibration_windows: How many training windows calibrate the int8 ranges.
    """

    run: Path
    out: Path
    data: Path
    int8: bool = False
    calibration_windows: int = CALIBRATION_WINDOWS

    def __post_init__(self) -> None:
        if Path(self.out).suffix != ONNX_SUFFIX:
            raise ExportError(f"--out must end in {ONNX_SUFFIX}, got {self.out}")
        if self.calibration_windows < 1:
            raise ExportError("--calibration-windows must be >= 1")


@dataclass(frozen=True)
class ExportResult:
    """What was written: the file, its metadata, and how far int8 moved the outputs."""

    path: Path
    metadata: dict[str, str]
    bytes: int
    max_abs_diff_dps: float
    """The largest |ONNX - torch| in deg/s over the check windows."""
    check_windows: int
    calibration_acquisitions: tuple[str, ...] = field(default_factory=tuple)


def _train_acquisitions(info: dict[str, Any]) -> list[str]:
    """The acquisitions a run fitted on (its inner validation's held out ones excluded)."""
    return list(info.get("fit_acquisitions") or info.get("train_acquisitions") or [])


def _windows(data: Path, acquisitions: list[str], nf: int, n: int, seed: int = 0) -> np.ndarray:
    """Up to ``n`` full-resolution segment windows of ``acquisitions``, drawn evenly."""
    from thermal_odometry_cli.dataset.reader import load_frames
    from thermal_odometry_cli.dataset.windows import make_windows

    frames = load_frames(data, acquisitions=acquisitions, pixels="celsius")
    x = make_windows(frames, nf, 1).x
    if len(x) > n:
        x = x[np.random.default_rng(seed).choice(len(x), n, replace=False)]
    return np.ascontiguousarray(x, np.float32)


def export_onnx(config: ExportConfig) -> ExportResult:
    """Export a trained run as ONNX (fp32, or int8 with ``config.int8``).

    Raises:
        ExportError: ``out`` exists, onnx/onnxruntime are missing, the run's training
            acquisitions are not in ``data`` (int8), or the exported graph does not
            give torch's numbers.
        TrainingError: the run's checkpoint cannot be loaded.
    """
    import torch

    from thermal_odometry_cli.dataset.files import atomic_write
    from thermal_odometry_cli.dataset.schema import LENSES_DEG, Manifest
    from thermal_odometry_cli.model.checkpoint import (
        CHECKPOINT_FILE,
        TrainingError,
        load_model,
        read_run_info,
    )
    from thermal_odometry_cli.model.cnn import count_parameters
    from thermal_odometry_cli.model.zoo import architecture_of, count_macs

    out = Path(config.out)
    if out.exists():
        raise ExportError(f"{out} exists already, not overwriting; remove it or pass another --out")
    onnx = require_module("onnx")
    if config.int8:
        require_module("onnxruntime")
    model, scale = load_model(Path(config.run) / CHECKPOINT_FILE)
    info = read_run_info(Path(config.run)) or {}
    manifest = Manifest.read(config.data)
    train = _train_acquisitions(info)
    missing = sorted(set(train) - {a.id for a in manifest.acquisitions})
    if missing:
        raise TrainingError(
            f"{config.run} was trained on {', '.join(missing[:3])}, which {config.data} does "
            "not hold: pass the --data it was trained on"
        )
    nf, nr = int(model.nf), int(model.nr)
    s = manifest.sensor
    meta = {
        "nf": str(nf),
        "nr": str(nr),
        "model": architecture_of(model),
        "arch": json.dumps(info.get("arch") or {"name": "paper"}),
        "input": f"(batch, {nf}, 24, 32) float32 degC, raw frames at full resolution",
        "output": "(batch,) float32 speed in deg/s, positive counter-clockwise from above",
        "lens": next(
            (name for name, fov in LENSES_DEG.items() if tuple(fov) == tuple(s.fov_deg)), "other"
        ),
        "fov_deg": json.dumps(list(s.fov_deg)),
        "fps": str(s.fps),
        "reading_pattern": s.reading_pattern,
        "norm_scale": repr(scale),
        "params": str(count_parameters(model)),
        "macs": str(count_macs(model)),
        "software": f"thermal-odometry-cli {__version__}",
        "torch": str(torch.__version__),
        "data_fingerprint": str(info.get("data_fingerprint", "")),
        "train_acquisitions": json.dumps(list(info.get("train_acquisitions", []))),
        "precision": "int8" if config.int8 else "fp32",
    }
    if hasattr(model, "real_arithmetic"):
        model.real_arithmetic = True  # the same numbers without complex tensors
    wrapped = raw_frames_model(model, scale)
    check = (
        _windows(config.data, train, nf, 256)
        if train
        else np.random.default_rng(0).normal(20.0, 3.0, (64, nf, 24, 32)).astype(np.float32)
    )
    calibration: tuple[str, ...] = ()
    with tempfile.TemporaryDirectory(prefix="todo-export-") as tmp:
        fp32 = Path(tmp) / "fp32.onnx"
        _torch_export(wrapped, nf, fp32)
        graph = onnx.load(str(fp32))
        if config.int8:
            if not train:
                raise ExportError(
                    f"{config.run} has no training acquisitions in its run.json to calibrate "
                    "int8 on; export it as fp32"
                )
            q = Path(tmp) / "int8.onnx"
            calib = _windows(config.data, train, nf, config.calibration_windows, seed=1)
            first_conv = next((n.name for n in graph.graph.node if n.op_type == "Conv"), None)
            _quantise(fp32, q, calib, exclude=[first_conv] if first_conv else [])
            graph = onnx.load(str(q))
            calibration = tuple(train)
            meta["calibration"] = json.dumps(
                {
                    "acquisitions": list(train),
                    "windows": len(calib),
                    "ops": list(INT8_OPS),
                    "float32": ["normalisation", *([first_conv] if first_conv else [])],
                }
            )
        del graph.metadata_props[:]
        for k, v in meta.items():
            graph.metadata_props.add(key=META_PREFIX + k, value=v)
        graph.producer_name = "thermal-odometry-cli"
        graph.producer_version = __version__
        blob = graph.SerializeToString()
    atomic_write(out, lambda f: _write(f, blob))
    with torch.no_grad():
        want = wrapped(torch.from_numpy(check)).numpy()
    got = OnnxModel.load(out).predict(check)
    diff = float(np.max(np.abs(got - want))) if len(check) else 0.0
    if not config.int8 and diff > FP32_TOLERANCE_DPS:
        with contextlib.suppress(OSError):
            out.unlink()
        raise ExportError(
            f"the exported graph gives other numbers than torch (up to {diff:.3g} deg/s apart, "
            f"more than {FP32_TOLERANCE_DPS:g}); not written. This is a bug: please report it"
        )
    return ExportResult(out, meta, len(blob), diff, len(check), calibration)


def _write(f: Any, blob: bytes) -> None:
    f.write(blob)


FP32_TOLERANCE_DPS = 1e-5 * 200.0
"""fp32 parity: 1e-5 of the model's output scale (speed / 200), in deg/s."""


def _torch_export(wrapped: Any, nf: int, path: Path) -> None:
    """The graph with a dynamic batch, through torch's TorchScript-based exporter: it
    exists in every torch this package supports (2.2 on) and needs only ``onnx``."""
    import torch

    x = torch.zeros(2, nf, 24, 32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its deprecation notice and tracer warnings
        kw: dict[str, Any] = {}
        if "dynamo" in torch.onnx.export.__code__.co_varnames:
            kw["dynamo"] = False
        torch.onnx.export(
            wrapped,
            (x,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            opset_version=OPSET,
            **kw,
        )


def _quantise(fp32: Path, out: Path, windows: np.ndarray, exclude: list[str]) -> None:
    """ONNX Runtime's static int8 quantisation of ``INT8_OPS`` but the nodes ``exclude``,
    calibrated on ``windows``."""
    from onnxruntime import quantization as q

    class Reader(q.CalibrationDataReader):  # type: ignore[misc]
        def __init__(self) -> None:
            self.items = iter(
                [{INPUT_NAME: windows[i : i + 64]} for i in range(0, len(windows), 64)]
            )

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.items, None)

    pre = out.with_name("pre.onnx")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            q.quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
        except Exception:  # optional: its shape inference, not the quantisation
            pre = fp32
        q.quantize_static(
            str(pre),
            str(out),
            Reader(),
            quant_format=q.QuantFormat.QDQ,
            op_types_to_quantize=list(INT8_OPS),
            nodes_to_exclude=exclude,
            per_channel=True,
            activation_type=q.QuantType.QInt8,
            weight_type=q.QuantType.QInt8,
            # the 99.999th percentile: a hot spot in a window does not set the range
            calibrate_method=q.CalibrationMethod.Percentile,
        )


@dataclass
class OnnxModel:
    """An exported model, run by ONNX Runtime on the CPU.

    Attributes:
        path: The file.
        nf, nr: Its windows.
        metadata: Its ``todo.*`` metadata, without the prefix.
    """

    path: Path
    nf: int
    nr: int
    metadata: dict[str, str]
    session: Any

    @classmethod
    def load(cls, path: Path, threads: int | None = None) -> OnnxModel:
        """Load an exported file.

        Raises:
            ExportError: missing, not ONNX, not exported by todo, or onnxruntime missing.
        """
        ort = require_module("onnxruntime")
        path = Path(path)
        if not path.is_file():
            raise ExportError(f"no ONNX file at {path}")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own untyped errors
            first = str(e).strip().splitlines()
            raise ExportError(
                f"{path} is not a model ONNX Runtime can run ({first[0][:160] if first else e})"
            ) from None
        props = session.get_modelmeta().custom_metadata_map
        meta = {k[len(META_PREFIX) :]: v for k, v in props.items() if k.startswith(META_PREFIX)}
        try:
            nf, nr = int(meta["nf"]), int(meta["nr"])
        except (KeyError, ValueError):
            raise ExportError(
                f"{path} is an ONNX model but not one `todo export` wrote (no todo.nf/todo.nr "
                "metadata)"
            ) from None
        return cls(path, nf, nr, meta, session)

    @property
    def train_acquisitions(self) -> list[str]:
        return list(json.loads(self.metadata.get("train_acquisitions", "[]")))

    @property
    def params(self) -> int:
        return int(self.metadata.get("params", 0))

    @property
    def macs(self) -> int:
        return int(self.metadata.get("macs", 0))

    def predict(self, windows: np.ndarray, batch: int = 1024) -> np.ndarray:
        """Speeds (deg/s) of raw full-resolution windows ``(N, nf, 24, 32)`` degC."""
        x = np.ascontiguousarray(windows, np.float32)
        out = [
            self.session.run([OUTPUT_NAME], {INPUT_NAME: x[i : i + batch]})[0]
            for i in range(0, len(x), batch)
        ]
        return np.concatenate(out).astype(np.float32) if out else np.zeros(0, np.float32)
