"""The sweep plan: which speeds, in which order, in both directions.

The servo sweeps back and forth between two angle limits. For each speed of
the schedule it makes at least two passes (one each way) and as many more as
fit in the dwell time; each pass is a trapezoid: accelerate, cruise at the
speed, decelerate to rest at the far limit. The same plan drives the real
servo controller (``todo record``) and the simulated one (``todo simulate``).

Positive speed is counter-clockwise seen from above: the servo angle increases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from thermal_odometry_cli.errors import ThermalOdometryError

DEFAULT_SPEEDS = "20:200:20"


class SweepError(ThermalOdometryError):
    """A speed schedule or sweep plan that cannot be run."""


def parse_speeds(text: str) -> tuple[float, ...]:
    """Parse ``START:STOP:STEP`` (inclusive) or a comma list into positive speeds.

    Example:
        >>> parse_speeds("20:100:40")
        (20.0, 60.0, 100.0)
        >>> parse_speeds("30,90")
        (30.0, 90.0)
    """
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if step <= 0 or stop < start:
                raise ValueError
            n = math.floor((stop - start) / step + 1e-9) + 1
            speeds = tuple(round(start + i * step, 6) for i in range(n))
        else:
            speeds = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise SweepError(
            f"cannot read speeds {text!r}: use START:STOP:STEP (e.g. 20:200:20) "
            "or a list (30,60,90)"
        ) from None
    if not speeds or any(not s > 0 for s in speeds):
        raise SweepError(f"speeds must be positive deg/s, got {text!r}")
    return speeds


@dataclass(frozen=True)
class Pass:
    """One constant-speed pass from one limit to the other (times in s from the start)."""

    speed_dps: float  # signed
    start_deg: float
    end_deg: float
    t_start: float
    t_cruise: float  # acceleration done
    t_decel: float  # deceleration starts
    t_end: float


@dataclass(frozen=True)
class SweepPlan:
    """Back-and-forth passes at each speed.

    Attributes:
        speeds_dps: The speeds, in the order they are swept.
        dwell_s: Time to spend at each speed (at least two passes each).
        limits_deg: The two angle limits of every pass.
        accel_dps2: Acceleration and deceleration of the velocity trapezoid.
        rest_s: Time at rest at the first limit before the first pass.
        filler_passes: Extra passes at the last speed, appended at the end
            (used to fill an exact recording length; the recording may cut them).
        explicit_steps: (speed, passes) pairs to run instead of deriving them
            from ``dwell_s`` (what the servo controller receives as PLAN lines).
    """

    speeds_dps: tuple[float, ...]
    dwell_s: float = 30.0
    limits_deg: tuple[float, float] = (0.0, 180.0)
    accel_dps2: float = 1500.0
    rest_s: float = 0.5
    filler_passes: int = 0
    explicit_steps: tuple[tuple[float, int], ...] | None = None
    passes: tuple[Pass, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo, hi = self.limits_deg
        if not hi > lo:
            raise SweepError(f"limits_deg must be increasing, got {self.limits_deg}")
        if not self.accel_dps2 > 0 or self.dwell_s < 0 or self.rest_s < 0:
            raise SweepError("accel_dps2 must be > 0, dwell_s and rest_s >= 0")
        for v in self.speeds_dps:
            if v**2 / self.accel_dps2 >= hi - lo:
                raise SweepError(
                    f"{v:g} deg/s cannot be reached within {hi - lo:g} deg at "
                    f"{self.accel_dps2:g} deg/s^2; lower the speed or raise the acceleration"
                )
        object.__setattr__(self, "passes", tuple(self._build()))

    def pass_time(self, speed: float) -> float:
        """Duration of one pass at ``speed`` (trapezoid)."""
        d = self.limits_deg[1] - self.limits_deg[0]
        return d / speed + speed / self.accel_dps2

    def passes_at(self, speed: float) -> int:
        """Passes made at ``speed``: as many as fit the dwell, at least two (both ways)."""
        return max(2, int(self.dwell_s // self.pass_time(speed)))

    def steps(self) -> list[tuple[float, int]]:
        """The (speed, passes) pairs in order, filler passes included."""
        if self.explicit_steps is not None:
            return [(float(v), int(n)) for v, n in self.explicit_steps]
        out = [(v, self.passes_at(v)) for v in self.speeds_dps]
        if self.filler_passes and self.speeds_dps:
            out.append((self.speeds_dps[-1], self.filler_passes))
        return out

    def _build(self) -> list[Pass]:
        lo, hi = self.limits_deg
        t, at = self.rest_s, lo
        out = []
        for v, n in self.steps():
            for _ in range(n):
                to = hi if at == lo else lo
                sign = 1.0 if to > at else -1.0
                ta = v / self.accel_dps2
                dur = self.pass_time(v)
                out.append(Pass(sign * v, at, to, t, t + ta, t + dur - ta, t + dur))
                t += dur
                at = to
        return out

    @property
    def duration_s(self) -> float:
        return self.passes[-1].t_end if self.passes else self.rest_s

    def angle(self, t: np.ndarray) -> np.ndarray:
        """The commanded angle (deg) at times ``t`` (s); at rest outside the passes."""
        t = np.asarray(t, dtype=np.float64)
        if not self.passes:
            return np.full_like(t, self.limits_deg[0])
        starts = np.array([p.t_start for p in self.passes])
        k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.passes) - 1)
        p0 = np.array([p.start_deg for p in self.passes])[k]
        p1 = np.array([p.end_deg for p in self.passes])[k]
        v = np.abs(np.array([p.speed_dps for p in self.passes]))[k]
        tau = np.clip(t - starts[k], 0.0, None)
        dur = np.array([p.t_end - p.t_start for p in self.passes])[k]
        tau = np.minimum(tau, dur)
        a = self.accel_dps2
        ta = v / a
        dist = np.where(
            tau < ta,
            0.5 * a * tau**2,
            np.where(
                tau < dur - ta,
                0.5 * a * ta**2 + v * (tau - ta),
                np.abs(p1 - p0) - 0.5 * a * (dur - tau) ** 2,
            ),
        )
        angle = p0 + np.sign(p1 - p0) * dist
        return np.where(t < self.rest_s, self.limits_deg[0], angle)

    @classmethod
    def for_duration(
        cls,
        speeds_dps: tuple[float, ...],
        duration_s: float,
        *,
        limits_deg: tuple[float, float] = (0.0, 180.0),
        accel_dps2: float = 1500.0,
        rest_s: float = 0.5,
    ) -> SweepPlan:
        """The plan whose regular passes fit ``duration_s``, topped up with filler passes.

        Every speed gets its passes in both directions before ``duration_s``;
        filler passes at the last speed cover the rest, so a recording of
        exactly ``duration_s`` ends inside a filler pass.

        Raises:
            SweepError: when even two passes per speed do not fit.
        """

        def plan(dwell: float, filler: int = 0) -> SweepPlan:
            return cls(speeds_dps, dwell, limits_deg, accel_dps2, rest_s, filler)

        if plan(0.0).duration_s > duration_s:
            need = plan(0.0).duration_s
            raise SweepError(
                f"{duration_s:.1f} s is too short to sweep {len(speeds_dps)} speeds both ways; "
                f"it needs at least {need:.1f} s"
            )
        lo, hi = 0.0, duration_s
        for _ in range(60):  # largest dwell whose regular passes still fit
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if plan(mid).duration_s <= duration_s else (lo, mid)
        base = plan(lo)
        last = speeds_dps[-1]
        filler = math.ceil(max(0.0, duration_s - base.duration_s) / base.pass_time(last)) + 1
        return plan(lo, filler)


PHASE_CODES = "IACD"  # idle, accelerating, constant, decelerating: indices into this string


@dataclass(frozen=True)
class Command:
    """What the controller commands at some times (arrays of the same shape).

    Attributes:
        angle_deg: Commanded angle.
        speed_dps: Commanded signed speed.
        phase: Index into :data:`PHASE_CODES`.
        pass_no: Pass number, -1 before the first.
    """

    angle_deg: np.ndarray
    speed_dps: np.ndarray
    phase: np.ndarray
    pass_no: np.ndarray


def command(plan: SweepPlan, t: np.ndarray) -> Command:
    """The plan's commanded angle, speed, phase and pass at times ``t`` (s from RUN)."""
    t = np.asarray(t, dtype=np.float64)
    angle = plan.angle(t)
    passes = plan.passes
    if not passes:
        z = np.zeros(t.shape)
        return Command(angle, z, z.astype(np.int8), np.full(t.shape, -1, np.int32))
    starts = np.array([p.t_start for p in passes])
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(passes) - 1)
    table = np.array([(p.t_start, p.t_cruise, p.t_decel, p.t_end, p.speed_dps) for p in passes])
    t0, tc, td, te, v = table[k].T
    inside = (t >= t0) & (t < te)
    accel = inside & (t < tc)
    const = inside & (t >= tc) & (t < td)
    decel = inside & (t >= td)
    speed = np.where(
        accel,
        v * (t - t0) / np.maximum(tc - t0, 1e-9),
        np.where(const, v, np.where(decel, v * (te - t) / np.maximum(te - td, 1e-9), 0.0)),
    )
    phase = np.where(accel, 1, np.where(const, 2, np.where(decel, 3, 0))).astype(np.int8)
    pass_no = np.where(t < starts[0], -1, k).astype(np.int32)
    return Command(angle, speed, phase, pass_no)
