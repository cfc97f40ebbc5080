"""Durable file operations: atomic writes, directory fsync, hashing, the locks.

A file becomes visible under its final name only when it is complete: it is
written under a temporary name in the same directory, fsynced, renamed with
``os.replace`` and the directory is fsynced. A crash at any instant leaves
either the old file, or the new one, plus perhaps a temporary file that
``todo repair`` removes.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

from thermal_odometry_cli.dataset.schema import (
    MANIFEST_FILE,
    MANIFEST_LOCK_FILE,
    Manifest,
    temp_name,
)
from thermal_odometry_cli.errors import DatasetError

try:  # POSIX advisory locks; Windows has none, and there a single writer is assumed.
    import fcntl
except ImportError:  # pragma: no cover - exercised on Windows only
    fcntl = None  # type: ignore[assignment]

WRITER_LOCK_FILE = ".writer.lock"
"""In an acquisition's directory, locked by the process writing it (:func:`lock_acquisition`)."""


def fsync_dir(path: Path) -> None:
    """Make a rename or unlink inside ``path`` durable."""
    if os.name == "nt":  # pragma: no cover - directories cannot be opened on Windows
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[BinaryIO], None], *, frames: int = 0) -> None:
    """Write ``path`` so that it appears only complete.

    Args:
        path: Final path.
        write: Called with a binary file object to fill.
        frames: How many frames the file holds, recorded in the temporary name
            so that a recovery step can count what a partial file lost.
    """
    tmp = path.with_name(temp_name(path.name, frames))
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    """Atomically replace ``path`` with ``text`` (UTF-8)."""
    data = text.encode("utf-8")

    def write(f: BinaryIO) -> None:
        f.write(data)

    atomic_write(path, write)


def remove_durably(paths: list[Path]) -> None:
    """Unlink files (those already gone are skipped) and fsync their directories."""
    dirs = set()
    for p in paths:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
        dirs.add(p.parent)
    for d in dirs:
        fsync_dir(d)


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def manifest_lock(root: Path) -> Iterator[None]:
    """Hold the dataset's manifest lock (so two writers never lose each other's update).

    It creates ``root`` and the lock file when they are missing, as a writer
    starting a new dataset needs; anything that only changes an existing
    dataset checks first that there is one (see :func:`update_manifest`).
    """
    root.mkdir(parents=True, exist_ok=True)
    with open(root / MANIFEST_LOCK_FILE, "a+b") as f:
        if fcntl is not None:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def lock_acquisition(adir: Path) -> BinaryIO:
    """Take an acquisition's writer lock without waiting; refuse if another process holds it.

    The holder keeps the returned file open for as long as it writes, and
    lets go with :func:`unlock_acquisition`, which removes the lock file; so
    after locking we check that the file we locked is still the one on disk,
    and if its holder removed it in between, we lock the new one.

    Args:
        adir: The acquisition's directory (it must exist).

    Returns:
        The open lock file.

    Raises:
        DatasetError: another process holds the lock.
    """
    path = adir / WRITER_LOCK_FILE
    while True:
        f = open(path, "a+b")  # noqa: SIM115 - held for the writer's lifetime
        if fcntl is None:
            return f
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise DatasetError(
                f"{adir} is being written by another process; wait for it to finish"
            ) from None
        try:
            if os.fstat(f.fileno()).st_ino == os.stat(path).st_ino:
                return f
        except FileNotFoundError:
            pass
        f.close()


def unlock_acquisition(adir: Path, lock_file: BinaryIO) -> None:
    """Remove the writer lock file, then let go of the lock.

    In that order, so that whoever locks next checks what it locked (see
    :func:`lock_acquisition`).
    """
    with contextlib.suppress(OSError):
        os.unlink(adir / WRITER_LOCK_FILE)
    lock_file.close()


def write_manifest(root: Path, manifest: Manifest) -> None:
    """Atomically replace the dataset's manifest (call it holding :func:`manifest_lock`)."""
    atomic_write_text(root / MANIFEST_FILE, manifest.to_json())


def update_manifest(root: Path, change: Callable[[Manifest], Manifest]) -> Manifest:
    """Read, change and atomically rewrite the manifest under the lock.

    Returns:
        The manifest as written.

    Raises:
        ManifestError: there is no manifest (then nothing is created: not the
            directory, not the lock), it is invalid, or the new one holds a
            NaN or infinity.
    """
    if not (root / MANIFEST_FILE).is_file():
        Manifest.read(root)  # raises, saying why (no directory, not a dataset, ...)
    with manifest_lock(root):
        new = change(Manifest.read(root))
        write_manifest(root, new)
    return new
