"""Follow-ups to the dataset review (issue 14's review).

Writers that must not leave a lock in a folder they refuse, repair saying
when the folds went with an unreadable manifest, folds that leak a held-out
acquisition or repeat a number, and fold messages that name the dataset.
"""

from __future__ import annotations

import json
import shlex
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner, Result

from tests.factories import SPEEDS, synthetic_batch
from thermal_odometry_cli.dataset.files import update_manifest
from thermal_odometry_cli.dataset.repair import repair_dataset
from thermal_odometry_cli.dataset.schema import MANIFEST_FILE, MANIFEST_LOCK_FILE, Manifest
from thermal_odometry_cli.dataset.split import Fold, fold, read_folds, write_folds
from thermal_odometry_cli.dataset.validate import validate_dataset
from thermal_odometry_cli.dataset.writer import AcquisitionWriter
from thermal_odometry_cli.errors import DatasetError


def listing(root: Path) -> list[str]:
    """Every path under ``root``, hidden ones too."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


def same_folds(a: list[Fold], b: list[Fold]) -> bool:
    """The same folds: each holds out and trains on the same acquisitions (in any order)."""
    return [(f.fold, set(f.test), set(f.train)) for f in a] == [
        (f.fold, set(f.test), set(f.train)) for f in b
    ]


def todo(*args: str) -> Result:
    from thermal_odometry_cli.cli import cli

    return CliRunner().invoke(cli, list(args))


@pytest.fixture
def tiny(tiny_with_folds: Path, tmp_path: Path) -> Path:
    """A private copy of the simulated `tiny` preset (garden-01..03) with its garden folds."""
    root = tmp_path / "tiny"
    shutil.copytree(tiny_with_folds, root)
    return root


@pytest.fixture
def unrelated(tmp_path: Path) -> Path:
    """A folder of someone's own files: no dataset."""
    root = tmp_path / "hm"
    root.mkdir()
    (root / "notes.txt").write_text("x\n")
    return root


# --- 1. no lock file left in a folder that is refused ------------------------


@pytest.mark.parametrize("resume", [False, True])
def test_simulate_into_a_folder_of_other_files_leaves_it_as_it_was(
    unrelated: Path, resume: bool
) -> None:
    before = listing(unrelated)
    r = todo("simulate", "--preset", "tiny", "--data", str(unrelated), *(["--resume"] * resume))
    assert r.exit_code == 1, r.output
    assert r.output.startswith("Error: ")
    assert "not a dataset" in r.output or "not empty" in r.output
    assert listing(unrelated) == before == ["notes.txt"]  # no .manifest.lock either


def test_simulate_names_the_folder_and_what_to_run(unrelated: Path) -> None:
    r = todo("simulate", "--preset", "tiny", "--data", str(unrelated))
    assert r.output == (
        f"Error: {unrelated} is not empty and has no manifest.json; not writing into it (if it "
        f"is a dataset that lost its manifest, run `todo repair --data {unrelated}`)\n"
    )


def test_the_writer_refuses_a_folder_of_other_files_before_taking_the_lock(
    unrelated: Path,
) -> None:
    before = listing(unrelated)
    with pytest.raises(DatasetError, match=r"is not empty and has no manifest\.json"):
        AcquisitionWriter.create(unrelated, "garden", speeds_dps=SPEEDS)
    assert listing(unrelated) == before


def test_the_writer_still_starts_a_dataset_in_an_empty_folder_or_beside_a_lone_lock(
    tmp_path: Path,
) -> None:
    for name, files in (("empty", []), ("lock", [MANIFEST_LOCK_FILE])):
        root = tmp_path / name
        root.mkdir()
        for f in files:
            (root / f).touch()
        with AcquisitionWriter.create(root, "garden", speeds_dps=SPEEDS) as w:
            w.append(synthetic_batch(16))
        assert [a.id for a in Manifest.read(root).acquisitions] == ["garden-01"]


def test_presets_names_the_lock_by_its_constant() -> None:
    import inspect

    import thermal_odometry_cli.sim.presets as presets

    assert '".manifest.lock"' not in inspect.getsource(presets)


# --- 2. repair says when the folds went with the manifest --------------------


def _nan_in_manifest(root: Path) -> None:
    path = root / MANIFEST_FILE
    data = json.loads(path.read_text())
    data["sensor"]["emissivity"] = float("nan")
    path.write_text(json.dumps(data))  # Python writes NaN; strict JSON readers refuse it


def _emptied(root: Path) -> None:
    (root / MANIFEST_FILE).write_text("")


def _deleted(root: Path) -> None:
    (root / MANIFEST_FILE).unlink()


def test_repair_of_a_manifest_with_a_nan_says_the_folds_were_lost(tiny: Path) -> None:
    folds = read_folds(Manifest.read(tiny))
    _nan_in_manifest(tiny)
    r = todo("repair", "--data", str(tiny))
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0].startswith("moved unreadable manifest aside to manifest.json.corrupt")
    assert lines[-2] == (
        f"the folds were lost with the manifest; run `todo split --data {tiny}` to write them "
        "again (fold k holds out the same acquisition as before)"
    )
    assert lines[-1].endswith(": nothing lost")
    assert Manifest.read(tiny).folds is None
    assert same_folds(write_folds(tiny), folds)  # what the note promises


