"""The library's exception hierarchy.

Every error a user can cause or fix derives from :class:`ThermalOdometryError`;
the CLI turns it into a one-line ``Error: ...`` message with exit status 1.
Anything else is a bug and keeps its traceback.
"""


class ThermalOdometryError(Exception):
    """Base class of every error the library raises on purpose."""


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
