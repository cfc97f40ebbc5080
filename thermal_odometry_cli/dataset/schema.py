"""The on-disk dataset format: path constants, the typed manifest, the frame schema.

The format is written down in ``docs/data-format.md``; this module is its single
source of truth in code. Every path the tools read or write is built from the
constants below, and the manifest is read and written only through
:class:`Manifest`, which checks its values and ignores unknown keys with a
warning (so a newer minor writer does not break an older reader).

This module imports only the standard library and numpy, so that the CLI can
use it without paying for pyarrow; the Arrow schema lives in
:mod:`thermal_odometry_cli.dataset.shards`.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from thermal_odometry_cli.errors import ManifestError
from thermal_odometry_cli.mlx90640 import COLS as COLS
from thermal_odometry_cli.mlx90640 import (
    EEPROM_WORDS,
    RAW_FRAME_WORDS,
    fov_problem,
    reading_pattern_problem,
    refresh_problem,
)
from thermal_odometry_cli.mlx90640 import LENSES_DEG as LENSES_DEG
from thermal_odometry_cli.mlx90640 import PIXEL_MAX_C as PIXEL_MAX_C
from thermal_odometry_cli.mlx90640 import PIXEL_MIN_C as PIXEL_MIN_C
from thermal_odometry_cli.mlx90640 import PIXELS as PIXELS
from thermal_odometry_cli.mlx90640 import REFRESH_RATES_HZ as REFRESH_RATES_HZ
from thermal_odometry_cli.mlx90640 import ROWS as ROWS

log = logging.getLogger(__name__)

# --- format identity -------------------------------------------------------

FORMAT_NAME = "todo-thermal-odometry"
FORMAT_VERSION = 1

# --- paths, all relative to the dataset root -------------------------------

MANIFEST_FILE = "manifest.json"
MANIFEST_LOCK_FILE = ".manifest.lock"
ACQUISITIONS_DIR = "acquisitions"
ACQUISITION_DIR = ACQUISITIONS_DIR + "/{acquisition_id}"
# A part holds one durable unit (<= 1 s of frames) written while recording.
PART_FILE = "part-{first_index:08d}.parquet"
# A shard is what parts are compacted into when an acquisition is closed.
SHARD_FILE = "shard-{seq:04d}.parquet"
# Files are written under a temporary name and renamed into place when complete.
# The frame count in the name lets `todo repair` say how many frames a partial
# file held even when it cannot be read.
TEMP_FILE = "{name}.{frames}.tmp"
CORRUPT_SUFFIX = ".corrupt"
ACQUISITION_ID = "{environment}-{index:02d}"

PART_RE = re.compile(r"^part-(\d{8})\.parquet$")
SHARD_RE = re.compile(r"^shard-(\d{4})\.parquet$")
TEMP_RE = re.compile(r"^(?P<name>.+)\.(?P<frames>\d+)\.tmp$")
ACQUISITION_ID_RE = re.compile(r"^[a-z][a-z0-9_]*-\d{2,}$")

# --- the sensor's frame ----------------------------------------------------
# ROWS, COLS, PIXELS, PIXEL_MIN_C and PIXEL_MAX_C are the MLX90640's, from mlx90640.py.

PIXEL_SCALE = 100  # stored value = degC x 100, as the GY-MCU90640 sends it

ENVIRONMENTS: tuple[str, ...] = ("lab", "dining", "kitchen", "garden")
"""The paper's four environments, in the order of its Table 1."""

ENVIRONMENT_TITLES = {
    "lab": "laboratory",
    "dining": "dining place",
    "kitchen": "kitchen",
    "garden": "garden",
}

UNITS: dict[str, str] = {
    "pixels": "centi-degC (int16, degC x 100), row-major 24x32, top-left origin",
    "sensor_temp": "centi-degC (int16)",
    "timestamp_ns": "ns since the Unix epoch, host clock at frame arrival",
    "speed_dps": "deg/s, positive = counter-clockwise seen from above",
    "angle_deg": "deg, servo angle",
}