@pytest.mark.parametrize("damage", [_emptied, _deleted])
def test_repair_that_cannot_tell_says_the_rebuilt_manifest_has_no_folds(
    tiny: Path, damage: Callable[[Path], None]
) -> None:
    damage(tiny)
    report = repair_dataset(tiny)
    assert report.exit_code == 0
    assert report.actions[-1] == (
        f"the rebuilt manifest.json has no folds; run `todo split --data {tiny}` to write them"
    )
    assert not any("lost with the manifest" in a for a in report.actions)
    assert Manifest.read(tiny).folds is None


def test_repair_names_the_test_environment_the_lost_folds_had(
    make_dataset: Callable[..., Path],
) -> None:
    root = make_dataset({"kitchen": [40, 40], "garden": [40]})
    folds = write_folds(root, "kitchen")
    _nan_in_manifest(root)
    report = repair_dataset(root)
    assert report.actions[-1] == (
        f"the folds were lost with the manifest; run `todo split --data {root} --test-env "
        "kitchen` to write them again (fold k holds out the same acquisition as before)"
    )
    assert same_folds(write_folds(root, "kitchen"), folds)


def test_repair_of_a_dataset_that_cannot_be_split_says_nothing_of_folds(
    make_dataset: Callable[..., Path],
) -> None:
    root = make_dataset({"lab": [40], "garden": [60]})
    _emptied(root)
    report = repair_dataset(root)
    assert report.exit_code == 0
    assert not any("folds" in a for a in report.actions), report.actions


def test_repair_of_a_readable_manifest_without_folds_says_nothing_of_folds(
    make_dataset: Callable[..., Path],
) -> None:
    root = make_dataset()  # garden-01, garden-02: could be split, but never was
    path = root / MANIFEST_FILE
    data = json.loads(path.read_text())
    data["acquisitions"][0]["frames"] += 1
    data["acquisitions"][0]["shards"][0]["frames"] += 1
    path.write_text(json.dumps(data))
    report = repair_dataset(root)
    assert report.actions == ["rewrote manifest.json to match the files: lab-01 (41 -> 40 frames)"]


def test_repair_says_the_folds_were_lost_when_only_a_shards_header_shows_them(
    make_dataset: Callable[..., Path],
) -> None:
    root = make_dataset()  # lab-01, garden-01, garden-02
    write_folds(root)
    # dining-01 is written after the split: its header carries the folds
    with AcquisitionWriter.create(root, "dining", speeds_dps=SPEEDS) as w:
        w.append(synthetic_batch(16))
    garden = Manifest.read(root).acquisition("garden-01")
    (root / garden.shards[0].path).write_bytes(b"garbage")  # repair drops garden-01 ...
    _emptied(root)  # ... and rebuilds the manifest from dining-01's header first
    report = repair_dataset(root)
    assert report.actions[-1] == (
        f"the folds were lost with the manifest; run `todo split --data {root}` to write them "
        "again (fold k holds out the same acquisition as before)"
    )
    assert not any(a.startswith("removed the folds") for a in report.actions)
    assert Manifest.read(root).folds is None


# --- 3. folds that leak, repeat a number, or hold nothing ---------------------


def _edit_folds(root: Path, edit: Callable[[list[dict[str, Any]]], None]) -> None:
    def change(m: Manifest) -> Manifest:
        assert m.folds is not None
        folds = [dict(f) for f in m.folds["folds"]]
        edit(folds)
        return replace(m, folds={**m.folds, "folds": folds})

    update_manifest(root, change)


def _leak_and_repeat(folds: list[dict[str, Any]]) -> None:
    folds[1]["train"] = [*folds[1]["train"], "garden-02"]  # fold 2 holds out garden-02
    folds[2]["fold"] = 2


def test_validate_reports_a_leaking_fold_and_a_repeated_number(tiny: Path) -> None:
    assert validate_dataset(tiny).ok()
    _edit_folds(tiny, _leak_and_repeat)
    assert [str(p) for p in validate_dataset(tiny).problems] == [
        "error   manifest.json:fold 2: fold 2 is listed 2 times; run `todo split` to write the "
        "folds again [fold-duplicate]",
        "error   manifest.json:fold 2: fold 2 holds garden-02 out for testing and trains on it "
        "too; run `todo split` to write the folds again [fold-leak]",
    ]
    r = todo("validate", "--data", str(tiny))
    assert r.exit_code == 1
    assert "[fold-leak]" in r.output and "[fold-duplicate]" in r.output


@pytest.mark.parametrize("side", ["test", "train"])
def test_validate_reports_a_fold_with_nothing_on_one_side(tiny: Path, side: str) -> None:
    def empty(folds: list[dict[str, Any]]) -> None:
        folds[0][side] = []

    _edit_folds(tiny, empty)
    assert [(p.code, p.where, p.message) for p in validate_dataset(tiny).problems] == [
        (
            "fold-empty",
            "manifest.json:fold 1",
            f"fold 1 has an empty {side} set; run `todo split` to write the folds again",
        )
    ]
    with pytest.raises(DatasetError, match=f"fold 1 has an empty {side} set"):
        read_folds(Manifest.read(tiny), tiny)


