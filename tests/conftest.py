"""Shared fixtures: small synthetic datasets written through the real writer."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


@pytest.fixture(scope="session")
def tiny_run(tiny_with_folds: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's CNN trained 2 epochs on fold 1 of the tiny preset (one thread), shared
    read-only: its run directory."""
    from thermal_odometry_cli.training.fit import TrainConfig, train

    runs = tmp_path_factory.mktemp("tiny-runs")
    return train(TrainConfig(data=tiny_with_folds, runs=runs, fold=1, epochs=2, threads=1)).run_dir


@pytest.fixture
def interrupt_after_first_epoch(monkeypatch: pytest.MonkeyPatch) -> Callable[[Any], None]:
    """A function that trains a config and stops it as Ctrl-C would, right after its first
    epoch was saved: the run is left half-finished."""
    import thermal_odometry_cli.training.fit as fit

    def interrupt(config: Any) -> None:
        real_save = fit._save

        def save_then_die(*args: Any, **kw: Any) -> None:
            real_save(*args, **kw)
            raise KeyboardInterrupt

        monkeypatch.setattr(fit, "_save", save_then_die)
        try:
            with pytest.raises(KeyboardInterrupt):
                fit.train(config)
        finally:
            monkeypatch.setattr(fit, "_save", real_save)
        assert json.loads((config.run_dir / fit.RUN_FILE).read_text())["epochs_done"] == 1

    return interrupt


@pytest.fixture
def tiny_copy(tiny_with_folds: Path, tmp_path: Path) -> Path:
    """A private copy of the simulated `tiny` preset with its garden folds, to edit."""
    import shutil

    root = tmp_path / "tiny"
    shutil.copytree(tiny_with_folds, root)
    return root
