"""The models ``todo train --model`` can train, built by name, and what each costs.

Every model takes the paper's input (``(B, nf, H, W)`` windows, normalised) and
gives the paper's output (speed / 200), so training, evaluation and the sweep
treat them alike. A checkpoint records the model's name and the settings it was
built with (``arch``); one without them is the paper's CNN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from torch import nn

from thermal_odometry_cli.model.cnn import ThermalOdometryCNN, input_shape
from thermal_odometry_cli.model.corr import MotionCorrNet
from thermal_odometry_cli.model.names import (
    DEFAULT_MODEL,
    MODEL_OPTIONS,
    MODELS,
    model_problem,
    options_problem,
)
from thermal_odometry_cli.model.shift import MotionShiftNet

__all__ = ["DEFAULT_MODEL", "MODELS", "arch", "build_model", "count_macs", "model_problem"]


def build_model(
    name: str,
    nf: int,
    nr: int,
    reading_pattern: str = "chess",
    options: Mapping[str, int] | None = None,
) -> nn.Module:
    """A freshly initialised model (torch's current seed decides its weights), with
    ``options`` (:data:`~.names.MODEL_OPTIONS`) set and the others at their defaults.

    Raises:
        ValueError: ``name`` is not in :data:`MODELS`, or ``options`` are not its own.
    """
    options = dict(options or {})
    problem = model_problem(name) or options_problem(name, options)
    if problem:
        raise ValueError(problem)
    o = {k: options.get(k, opt.default) for k, opt in MODEL_OPTIONS[name].items()}
    if name == "paper":
        return ThermalOdometryCNN(nf, nr)
    # the motion models' shared settings, then each one's own switches
    shared: dict[str, Any] = {
        "max_shift": math.ceil(o["max_shift"] / nr),
        "bands": (o["row_bands"], o["col_bands"]),
        "hidden": o["hidden"],
    }
    if name == "shift":
        switches: dict[str, Any] = {
            "warp": int(o["warp"]),
            "pair_mean": bool(o["pair_mean"]),
            "subpage_pairs": bool(o["subpage_pairs"]),
            "zero_mean": bool(o["zero_mean"]),
        }
        return MotionShiftNet(nf, nr, reading_pattern, **shared, **switches)
    return MotionCorrNet(nf, nr, reading_pattern, **shared, pair_head=bool(o["pair_head"]))


def architecture_of(model: nn.Module) -> str:
    """The name in :data:`MODELS` of a model :func:`build_model` built."""
    if isinstance(model, MotionShiftNet):
        return "shift"
    return "corr" if isinstance(model, MotionCorrNet) else "paper"


def arch(
    name: str, reading_pattern: str, options: Mapping[str, int] | None = None
) -> dict[str, Any]:
    """What a checkpoint records to build the model again (``reading_pattern`` only
    where the model depends on it, ``options`` only where some are set)."""
    return {
        "name": name,
        **({"reading_pattern": reading_pattern} if name != "paper" else {}),
        **({"options": dict(options)} if options else {}),
    }


def count_macs(model: nn.Module) -> int:
    """Multiply-accumulates of one estimate (batch 1): every ``nn.Conv2d`` and
    ``nn.Linear`` the forward pass runs (counted as it runs, by hooks, so a layer run
    twice counts twice), plus what a model reports for its own operations
    (``extra_macs()``). Additions, poolings and activations are not counted.
    """
    import torch

    total = 0

    def conv(m: nn.Conv2d, _inp: Any, out: torch.Tensor) -> None:
        nonlocal total
        kh, kw = m.kernel_size
        total += out.numel() * (m.in_channels // m.groups) * kh * kw

    def linear(m: nn.Linear, _inp: Any, out: torch.Tensor) -> None:
        nonlocal total
        total += out.numel() * m.in_features

    hooks = []
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(conv))
        elif isinstance(m, nn.Linear):
            hooks.append(m.register_forward_hook(linear))
    nf, nr = int(model.nf), int(model.nr)  # type: ignore[arg-type]
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            model(torch.zeros(1, nf, *input_shape(nr)))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    extra = getattr(model, "extra_macs", None)
    return total + (int(extra()) if callable(extra) else 0)
