"""Checks on content, not just structure (issue 13).

Strict JSON for the manifest, pixels stuck on the sensor's rails, folds that
name acquisitions that are gone, and commands that must not write into a
folder that is not a dataset.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from thermal_odometry_cli.dataset.files import update_manifest, write_manifest
from thermal_odometry_cli.dataset.repair import repair_dataset
from thermal_odometry_cli.dataset.schema import (
    MANIFEST_FILE,
    MANIFEST_LOCK_FILE,
    PIXEL_MAX_C,
    PIXEL_MIN_C,
    PIXEL_SCALE,
    Manifest,
    acquisition_dir,
)
from thermal_odometry_cli.dataset.shards import read_verified, write_shard
from thermal_odometry_cli.dataset.split import read_folds, unknown_acquisitions, write_folds
from thermal_odometry_cli.dataset.validate import RAIL_FRACTION_MAX, validate_dataset
from thermal_odometry_cli.dataset.writer import AcquisitionWriter
from thermal_odometry_cli.errors import DatasetError, ManifestError, RepairError

LOW, HIGH = round(PIXEL_MIN_C * PIXEL_SCALE), round(PIXEL_MAX_C * PIXEL_SCALE)


@pytest.fixture
def tiny(tiny_with_folds: Path, tmp_path: Path) -> Path:
    """A private copy of the simulated `tiny` preset with its garden folds."""
    root = tmp_path / "tiny"
    shutil.copytree(tiny_with_folds, root)
    return root


def rewrite_column(
    root: Path, acq_id: str, name: str, change: Callable[[np.ndarray], None]
) -> None:
    """Rewrite the first shard of ``acq_id`` through the real shard writer, changing one
    int16 column (``pixels`` as (n, 768), or ``sensor_temp``), and relist it."""
    import pyarrow as pa

    record = Manifest.read(root).acquisition(acq_id)
    path = root / record.shards[0].path
    meta, table = read_verified(path)
    col = table.column(name).combine_chunks()
    if name == "pixels":
        values = col.flatten().to_numpy().reshape(len(col), -1).copy()
        change(values)
        arr: pa.Array = pa.FixedSizeListArray.from_arrays(
            pa.array(values.reshape(-1), pa.int16()), values.shape[1]
        )
    else:
        values = col.to_numpy().copy()
        change(values)
        arr = pa.array(values, col.type)
    i = table.schema.get_field_index(name)
    table = table.set_column(i, table.schema.field(i), arr)
    rec = write_shard(
        root, path, table, kind="shard", acquisition=meta.acquisition, dataset=meta.dataset
    )
    shards = (rec, *record.shards[1:])
    update_manifest(root, lambda m: m.with_acquisition(replace(record, shards=shards)))


def codes(root: Path) -> list[str]:
    return [p.code for p in validate_dataset(root).problems]


def listing(root: Path) -> list[str] | None:
    """Every path under ``root`` (hidden ones too), or None when it does not exist."""
    if not root.exists():
        return None
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


# --- strict JSON ------------------------------------------------------------


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_manifest_with_a_non_finite_number_is_not_written(tmp_path: Path, value: float) -> None:
    m = Manifest(simulated=True, simulator={"seed": 0, "sensor": {"noise_scale": value}})
    with pytest.raises(ManifestError) as e:
        write_manifest(tmp_path, m)
    assert str(e.value) == (
        f"manifest: simulator.sensor.noise_scale is {value!r}, and JSON has no NaN or "
        "infinity (give it a finite number)"
    )
    assert listing(tmp_path) == []


def test_a_writer_refuses_a_nan_simulator_setting_before_any_manifest(tmp_path: Path) -> None:
    root = tmp_path / "data"
    with pytest.raises(ManifestError, match=r"simulator\.noise_scale is nan"):
        AcquisitionWriter.create(
            root, "garden", simulated=True, simulator={"noise_scale": math.nan}
        )
    assert not (root / MANIFEST_FILE).exists()


def test_the_manifest_written_is_strict_json(tiny: Path) -> None:
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in manifest.json")

    data = json.loads((tiny / MANIFEST_FILE).read_text(), parse_constant=refuse)
    assert data["simulated"] is True


@pytest.mark.parametrize(
    ("literal", "value"), [("NaN", "nan"), ("Infinity", "inf"), ("-Infinity", "-inf")]
)
def test_validate_reports_nan_or_infinity_in_the_manifest(
    tiny: Path, literal: str, value: str
) -> None:
    path = tiny / MANIFEST_FILE
    data = json.loads(path.read_text())
    data["simulator"]["seed"] = "PLACEHOLDER"
    path.write_text(json.dumps(data).replace('"PLACEHOLDER"', literal))
    (problem,) = validate_dataset(tiny).problems
    assert (problem.code, problem.where) == ("manifest", MANIFEST_FILE)
    assert problem.message == (
        f"manifest: simulator.seed is {value}, and JSON has no NaN or infinity "
        "(give it a finite number)"
    )


# --- pixels on the rails, sensor temperature --------------------------------


def test_the_simulated_scenes_are_far_below_the_rail_threshold(tiny: Path) -> None:
    from thermal_odometry_cli.dataset.reader import load_frames

    frames = load_frames(tiny, pixels="raw")
    assert frames.pixels is not None
    on_rails = np.isin(frames.pixels, [LOW, HIGH]).mean()
    assert on_rails < RAIL_FRACTION_MAX / 10
    assert codes(tiny) == []


def test_pixels_clipped_as_infinite_noise_clips_them_are_an_error(tiny: Path) -> None:
    rng = np.random.default_rng(0)

    def clip_like_infinite_noise(p: np.ndarray) -> None:
        p[:] = np.where(rng.random(p.shape) < 0.5, LOW, HIGH)

    rewrite_column(tiny, "garden-02", "pixels", clip_like_infinite_noise)
    (problem,) = validate_dataset(tiny).problems
    assert (problem.severity, problem.code) == ("error", "pixel-rails")
    assert problem.where == "acquisitions/garden-02@frame 0"
    assert problem.message.startswith("100.0% of its pixel values sit on the sensor's rails (")


def test_rail_pixels_are_an_error_only_above_the_threshold(tiny: Path) -> None:
    # 1% of a 768-pixel frame is 7.68 pixels: 7 stuck pixels per frame pass, 8 do not.
    def stick(k: int) -> Callable[[np.ndarray], None]:
        def change(p: np.ndarray) -> None:
            p[:, :k] = HIGH

        return change

    rewrite_column(tiny, "lab-01", "pixels", stick(7))
    assert codes(tiny) == []
    rewrite_column(tiny, "lab-01", "pixels", stick(8))
    assert [str(p) for p in validate_dataset(tiny).problems] == [
        "error   acquisitions/lab-01@frame 0: 1.0% of its pixel values sit on the sensor's "
        "rails (0 at -40 degC, 3840 at 300 degC; a real scene stays under 1%): "
        "the data is clipped [pixel-rails]"
    ]


def test_a_sensor_temperature_no_mlx90640_can_report_is_an_error(tiny: Path) -> None:
    def garbage(ta: np.ndarray) -> None:
        ta[5] = np.iinfo(np.int16).min  # what a NaN turns into when cast to int16

    rewrite_column(tiny, "kitchen-01", "sensor_temp", garbage)
    (problem,) = validate_dataset(tiny).problems
    assert (problem.code, problem.where) == (
        "sensor-temp-range",
        f"{Manifest.read(tiny).acquisition('kitchen-01').shards[0].path}@frame 5",
    )


# --- folds ------------------------------------------------------------------


def test_validate_reports_folds_that_name_missing_acquisitions(tiny: Path) -> None:
    def rename(m: Manifest) -> Manifest:
        assert m.folds is not None
        folds = [dict(f) for f in m.folds["folds"]]
        folds[1] = {**folds[1], "test": ["garden-09"]}
        return replace(m, folds={**m.folds, "folds": folds})

    update_manifest(tiny, rename)
    report = validate_dataset(tiny)
    assert [str(p) for p in report.problems] == [
        "error   manifest.json:fold 2: names garden-09, not in the dataset; run `todo split` "
        "to write the folds again [fold-unknown-acquisition]"
    ]


def test_validate_reports_folds_it_cannot_read(tiny: Path) -> None:
    update_manifest(tiny, lambda m: replace(m, folds={"folds": [{"fold": 1}]}))
    assert codes(tiny) == ["bad-folds"]


def test_repair_that_drops_an_acquisition_removes_the_folds_and_says_so(tiny: Path) -> None:
    shard = tiny / Manifest.read(tiny).acquisition("garden-01").shards[0].path
    shard.write_bytes(b"garbage")
    report = repair_dataset(tiny)
    assert report.exit_code == 3
    assert report.actions[-1] == (
        "removed the folds from manifest.json: they name garden-01, which the dataset no "
        "longer holds; run `todo split` to write new ones (runs trained on the old folds saw "
        "other data)"
    )
    manifest = Manifest.read(tiny)
    assert manifest.folds is None
    with pytest.raises(DatasetError, match="run `todo split` first"):
        read_folds(manifest)  # what train and eval now say, instead of failing later
    assert [p.severity for p in validate_dataset(tiny).problems] == ["warning"]  # the .corrupt
    folds = write_folds(tiny)
    assert [f.test for f in folds] == [("garden-02",), ("garden-03",)]
    assert unknown_acquisitions(Manifest.read(tiny)) == {}


def test_repair_keeps_folds_that_still_hold(tiny: Path) -> None:
    before = Manifest.read(tiny).folds
    path = tiny / MANIFEST_FILE
    data = json.loads(path.read_text())
    lab = next(a for a in data["acquisitions"] if a["id"] == "lab-01")
    lab["frames"] += 1
    lab["shards"][0]["frames"] += 1
    path.write_text(json.dumps(data))
    report = repair_dataset(tiny)
    assert (report.exit_code, report.actions) == (
        0,
        ["rewrote manifest.json to match the files: lab-01 (481 -> 480 frames)"],
    )
    assert before is not None and Manifest.read(tiny).folds == before


# --- folders that are not datasets ------------------------------------------


def _empty(root: Path) -> None:
    root.mkdir()


def _unrelated(root: Path) -> None:
    root.mkdir()
    (root / "notes.txt").write_text("mine")
    (root / "photos").mkdir()
    (root / "photos/a.png").write_bytes(b"\x89PNG")


def _lock_only(root: Path) -> None:
    """What `todo split` used to leave in a folder with no dataset."""
    root.mkdir()
    (root / MANIFEST_LOCK_FILE).touch()


def _missing(root: Path) -> None:
    pass


FOLDERS: dict[str, Callable[[Path], None]] = {
    "empty": _empty,
    "unrelated files": _unrelated,
    "a lone manifest lock": _lock_only,
    "missing": _missing,
}


@pytest.mark.parametrize("command", ["split", "repair", "validate", "info"])
@pytest.mark.parametrize("folder", list(FOLDERS))
def test_no_command_writes_into_a_folder_that_is_not_a_dataset(
    tmp_path: Path, command: str, folder: str
) -> None:
    from thermal_odometry_cli.cli import cli

    root = tmp_path / "data"
    FOLDERS[folder](root)
    before = listing(root)
    result = CliRunner().invoke(cli, [command, "--data", str(root)])
    assert result.exit_code == 1, result.output
    if folder == "missing":
        expected = (
            f"Error: cannot repair {root}: no such directory\n"
            if command == "repair"
            else f"Error: no dataset at {root}: the directory does not exist (pass --data DIR, "
            "or create one with `todo simulate` or `todo record`)\n"
        )
    elif command == "repair":
        expected = (
            f"Error: cannot repair {root}: it is not a dataset (no manifest.json, no "
            "acquisitions/), so repair changed nothing; pass --data DIR, or create one with "
            "`todo simulate` or `todo record`\n"
        )
    else:
        expected = (
            f"Error: {root} is not a dataset (no manifest.json): pass --data DIR, or create "
            "one with `todo simulate` or `todo record`\n"
        )
    assert result.output == expected
    assert listing(root) == before


def test_the_library_refuses_a_folder_that_is_not_a_dataset(tmp_path: Path) -> None:
    _unrelated(tmp_path / "data")
    root = tmp_path / "data"
    before = listing(root)
    with pytest.raises(ManifestError, match="is not a dataset"):
        write_folds(root)
    with pytest.raises(ManifestError, match="is not a dataset"):
        validate_dataset(root)
    with pytest.raises(RepairError, match="is not a dataset"):
        repair_dataset(root)
    assert listing(root) == before


def test_a_dataset_that_lost_its_manifest_is_still_one_to_repair(tiny: Path) -> None:
    (tiny / MANIFEST_FILE).unlink()
    before = listing(tiny)
    assert codes(tiny) == ["manifest"]
    with pytest.raises(ManifestError, match="is missing; if shards are there, `todo repair"):
        write_folds(tiny)
    assert listing(tiny) == before


def test_repair_says_what_it_removed_and_kept_after_a_crash_before_any_manifest(
    tmp_path: Path,
) -> None:
    from thermal_odometry_cli.cli import cli

    root = tmp_path / "data"
    adir = acquisition_dir(root, "garden-01")
    adir.mkdir(parents=True)
    (adir / ".writer.lock").touch()
    (root / "manifest.json.0.tmp").write_text('{"format": "todo-thermal-od')
    (root / "notes.txt").write_text("mine")
    result = CliRunner().invoke(cli, ["repair", "--data", str(root)])
    assert (result.exit_code, result.output) == (
        0,
        "removed leftover manifest.json.0.tmp\n"
        f"no frame was ever written to {root} (a crash before its first manifest), so it is "
        "not a dataset yet: removed todo's leftovers (acquisitions/garden-01/.writer.lock, "
        "acquisitions/garden-01/, acquisitions/) and kept the 1 other file(s) and folder(s) "
        "in it; record or simulate into it again\n"
        f"cleaned up {root}: nothing lost, and there is no dataset in it yet; run "
        f"`todo record --data {root}` or `todo simulate --data {root}`\n",
    )
    assert listing(root) == [MANIFEST_LOCK_FILE, "notes.txt"]
    assert (root / "notes.txt").read_text() == "mine"


def test_validate_reports_nan_in_a_shards_header(tiny: Path) -> None:
    import pyarrow.parquet as pq

    from thermal_odometry_cli.dataset.files import sha256_file

    record = Manifest.read(tiny).acquisition("dining-01")
    path = tiny / record.shards[0].path
    table = pq.read_table(path)
    md = dict(table.schema.metadata)
    header = json.loads(md[b"todo.dataset"])
    header["simulator"]["seed"] = math.inf
    md[b"todo.dataset"] = json.dumps(header).encode()  # what an older todo wrote
    pq.write_table(table.replace_schema_metadata(md), path)
    shard = replace(record.shards[0], sha256=sha256_file(path), bytes=path.stat().st_size)
    update_manifest(tiny, lambda m: m.with_acquisition(replace(record, shards=(shard,))))
    assert [str(p) for p in validate_dataset(tiny).problems] == [
        f"error   {record.shards[0].path}: metadata: todo.dataset.simulator.seed is inf, and "
        "JSON has no NaN or infinity (give it a finite number) [bad-metadata]"
    ]
