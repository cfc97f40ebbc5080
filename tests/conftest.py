"""Shared fixtures: small synthetic datasets written through the real writer."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from tests.factories import write_dataset

SMALL = {"lab": [40], "garden": [60, 50]}


@pytest.fixture
def make_dataset(tmp_path: Path) -> Callable[..., Path]:
    """Factory: ``make_dataset(counts=None, name="data", **kw)`` writes and returns a dataset."""

    def make(counts: dict[str, list[int]] | None = None, name: str = "data", **kw: object) -> Path:
        root = tmp_path / name
        write_dataset(root, counts or SMALL, **kw)  # type: ignore[arg-type]
        return root

    return make


@pytest.fixture
def dataset(make_dataset: Callable[..., Path]) -> Path:
    """A clean dataset: lab-01 (40 frames), garden-01 (60), garden-02 (50)."""
    return make_dataset()


@pytest.fixture(scope="session")
def tiny_with_folds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simulated `tiny` preset (seed 2) with its garden folds written, shared read-only."""
    from thermal_odometry_cli.dataset.split import write_folds
    from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset

    root = tmp_path_factory.mktemp("tiny-folds") / "tiny"
    simulate_dataset(SimulateConfig(data=root, preset="tiny", seed=2))
    write_folds(root)
    return root
