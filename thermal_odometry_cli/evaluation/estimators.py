"""Estimators of a window's speed, alike for ``todo eval`` and ``todo live``.

Three kinds give the speed (deg/s) of windows of Nf raw frames: a trained model
in torch (a checkpoint or a run directory), the same model exported to ONNX
(:mod:`thermal_odometry_cli.model.onnx`, run by ONNX Runtime), and the
phase-correlation baseline; and an ensemble of trained models, the mean of their
estimates (:func:`ensemble_estimator`). Each takes windows at its own input resolution
(:attr:`Estimator.input_nr`: the torch model the Nr-averaged frames it was
trained on, the ONNX graph the full-resolution frames it averages itself) through
:meth:`Estimator.predict_windows`, and full-resolution windows, as the camera
sends them, through calling it. So ``todo eval`` gives the numbers it always
gave, and ``todo live`` gets the same numbers frame by frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.windows import downsample
from thermal_odometry_cli.model.checkpoint import predict


@dataclass
class Estimator:
    """A window's speed from its frames.

    Attributes:
        name: ``cnn``, ``corr`` (torch), ``onnx-fp32``/``onnx-int8``, ``phase-correlation``;
            an ensemble's, its members' where they share one.
        nf, nr: Its windows.
        input_nr: The resolution factor :meth:`predict_windows` takes windows at.
        params, macs: Its parameters and multiply-accumulates per estimate (0 for the
            baseline, whose FFTs are not a learned layer's).
        architecture: The model's name (``paper``, ``corr``), or the baseline's; an
            ensemble's, its members' joined by ``+``.
        train_acquisitions: What it was trained on, where known (None: not known).
        data_fingerprint: The sha256 of that data, where known.
        source: The file it was loaded from (an ensemble's: its first member's).
        members: An ensemble's members (empty for one model).
    """

    name: str
    nf: int
    nr: int
    input_nr: int
    params: int
    macs: int
    architecture: str
    train_acquisitions: list[str] | None = None
    data_fingerprint: str | None = None
    source: Path | None = None
    members: tuple[Estimator, ...] = ()
    _predict: Any = field(default=None, repr=False)

    def predict_windows(self, x: np.ndarray) -> np.ndarray:
        """Speeds (deg/s) of windows ``(N, nf, H, W)`` at :attr:`input_nr` (degC)."""
        return np.asarray(self._predict(x), np.float32)

    def __call__(self, windows: np.ndarray) -> np.ndarray:
        """Speeds (deg/s) of full-resolution windows ``(N, nf, 24, 32)`` (degC)."""
        return self.predict_windows(downsample(np.asarray(windows, np.float32), self.input_nr))


def torch_estimator(checkpoint: Path) -> Estimator:
    """A checkpoint's model, run by torch.

    Raises:
        TrainingError: the checkpoint cannot be loaded.
    """
    from thermal_odometry_cli.model.checkpoint import load_model, read_run_info
    from thermal_odometry_cli.model.cnn import count_parameters
    from thermal_odometry_cli.model.zoo import architecture_of, count_macs

    model, scale = load_model(checkpoint)
    info = read_run_info(Path(checkpoint).parent)
    arch = architecture_of(model)
    return Estimator(
        name="cnn" if arch == "paper" else arch,
        nf=int(model.nf),
        nr=int(model.nr),
        input_nr=int(model.nr),
        params=count_parameters(model),
        macs=count_macs(model),
        architecture=arch,
        train_acquisitions=None if info is None else list(info.get("train_acquisitions", [])),
        data_fingerprint=None if info is None else info.get("data_fingerprint"),
        source=Path(checkpoint),
        _predict=lambda x: predict(model, scale, x),
    )


def onnx_estimator(path: Path, threads: int | None = None) -> Estimator:
    """A file ``todo export`` wrote, run by ONNX Runtime.

    Raises:
        ExportError: the file cannot be loaded, or onnxruntime is not installed.
    """
    from thermal_odometry_cli.model.onnx import OnnxModel

    m = OnnxModel.load(path, threads=threads)
    return Estimator(
        name=f"onnx-{m.metadata.get('precision', 'fp32')}",
        nf=m.nf,
        nr=m.nr,
        input_nr=1,
        params=m.params,
        macs=m.macs,
        architecture=m.metadata.get("model", "paper"),
        train_acquisitions=m.train_acquisitions,
        data_fingerprint=m.metadata.get("data_fingerprint") or None,
        source=Path(path),
        _predict=m.predict,
    )


def baseline_estimator(
    nf: int, fov_x_deg: float, fps: float, chess: bool = True, gain: float = 1.0
) -> Estimator:
    """The phase-correlation baseline on windows of ``nf`` frames (at least 2), its
    speeds multiplied by ``gain`` (1: raw; a calibrated gain from ``todo baseline``)."""
    from thermal_odometry_cli.evaluation.baseline import baseline_speeds

    if nf < 2:
        raise ValueError("phase correlation needs windows of at least 2 frames")
    return Estimator(
        name="phase-correlation",
        nf=nf,
        nr=1,
        input_nr=1,
        params=0,
        macs=0,
        architecture="phase-correlation",
        _predict=lambda x: gain * baseline_speeds(x, fov_x_deg, fps, chess=chess),
    )


def load_estimator(path: Path, threads: int | None = None) -> Estimator:
    """The estimator in ``path``: an ``.onnx`` file, a checkpoint, or a run directory.

    Raises:
        TrainingError, ExportError: it cannot be loaded.
    """
    from thermal_odometry_cli.model.checkpoint import CHECKPOINT_FILE
    from thermal_odometry_cli.model.onnx import ONNX_SUFFIX

    path = Path(path)
    if path.suffix == ONNX_SUFFIX:
        return onnx_estimator(path, threads)
    return torch_estimator(path / CHECKPOINT_FILE if path.is_dir() else path)


def ensemble_estimator(members: list[Estimator]) -> Estimator:
    """The mean of ``members``' estimates: models trained on the same acquisitions (of
    one fold), each on its own recipe. Its parameters and multiply-accumulates per
    estimate are the members' sums.

    Raises:
        TrainingError: fewer than two members, members of another Nf or input
            resolution than the first, or trained on other acquisitions or data than it.
    """
    from thermal_odometry_cli.model.checkpoint import TrainingError

    if len(members) < 2:
        raise TrainingError("an ensemble needs at least two models")
    first = members[0]
    for m in members[1:]:
        if (m.nf, m.input_nr) != (first.nf, first.input_nr):
            raise TrainingError(
                f"{m.source} reads windows of Nf={m.nf} at Nr={m.input_nr} and {first.source} "
                f"of Nf={first.nf} at Nr={first.input_nr}: an ensemble's members read the "
                "same windows"
            )
        known = m.train_acquisitions is not None and first.train_acquisitions is not None
        if known and (
            sorted(m.train_acquisitions or ()) != sorted(first.train_acquisitions or ())
            or m.data_fingerprint != first.data_fingerprint
        ):
            raise TrainingError(
                f"{m.source} and {first.source} were trained on other acquisitions or data: "
                "an ensemble's members are runs of the same fold of the same dataset"
            )
    names = {m.name for m in members}
    trained = [m.train_acquisitions for m in members if m.train_acquisitions is not None]

    def mean(x: np.ndarray) -> np.ndarray:
        return np.asarray(np.mean([m.predict_windows(x) for m in members], axis=0))

    return Estimator(
        name=first.name if len(names) == 1 else "ensemble",
        nf=first.nf,
        nr=first.nr,
        input_nr=first.input_nr,
        params=sum(m.params for m in members),
        macs=sum(m.macs for m in members),
        architecture="+".join(m.architecture for m in members),
        train_acquisitions=trained[0] if trained else None,
        data_fingerprint=next((m.data_fingerprint for m in members if m.data_fingerprint), None),
        source=first.source,
        members=tuple(members),
        _predict=mean,
    )


def load_estimators(paths: list[Path], threads: int | None = None) -> Estimator:
    """The estimator in one path (:func:`load_estimator`), or the ensemble of several
    (:func:`ensemble_estimator`)."""
    found = [load_estimator(p, threads) for p in paths]
    return found[0] if len(found) == 1 else ensemble_estimator(found)


def describe(e: Estimator) -> dict[str, Any]:
    """What ``--json`` says of an estimator."""
    return {
        "estimator": e.name,
        "architecture": e.architecture,
        "nf": e.nf,
        "nr": e.nr,
        "params": e.params,
        "macs": e.macs,
        "source": None if e.source is None else str(e.source),
        **({"members": [describe(m) for m in e.members]} if e.members else {}),
    }


__all__ = [
    "Estimator",
    "baseline_estimator",
    "describe",
    "ensemble_estimator",
    "load_estimator",
    "load_estimators",
    "onnx_estimator",
    "predict",
    "torch_estimator",
]
