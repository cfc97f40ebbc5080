"""``todo split``: the evaluation folds, by acquisition of a test environment.

Fold k (1..N) holds out acquisition k of the test environment (garden by
default, as in the paper) and trains on every other acquisition of every
environment. The folds are written into the manifest.
"""

from __future__ import annotations

import shlex
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from thermal_odometry_cli.dataset.files import update_manifest
from thermal_odometry_cli.dataset.schema import Manifest
from thermal_odometry_cli.errors import DatasetError, UsageError


class NoSuchFoldError(DatasetError, UsageError):
    """``--fold K`` names a fold the dataset does not have (exit 2)."""


@dataclass(frozen=True)
class Fold:
    """One fold: the acquisitions held out for testing, and those to train on."""

    fold: int
    test: tuple[str, ...]
    train: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"fold": self.fold, "test": list(self.test), "train": list(self.train)}


def make_folds(manifest: Manifest, test_environment: str = "garden") -> list[Fold]:
    """The leave-one-acquisition-out folds of ``test_environment``.

    Raises:
        DatasetError: the environment has fewer than 2 acquisitions (one of
            them would leave nothing of it to train on), or a fold would hold an
            acquisition on both sides.
    """
    test = [a for a in manifest.acquisitions if a.environment == test_environment]
    if len(test) < 2:
        have = {a.environment for a in manifest.acquisitions}
        raise DatasetError(
            f"--test-env {test_environment} has {len(test)} acquisition(s); folds need at "
            f"least 2 (environments here: {', '.join(sorted(have)) or 'none'})"
        )
    folds = []
    for k, held in enumerate(sorted(test, key=lambda a: a.index), start=1):
        train = tuple(a.id for a in manifest.acquisitions if a.id != held.id)
        fold = Fold(k, (held.id,), train)
        if set(fold.test) & set(fold.train):  # the proof the issue asks for, kept as a check
            raise DatasetError(f"fold {k} would hold {held.id} on both sides")
        folds.append(fold)
    return folds


def write_folds(root: Path, test_environment: str = "garden") -> list[Fold]:
    """Compute the folds and write them into the manifest.

    Raises:
        ManifestError: ``root`` is not a dataset (nothing is written there).
        DatasetError: the folds cannot be made (see :func:`make_folds`).
    """
    folds: list[Fold] = []

    def change(m: Manifest) -> Manifest:
        folds.extend(make_folds(m, test_environment))
        return replace(
            m,
            folds={"test_environment": test_environment, "folds": [f.to_dict() for f in folds]},
        )

    update_manifest(Path(root), change)
    return folds


def _split_hint(root: Path | str | None) -> str:
    """The split command to run, naming the dataset when it is known."""
    if root is None:
        return "todo split"
    return f"todo split --data {shlex.quote(str(root))}"


def _where(root: Path | str | None) -> str:
    return "the dataset" if root is None else f"the dataset in {root}"


def listed_folds(manifest: Manifest, root: Path | str | None = None) -> list[Fold]:
    """The folds as the manifest lists them, unchecked (empty when there are none).

    For checks that report every problem (``todo validate``); train and eval
    use :func:`read_folds`, which refuses folds that cannot be used.

    Raises:
        DatasetError: they cannot be read (a missing key, a value of the wrong type).
    """
    if not manifest.folds or not manifest.folds.get("folds"):
        return []
    try:
        folds = []
        for f in manifest.folds["folds"]:
            test, train = tuple(f["test"]), tuple(f["train"])
            if isinstance(f["test"], str) or isinstance(f["train"], str):
                raise TypeError("test and train must be lists of acquisition ids")
            if not all(isinstance(i, str) for i in (*test, *train)):
                raise TypeError("acquisition ids must be strings")
            folds.append(Fold(int(f["fold"]), test, train))
        return folds
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(
            f"the manifest's folds cannot be read ({e}); run `{_split_hint(root)}` again"
        ) from None


