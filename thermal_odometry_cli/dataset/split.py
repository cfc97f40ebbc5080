"""``todo split``: the evaluation folds, by acquisition of a test environment.

Fold k (1..N) holds out acquisition k of the test environment (garden by
default, as in the paper) and trains on every other acquisition of every
environment. The folds are written into the manifest.
"""

from __future__ import annotations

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


def read_folds(manifest: Manifest) -> list[Fold]:
    """The folds in the manifest.

    Raises:
        DatasetError: there are none (run ``todo split``).
    """
    if not manifest.folds or not manifest.folds.get("folds"):
        raise DatasetError("the dataset has no folds yet: run `todo split` first")
    try:
        return [
            Fold(int(f["fold"]), tuple(f["test"]), tuple(f["train"]))
            for f in manifest.folds["folds"]
        ]
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(
            f"the manifest's folds cannot be read ({e}); run `todo split` again"
        ) from None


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
    if not manifest.folds or not manifest.folds.get("folds"):
        return {}
    known = {a.id for a in manifest.acquisitions}
    unknown: dict[int, list[str]] = {}
    for f in read_folds(manifest):
        missing = [i for i in (*f.test, *f.train) if i not in known]
        if missing:
            unknown[f.fold] = missing
    return unknown


def fold(manifest: Manifest, k: int) -> Fold:
    folds = read_folds(manifest)
    for f in folds:
        if f.fold == k:
            return f
    raise NoSuchFoldError(f"there is no fold {k}; the dataset has folds 1..{len(folds)}")
