"""Labels for frames, from what the servo controller commanded: one labeller for all.

The recorder and the simulator label frames with this same function, from the
controller's status stream (every 20 ms: its clock, the commanded angle and
speed, the phase, the pass), so a simulated dataset is what the recorder
would have written.

The latency model (``docs/hardware.md``): a frame's exposure is the 1/fps
before its last byte was sent, i.e. ``[arrival - transfer - 1/fps, arrival -
transfer]`` on the rig's clock; the servo follows its commanded position
``lag_s`` late (50 Hz hold + its position loop) and needs ``settle_s`` after
the command reaches a constant speed before its own speed is constant.

- ``segment_id``: the pass, if the controller commanded constant speed in that
  pass for the whole exposure and for ``settle_s`` before it; else -1.
- ``speed_dps``: the commanded speed in a segment; elsewhere the commanded
  angle's change over the exposure, ``lag_s`` earlier.
- ``angle_deg``: the commanded angle at mid-exposure, ``lag_s`` earlier.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from thermal_odometry_cli.dataset.schema import NO_SEGMENT
from thermal_odometry_cli.mlx90640 import GY_BAUD, frame_transfer_s
from thermal_odometry_cli.rig.servo import Status
from thermal_odometry_cli.rig.sweep import PHASE_CODES, SweepPlan, command
from thermal_odometry_cli.servo_spec import ServoParams

CONSTANT = PHASE_CODES.index("C")


@dataclass(frozen=True)
class Latency:
    """The timing between the camera, the controller and the servo.

    Attributes:
        transfer_s: From the end of a frame's exposure to its last byte
            arriving (1544 bytes at 460800 baud: 33.5 ms).
        lag_s: How far the servo's motion trails the command.
        settle_s: Constant commanded speed needed before the servo's own speed is.
    """

    transfer_s: float = frame_transfer_s(GY_BAUD)
    lag_s: float = ServoParams().lag_s
    settle_s: float = ServoParams().settle_s


@dataclass(frozen=True)
class StatusArrays:
    """A controller status stream as arrays (time in s on the controller's clock)."""

    t: np.ndarray
    angle_deg: np.ndarray
    speed_dps: np.ndarray
    phase: np.ndarray  # index into PHASE_CODES
    pass_no: np.ndarray


@dataclass(frozen=True)
class Labels:
    speed_dps: np.ndarray
    angle_deg: np.ndarray
    segment_id: np.ndarray


def label_frames(
    status: StatusArrays, t_start: np.ndarray, period: float, latency: Latency
) -> Labels:
    """Label frames whose exposures start at ``t_start`` (controller clock, s).

    Statuses must cover each exposure (the caller waits for them).
    """
    t0 = np.asarray(t_start, dtype=np.float64) - latency.lag_s
    t1 = t0 + period
    a0 = np.interp(t0, status.t, status.angle_deg)
    a1 = np.interp(t1, status.t, status.angle_deg)
    mid = np.interp((t0 + t1) / 2, status.t, status.angle_deg)
    # A frame is in a segment if every status from settle_s before its (lagged)
    # exposure to its end says "constant", in one pass.
    not_const = (status.phase != CONSTANT).astype(np.int64)
    bad_before = np.concatenate([[0], np.cumsum(not_const)])
    lo = np.searchsorted(status.t, t0 + latency.lag_s - latency.settle_s, side="left")
    hi = np.searchsorted(status.t, t0 + latency.lag_s + period, side="right")
    covered = (lo > 0) & (hi < len(status.t)) & (hi > lo)
    all_const = covered & (bad_before[hi] - bad_before[lo] == 0)
    lo_c = np.clip(lo, 0, len(status.t) - 1)
    hi_c = np.clip(hi - 1, 0, len(status.t) - 1)
    one_pass = status.pass_no[lo_c] == status.pass_no[hi_c]
    in_seg = all_const & one_pass
    speed = np.where(in_seg, status.speed_dps[hi_c], (a1 - a0) / period)
    return Labels(
        speed_dps=speed.astype(np.float32),
        angle_deg=mid.astype(np.float32),
        segment_id=np.where(in_seg, status.pass_no[hi_c], NO_SEGMENT).astype(np.int32),
    )


def plan_status(plan: SweepPlan, t_end: float, hz: float = 50.0) -> StatusArrays:
    """The status stream a controller running ``plan`` sends, as the wire quantises it
    (ms clock, 0.01 deg, 0.01 deg/s)."""
    t = np.round(np.arange(0.0, t_end + 1 / hz, 1 / hz) * 1000) / 1000
    c = command(plan, t)
    return StatusArrays(
        t=t,
        angle_deg=np.round(c.angle_deg * 100) / 100,
        speed_dps=np.round(c.speed_dps * 100) / 100,
        phase=c.phase,
        pass_no=c.pass_no,
    )


def status_arrays(statuses: list[Status], t_offset_ms: int = 0) -> StatusArrays:
    """Received status lines as arrays, time in s from ``t_offset_ms`` on the controller clock."""
    return StatusArrays(
        t=np.array([(s.ms - t_offset_ms) / 1000 for s in statuses]),
        angle_deg=np.array([s.angle_deg for s in statuses]),
        speed_dps=np.array([s.speed_dps for s in statuses]),
        phase=np.array([PHASE_CODES.index(s.phase) for s in statuses], dtype=np.int8),
        pass_no=np.array([s.pass_no for s in statuses], dtype=np.int32),
    )
