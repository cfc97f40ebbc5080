"""The typed manifest checks its values and ignores unknown keys with a warning."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from thermal_odometry_cli.dataset.schema import (
    FORMAT_VERSION,
    MANIFEST_FILE,
    AcquisitionRecord,
    Manifest,
    SensorConfig,
    ShardRecord,
)
from thermal_odometry_cli.errors import ManifestError


def test_manifest_round_trips_through_json(dataset: Path) -> None:
    m = Manifest.read(dataset)
    assert Manifest.from_dict(json.loads(m.to_json())) == m
    assert [a.id for a in m.acquisitions] == ["lab-01", "garden-01", "garden-02"]
    assert m.total_frames == 150


def test_unknown_keys_are_ignored_with_a_warning(
    dataset: Path, caplog: pytest.LogCaptureFixture
) -> None:
    data = json.loads((dataset / MANIFEST_FILE).read_text())
    data["from_the_future"] = 1
    data["sensor"]["gain"] = 2
    with caplog.at_level(logging.WARNING):
        m = Manifest.from_dict(data)
    assert m.total_frames == 150
    assert "manifest: ignoring unknown key(s) from_the_future" in caplog.text
    assert "sensor: ignoring unknown key(s) gain" in caplog.text


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda d: d.update(format_version=FORMAT_VERSION + 1),
            "format_version 2 is not supported",
        ),
        (lambda d: d["sensor"].update(fps=20.0), "fps must be in (0, refresh_hz=16.0]"),
        (lambda d: d["sensor"].update(refresh_hz=10), "refresh_hz must be one of"),
        (lambda d: d["sensor"].update(rows=32), "frame size must be 24x32"),
        (lambda d: d["acquisitions"][0].update(frames=41), "frames=41 but its shards hold 40"),
        (lambda d: d["acquisitions"][0].update(id="Lab 1"), "id must look like 'garden-01'"),
        (lambda d: d["acquisitions"][0].update(status="done"), "status must be one of"),
        (lambda d: d["acquisitions"][0]["shards"][0].update(sha256="xyz"), "sha256 must be 64"),
        (lambda d: d["acquisitions"][0]["shards"][0].update(path="/etc/passwd"), "relative"),
        (lambda d: d.update(environments=["Lab"]), "environments must be distinct lowercase"),
    ],
)
def test_invalid_values_are_refused_with_where_they_are(
    dataset: Path, change: object, message: str
) -> None:
    data = json.loads((dataset / MANIFEST_FILE).read_text())
    change(data)  # type: ignore[operator]
    with pytest.raises(ManifestError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Manifest.from_dict(data)


def test_missing_manifest_says_what_to_run(tmp_path: Path) -> None:
    with pytest.raises(ManifestError, match="does not exist"):
        Manifest.read(tmp_path / "nowhere")
    with pytest.raises(ManifestError, match="is not a dataset"):
        Manifest.read(tmp_path)


def test_records_check_their_own_consistency() -> None:
    shard = ShardRecord("acquisitions/lab-01/shard-0000.parquet", 8, 0, 7, "0" * 64, 100)
    rec = AcquisitionRecord("lab-01", "lab", 1, "closed", 8, (20.0,), 200.0, shards=(shard,))
    assert rec.frames == 8
    with pytest.raises(ManifestError, match="last_index is before first_index"):
        ShardRecord("a/b.parquet", 9, 8, 7, "0" * 64, 100)
    with pytest.raises(ManifestError, match="exceeds max_speed_dps"):
        AcquisitionRecord("lab-01", "lab", 1, speeds_dps=(250.0,), max_speed_dps=200.0)
    with pytest.raises(ManifestError, match="fov_deg"):
        SensorConfig(fov_deg=(0.0, 35.0))
