"""The names ``todo train --model`` takes, and each model's options (no torch: the CLI's
``--help`` reads them)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import NamedTuple

DEFAULT_MODEL = "paper"
MODELS: dict[str, str] = {
    "paper": "the paper's 4-layer CNN (2 convolutions, 3 fully connected layers)",
    "corr": "a learned phase correlation of consecutive frames per image region and "
    "subpage, read by a small MLP; odd under the mirror by construction (docs/training.md)",
    "shift": "a learned least-squares measurement of each subpage's displacement between "
    "consecutive frames, and a learned confidence-weighted mean of them; linear in the "
    "motion, odd under the mirror by construction (docs/training.md)",
}


class ModelOption(NamedTuple):
    """One integer setting of a model's architecture (``--model-option NAME=VALUE``)."""

    default: int
    low: int
    high: int
    help: str


MODEL_OPTIONS: dict[str, dict[str, ModelOption]] = {
    "paper": {},
    "corr": {
        "max_shift": ModelOption(
            16, 2, 31, "largest horizontal shift read, in full-resolution pixels (/Nr)"
        ),
        "hidden": ModelOption(32, 4, 512, "width of the MLP that reads the surfaces"),
        "row_bands": ModelOption(3, 1, 24, "bands of rows, each with its own surfaces"),
        "col_bands": ModelOption(2, 1, 32, "bands of columns, each with its own surfaces"),
        "pair_head": ModelOption(
            0,
            0,
            1,
            "1: the MLP reads each pair of frames alone and the pairs' speeds are averaged "
            "(0: one MLP reads all pairs at once)",
        ),
    },
    "shift": {
        "max_shift": ModelOption(
            16, 2, 31, "largest horizontal shift read, in full-resolution pixels (/Nr)"
        ),
        "hidden": ModelOption(8, 2, 64, "width of the small MLP that rates each minimum"),
        "row_bands": ModelOption(1, 1, 24, "bands of rows, each with its own displacement"),
        "col_bands": ModelOption(1, 1, 32, "bands of columns, likewise"),
        "warp": ModelOption(
            0,
            0,
            2,
            "a learned lens: 1, a warp of the columns, even about the middle; 2, of the "
            "columns and the rows (a radial distortion's curved motion)",
        ),
        "pair_mean": ModelOption(
            0,
            0,
            1,
            "1: every pair of frames weighs alike (the confidences weigh the regions of a "
            "pair among themselves), so each pair counts once in the heading",
        ),
        "subpage_pairs": ModelOption(
            0,
            0,
            1,
            "1: each subpage against the next one measured (the other subpage, 1/16 s later: "
            "half a frame's motion, so more of the image overlaps at high speeds), searched "
            "to 5/8 of max_shift; 0: against itself in the next frame (Nr=1 only; at Nr>1 "
            "frames are compared either way)",
        ),
        "zero_mean": ModelOption(
            0,
            0,
            1,
            "1: each shift's cost is the variance of the difference over where the two "
            "images overlap (its mean taken out there), so an offset between them costs "
            "nothing; with subpage_pairs, in place of taking out each image's mean, which "
            "reads the fastest windows short",
        ),
    },
}


def model_problem(name: object) -> str | None:
    """Why ``name`` is not a model ``todo`` knows, or None."""
    if name in MODELS:
        return None
    return f"--model must be one of {', '.join(MODELS)}, got {name!r}"


def options_problem(name: str, options: Mapping[str, object]) -> str | None:
    """Why ``options`` are not settings model ``name`` takes (unknown names, values that
    are not integers in range), or None."""
    known = MODEL_OPTIONS.get(name, {})
    for key, value in options.items():
        if key not in known:
            takes = ", ".join(known) if known else "none"
            return f"--model {name} has no option {key!r} (it takes: {takes})"
        opt = known[key]
        if isinstance(value, bool) or not isinstance(value, int):
            return f"--model-option {key} must be an integer, got {value!r}"
        if not opt.low <= value <= opt.high:
            return f"--model-option {key} must be in {opt.low}..{opt.high}, got {value}"
    return None


def parse_model_options(name: str, items: Iterable[str]) -> dict[str, int]:
    """``["max_shift=24", ...]`` as settings of model ``name``; a setting at its default
    is left out (so the same model has one spelling).

    Raises:
        ValueError: an item is not ``NAME=INTEGER``, or not an option of ``name``.
    """
    out: dict[str, int] = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip().replace("-", "_")
        try:
            value = int(text.strip()) if eq else None
        except ValueError:
            value = None
        if value is None:
            raise ValueError(f"--model-option takes NAME=INTEGER (e.g. max_shift=24), got {item!r}")
        problem = options_problem(name, {key: value})
        if problem:
            raise ValueError(problem)
        if value != MODEL_OPTIONS[name][key].default:
            out[key] = value
        else:
            out.pop(key, None)
    return out


def options_help() -> str:
    """One line per model option, for ``--help``."""
    return "; ".join(
        f"{model}: {key} ({opt.help}; default {opt.default})"
        for model, opts in MODEL_OPTIONS.items()
        for key, opt in opts.items()
    )
