"""`todo release`: reproducible archives, Croissant, the card, the datasheet, verify."""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

from thermal_odometry_cli.dataset.split import write_folds
from thermal_odometry_cli.release.build import build_release
from thermal_odometry_cli.release.config import UNANSWERED, ReleaseError, write_template
from thermal_odometry_cli.release.verify import verify_release
from thermal_odometry_cli.sim.presets import SimulateConfig, simulate_dataset

COUNTS = {"lab": [200], "garden": [200, 200]}


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rel") / "data"
    simulate_dataset(SimulateConfig(data=root, seed=1, counts=COUNTS, speeds_dps=(40.0, 120.0)))
    write_folds(root)
    return root


@pytest.fixture
def config(tmp_path: Path) -> Path:
    return write_template(tmp_path / "release.toml")


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_rebuilding_gives_the_same_archive_even_after_touching_every_file(
    data: Path, config: Path, tmp_path: Path
) -> None:
    a = build_release(data, "1.0.0", config, tmp_path / "a").archive
    for p in data.rglob("*"):
        os.utime(p, (1_000_000_000, 1_000_000_000))
    b = build_release(data, "1.0.0", config, tmp_path / "b").archive
    assert sha(a) == sha(b)
    assert (a.parent / (a.name + ".sha256")).read_text().split()[0] == sha(a)
    with tarfile.open(a) as tar:
        names = tar.getnames()
        assert names == sorted(names, key=lambda n: n)
        assert {(m.uid, m.gid, m.uname, m.gname) for m in tar.getmembers()} == {(0, 0, "", "")}
    assert a.read_bytes()[4:8] == b"\x00\x00\x00\x00"  # gzip mtime 0


def test_a_version_is_never_overwritten_and_an_invalid_dataset_is_refused(
    data: Path, config: Path, tmp_path: Path
) -> None:
    build_release(data, "1.0.0", config, tmp_path)
    with pytest.raises(ReleaseError, match="exists already, not overwriting"):
        build_release(data, "1.0.0", config, tmp_path)
    with pytest.raises(ReleaseError, match=r"X\.Y\.Z"):
        build_release(data, "v1", config, tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(data, broken)
    next(broken.rglob("shard-0000.parquet")).unlink()
    with pytest.raises(ReleaseError, match="does not validate"):
        build_release(broken, "1.0.0", config, tmp_path / "x")


def test_sha256sums_checks_with_sha256sum_and_a_flipped_byte_fails_verify(
    data: Path, config: Path, tmp_path: Path
) -> None:
    built = build_release(data, "1.0.0", config, tmp_path)
    target, archive = built.directory, built.archive
    if shutil.which("sha256sum"):
        subprocess.run(
            ["sha256sum", "-c", "--strict", "--quiet", "SHA256SUMS"], cwd=target, check=True
        )
    assert verify_release(archive).ok
    assert verify_release(target).ok
    shard = next(target.rglob("shard-0000.parquet"))
    b = bytearray(shard.read_bytes())
    b[len(b) // 2] ^= 1
    shard.write_bytes(bytes(b))
    report = verify_release(target)
    assert not report.ok
    assert (
        f"{shard.relative_to(target).as_posix()}: sha256 differs from SHA256SUMS" in report.problems
    )


def test_croissant_validates_and_reads_frames(data: Path, config: Path, tmp_path: Path) -> None:
    mlc = pytest.importorskip("mlcroissant")
    target = build_release(data, "1.0.0", config, tmp_path).directory
    jsonld = target / "croissant.json"
    exe = shutil.which("mlcroissant") or str(Path(os.sys.executable).parent / "mlcroissant")
    subprocess.run([exe, "validate", "--jsonld", str(jsonld)], check=True, capture_output=True)
    ds = mlc.Dataset(jsonld=str(jsonld))
    first = next(iter(ds.records(record_set="frames")))
    assert len(first["frames/pixels"]) == 768
    doc = json.loads(jsonld.read_text())
    assert doc["dct:conformsTo"] == "http://mlcommons.org/croissant/1.1"
    assert all("sha256" in d for d in doc["distribution"] if d["@type"] == "cr:FileObject")


def test_hugging_face_datasets_reads_the_card_configs(
    data: Path, config: Path, tmp_path: Path
) -> None:
    datasets = pytest.importorskip("datasets")
    target = build_release(data, "1.0.0", config, tmp_path).directory
    card = (target / "README.md").read_text()
    files = [line.strip()[2:] for line in card.splitlines() if line.startswith("    - data/")]
    ds = datasets.load_dataset("parquet", data_files=[str(target / f) for f in files[:1]])
    assert len(ds["train"][0]["pixels"]) == 768


def test_card_and_datasheet_say_what_the_data_says(
    data: Path, config: Path, tmp_path: Path
) -> None:
    target = build_release(data, "1.0.0", config, tmp_path).directory
    card = (target / "README.md").read_text()
    assert card.startswith("---\nlicense: cc-by-4.0\ntask_categories:\n- robotics\n")
    assert "- config_name: fold-2" in card and "Simulated data" in card
    sheet = (target / "DATASHEET.md").read_text()
    for section in (
        "Motivation",
        "Composition",
        "Collection Process",
        "Preprocessing/Cleaning/Labeling",
        "Uses",
        "Distribution",
        "Maintenance",
    ):
        assert f"## {section}" in sheet
    assert sheet.count("**Any other comments?**") == 7
    assert "600 frames in 3 acquisitions" in sheet
    assert UNANSWERED in sheet  # the template's questions were not answered: said so, not invented
    assert (target / "CITATION.cff").read_text().startswith("cff-version: 1.2.0\n")


def _evil_archive(path: Path, kind: str) -> None:
    with tarfile.open(path, "w:gz") as tar:

        def add(name: str, data: bytes = b"x", **kw: object) -> None:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            for k, v in kw.items():
                setattr(info, k, v)
            tar.addfile(info, io.BytesIO(data) if info.isfile() else None)

        add("rel-1.0.0/SHA256SUMS")
        if kind == "traversal":
            add("rel-1.0.0/../../escaped.txt")
        elif kind == "absolute":
            add("/tmp/todo-absolute-escape.txt")
        elif kind == "symlink":
            add("rel-1.0.0/link", type=tarfile.SYMTYPE, linkname="/etc/passwd", size=0)


@pytest.mark.parametrize(
    ("kind", "message"),
    [("traversal", "climbs out"), ("absolute", "absolute path"), ("symlink", "is a link")],
)
def test_verify_refuses_archives_that_escape(tmp_path: Path, kind: str, message: str) -> None:
    evil = tmp_path / "evil.tar.gz"
    _evil_archive(evil, kind)
    before = set(tmp_path.parent.iterdir())
    with pytest.raises(ReleaseError, match=message):
        verify_release(evil)
    assert set(tmp_path.parent.iterdir()) == before
    assert not Path("/tmp/todo-absolute-escape.txt").exists()


def test_release_commands(data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    from thermal_odometry_cli.cli import cli

    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(cli, ["release", "init", "--data", str(data)])
    assert result.output == (
        f"wrote release.toml: answer its questions, then `todo release --data {data}`\n"
    )
    assert runner.invoke(cli, ["release", "init", "--data", str(data)]).exit_code == 1
    result = runner.invoke(cli, ["release", "--data", str(data)])
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith("built dist/thermal-odometry-0.1.0\n")
    result = runner.invoke(cli, ["release", "verify", "dist/thermal-odometry-0.1.0.tar.gz"])
    assert result.exit_code == 0 and result.output.startswith("ok: ")
