"""The names ``todo train --model`` takes (no torch: the CLI's ``--help`` reads them)."""

from __future__ import annotations

DEFAULT_MODEL = "paper"
MODELS: dict[str, str] = {
    "paper": "the paper's 4-layer CNN (2 convolutions, 3 fully connected layers)",
    "corr": "a learned phase correlation of consecutive frames per image region and "
    "subpage, read by a small MLP; odd under the mirror by construction (docs/training.md)",
}


def model_problem(name: object) -> str | None:
    """Why ``name`` is not a model ``todo`` knows, or None."""
    if name in MODELS:
        return None
    return f"--model must be one of {', '.join(MODELS)}, got {name!r}"
