"""The library's exception hierarchy.

Every error a user can cause or fix derives from :class:`ThermalOdometryError`;
the CLI turns it into a one-line ``Error: ...`` message with exit status 1, or
2 for a :class:`UsageError` (a value the user gave that cannot be used, like
click's own usage errors). Anything else is a bug and keeps its traceback.
"""


class ThermalOdometryError(Exception):
    """Base class of every error the library raises on purpose."""


class UsageError(ThermalOdometryError):
    """A value the user gave (an option, an argument) cannot be used: the CLI exits 2.

    Mixed into the specific errors, e.g. ``class NoSuchFold(DatasetError, UsageError)``.
    """


class DatasetError(ThermalOdometryError):
    """A dataset directory is missing, unreadable or inconsistent."""


class ManifestError(DatasetError):
    """The manifest is missing, not valid JSON, or holds invalid values."""


class AcquisitionExistsError(DatasetError):
    """Writing would overwrite an acquisition that is already on disk."""


class DatasetMismatchError(DatasetError):
    """New frames do not match the dataset they would be added to."""


class ShardError(DatasetError):
    """A Parquet shard is truncated, corrupt or has the wrong schema."""


class RepairError(DatasetError):
    """A dataset cannot be repaired automatically."""


class SensorError(ThermalOdometryError, ValueError):
    """A camera setting the MLX90640 does not have (a lens, a refresh rate, a readout
    pattern), or a simulated sensor parameter out of range.

    Also a ``ValueError``, which the simulator's sensor settings raised before.
    """


class SimulationError(ThermalOdometryError):
    """The simulator cannot run with these settings."""
