"""Run directories: where a run lives, its ``run.json`` and its checkpoint, read and written.

A run directory (``RUNS/nfN-nrR/fold-K``) holds ``checkpoint.pt`` (weights,
optimiser and generator state, written atomically after every epoch, loaded
with ``torch.load(weights_only=True)``, so loading never runs code) and
``run.json`` (the recipe, the normalisation, the data fingerprint, the
per-epoch losses, the package version). Training writes them and evaluation
reads them; both import this module, neither imports the other.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from thermal_odometry_cli.dataset.files import atomic_write, atomic_write_text
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.errors import ThermalOdometryError

CHECKPOINT_FILE = "checkpoint.pt"
RUN_FILE = "run.json"
CHECKPOINT_FORMAT = "todo-checkpoint"
CHECKPOINT_VERSION = 1


class TrainingError(ThermalOdometryError):
    """A training run that cannot start, resume, load or be evaluated."""


def run_dir(runs: Path, nf: int, nr: int, fold: int, model: str = "paper") -> Path:
    """``runs/nf3-nr1/fold-4`` for the paper's CNN, ``runs/corr/nf3-nr1/fold-4`` for another
    model (so that runs of different models never meet)."""
    base = Path(runs) if model == "paper" else Path(runs) / model
    return base / f"nf{nf}-nr{nr}" / f"fold-{fold}"


def read_run_info(directory: Path) -> dict[str, Any] | None:
    """A run directory's ``run.json``, or None when it has none.

    Raises:
        TrainingError: it is not readable JSON (a damaged run).
    """
    path = Path(directory) / RUN_FILE
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TrainingError(
            f"{path} is damaged ({e}); remove the run directory {directory} and train it again"
        ) from None
    if not isinstance(info, dict):
        raise TrainingError(f"{path} is not a run file (not a JSON object)")
    return info


def write_run_info(directory: Path, info: dict[str, Any]) -> None:
    """Write ``run.json`` atomically (after the checkpoint: it says the epoch is done)."""
    atomic_write_text(Path(directory) / RUN_FILE, json.dumps(info, indent=2) + "\n")


def fingerprint(manifest: Manifest, acquisitions: list[str]) -> str:
    """sha256 of what the run saw: the acquisitions' ids and their shards' sha256."""
    used = [
        [a.id, [s.sha256 for s in a.shards]] for a in manifest.acquisitions if a.id in acquisitions
    ]
    return hashlib.sha256(json.dumps(used).encode()).hexdigest()


def save_checkpoint(
    directory: Path,
    *,
    nf: int,
    nr: int,
    norm_scale: float,
    epoch: int,
    model: dict[str, Any],
    optimizer: dict[str, Any],
    generator: Any,
    arch: dict[str, Any] | None = None,
) -> None:
    """Write ``checkpoint.pt`` atomically: the state dicts, the generator's state, and
    what :func:`load_model` needs to rebuild the model (``nf``, ``nr``, ``norm_scale``,
    and ``arch``, the model's name and settings: :func:`~.zoo.arch`; left out for the
    paper's CNN, so its checkpoints are as before)."""
    import torch

    ckpt = {
        **({"arch": arch} if arch and arch.get("name", "paper") != "paper" else {}),
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "nf": nf,
        "nr": nr,
        "norm_scale": norm_scale,
        "epoch": epoch,
        "model": model,
        "optimizer": optimizer,
        "generator": generator,
    }
    atomic_write(Path(directory) / CHECKPOINT_FILE, lambda f: torch.save(ckpt, f))


def _damage(path: Path) -> str | None:
    """Why ``path`` cannot be a checkpoint before unpickling anything: the file is
    empty, not a PyTorch file at all, or a PyTorch archive that is truncated or
    damaged. None when it looks whole (then ``weights_only`` judges its contents)."""
    import zipfile

    with open(path, "rb") as f:
        head = f.read(4)
    if not head:
        return f"{path} is empty (0 bytes): a damaged copy; copy or train it again"
    if head.startswith(b"PK"):  # torch.save's zip archive
        try:
            with zipfile.ZipFile(path) as z:
                bad = z.testzip()
        except (zipfile.BadZipFile, EOFError, OSError) as e:
            size = path.stat().st_size
            return (
                f"{path} is a truncated or damaged PyTorch file ({size} bytes: {e}); "
                "copy or train it again"
            )
        if bad is not None:
            return f"{path} is a damaged PyTorch file ({bad} fails its CRC); copy or train it again"
        return None
    if head[:1] == b"\x80":  # a legacy (pre-1.6) pickle: weights_only decides
        return None
    return (
        f"{path} is not a checkpoint (not a PyTorch file); todo's checkpoints are "
        f"RUNS/nfN-nrR/fold-K/{CHECKPOINT_FILE}"
    )


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint without running any code in it.

    Raises:
        TrainingError: missing; corrupt (empty, truncated, damaged); the wrong kind
            of file (not PyTorch, or not todo's); or unsafe (it holds objects
            whose unpickling could run code).
    """
    import pickle

    import torch

    try:
        damage = _damage(path)
    except FileNotFoundError:
        raise TrainingError(f"no checkpoint at {path}") from None
    if damage:
        raise TrainingError(damage)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise TrainingError(
            f"refusing {path}: it holds objects other than tensors and plain values, and "
            f"loading them could run code ({str(e).splitlines()[0][:160]}); only load it "
            "with torch yourself if you trust where it came from"
        ) from None
    except (RuntimeError, EOFError, ValueError, AttributeError, KeyError, IndexError) as e:
        raise TrainingError(
            f"{path} cannot be read as a PyTorch file ({str(e).splitlines()[0][:160]}); "
            "it is damaged or not a checkpoint"
        ) from None
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise TrainingError(f"{path} is a PyTorch file but not a todo checkpoint")
    missing = [k for k in ("nf", "nr", "norm_scale", "epoch", "model") if k not in obj]
    if missing:
        raise TrainingError(f"{path} is an incomplete todo checkpoint (no {', '.join(missing)})")
    version = obj.get("version", 1)
    if not isinstance(version, int) or version > CHECKPOINT_VERSION:
        raise TrainingError(
            f"{path} is a todo checkpoint of format version {version!r}; this todo reads "
            f"versions up to {CHECKPOINT_VERSION}: use the todo that wrote it, or a newer one"
        )
    return obj


def load_model(checkpoint: Path) -> tuple[Any, float]:
    """A trained model (in eval mode) and its normalisation scale, from a checkpoint.

    Raises:
        TrainingError: the checkpoint cannot be loaded (:func:`load_checkpoint`).
    """
    from thermal_odometry_cli.dataset.windows import NF_RANGE, NR_RANGE
    from thermal_odometry_cli.model.names import model_problem, options_problem
    from thermal_odometry_cli.model.zoo import build_model

    ckpt = load_checkpoint(checkpoint)
    nf, nr, scale = ckpt["nf"], ckpt["nr"], ckpt["norm_scale"]
    arch = ckpt.get("arch") or {"name": "paper"}
    name = arch.get("name") if isinstance(arch, dict) else None
    pattern = arch.get("reading_pattern", "chess") if isinstance(arch, dict) else None
    options = arch.get("options", {}) if isinstance(arch, dict) else None
    problem = (
        model_problem(name)
        or (None if pattern in ("chess", "interleaved") else f"reading pattern {pattern!r}")
        or (
            options_problem(str(name), options)
            if isinstance(options, dict)
            else f"options {options!r}"
        )
    )
    if problem:
        raise TrainingError(
            f"{checkpoint} is a todo checkpoint of a model this todo cannot build ({problem}); "
            "use the todo that wrote it, or a newer one"
        )
    bad = [
        f"{name} {value!r}"
        for name, value, ok in (
            ("nf", nf, isinstance(nf, int) and nf in NF_RANGE),
            ("nr", nr, isinstance(nr, int) and nr in NR_RANGE),
            (
                "norm_scale",
                scale,
                isinstance(scale, float | int) and math.isfinite(scale) and scale > 0,
            ),
        )
        if not ok
    ]
    if bad:
        raise TrainingError(
            f"{checkpoint} is a todo checkpoint with impossible settings ({', '.join(bad)}); "
            "copy or train it again"
        )
    model = build_model(str(name), nf, nr, str(pattern), options)
    try:
        model.load_state_dict(ckpt["model"])
    except (RuntimeError, KeyError, TypeError, ValueError, AttributeError) as e:
        first = str(e).strip().splitlines()
        what = "the CNN" if name == "paper" else f"the {name} model"
        raise TrainingError(
            f"{checkpoint}'s weights do not fit {what} at Nf={nf}, Nr={nr} "
            f"({first[-1][:160] if first else type(e).__name__}); copy or train it again"
        ) from None
    model.eval()
    return model, float(scale)


def predict(model: Any, scale: float, x: np.ndarray, batch: int = 1024) -> np.ndarray:
    """Model predictions in deg/s for raw windows ``x`` (N, nf, H, W)."""
    import torch

    from thermal_odometry_cli.dataset.windows import Normalisation
    from thermal_odometry_cli.model.cnn import TARGET_SCALE

    norm = Normalisation(scale)
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            xb = torch.from_numpy(norm.apply(x[i : i + batch]))
            out.append(model(xb).numpy() * TARGET_SCALE)
    return np.concatenate(out) if out else np.zeros(0, np.float32)