@dataclass(frozen=True)
class FoldProblem:
    """A fold that cannot be trained or evaluated on as it stands.

    Attributes:
        code: ``fold-leak`` (an acquisition on both sides), ``fold-duplicate``
            (two folds with one number) or ``fold-empty`` (no test or no
            training acquisition).
        fold: The fold's number.
        message: What is wrong with it.
    """

    code: str
    fold: int
    message: str


def fold_problems(folds: list[Fold]) -> list[FoldProblem]:
    """What makes each fold unusable: a held-out acquisition trained on, a number
    used twice, nothing to test or to train on.

    A hand-edited manifest can hold any of these; ``todo split`` writes none.

    Returns:
        The problems, by fold number (empty when every fold is usable).
    """
    problems = []
    counts = Counter(f.fold for f in folds)
    for k in sorted(k for k, n in counts.items() if n > 1):
        problems.append(FoldProblem("fold-duplicate", k, f"fold {k} is listed {counts[k]} times"))
    for f in sorted(folds, key=lambda f: f.fold):
        both = [i for i in dict.fromkeys(f.test) if i in set(f.train)]
        if both:
            problems.append(
                FoldProblem(
                    "fold-leak",
                    f.fold,
                    f"fold {f.fold} holds {', '.join(both)} out for testing and trains on it too",
                )
            )
        for side, ids in (("test", f.test), ("train", f.train)):
            if not ids:
                problems.append(
                    FoldProblem("fold-empty", f.fold, f"fold {f.fold} has an empty {side} set")
                )
    return problems


def read_folds(manifest: Manifest, root: Path | str | None = None) -> list[Fold]:
    """The folds in the manifest, checked to be usable.

    Args:
        manifest: The dataset's manifest.
        root: The dataset's folder, when the caller knows it: the messages then
            name it, and the ``todo split --data ...`` to run.

    Raises:
        DatasetError: there are none, they cannot be read, or one of them is
            unusable (see :func:`fold_problems`); each says to run ``todo split``.
    """
    split = _split_hint(root)
    if not manifest.folds or not manifest.folds.get("folds"):
        raise DatasetError(f"{_where(root)} has no folds yet: run `{split}` first")
    folds = listed_folds(manifest, root)
    problems = fold_problems(folds)
    if problems:
        raise DatasetError(
            f"{_where(root)} has unusable folds: {'; '.join(p.message for p in problems)}; "
            f"run `{split}` to write them again"
        )
    return folds


def unknown_acquisitions(manifest: Manifest) -> dict[int, list[str]]:
    """The acquisitions each fold names that the manifest does not list.

    A fold that names a missing acquisition cannot be used: training would
    skip data it was meant to see, and evaluating a held-out acquisition that
    is gone fails. ``todo validate`` reports such folds, and ``todo repair``
    removes the folds when it drops an acquisition they name.

    Returns:
        Fold number -> its unknown acquisition ids (held-out first), for the
        folds that have any; empty when every name is known or there are no folds.

    Raises:
        DatasetError: the folds cannot be read.
    """
    known = {a.id for a in manifest.acquisitions}
    unknown: dict[int, list[str]] = {}
    for f in listed_folds(manifest):
        missing = [i for i in (*f.test, *f.train) if i not in known]
        if missing:
            unknown[f.fold] = missing
    return unknown


def fold(manifest: Manifest, k: int, root: Path | str | None = None) -> Fold:
    """Fold ``k`` of the manifest's folds.

    Args:
        manifest: The dataset's manifest.
        k: The fold's number.
        root: The dataset's folder, when the caller knows it (for the messages).

    Raises:
        NoSuchFoldError: there is no fold ``k``.
        DatasetError: as :func:`read_folds`.
    """
    folds = read_folds(manifest, root)
    for f in folds:
        if f.fold == k:
            return f
    numbers = sorted(f.fold for f in folds)
    contiguous = numbers == list(range(1, len(numbers) + 1))
    have = f"1..{len(numbers)}" if contiguous else ", ".join(map(str, numbers))
    raise NoSuchFoldError(f"there is no fold {k}; the dataset has folds {have}")
