"""``todo rig capture``: read frames from the camera alone and say how the link does.

:func:`capture` reads frames from an open :class:`~thermal_odometry_cli.rig.camera.GYCamera`
until it has the number asked for, handing each batch to a
:class:`~thermal_odometry_cli.dataset.capture.CaptureWriter` if one is given,
and reports the frame rate and what the parser saw (bad checksums, resyncs,
skipped bytes). Ctrl-C ends it early, like reaching the count: the report says
so, and every frame received was handed to the writer.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from thermal_odometry_cli.errors import ThermalOdometryError
from thermal_odometry_cli.rig.camera import CameraError
from thermal_odometry_cli.rig.sources import Camera

if TYPE_CHECKING:
    from thermal_odometry_cli.dataset.capture import CaptureWriter

CAPTURE_TIMEOUT_S = 3.0  # a camera silent this long has stopped answering
READ_TIMEOUT_S = 0.25  # longest wait in one read: how often the writer gets to flush while idle


class CaptureConfigError(ThermalOdometryError):
    """A capture was asked for something it cannot do."""


@dataclass(frozen=True)
class CaptureConfig:
    """How many frames to read, and when a silent camera counts as stopped.

    Attributes:
        frames: Read this many frames, then stop.
        stall_timeout_s: A camera that sends no valid frame for this long has stopped, s.
        read_timeout_s: Longest wait in one read, s (an idle writer is flushed this often).

    Raises:
        CaptureConfigError: a setting out of range.
    """

    frames: int
    stall_timeout_s: float = CAPTURE_TIMEOUT_S
    read_timeout_s: float = READ_TIMEOUT_S

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise CaptureConfigError(f"a capture needs at least 1 frame, not {self.frames}")
        for name in ("stall_timeout_s", "read_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise CaptureConfigError(
                    f"the capture's {name} must be a finite number > 0, not {value:g}"
                )


@dataclass(frozen=True)
class CaptureReport:
    """What a capture received, and what the parser saw on the way.

    Attributes:
        port: The camera's port.
        baud: Its baud rate.
        frames: Frames received (and handed to the writer).
        seconds: From the first read to the end.
        bad_checksums: Header-aligned frames whose checksum did not match.
        resyncs: Times the parser skipped bytes to find the next header.
        skipped_bytes: Bytes it threw away doing so.
        mean_c: Mean pixel temperature over the frames, degC (None without frames).
        interrupted: Ctrl-C ended the capture before ``frames`` were received.
    """

    port: str
    baud: int | None
    frames: int
    seconds: float
    bad_checksums: int
    resyncs: int
    skipped_bytes: int
    mean_c: float | None
    interrupted: bool = False

    @property
    def fps(self) -> float | None:
        """Frames per second between the first frame and the last (None for fewer than two)."""
        if self.frames > 1 and self.seconds > 0:
            return (self.frames - 1) / self.seconds
        return None

    def to_dict(self) -> dict[str, Any]:
        """The report as ``todo rig capture --json`` prints it (fps and degC rounded)."""
        fps = self.fps
        return {
            "port": self.port,
            "baud": self.baud,
            "frames": self.frames,
            "fps": round(fps, 2) if fps is not None else None,
            "bad_checksums": self.bad_checksums,
            "resyncs": self.resyncs,
            "skipped_bytes": self.skipped_bytes,
            "mean_c": round(self.mean_c, 2) if self.mean_c is not None else None,
        }


def frames_text(n: int) -> str:
    """``1 frame``, ``2 frames``."""
    return f"{n} frame" if n == 1 else f"{n} frames"


def capture(
    camera: Camera, config: CaptureConfig, writer: CaptureWriter | None = None
) -> CaptureReport:
    """Read ``config.frames`` frames from ``camera``, handing them to ``writer``.

    The writer is appended to after every read, with or without frames, so what
    it holds reaches the disk on time while the camera is quiet; closing it is
    the caller's (its ``with`` block).

    Args:
        camera: An open camera.
        config: How many frames, and the timeouts.
        writer: Where the frames go, if anywhere.

    Returns:
        The frames received, the rate and the parser's counts; ``interrupted``
        if Ctrl-C ended it early.

    Raises:
        CameraError: the port failed, or no valid frame came for ``stall_timeout_s``.
        CaptureError: the writer could not write a part.
    """
    count, mean_sum = 0, 0.0
    interrupted = False
    start = last = time.monotonic()
    try:
        while count < config.frames:
            got = camera.read(config.read_timeout_s)[: config.frames - count]
            if writer is not None:
                writer.append(got)  # also makes what is held durable on time while idle
            if got:
                count += len(got)
                mean_sum += sum(float(f.pixels.mean()) for f in got)
                last = time.monotonic()
            elif time.monotonic() - last > config.stall_timeout_s:
                raise CameraError(_stalled(camera, count, config.stall_timeout_s))
    except KeyboardInterrupt:
        interrupted = True
    seconds = time.monotonic() - start
    st = camera.stats
    return CaptureReport(
        port=camera.url,
        baud=camera.baud,
        frames=count,
        seconds=seconds,
        bad_checksums=st.bad_checksums,
        resyncs=st.resyncs,
        skipped_bytes=st.skipped_bytes,
        mean_c=mean_sum / count / 100 if count else None,
        interrupted=interrupted,
    )


def _stalled(camera: Camera, count: int, timeout_s: float) -> str:
    """Why a capture stopped: the camera went quiet after ``count`` frames (or sent none)."""
    st = camera.stats
    seen = f"{st.skipped_bytes} bytes skipped, {st.bad_checksums} bad checksums"
    if count:
        return (
            f"{camera.url} stopped sending: no valid frame for {timeout_s:g} s after "
            f"{frames_text(count)} ({seen})"
        )
    return (
        f"no valid frame from {camera.url} in {timeout_s:g} s"
        + (f" at {camera.baud} baud" if camera.baud else "")
        + f" ({seen}): "
        "is it the camera's port?"
    )