AcquisitionStatus = Literal["recording", "closed"]
ACQUISITION_STATUSES = ("recording", "closed")
NO_SEGMENT = -1
RAW_SHAPE = (2, RAW_FRAME_WORDS)
"""A frame's raw words from a bare sensor: its two subpages."""
"""Segment id of frames taken during acceleration or reversal."""


def has_dataset_files(root: Path) -> bool:
    """Whether ``root`` holds anything a todo dataset writes besides its lock.

    That is a manifest, a temporary manifest, or an acquisitions directory. A
    folder without any of them is not a dataset (a lone ``.manifest.lock`` is
    not enough: taking the lock is the first thing a writer does), and no
    command but ``simulate`` and ``record`` may write into it, and they only
    when it holds nothing else (the writer checks before taking the lock).
    """
    root = Path(root)
    return (
        (root / MANIFEST_FILE).exists()
        or (root / ACQUISITIONS_DIR).is_dir()
        or any(root.glob(TEMP_FILE.format(name=MANIFEST_FILE, frames="*")))
    )


def acquisition_dir(root: Path, acquisition_id: str) -> Path:
    """The directory holding one acquisition's shards."""
    return root / ACQUISITION_DIR.format(acquisition_id=acquisition_id)


def temp_name(name: str, frames: int) -> str:
    """The temporary name a file is written under before it is renamed to ``name``."""
    return TEMP_FILE.format(name=name, frames=frames)


# --- strict JSON -----------------------------------------------------------


def _non_finite(value: Any, where: str) -> tuple[str, float] | None:
    """The path and value of the first NaN or infinite number in ``value``, if any."""
    if isinstance(value, float):
        return None if math.isfinite(value) else (where, value)
    items: Any = ()
    if isinstance(value, Mapping):
        items = ((f"{where}.{k}" if where else str(k), v) for k, v in value.items())
    elif isinstance(value, list | tuple):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(value))
    for path, v in items:
        found = _non_finite(v, path)
        if found is not None:
            return found
    return None


def require_finite(value: Any, what: str) -> None:
    """Refuse a NaN or infinite number anywhere in ``value``: JSON has none.

    Args:
        value: A JSON-like object (dicts, lists, numbers, strings).
        what: What it is, for the message (``manifest``, ``metadata``).

    Raises:
        ManifestError: naming the field, e.g. ``simulator.sensor.noise_scale``.
    """
    try:
        found = _non_finite(value, "")
    except RecursionError:
        raise ManifestError(f"{what}: nested too deeply") from None
    if found is not None:
        path, v = found
        raise ManifestError(
            f"{what}: {path or 'the value'} is {v!r}, and JSON has no NaN or infinity "
            "(give it a finite number)"
        )


def strict_json_dumps(value: Any, what: str, **kw: Any) -> str:
    """``json.dumps`` that writes strict JSON (``allow_nan=False``).

    Raises:
        ManifestError: ``value`` holds a NaN or infinity (naming the field).
    """
    require_finite(value, what)
    return json.dumps(value, allow_nan=False, **kw)


# --- typed manifest --------------------------------------------------------


