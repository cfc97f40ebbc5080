"""New environments: a dataset holds acquisitions of the environments its manifest lists.

A dataset starts with the paper's four (:data:`~thermal_odometry_cli.dataset.schema.ENVIRONMENTS`);
``todo record --env other:NAME`` records somewhere else, and first adds ``NAME``
to the list with :func:`add_environment`.
"""

from __future__ import annotations

import re
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

from thermal_odometry_cli import __version__
from thermal_odometry_cli.dataset.files import manifest_lock, write_manifest
from thermal_odometry_cli.dataset.schema import (
    ENVIRONMENTS,
    MANIFEST_FILE,
    MANIFEST_LOCK_FILE,
    Manifest,
    SensorConfig,
)
from thermal_odometry_cli.errors import DatasetError, DatasetMismatchError

ENVIRONMENT_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


def check_environment_name(name: str) -> str:
    """``name`` if it can name an environment (it becomes part of acquisition ids).

    Raises:
        DatasetMismatchError: it is not a lowercase name (letters, digits, ``_``).
    """
    if not ENVIRONMENT_NAME_RE.match(name):
        raise DatasetMismatchError(
            f"environment name {name!r} must start with a lowercase letter and hold only "
            "lowercase letters, digits and _ (e.g. attic, car_park)"
        )
    return name


def add_environment(root: Path, name: str, *, sensor: SensorConfig) -> Manifest:
    """Let the dataset at ``root`` hold acquisitions of environment ``name``.

    An existing dataset gets ``name`` appended to its environments (nothing
    else changes; nothing at all if it lists it already). Where there is no
    dataset yet, an empty one is started: the paper's four environments and
    ``name``, with ``sensor``, as the first recording would have started it.

    Args:
        root: The dataset directory.
        name: The new environment.
        sensor: The camera settings of a new dataset (an existing one keeps its own).

    Returns:
        The manifest as it is now.

    Raises:
        DatasetMismatchError: ``name`` is not a valid environment name.
        DatasetError: ``root`` is a folder that holds files but no dataset.
        ManifestError: the manifest cannot be read.
    """
    check_environment_name(name)
    root = Path(root)
    if not (root / MANIFEST_FILE).exists() and root.is_dir():
        others = [p.name for p in root.iterdir() if p.name != MANIFEST_LOCK_FILE]
        if others:
            raise DatasetError(
                f"{root} is not empty and has no {MANIFEST_FILE}; not writing into it "
                f"(if it is a dataset that lost its manifest, run `todo repair --data {root}`)"
            )
    with manifest_lock(root):
        if (root / MANIFEST_FILE).exists():
            manifest = Manifest.read(root)
            if name in manifest.environments:
                return manifest
            manifest = replace(manifest, environments=(*manifest.environments, name))
        else:
            manifest = Manifest(
                sensor=sensor,
                environments=tuple(dict.fromkeys((*ENVIRONMENTS, name))),
                created_utc=datetime.now(UTC).isoformat(timespec="seconds"),
                software=f"thermal-odometry-cli {__version__}",
            )
        write_manifest(root, manifest)
    return manifest
