"""``todo repair``: bring a dataset left by a crash back to a valid state.

Like ``mcap recover``, it keeps the verified prefix of what is on disk and says
what could not be kept:

- a temporary file of a part (a durable unit being written when the process
  died) is kept if it is complete and verifies, and removed otherwise, its
  frames counted as lost (the count is in its name);
- temporary shards and manifests are removed (their content is still on disk
  in the parts, or in the previous manifest);
- a file that does not verify is moved aside to ``NAME.corrupt``;
- parts already compacted into a shard are removed; the others are compacted;
- the manifest is rebuilt from the shards (each shard carries its
  acquisition's and the dataset's header), keeping what the old manifest knew;
- folds that name an acquisition the dataset no longer holds are removed
  (they cannot be renumbered without changing what each fold means), and the
  report says to run ``todo split``;
- a manifest rebuilt without folds is reported: the folds were lost with an
  unreadable manifest (when it, or a shard's header, shows them), or the
  rebuilt one has none (when an environment could be split).

A folder with no manifest, no temporary manifest and no ``acquisitions/`` is
not a dataset: repair refuses it (exit 1) and creates nothing there.

Exit statuses, as the CLI maps them: 0 nothing lost, 3 frames lost, 1 cannot repair.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import os
import shlex
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from thermal_odometry_cli.dataset.files import (
    WRITER_LOCK_FILE,
    fsync_dir,
    lock_acquisition,
    manifest_lock,
    remove_durably,
    sha256_file,
    unlock_acquisition,
    write_manifest,
)
from thermal_odometry_cli.dataset.schema import (
    ACQUISITION_ID_RE,
    ACQUISITIONS_DIR,
    CORRUPT_SUFFIX,
    MANIFEST_FILE,
    MANIFEST_LOCK_FILE,
    PART_RE,
    SHARD_RE,
    TEMP_RE,
    AcquisitionRecord,
    Manifest,
    SensorConfig,
    ShardRecord,
    acquisition_dir,
    has_dataset_files,
)
from thermal_odometry_cli.errors import DatasetError, ManifestError, RepairError, ShardError

log = logging.getLogger(__name__)


@dataclass
class RepairReport:
    """What ``repair`` did.

    Attributes:
        actions: One line per change made, in order.
        lost_frames: Frames that were on disk (or listed) and could not be kept.
        lost_unknown: Files of unknown frame count could not be kept.
        acquisitions: Acquisitions in the repaired manifest.
        frames: Frames in the repaired manifest.
        has_manifest: False when there was nothing to make a dataset from (no
            frame was ever written: a crash before the first manifest), so
            that after cleaning up there is still no manifest.
    """

    actions: list[str] = field(default_factory=list)
    lost_frames: int = 0
    lost_unknown: int = 0
    acquisitions: int = 0
    frames: int = 0
    has_manifest: bool = True

    @property
    def lost_anything(self) -> bool:
        return self.lost_frames > 0 or self.lost_unknown > 0

    @property
    def exit_code(self) -> int:
        return 3 if self.lost_anything else 0


@dataclass
class _Found:
    path: Path
    kind: str  # "part" or "shard"
    first: int
    last: int
    frames: int
    acquisition: dict[str, Any]
    dataset: dict[str, Any]


def repair_dataset(root: Path) -> RepairReport:
    """Repair every acquisition of the dataset at ``root`` and rebuild its manifest.

    Raises:
        RepairError: when it cannot repair (no such directory, a folder that is
            not a dataset, no manifest and no readable shard to rebuild it
            from, conflicting files, a writer still running).
    """
    return _repair(Path(root), only=None, locked=frozenset(), keep_empty=False)


def recover_acquisition(
    root: Path, acquisition_id: str, *, keep_empty: bool = False
) -> RepairReport:
    """Repair one acquisition whose writer lock the caller holds (used by resume).

    Args:
        keep_empty: Keep it in the manifest even if it holds no frame (so that
            it can be resumed).
    """
    return _repair(
        Path(root), only={acquisition_id}, locked=frozenset({acquisition_id}), keep_empty=keep_empty
    )


def _repair(
    root: Path, only: set[str] | None, locked: frozenset[str], keep_empty: bool
) -> RepairReport:
    if not root.is_dir():
        raise RepairError(f"cannot repair {root}: no such directory")
    if not has_dataset_files(root):  # checked before the lock, which would create a file
        raise RepairError(
            f"cannot repair {root}: it is not a dataset (no {MANIFEST_FILE}, no "
            f"{ACQUISITIONS_DIR}/), so repair changed nothing; pass --data DIR, or create "
            "one with `todo simulate` or `todo record`"
        )
    report = RepairReport()
    # The whole repair holds the manifest lock, so no writer creates or closes an
    # acquisition (or has a manifest write in flight) meanwhile.
    with manifest_lock(root):
        before, manifest, lost_folds = _read_or_recover_manifest(root, report)
        rebuilt = False
        acq_root = root / ACQUISITIONS_DIR
        dir_ids = (
            sorted(p.name for p in acq_root.iterdir() if p.is_dir()) if acq_root.is_dir() else []
        )
        listed = {a.id: a for a in manifest.acquisitions} if manifest else {}
        ids = [a for a in listed if only is None or a in only]
        ids += [d for d in dir_ids if d not in listed and (only is None or d in only)]

        found: dict[str, list[_Found]] = {}
        records: dict[str, AcquisitionRecord | None] = {}
        with contextlib.ExitStack() as stack:
            for acq_id in ids:
                adir = acquisition_dir(root, acq_id)
                if acq_id not in locked and adir.is_dir():
                    stack.enter_context(_writer_lock(adir))
                found[acq_id] = _scan(root, acq_id, listed.get(acq_id), report)
            if manifest is None:
                if not any(found.values()):
                    return _nothing_recorded(root, report)
                manifest = _manifest_from_files(root, found)
                rebuilt = True
            superseded: list[Path] = []
            for acq_id in ids:
                records[acq_id], dead = _rebuild(
                    root, manifest, acq_id, listed.get(acq_id), found[acq_id], report, keep_empty
                )
                superseded += dead
            current = manifest
            for acq_id, rec in records.items():
                current = (
                    current.without_acquisition(acq_id)
                    if rec is None
                    else current.with_acquisition(rec)
                )
            if before is None:  # the manifest was unreadable or missing
                lost_folds = lost_folds or manifest.folds  # the shards' headers may hold them
            current, folds_note = _without_stale_folds(current)
            lost_note = None
            if before is None and not current.folds:
                lost_note = _lost_folds_note(root, current, lost_folds, rebuilt)
                if lost_note is not None:
                    folds_note = None  # the folds of a lost manifest: one note says it
            if before is None or current.to_dict() != before.to_dict():
                if not report.actions and folds_note is None:
                    report.actions.append(_describe_change(before, current))
                report.actions += [n for n in (folds_note, lost_note) if n is not None]
                write_manifest(root, current)
            remove_durably(superseded)
        # After the writer locks are released (their files removed): drop emptied directories.
        for acq_id in ids:
            adir = acquisition_dir(root, acq_id)
            if records[acq_id] is None and adir.is_dir() and not any(adir.iterdir()):
                adir.rmdir()
                report.actions.append(f"removed empty {adir.relative_to(root).as_posix()}")
    report.acquisitions = len(current.acquisitions)
    report.frames = current.total_frames
    return report


def _read_or_recover_manifest(
    root: Path, report: RepairReport
) -> tuple[Manifest | None, Manifest | None, Mapping[str, Any] | None]:
    """The manifest as found (None if unusable), the one to repair from, and the
    folds of an unreadable manifest (when it still shows them).

    A temporary manifest left by a crash is promoted if it is complete and the
    real one is missing; otherwise it is removed.
    """
    path = root / MANIFEST_FILE
    before: Manifest | None = None
    lost_folds: Mapping[str, Any] | None = None
    try:
        before = Manifest.read(root)
    except ManifestError as e:
        if path.exists():
            lost_folds = _folds_of_unreadable(path)
            aside = path.with_name(MANIFEST_FILE + CORRUPT_SUFFIX)
            os.replace(path, aside)
            report.actions.append(f"moved unreadable manifest aside to {aside.name} ({e})")
    manifest = before
    for tmp in sorted(root.glob(MANIFEST_FILE + ".*.tmp")):
        if not tmp.is_file():
            continue
        if manifest is None:
            try:
                manifest = Manifest.from_dict(json.loads(tmp.read_text(encoding="utf-8")))
            except (ManifestError, ValueError, UnicodeDecodeError, RecursionError):
                pass
            else:
                os.replace(tmp, path)
                report.actions.append(f"kept complete {tmp.name} as {MANIFEST_FILE}")
                continue
        tmp.unlink()
        report.actions.append(f"removed leftover {tmp.name}")
    fsync_dir(root)
    return before, manifest, lost_folds


def _folds_of_unreadable(path: Path) -> Mapping[str, Any] | None:
    """The folds an unreadable manifest still shows, if it parses as (lax) JSON.

    Python's ``json`` reads the ``NaN`` that makes a manifest invalid; an empty
    or truncated file shows nothing (and whether it had folds cannot be told).
    """
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        return None
    folds = data.get("folds") if isinstance(data, dict) else None
    if isinstance(folds, dict) and folds.get("folds"):
        return folds
    return None


def _lost_folds_note(
    root: Path, manifest: Manifest, lost: Mapping[str, Any] | None, rebuilt: bool
) -> str | None:
    """What to say when the manifest repair rebuilt has no folds.

    That the folds were lost with the manifest, when the unreadable manifest
    (or the shards' headers) showed some; else, for a manifest rebuilt from
    the shards, that it has none, when an environment has the 2 acquisitions
    folds need. Otherwise nothing.
    """
    envs = Counter(a.environment for a in manifest.acquisitions)
    if lost:  # split them as they were split
        test_env = str(lost.get("test_environment") or "garden")
    else:
        test_env = "garden"  # `todo split`'s default, else the first that can be split
        if envs[test_env] < 2:
            test_env = next((e for e, n in envs.items() if n >= 2), test_env)
    split = f"todo split --data {shlex.quote(str(root))}"
    if test_env != "garden":
        split += f" --test-env {shlex.quote(test_env)}"
    if lost:
        return (
            f"the folds were lost with the manifest; run `{split}` to write them again "
            "(fold k holds out the same acquisition as before)"
        )
    if rebuilt and envs[test_env] >= 2:
        return f"the rebuilt {MANIFEST_FILE} has no folds; run `{split}` to write them"
    return None


def _nothing_recorded(root: Path, report: RepairReport) -> RepairReport:
    """No manifest and no frame anywhere: a crash before the first manifest was written.

    Only todo's own leftovers (writer locks, temporary files, the directories
    they emptied) are removed; every other file is kept, and the report says so.
    """
    acq_root = root / ACQUISITIONS_DIR
    leftovers = [p for p in sorted(acq_root.glob("*/*")) if p.is_file()]
    if any(not (p.name == WRITER_LOCK_FILE or TEMP_RE.match(p.name)) for p in leftovers):
        raise RepairError(
            f"cannot repair {root}: there is no readable manifest and no readable shard to "
            "rebuild it from"
        )
    removed = []
    for p in leftovers:
        p.unlink()
        removed.append(p.relative_to(root).as_posix())
    for d in [*sorted(acq_root.glob("*")), acq_root]:
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()
            removed.append(d.relative_to(root).as_posix() + "/")
    kept = [p for p in root.iterdir() if p.name != MANIFEST_LOCK_FILE]
    what = f"removed todo's leftovers ({', '.join(removed)})" if removed else "removed nothing"
    if kept:
        what += f" and kept the {len(kept)} other file(s) and folder(s) in it"
    report.actions.append(
        f"no frame was ever written to {root} (a crash before its first manifest), so it "
        f"is not a dataset yet: {what}; record or simulate into it again"
    )
    report.has_manifest = False
    return report


def _without_stale_folds(manifest: Manifest) -> tuple[Manifest, str | None]:
    """Remove the folds if they name an acquisition the manifest no longer lists.

    Renumbering the folds would change what fold k means (runs trained for it
    would then be evaluated on another acquisition), so they are removed and
    the user is told to run ``todo split``. Folds that cannot be read are left
    for ``todo validate`` to report.
    """
    from thermal_odometry_cli.dataset.split import unknown_acquisitions

    try:
        unknown = unknown_acquisitions(manifest)
    except DatasetError:
        return manifest, None
    if not unknown:
        return manifest, None
    gone = sorted({i for ids in unknown.values() for i in ids})
    return replace(manifest, folds=None), (
        f"removed the folds from {MANIFEST_FILE}: they name {', '.join(gone)}, which the "
        "dataset no longer holds; run `todo split` to write new ones (runs trained on the "
        "old folds saw other data)"
    )


def _describe_change(before: Manifest | None, after: Manifest) -> str:
    if before is None:
        return f"rebuilt {MANIFEST_FILE} from the shards"
    old = {a.id: a for a in before.acquisitions}
    changed = [
        f"{a.id} ({old[a.id].frames} -> {a.frames} frames)" if a.id in old else f"{a.id} (new)"
        for a in after.acquisitions
        if a.id not in old or old[a.id] != a
    ]
    gone = [i for i in old if i not in {a.id for a in after.acquisitions}]
    what = ", ".join(changed + [f"{i} (dropped)" for i in gone]) or "its layout"
    return f"rewrote {MANIFEST_FILE} to match the files: {what}"


@contextlib.contextmanager
def _writer_lock(adir: Path) -> Iterator[None]:
    try:
        f = lock_acquisition(adir)
    except DatasetError as e:
        raise RepairError(f"cannot repair: {e}") from None
    try:
        yield
    finally:
        unlock_acquisition(adir, f)


def _scan(
    root: Path, acq_id: str, record: AcquisitionRecord | None, report: RepairReport
) -> list[_Found]:
    """Sort out one acquisition directory's files; return the verified ones."""
    from thermal_odometry_cli.dataset.shards import read_verified

    adir = acquisition_dir(root, acq_id)
    if not adir.is_dir():
        return []
    listed_frames = {Path(s.path).name: s.frames for s in record.shards} if record else {}
    out: list[_Found] = []
    for p in sorted(adir.iterdir()):
        if not p.is_file():
            continue  # not ours: validate lists it, repair leaves it alone
        rel = p.relative_to(root).as_posix()
        m = TEMP_RE.match(p.name)
        if m:
            final, frames = p.with_name(m.group("name")), int(m.group("frames"))
            if PART_RE.match(final.name) and not final.exists():
                try:
                    read_verified(p)
                except ShardError:
                    p.unlink()
                    report.lost_frames += frames
                    report.actions.append(f"removed partial {rel}: {frames} frames lost")
                    continue
                os.replace(p, final)
                fsync_dir(adir)
                report.actions.append(f"kept complete {rel} as {final.name}")
                p = final
            else:
                p.unlink()
                report.actions.append(f"removed leftover {rel} (its frames are in other files)")
                continue
        if not (PART_RE.match(p.name) or SHARD_RE.match(p.name)):
            continue
        try:
            meta, _ = read_verified(p)
            if meta.acquisition.get("id") != acq_id:
                raise ShardError(f"{p} belongs to acquisition {meta.acquisition.get('id')!r}")
        except ShardError as e:
            aside = p.with_name(p.name + CORRUPT_SUFFIX)
            os.replace(p, aside)
            if p.name in listed_frames:
                report.lost_frames += listed_frames[p.name]
            else:
                report.lost_unknown += 1
            report.actions.append(f"moved {rel} aside to {aside.name}: {e}")
            continue
        out.append(
            _Found(
                p,
                meta.kind,
                meta.first_index,
                meta.last_index,
                meta.frames,
                meta.acquisition,
                meta.dataset,
            )
        )
    fsync_dir(adir)  # the renames and removals above, made durable
    return out