def _known(cls: type, data: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Keep the keys ``cls`` knows; warn once about each unknown one."""
    if not isinstance(data, Mapping):
        raise ManifestError(f"{where}: expected an object, got {type(data).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        log.warning("%s: ignoring unknown key(s) %s", where, ", ".join(unknown))
    return {k: v for k, v in data.items() if k in names}


def _require(cond: bool, where: str, message: str) -> None:
    if not cond:
        raise ManifestError(f"{where}: {message}")


def _require_fact(problem: str | None, where: str) -> None:
    """Refuse a setting the MLX90640 does not have (``problem`` from ``mlx90640.py``)."""
    if problem is not None:
        raise ManifestError(f"{where}: {problem}")


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: object) -> bool:
    return (isinstance(v, int | float) and not isinstance(v, bool)) and math.isfinite(v)


@dataclass(frozen=True)
class SensorConfig:
    """How the camera was set up; one per dataset (all acquisitions share it).

    Attributes:
        model: Sensor chip.
        board: Readout board.
        rows, cols: Frame size in pixels.
        fov_deg: Lens field of view (horizontal, vertical) in degrees.
        refresh_hz: The MLX90640 refresh setting (per subpage).
        fps: Full frames per second (half the refresh setting).
        reading_pattern: ``chess`` (factory default) or ``interleaved``.
        emissivity: Emissivity the board was set to.
        eeprom: A bare sensor's 832 EEPROM words, the calibration its raw words
            (the shards' optional ``raw_words`` column) are turned into degC with;
            None for a board that calibrates the sensor itself.
    """

    model: str = "MLX90640"
    board: str = "GY-MCU90640"
    rows: int = ROWS
    cols: int = COLS
    fov_deg: tuple[float, float] = LENSES_DEG["BAB"]
    refresh_hz: float = 16.0
    fps: float = 8.0
    reading_pattern: str = "chess"
    emissivity: float = 0.95
    eeprom: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        where = "sensor"
        _require(
            (self.rows, self.cols) == (ROWS, COLS),
            where,
            f"frame size must be {ROWS}x{COLS}, got {self.rows}x{self.cols}",
        )
        _require_fact(fov_problem(self.fov_deg), where)
        fov = tuple(self.fov_deg)
        object.__setattr__(self, "fov_deg", (float(fov[0]), float(fov[1])))
        _require_fact(refresh_problem(self.refresh_hz), where)
        _require(
            _is_number(self.fps) and 0 < self.fps <= self.refresh_hz,
            where,
            f"fps must be in (0, refresh_hz={self.refresh_hz}], got {self.fps!r}",
        )
        _require_fact(reading_pattern_problem(self.reading_pattern), where)
        _require(
            _is_number(self.emissivity) and 0 < self.emissivity <= 1,
            where,
            f"emissivity must be in (0, 1], got {self.emissivity!r}",
        )
        if self.eeprom is not None:
            words = tuple(self.eeprom)
            _require(
                len(words) == EEPROM_WORDS
                and all(isinstance(w, int) and 0 <= w <= 0xFFFF for w in words),
                where,
                f"eeprom must be {EEPROM_WORDS} words in 0..65535",
            )
            object.__setattr__(self, "eeprom", words)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["fov_deg"] = list(self.fov_deg)
        if self.eeprom is None:
            del d["eeprom"]  # a board's dataset, as before bare sensors
        else:
            d["eeprom"] = list(self.eeprom)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SensorConfig:
        kw = _known(cls, data, "sensor")
        for key in ("fov_deg", "eeprom"):
            if key in kw and isinstance(kw[key], list):
                kw[key] = tuple(kw[key])
        try:
            return cls(**kw)
        except TypeError as e:  # a value of the wrong type reached a comparison
            raise ManifestError(f"sensor: {e}") from None


@dataclass(frozen=True)
class ShardRecord:
    """One Parquet file of an acquisition, as the manifest lists it.

    Attributes:
        path: Path relative to the dataset root, with ``/`` separators.
        frames: Number of rows (frames).
        first_index, last_index: Frame indices of its first and last row.
        sha256: Hex digest of the file's bytes.
        bytes: File size.
    """

    path: str
    frames: int
    first_index: int
    last_index: int
    sha256: str
    bytes: int

    def __post_init__(self) -> None:
        where = f"shard {self.path!r}"
        _require(
            isinstance(self.path, str)
            and bool(self.path)
            and not self.path.startswith("/")
            and ".." not in self.path.split("/")
            and "\\" not in self.path
            and "\x00" not in self.path,
            where,
            "path must be relative to the dataset root, with / separators",
        )
        _require(
            _is_int(self.frames) and self.frames > 0, where, "frames must be a positive integer"
        )
        _require(
            _is_int(self.first_index) and _is_int(self.last_index),
            where,
            "first_index and last_index must be integers",
        )
        _require(
            self.last_index >= self.first_index,
            where,
            "last_index is before first_index",
        )
        _require(
            isinstance(self.sha256, str) and re.fullmatch(r"[0-9a-f]{64}", self.sha256) is not None,
            where,
            "sha256 must be 64 lowercase hex digits",
        )
        _require(_is_int(self.bytes) and self.bytes > 0, where, "bytes must be positive")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "shard") -> ShardRecord:
        try:
            return cls(**_known(cls, data, where))
        except TypeError as e:
            raise ManifestError(f"{where}: {e}") from None


@dataclass(frozen=True)
class AcquisitionRecord:
    """One acquisition (one recording session in one place).

    Attributes:
        id: ``{environment}-{index:02d}``, unique in the dataset.
        environment: One of the dataset's environments.
        index: 1-based index among the acquisitions of its environment.
        status: ``recording`` while a writer has it open (or after a crash),
            ``closed`` when every frame is in a listed shard.
        frames: Number of frames in its shards.
        speeds_dps: The speed schedule it was swept through (magnitudes).
        max_speed_dps: The largest |label| a frame may carry.
        started_utc: When recording started (ISO 8601), if known.
        source: ``recorded`` or ``simulated``.
        shards: Its files, in frame order.
    """

    id: str
    environment: str
    index: int
    status: AcquisitionStatus = "recording"
    frames: int = 0
    speeds_dps: tuple[float, ...] = ()
    max_speed_dps: float = 200.0
    started_utc: str | None = None
    source: str = "recorded"
    shards: tuple[ShardRecord, ...] = ()

    def __post_init__(self) -> None:
        where = f"acquisition {self.id!r}"
        _require(
            isinstance(self.id, str) and ACQUISITION_ID_RE.match(self.id) is not None,
            where,
            "id must look like 'garden-01' (environment, dash, two or more digits)",
        )
        _require(
            isinstance(self.environment, str) and bool(self.environment),
            where,
            "environment must be a non-empty string",
        )
        _require(_is_int(self.index) and self.index >= 1, where, "index must be >= 1")
        _require(
            self.id == ACQUISITION_ID.format(environment=self.environment, index=self.index),
            where,
            f"id must be {{environment}}-{{index:02d}}, i.e. "
            f"{ACQUISITION_ID.format(environment=self.environment, index=self.index)!r}",
        )
        _require(
            self.status in ACQUISITION_STATUSES,
            where,
            f"status must be one of {ACQUISITION_STATUSES}, got {self.status!r}",
        )
        _require(_is_int(self.frames) and self.frames >= 0, where, "frames must be >= 0")
        speeds = tuple(self.speeds_dps)
        _require(
            all(_is_number(s) and s > 0 for s in speeds),
            where,
            "speeds_dps must be positive numbers",
        )
        object.__setattr__(self, "speeds_dps", tuple(float(s) for s in speeds))
        _require(
            _is_number(self.max_speed_dps) and self.max_speed_dps > 0,
            where,
            "max_speed_dps must be a positive number",
        )
        _require(
            all(s <= self.max_speed_dps for s in self.speeds_dps),
            where,
            "a scheduled speed exceeds max_speed_dps",
        )
        _require(
            self.source in ("recorded", "simulated"),
            where,
            "source must be 'recorded' or 'simulated'",
        )
        _require(
            sum(s.frames for s in self.shards) == self.frames,
            where,
            f"frames={self.frames} but its shards hold {sum(s.frames for s in self.shards)}",
        )

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["speeds_dps"] = list(self.speeds_dps)
        d["shards"] = [s.to_dict() for s in self.shards]
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AcquisitionRecord:
        where = f"acquisition {data.get('id', '?')!r}" if isinstance(data, Mapping) else "acq"
        kw = _known(cls, data, where)
        shards = kw.get("shards", ())
        _require(isinstance(shards, list | tuple), where, "shards must be a list")
        kw["shards"] = tuple(ShardRecord.from_dict(s, f"{where} shard") for s in shards)
        speeds = kw.get("speeds_dps", ())
        _require(isinstance(speeds, list | tuple), where, "speeds_dps must be a list")
        kw["speeds_dps"] = tuple(speeds)
        try:
            return cls(**kw)
        except TypeError as e:
            raise ManifestError(f"{where}: {e}") from None


PHYSICS_WORDS = {
    "realistic": (
        "realistic physics: a drawn lens projection and distortion, pointing error, mounting "
        "tilt and axis offset (parallax), residual non-uniformity, stripes and chess pattern, "
        "an RC frame clock, the servo's scale error, deadband and backlash"
    ),
    "ideal": (
        "ideal physics: equal-angle pixels and a camera turning about its optical centre, "
        "so a rotation is an exact image shift"
    ),
}
"""What each of the simulator's physics is, in words (docs/simulator.md)."""


@dataclass(frozen=True)
class Manifest:
    """The dataset manifest (``manifest.json``): what the dataset holds.

    Attributes:
        format: Always :data:`FORMAT_NAME`.
        format_version: The format version the files follow.
        sensor: The camera settings every acquisition shares.
        environments: Environment names acquisitions may use.
        acquisitions: Every acquisition, in the order they were created.
        units: Units of the stored columns (informative, fixed by the format).
        simulated: True when the frames come from the simulated rig.
        simulator: The simulator's parameters and seed, when simulated.
        created_utc: When the dataset was created.
        software: The package and version that created it.
        folds: The evaluation folds written by ``todo split``:
            ``{"test_environment": ..., "folds": [{"fold": k, "test": [...],
            "train": [...]}, ...]}``.
        extra: Top-level keys this version does not know (written by a newer
            todo), kept as they are so that rewriting the manifest loses nothing.
    """

    sensor: SensorConfig = field(default_factory=SensorConfig)
    environments: tuple[str, ...] = ENVIRONMENTS
    acquisitions: tuple[AcquisitionRecord, ...] = ()
    format: str = FORMAT_NAME
    format_version: int = FORMAT_VERSION
    units: Mapping[str, str] = field(default_factory=lambda: dict(UNITS))
    simulated: bool = False
    simulator: Mapping[str, Any] | None = None
    created_utc: str | None = None
    software: str | None = None
    folds: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def physics(self) -> str | None:
        """Which physics the simulator made the data with (``realistic`` or ``ideal``;
        simulations made before the choice existed are ``ideal``), None for recorded data."""
        if not self.simulated:
            return None
        record = self.simulator or {}
        return str(record.get("physics", "ideal"))

    @property
    def physics_words(self) -> str | None:
        """One line on what :attr:`physics` means, for cards and summaries."""
        return PHYSICS_WORDS.get(self.physics or "")

    def __post_init__(self) -> None:
        _require(self.format == FORMAT_NAME, "manifest", f"format must be {FORMAT_NAME!r}")
        _require(
            _is_int(self.format_version) and self.format_version == FORMAT_VERSION,
            "manifest",
            f"format_version {self.format_version!r} is not supported "
            f"(this todo reads version {FORMAT_VERSION})",
        )
        envs = tuple(self.environments)
        _require(
            all(isinstance(e, str) and re.fullmatch(r"[a-z][a-z0-9_]*", e) for e in envs)
            and len(set(envs)) == len(envs)
            and len(envs) > 0,
            "manifest",
            "environments must be distinct lowercase names",
        )
        object.__setattr__(self, "environments", envs)
        object.__setattr__(self, "acquisitions", tuple(self.acquisitions))
        _require(isinstance(self.simulated, bool), "manifest", "simulated must be true or false")
        _require(
            isinstance(self.units, Mapping)
            and all(isinstance(k, str) and isinstance(v, str) for k, v in self.units.items()),
            "manifest",
            "units must map column names to strings",
        )
        _require(
            self.simulator is None or isinstance(self.simulator, Mapping),
            "manifest",
            "simulator must be an object or null",
        )
        for name in ("created_utc", "software"):
            value = getattr(self, name)
            _require(
                value is None or isinstance(value, str), "manifest", f"{name} must be a string"
            )
        _require(isinstance(self.extra, Mapping), "manifest", "extra must be an object")
        _require(
            self.folds is None or isinstance(self.folds, Mapping),
            "manifest",
            "folds must be an object or absent",
        )

    # -- lookups --

    def acquisition(self, acquisition_id: str) -> AcquisitionRecord:
        """The acquisition with this id.

        Raises:
            ManifestError: when there is none.
        """
        for a in self.acquisitions:
            if a.id == acquisition_id:
                return a
        known = ", ".join(a.id for a in self.acquisitions) or "none"
        raise ManifestError(f"no acquisition {acquisition_id!r} in the dataset (it has: {known})")

    def with_acquisition(self, record: AcquisitionRecord) -> Manifest:
        """A copy with ``record`` replacing the acquisition of the same id (or appended)."""
        acqs = list(self.acquisitions)
        for i, a in enumerate(acqs):
            if a.id == record.id:
                acqs[i] = record
                break
        else:
            acqs.append(record)
        return replace(self, acquisitions=tuple(acqs))

    def without_acquisition(self, acquisition_id: str) -> Manifest:
        return replace(
            self, acquisitions=tuple(a for a in self.acquisitions if a.id != acquisition_id)
        )

    def next_index(self, environment: str) -> int:
        """The next free 1-based acquisition index for ``environment``."""
        used = [a.index for a in self.acquisitions if a.environment == environment]
        return max(used, default=0) + 1

    @property
    def total_frames(self) -> int:
        return sum(a.frames for a in self.acquisitions)

    # -- (de)serialisation --

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": self.format,
            "format_version": self.format_version,
            "created_utc": self.created_utc,
            "software": self.software,
            "simulated": self.simulated,
            "simulator": dict(self.simulator) if self.simulator is not None else None,
            "sensor": self.sensor.to_dict(),
            "units": dict(self.units),
            "environments": list(self.environments),
            "acquisitions": [a.to_dict() for a in self.acquisitions],
            **({"folds": dict(self.folds)} if self.folds is not None else {}),
            **{k: v for k, v in self.extra.items() if k not in _MANIFEST_KEYS},
        }

    def to_json(self) -> str:
        """The manifest as strict JSON (no NaN or infinity, which JSON does not have).

        Raises:
            ManifestError: a value is NaN or infinite (the message names it).
        """
        return strict_json_dumps(self.to_dict(), "manifest", indent=2, sort_keys=False) + "\n"

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Manifest:
        """Check and build a manifest from parsed JSON.

        Raises:
            ManifestError: a value is missing, of the wrong type, out of range,
                or NaN or infinite (Python's ``json`` reads ``NaN`` and
                ``Infinity``, which strict JSON does not allow).
        """
        require_finite(data, "manifest")
        kw = _known(cls, data, "manifest")
        kw.pop("extra", None)
        kw["extra"] = {k: v for k, v in data.items() if k not in _MANIFEST_KEYS}
        if "sensor" in kw:
            kw["sensor"] = SensorConfig.from_dict(kw["sensor"])
        acqs = kw.get("acquisitions", [])
        _require(isinstance(acqs, list), "manifest", "acquisitions must be a list")
        kw["acquisitions"] = tuple(AcquisitionRecord.from_dict(a) for a in acqs)
        envs = kw.get("environments", list(ENVIRONMENTS))
        _require(isinstance(envs, list), "manifest", "environments must be a list")
        kw["environments"] = tuple(envs)
        try:
            return cls(**kw)
        except TypeError as e:
            raise ManifestError(f"manifest: {e}") from None

    @classmethod
    def read(cls, root: Path) -> Manifest:
        """Read ``root/manifest.json``.

        Raises:
            ManifestError: when it is missing, not JSON, or invalid.
        """
        path = root / MANIFEST_FILE
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            if not root.exists():
                raise ManifestError(
                    f"no dataset at {root}: the directory does not exist "
                    "(pass --data DIR, or create one with `todo simulate` or `todo record`)"
                ) from None
            if not has_dataset_files(root):
                raise ManifestError(
                    f"{root} is not a dataset (no {MANIFEST_FILE}): pass --data DIR, "
                    "or create one with `todo simulate` or `todo record`"
                ) from None
            raise ManifestError(
                f"{path} is missing; if shards are there, `todo repair --data {root}` "
                "rebuilds it from them"
            ) from None
        except (OSError, UnicodeDecodeError) as e:
            raise ManifestError(f"{path} cannot be read: {e}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ManifestError(f"{path} is not valid JSON: {e}") from None
        except RecursionError:
            raise ManifestError(f"{path} is nested too deeply to be a manifest") from None
        return cls.from_dict(data)


_MANIFEST_KEYS = frozenset(f.name for f in fields(Manifest)) - {"extra"}


# --- frames in memory ------------------------------------------------------


@dataclass
class FrameBatch:
    """Consecutive frames of one acquisition as columns, the unit writers take.

    Attributes:
        pixels: (n, 24, 32) int16, centi-degC as the sensor sent them.
        timestamp_ns: (n,) int64 host timestamps.
        sensor_temp: (n,) int16 sensor temperature Ta, centi-degC.
        speed_dps: (n,) float32 signed angular speed label.
        angle_deg: (n,) float32 servo angle.
        segment_id: (n,) int32, :data:`NO_SEGMENT` outside constant-speed passes.
        frame_index: (n,) int64, or None to number frames on from the last one.
        raw_words: (n, 2, 834) uint16, the raw subpage words a bare sensor's pixels
            were computed from (subpage 0, then 1), or None.
    """

    pixels: np.ndarray
    timestamp_ns: np.ndarray
    sensor_temp: np.ndarray
    speed_dps: np.ndarray
    angle_deg: np.ndarray
    segment_id: np.ndarray
    frame_index: np.ndarray | None = None
    raw_words: np.ndarray | None = None

    def __post_init__(self) -> None:
        from thermal_odometry_cli.errors import DatasetMismatchError

        self.pixels = np.asarray(self.pixels)
        n = self.pixels.shape[0] if self.pixels.ndim == 3 else -1
        if self.pixels.shape[1:] != (ROWS, COLS) or self.pixels.dtype != np.int16:
            raise DatasetMismatchError(
                f"pixels must be int16 of shape (n, {ROWS}, {COLS}), got "
                f"{self.pixels.dtype} {self.pixels.shape}"
            )
        cols: dict[str, Any] = {
            "timestamp_ns": np.int64,
            "sensor_temp": np.int16,
            "speed_dps": np.float32,
            "angle_deg": np.float32,
            "segment_id": np.int32,
        }
        if self.frame_index is not None:
            cols["frame_index"] = np.int64
        for name, dtype in cols.items():
            a = np.asarray(getattr(self, name))
            if a.shape != (n,):
                raise DatasetMismatchError(f"{name} must have shape ({n},), got {a.shape}")
            setattr(self, name, a.astype(dtype, copy=False))
        if self.raw_words is not None:
            raw = np.asarray(self.raw_words)
            if raw.shape != (n, *RAW_SHAPE):
                raise DatasetMismatchError(
                    f"raw_words must have shape ({n}, 2, 834), got {raw.shape}"
                )
            self.raw_words = raw.astype(np.uint16, copy=False)

    def __len__(self) -> int:
        return int(self.pixels.shape[0])

    def slice(self, start: int, stop: int) -> FrameBatch:
        return FrameBatch(
            pixels=self.pixels[start:stop],
            timestamp_ns=self.timestamp_ns[start:stop],
            sensor_temp=self.sensor_temp[start:stop],
            speed_dps=self.speed_dps[start:stop],
            angle_deg=self.angle_deg[start:stop],
            segment_id=self.segment_id[start:stop],
            frame_index=None if self.frame_index is None else self.frame_index[start:stop],
            raw_words=None if self.raw_words is None else self.raw_words[start:stop],
        )

    @staticmethod
    def concat(batches: Sequence[FrameBatch]) -> FrameBatch:
        """Join batches end to end (all must have frame_index set, or none)."""
        has_index = [b.frame_index is not None for b in batches]
        if any(has_index) and not all(has_index):
            raise ValueError("cannot join batches with and without frame_index")
        return FrameBatch(
            pixels=np.concatenate([b.pixels for b in batches]),
            timestamp_ns=np.concatenate([b.timestamp_ns for b in batches]),
            sensor_temp=np.concatenate([b.sensor_temp for b in batches]),
            speed_dps=np.concatenate([b.speed_dps for b in batches]),
            angle_deg=np.concatenate([b.angle_deg for b in batches]),
            segment_id=np.concatenate([b.segment_id for b in batches]),
            frame_index=(
                np.concatenate([b.frame_index for b in batches])
                if all(has_index) and batches
                else None
            ),
            raw_words=(
                np.concatenate([b.raw_words for b in batches])
                if batches and all(b.raw_words is not None for b in batches)
                else None
            ),
        )