def test_read_folds_refuses_a_leaking_fold_naming_it_and_the_dataset(tiny: Path) -> None:
    _edit_folds(tiny, _leak_and_repeat)
    manifest = Manifest.read(tiny)
    with pytest.raises(DatasetError) as e:
        read_folds(manifest, tiny)
    assert str(e.value) == (
        f"the dataset in {tiny} has unusable folds: fold 2 is listed 2 times; fold 2 holds "
        f"garden-02 out for testing and trains on it too; run `todo split --data {tiny}` to "
        "write them again"
    )
    with pytest.raises(DatasetError, match="fold 2 holds garden-02 out for testing"):
        fold(manifest, 1)  # no fold is used while any is wrong


def test_train_refuses_to_train_on_the_held_out_acquisition(tiny: Path, tmp_path: Path) -> None:
    def leak(folds: list[dict[str, Any]]) -> None:
        folds[1]["train"] = [*folds[1]["train"], "garden-02"]

    _edit_folds(tiny, leak)
    runs = tmp_path / "runs"
    r = todo("train", "--fold", "2", "--epochs", "1", "--data", str(tiny), "--runs", str(runs))
    assert r.exit_code == 1, r.output
    assert r.output == (
        f"Error: the dataset in {tiny} has unusable folds: fold 2 holds garden-02 out for "
        f"testing and trains on it too; run `todo split --data {tiny}` to write them again\n"
    )
    assert not runs.exists()


def test_folds_split_writes_pass_every_check(tiny: Path) -> None:
    from thermal_odometry_cli.dataset.split import fold_problems

    assert fold_problems(read_folds(Manifest.read(tiny), tiny)) == []


# --- 4. "no folds yet" names the dataset --------------------------------------


def test_no_folds_yet_names_the_dataset_and_the_command(
    make_dataset: Callable[..., Path],
) -> None:
    root = make_dataset(name="my data")
    manifest = Manifest.read(root)
    with pytest.raises(DatasetError) as e:
        read_folds(manifest, root)
    assert str(e.value) == (
        f"the dataset in {root} has no folds yet: run `todo split --data "
        f"{shlex.quote(str(root))}` first"
    )
    assert "'" in str(e.value)  # the space is quoted
    with pytest.raises(DatasetError) as e:
        read_folds(manifest)  # a caller that does not know the folder
    assert str(e.value) == "the dataset has no folds yet: run `todo split` first"


@pytest.mark.parametrize(
    "command",
    [
        ("train", "--epochs", "1"),
        ("train", "--fold", "1", "--epochs", "1"),
        ("eval", "--fold", "all"),
        ("sweep", "--nf", "3", "--nr", "1"),
    ],
)
def test_train_eval_and_sweep_name_the_dataset_without_folds(
    make_dataset: Callable[..., Path], tmp_path: Path, command: tuple[str, ...]
) -> None:
    root = make_dataset(name="my data")
    r = todo(*command, "--data", str(root), "--runs", str(tmp_path / "runs"))
    assert r.exit_code == 1, r.output
    assert r.output.endswith(
        f"Error: the dataset in {root} has no folds yet: run `todo split --data "
        f"{shlex.quote(str(root))}` first\n"
    )


def test_the_library_entry_points_name_the_dataset_without_folds(
    make_dataset: Callable[..., Path], tmp_path: Path
) -> None:
    from thermal_odometry_cli.evaluation.evaluate import evaluate_baseline
    from thermal_odometry_cli.sweep import SweepConfig, run_sweep
    from thermal_odometry_cli.training.fit import TrainConfig, train

    root = make_dataset(name="my data")
    message = (
        f"the dataset in {root} has no folds yet: run `todo split --data "
        f"{shlex.quote(str(root))}` first"
    )
    calls: list[Callable[[], object]] = [
        lambda: train(TrainConfig(data=root, runs=tmp_path / "runs", epochs=1, device="cpu")),
        lambda: evaluate_baseline(root, 1),
        lambda: run_sweep(SweepConfig(data=root, runs=tmp_path / "runs", epochs=1)),
    ]
    for call in calls:
        with pytest.raises(DatasetError) as e:
            call()
        assert str(e.value) == message


def test_record_refuses_a_folder_that_is_no_dataset_before_opening_any_device(
    tmp_path: Path,
) -> None:
    from thermal_odometry_cli.rig.record import RecordConfig, record

    unrelated = tmp_path / "hm"
    unrelated.mkdir()
    (unrelated / "notes.txt").write_text("x\n")
    config = RecordConfig(
        data=unrelated,
        environment="garden",
        camera=str(tmp_path / "no-camera"),  # opening these would fail with a port error
        servo=str(tmp_path / "no-servo"),
        frames=480,
    )
    with pytest.raises(DatasetError, match=r"is not empty and has no manifest\.json"):
        record(config)
    assert sorted(p.name for p in unrelated.iterdir()) == ["notes.txt"]
