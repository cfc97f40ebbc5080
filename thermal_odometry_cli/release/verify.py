"""``todo release verify``: check a release archive or directory before trusting it."""

from __future__ import annotations

import gzip
import json
import re
import tarfile
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from thermal_odometry_cli.dataset.files import sha256_file
from thermal_odometry_cli.release.build import DATA_DIR, METADATA_FILES
from thermal_odometry_cli.release.config import (
    DamagedArchiveError,
    NoSuchReleaseError,
    ReleaseError,
)

# What reading a truncated or corrupt .tar.gz raises: gzip's EOFError (cut short),
# BadGzipFile (not gzip, CRC or length wrong), zlib.error (corrupt deflate data),
# tarfile's errors (a damaged tar inside).
_DAMAGED = (EOFError, gzip.BadGzipFile, zlib.error, tarfile.TarError)


@dataclass
class VerifyReport:
    root: Path
    problems: list[str] = field(default_factory=list)
    files: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``todo release verify --json``)."""
        return {
            "path": str(self.root),
            "ok": self.ok,
            "files": self.files,
            "problems": self.problems,
        }


def safe_extract(archive: Path, target: Path) -> Path:
    """Extract ``archive`` into ``target``, refusing anything that could escape it.

    Raises:
        DamagedArchiveError: the archive is truncated or corrupt.
        ReleaseError: an absolute path, a ``..``, a link, a device or another
            special file, or more than one top-level directory; or the file
            cannot be opened.
    """
    try:
        # Decompress to the end first: tarfile stops at the tar's end marker and would
        # never see a cut-off gzip trailer or a CRC that does not match.
        with gzip.open(archive, "rb") as gz:
            while gz.read(1 << 20):
                pass
        tar = tarfile.open(archive, "r:gz")  # noqa: SIM115 - closed by the with below
    except _DAMAGED as e:
        raise _damaged(archive, e) from None
    except OSError as e:
        raise ReleaseError(f"{archive} is not a readable .tar.gz: {e}") from None
    try:
        with tar:
            return _extract(archive, tar, target)
    except tarfile.FilterError as e:  # the data filter refused a member: not damage
        raise ReleaseError(f"refusing {archive}: {e}") from None
    except _DAMAGED as e:  # sound gzip around a damaged tar
        raise _damaged(archive, e) from None


def _damaged(archive: Path, e: BaseException) -> DamagedArchiveError:
    return DamagedArchiveError(
        f"{archive} is a truncated or damaged .tar.gz ({str(e) or type(e).__name__}); "
        "download or build it again"
    )


def _extract(archive: Path, tar: tarfile.TarFile, target: Path) -> Path:
    members = tar.getmembers()
    tops = set()
    for m in members:
        p = PurePosixPath(m.name)
        if p.is_absolute() or m.name.startswith("/"):
            raise ReleaseError(f"refusing {archive}: {m.name!r} is an absolute path")
        if ".." in p.parts:
            raise ReleaseError(f"refusing {archive}: {m.name!r} climbs out with '..'")
        if m.issym() or m.islnk():
            raise ReleaseError(f"refusing {archive}: {m.name!r} is a link")
        if not (m.isfile() or m.isdir()):
            raise ReleaseError(f"refusing {archive}: {m.name!r} is a device or special file")
        tops.add(p.parts[0])
    if len(tops) != 1:
        raise ReleaseError(f"refusing {archive}: it should hold one directory, not {sorted(tops)}")
    tar.extractall(target, filter="data")
    return target / tops.pop()


def verify_release(path: Path) -> VerifyReport:
    """Check every sha256, the agreement of card, datasheet, Croissant and manifest, and
    the data itself.

    Returns:
        The report: a truncated or damaged archive is one of its problems.

    Raises:
        NoSuchReleaseError: ``path`` is neither a file nor a directory.
        ReleaseError: the archive tries to escape its directory (see :func:`safe_extract`).
    """
    path = Path(path)
    if path.is_file():
        # Extract into a fresh temporary directory, check there, and remove it.
        with tempfile.TemporaryDirectory(prefix="todo-verify-") as tmp:
            try:
                root = safe_extract(path, Path(tmp))
            except DamagedArchiveError as e:  # a problem with the release, like a bad sha256
                return VerifyReport(path, [str(e)])
            report = _verify_tree(root)
        report.root = path
        return report
    if path.is_dir():
        return _verify_tree(path)
    raise NoSuchReleaseError(
        f"no release at {path}: give a NAME-X.Y.Z.tar.gz archive or a NAME-X.Y.Z directory "
        "(`todo release` builds both in dist/)"
    )


def _verify_tree(root: Path) -> VerifyReport:
    report = VerifyReport(root)
    sums = root / "SHA256SUMS"
    if not sums.is_file():
        report.problems.append("SHA256SUMS is missing")
        return report
    listed: dict[str, str] = {}
    for line in sums.read_text(encoding="utf-8").splitlines():
        m = re.fullmatch(r"([0-9a-f]{64})  (.+)", line)
        if not m:
            report.problems.append(f"SHA256SUMS: cannot read line {line!r}")
            continue
        listed[m.group(2)] = m.group(1)
    on_disk = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()} - {
        "SHA256SUMS"
    }
    for rel in sorted(set(listed) - on_disk):
        report.problems.append(f"{rel}: listed in SHA256SUMS but missing")
    for rel in sorted(on_disk - set(listed)):
        report.problems.append(f"{rel}: not listed in SHA256SUMS")
    for rel in sorted(set(listed) & on_disk):
        if sha256_file(root / rel) != listed[rel]:
            report.problems.append(f"{rel}: sha256 differs from SHA256SUMS")
    report.files = len(on_disk)
    for name in METADATA_FILES:
        if not (root / name).is_file():
            report.problems.append(f"{name} is missing")
    if report.problems:
        return report
    _cross_check(root, report)
    from thermal_odometry_cli.dataset.validate import validate_dataset

    for p in validate_dataset(root / DATA_DIR).errors:
        report.problems.append(f"data: {p.where}: {p.message}")
    return report


def _cross_check(root: Path, report: VerifyReport) -> None:
    from thermal_odometry_cli.dataset.schema import Manifest

    manifest = Manifest.read(root / DATA_DIR)
    shard_paths = {f"{DATA_DIR}/{s.path}" for a in manifest.acquisitions for s in a.shards}
    frames = manifest.total_frames
    crois = json.loads((root / "croissant.json").read_text())
    objects = {
        d["contentUrl"]: d.get("sha256")
        for d in crois.get("distribution", [])
        if d.get("@type") == "cr:FileObject"
    }
    for rel in sorted(shard_paths - set(objects)):
        report.problems.append(f"croissant.json does not list {rel}")
    for rel, sha in objects.items():
        if not (root / rel).is_file():
            report.problems.append(f"croissant.json lists {rel}, which is missing")
        elif sha != sha256_file(root / rel):
            report.problems.append(f"croissant.json: sha256 of {rel} differs")
    card = (root / "README.md").read_text(encoding="utf-8")
    in_card = set(re.findall(r"^    - (data/\S+\.parquet)$", card, re.M))
    for rel in sorted(shard_paths - in_card):
        report.problems.append(f"README.md (the card) does not list {rel}")
    if f"Frames: {frames} in {len(manifest.acquisitions)} acquisitions" not in card:
        report.problems.append(f"README.md does not say the manifest's {frames} frames")
    sheet = (root / "DATASHEET.md").read_text(encoding="utf-8")
    if f"{frames} frames in {len(manifest.acquisitions)} acquisitions" not in sheet:
        report.problems.append(f"DATASHEET.md does not say the manifest's {frames} frames")