def _manifest_from_files(root: Path, found: dict[str, list[_Found]]) -> Manifest:
    for files in found.values():
        for f in files:
            d = dict(f.dataset)
            try:
                return Manifest.from_dict(
                    {
                        **d,
                        "sensor": SensorConfig.from_dict(d["sensor"]).to_dict(),
                        "acquisitions": [],
                    }
                )
            except (ManifestError, KeyError):
                continue
    raise RepairError(
        f"cannot repair {root}: there is no readable manifest and no readable shard to "
        "rebuild it from"
    )


def _rebuild(
    root: Path,
    manifest: Manifest,
    acq_id: str,
    record: AcquisitionRecord | None,
    files: list[_Found],
    report: RepairReport,
    keep_empty: bool = False,
) -> tuple[AcquisitionRecord | None, list[Path]]:
    """The acquisition's new record, and the files to delete once it is written."""
    from thermal_odometry_cli.dataset.shards import SHARD_FRAMES, compact, next_shard_seq

    shards = sorted((f for f in files if f.kind == "shard"), key=lambda f: f.first)
    parts = sorted((f for f in files if f.kind == "part"), key=lambda f: f.first)
    dead = [p for p in parts if any(s.first <= p.first and p.last <= s.last for s in shards)]
    live = [p for p in parts if p not in dead]
    for p in dead:
        report.actions.append(
            f"removing {p.path.relative_to(root).as_posix()} (already in a shard)"
        )
    ordered = sorted(shards + live, key=lambda f: f.first)
    for a, b in itertools.pairwise(ordered):
        if b.first <= a.last:
            raise RepairError(
                f"cannot repair {acq_id}: {a.path.name} and {b.path.name} hold overlapping "
                "frames; move the wrong one out of the dataset and run repair again"
            )
    # Frames the manifest listed whose file is gone altogether.
    if record is not None:
        on_disk = {f.path.name for f in files}
        for s in record.shards:
            name = Path(s.path).name
            if name not in on_disk and not (root / (s.path + CORRUPT_SUFFIX)).exists():
                report.lost_frames += s.frames
                report.actions.append(f"{s.path} is missing: {s.frames} frames lost")

    if not ordered:
        if record is not None and keep_empty:
            return replace(record, status="closed", shards=(), frames=0), [p.path for p in dead]
        if record is not None:
            report.actions.append(f"removed {acq_id} from the manifest: it holds no frames")
        return None, [p.path for p in dead]

    if record is None:
        header = dict(files[0].acquisition)
        if not ACQUISITION_ID_RE.match(acq_id):
            raise RepairError(f"cannot repair: {acq_id!r} is not an acquisition id")
        record = AcquisitionRecord(
            id=acq_id,
            environment=header.get("environment", acq_id.rsplit("-", 1)[0]),
            index=int(header.get("index", acq_id.rsplit("-", 1)[-1])),
            speeds_dps=tuple(header.get("speeds_dps", ())),
            max_speed_dps=float(header.get("max_speed_dps", 200.0)),
            started_utc=header.get("started_utc"),
            source=header.get("source", "recorded"),
        )
        report.actions.append(f"added {acq_id} to the manifest from its shards")
    listed = record
    record = replace(record, shards=(), frames=0)

    new_shards = compact(
        root,
        record,
        manifest,
        [p.path for p in live],
        first_seq=next_shard_seq(acquisition_dir(root, acq_id)),
        shard_frames=SHARD_FRAMES,
    )
    if live:
        report.actions.append(
            f"compacted {len(live)} part(s) of {acq_id} into {len(new_shards)} shard(s)"
        )
    old_sha = {Path(s.path).name: s.sha256 for s in (listed.shards if listed else ())}
    shard_records = [
        ShardRecord(
            path=s.path.relative_to(root).as_posix(),
            frames=s.frames,
            first_index=s.first,
            last_index=s.last,
            sha256=sha256_file(s.path),
            bytes=s.path.stat().st_size,
        )
        for s in shards
    ]
    for r in shard_records:
        name = Path(r.path).name
        if name in old_sha and old_sha[name] != r.sha256:
            report.actions.append(
                f"re-hashed {r.path}: it verifies, but its sha256 was not the listed one"
            )
    all_shards = tuple(sorted(shard_records + new_shards, key=lambda s: s.first_index))
    rebuilt = replace(
        record, status="closed", shards=all_shards, frames=sum(s.frames for s in all_shards)
    )
    return rebuilt, [p.path for p in dead + live]
