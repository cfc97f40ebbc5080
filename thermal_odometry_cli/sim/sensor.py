"""The simulated MLX90640 on its GY-MCU90640 board.

What it models, each from the datasheet or the board's manual
(``../shared/reference/hardware.md``):

- **Optics.** 24 x 32 pixels over the lens's field of view (55 x 35 deg BAB by
  default, 110 x 75 deg BAA), equal angular pitch; each pixel integrates the
  scene over its footprint (a box one pitch wide and high).
- **Timing.** The refresh setting is per subpage (16 Hz = 8 full frames/s).
  In chess mode the two subpages are the two colours of a checkerboard and are
  measured one subpage period apart, each integrating over its own period:
  a rotating camera smears each subpage (motion blur) and displaces the two
  against each other by ``omega * T_sub * 32 / FOV_x`` pixels.
- **Noise.** Temporal noise per pixel, RMS from the datasheet's figure for the
  lens and refresh rate, rising towards the corners; per-pixel fixed-pattern
  offsets (one camera, so the same in every acquisition of a dataset).
- **Sensor temperature Ta.** The board warms up after power-on (settling over
  minutes) and then wanders slowly; its drift leaks into the readings a little.
- **Output.** Quantised to 0.01 degC and clamped to -40..300 degC; the
  board's bytes are produced by :func:`thermal_odometry_cli.rig.camera.encode_frames`.

The hardware's facts (lenses, refresh rates, the datasheet's noise, readout
patterns, the frame's transfer time) live in :mod:`thermal_odometry_cli.mlx90640`;
this module is the model built on them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from thermal_odometry_cli.errors import SensorError
from thermal_odometry_cli.mlx90640 import (
    COLS,
    GY_BAUD,
    LENSES_DEG,
    PIXEL_MAX_C,
    PIXEL_MIN_C,
    ROWS,
    frame_transfer_s,
    lens_problem,
    reading_pattern_problem,
    refresh_problem,
)
from thermal_odometry_cli.mlx90640 import NOISE_RMS_C as NOISE_RMS_C
from thermal_odometry_cli.mlx90640 import subpage_mask as subpage_mask
from thermal_odometry_cli.sim.scene import AZ_CELLS, AZ_STEP_DEG, World, elevations


@dataclass(frozen=True)
class SensorParams:
    """The simulated camera's settings.

    Attributes:
        lens: ``BAB`` (55 x 35 deg) or ``BAA`` (110 x 75 deg).
        refresh_hz: The MLX90640 refresh setting (per subpage).
        reading_pattern: ``chess`` (default) or ``interleaved`` (TV mode: the
            subpages are alternate rows).
        noise_scale: Multiplies the datasheet noise (0 turns noise off).
        corner_noise_gain: Noise at the far corners relative to the centre.
        fixed_pattern_c: RMS of the per-pixel offsets left after calibration.
        ta_self_heating_c: How far the sensor settles above ambient.
        ta_settle_s: Time constant of that warm-up.
        ta_wander_c: RMS of Ta's slow random walk over one minute.
        ta_leak: Fraction of Ta's deviation from its settled value that shows in readings.
        latency_jitter_s: Spread of the host's arrival timestamps.

    Raises:
        SensorError: a lens, refresh rate or readout pattern the MLX90640 does
            not have (checked by :mod:`thermal_odometry_cli.mlx90640`), or a
            noise setting out of range. Non-finite numbers are refused by
            :class:`Camera` (and ``SimulateConfig``), not here.
    """

    lens: str = "BAB"
    refresh_hz: float = 16.0
    reading_pattern: str = "chess"
    noise_scale: float = 1.0
    corner_noise_gain: float = 1.5
    fixed_pattern_c: float = 0.25
    ta_self_heating_c: float = 8.0
    ta_settle_s: float = 100.0
    ta_wander_c: float = 0.05
    ta_leak: float = 0.03
    latency_jitter_s: float = 0.002

    def __post_init__(self) -> None:
        for check, value in (
            (lens_problem, self.lens),
            (refresh_problem, self.refresh_hz),
            (reading_pattern_problem, self.reading_pattern),
        ):
            problem = check(value)
            if problem is not None:
                raise SensorError(problem)
        if self.noise_scale < 0 or self.corner_noise_gain < 1:
            raise SensorError("noise_scale must be >= 0 and corner_noise_gain >= 1")

    @property
    def fov_deg(self) -> tuple[float, float]:
        return LENSES_DEG[self.lens]

    @property
    def fps(self) -> float:
        """Full frames per second: half the subpage rate."""
        return self.refresh_hz / 2

    @property
    def subpage_s(self) -> float:
        return 1.0 / self.refresh_hz

    @property
    def pitch_deg(self) -> tuple[float, float]:
        """Angular size of one pixel (horizontal, vertical)."""
        return self.fov_deg[0] / COLS, self.fov_deg[1] / ROWS

    @property
    def noise_rms_c(self) -> float:
        """The datasheet's temporal noise for this lens and refresh rate."""
        return NOISE_RMS_C[self.lens][self.refresh_hz] * self.noise_scale

    @property
    def transfer_s(self) -> float:
        """Time to send one frame over the serial line at 460800 baud."""
        return frame_transfer_s(GY_BAUD)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _require_finite(params: SensorParams) -> None:
    """Refuse NaN and infinities: ``nan`` passes every ``<`` check and poisons the frames."""
    for name, v in params.to_dict().items():
        if isinstance(v, int | float) and not isinstance(v, bool) and not math.isfinite(v):
            raise SensorError(f"sensor.{name} must be a finite number, got {v!r}")


def noise_gain(corner_gain: float) -> np.ndarray:
    """(24, 32) temporal-noise multiplier: 1 in the centre, ``corner_gain`` at the corners."""
    r, c = np.mgrid[0:ROWS, 0:COLS]
    rho2 = ((r - 11.5) / 11.5) ** 2 / 2 + ((c - 15.5) / 15.5) ** 2 / 2
    return np.asarray(1.0 + (corner_gain - 1.0) * rho2**2)


def pixel_offsets_deg(params: SensorParams) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth offset of each column and elevation of each row, relative to the optical axis.

    Column 0 is the image's left edge: it looks furthest counter-clockwise.
    """
    px, py = params.pitch_deg
    return -(np.arange(COLS) - 15.5) * px, (11.5 - np.arange(ROWS)) * py


class Camera:
    """One simulated camera looking at one world.

    Args:
        params: Sensor settings.
        world: What it looks at.
        sensor_seed: Fixes this physical sensor's fixed-pattern offsets.
        noise_seed: Fixes the temporal noise and Ta's wandering. Each frame's
            draws are keyed by its frame number, so a frame comes out the same
            whether it is rendered alone (the emulated camera) or in a batch
            (``todo simulate``).

    Raises:
        SensorError: a setting of ``params`` is NaN or infinite.
    """

    def __init__(
        self, params: SensorParams, world: World, sensor_seed: int, noise_seed: int
    ) -> None:
        _require_finite(params)
        self.params = params
        self.world = world
        self.noise_seed = noise_seed
        self.col_az, self.row_el = pixel_offsets_deg(params)
        self.mask1 = subpage_mask(params.reading_pattern)
        self.gain = noise_gain(params.corner_noise_gain)
        self.fixed = np.random.default_rng(sensor_seed).normal(
            0.0, params.fixed_pattern_c, (ROWS, COLS)
        )
        self._rows, self._cum = self._tables(world.panorama)
        self._walk = 0.0  # Ta's random walk so far (frames are rendered in chunks)
        self._next = 0  # the next frame number, when none are given

    def _tables(self, pano: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per pixel row: the scene averaged over the row's footprint, and its running integral."""
        px, py = self.params.pitch_deg
        el = elevations()
        # Vertical footprint: mean over [el - py/2, el + py/2] via the running sum down the rows.
        csum = np.concatenate([np.zeros((1, AZ_CELLS)), np.cumsum(pano, axis=0, dtype=np.float64)])
        edges = (el[0] + AZ_STEP_DEG / 2 - self.row_el)[:, None] / AZ_STEP_DEG
        top, bottom = edges - py / 2 / AZ_STEP_DEG, edges + py / 2 / AZ_STEP_DEG
        rows = np.stack(
            [
                (_interp_rows(csum, bottom[r, 0]) - _interp_rows(csum, top[r, 0]))
                / (bottom[r, 0] - top[r, 0])
                for r in range(ROWS)
            ]
        )
        # Horizontal footprint: a box one pitch wide, applied exactly in frequency space
        # (the panorama is periodic in azimuth).
        f = np.fft.rfftfreq(AZ_CELLS, d=AZ_STEP_DEG)
        rows = np.fft.irfft(np.fft.rfft(rows, axis=1) * np.sinc(f * px), n=AZ_CELLS, axis=1)
        cum = np.concatenate([np.zeros((ROWS, 1)), np.cumsum(rows, axis=1)], axis=1) * AZ_STEP_DEG
        return rows, cum

    def _integral(self, x_deg: np.ndarray) -> np.ndarray:
        """Running integral of each row's profile up to azimuth ``x`` (any real, periodic).

        ``x_deg`` has shape (..., 32); the result (..., 24, 32).
        """
        q = x_deg / AZ_STEP_DEG
        turns = np.floor(q / AZ_CELLS)
        q = q - turns * AZ_CELLS
        k = np.minimum(q.astype(np.int64), AZ_CELLS - 1)
        frac = q - k
        total = self._cum[:, -1]  # (24,)
        c0 = self._cum[:, k]  # (24, ..., 32)
        c1 = self._cum[:, k + 1]
        out = c0 + frac[None] * (c1 - c0) + turns[None] * total.reshape((ROWS,) + (1,) * x_deg.ndim)
        return np.moveaxis(out, 0, -2)

    def _point(self, x_deg: np.ndarray) -> np.ndarray:
        q = (x_deg / AZ_STEP_DEG) % AZ_CELLS
        k = q.astype(np.int64) % AZ_CELLS
        frac = q - np.floor(q)
        v = self._rows[:, k] * (1 - frac[None]) + self._rows[:, (k + 1) % AZ_CELLS] * frac[None]
        return np.moveaxis(v, 0, -2)

    def exposure(self, h0: np.ndarray, h1: np.ndarray) -> np.ndarray:
        """Each pixel's scene temperature averaged over an exposure that turns from heading
        ``h0`` to ``h1`` (deg, shape (n,)): footprint and motion blur. Returns (n, 24, 32)."""
        a = h0[:, None] + self.col_az[None, :]
        b = h1[:, None] + self.col_az[None, :]
        width = (b - a)[:, None, :]
        still = np.abs(width) < 1e-3
        with np.errstate(invalid="ignore", divide="ignore"):
            blurred = (self._integral(b) - self._integral(a)) / width
        if still.any():
            blurred = np.where(still, self._point((a + b) / 2), blurred)
        return np.asarray(blurred)

    def _scene(self, h0: np.ndarray, h1: np.ndarray, t_mid: np.ndarray) -> np.ndarray:
        """The static world as each pixel sees it over an exposure from heading ``h0`` to
        ``h1`` whose middle is at ``t_mid`` (s): here :meth:`exposure`."""
        return self.exposure(h0, h1)

    def _movers(self, values: np.ndarray, t: np.ndarray, h0: np.ndarray, h1: np.ndarray) -> None:
        """Paint the movers over (n, 24, 32) ``values`` seen between headings h0 and h1."""
        px, py = self.params.pitch_deg
        heading = (h0 + h1) / 2
        blur = np.abs(h1 - h0)[:, None]
        for m in self.world.movers:
            rel = (m.azimuth(t) - heading + 180.0) % 360.0 - 180.0  # (n,)
            d = self.col_az[None, :] - rel[:, None]  # pixel centre relative to the mover, deg
            half = (px + blur) / 2
            over_x = overlap(d, half, m.width_deg / 2) / (2 * half)
            over_y = overlap(self.row_el - m.el_deg, py / 2, m.height_deg / 2) / py
            cover = over_y[None, :, None] * over_x[:, None, :]
            values *= 1.0 - cover
            values += cover * m.temp_c

    def frames(
        self,
        t_start: np.ndarray,
        heading_at: Callable[[np.ndarray], np.ndarray],
        numbers: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render frames whose first subpage starts at ``t_start`` (s since power-on).

        Frames must be rendered in order of their numbers (Ta wanders from one
        to the next).

        Args:
            t_start: (n,) start of each frame's first subpage.
            heading_at: The camera's heading (deg) at any times.
            numbers: (n,) frame numbers keying the noise; default 0, 1, 2, ...
                continuing from the last call.

        Returns:
            pixels (n, 24, 32) int16 centi-degC as the sensor reports them, and
            Ta (n,) int16 centi-degC.
        """
        p = self.params
        ts = self.subpage_s
        temps = self._seen(t_start, heading_at)
        if numbers is None:
            numbers = self._next + np.arange(len(t_start))
        self._next = int(numbers[-1]) + 1 if len(numbers) else self._next
        draws = [np.random.default_rng([self.noise_seed, int(k)]) for k in numbers]
        ta = self._ta(t_start + 2 * ts, np.array([g.standard_normal() for g in draws]))
        self._residuals(temps, ta)
        settled = self.world.ambient_c + p.ta_self_heating_c
        temps += self.fixed[None] + p.ta_leak * (ta - settled)[:, None, None]
        if p.noise_rms_c > 0:
            noise = np.stack([g.standard_normal((ROWS, COLS)) for g in draws])
            temps += noise * (p.noise_rms_c * self.gain)[None]
        pixels = np.clip(np.rint(temps * 100), PIXEL_MIN_C * 100, PIXEL_MAX_C * 100)
        return pixels.astype(np.int16), np.rint(ta * 100).astype(np.int16)

    def _seen(
        self, t_start: np.ndarray, heading_at: Callable[[np.ndarray], np.ndarray]
    ) -> np.ndarray:
        """(n, 24, 32) float: what each pixel sees of the world (static scene and movers)
        over its subpage's exposure, for frames starting at ``t_start``."""
        ts = self.subpage_s
        h = heading_at(np.concatenate([t_start, t_start + ts, t_start + 2 * ts])).reshape(3, -1)
        sub = []
        for s in (0, 1):
            v = self._scene(h[s], h[s + 1], t_start + (s + 0.5) * ts)
            self._movers(v, t_start + (s + 0.5) * ts, h[s], h[s + 1])
            sub.append(v)
        return np.asarray(np.where(self.mask1[None], sub[1], sub[0]))

    def mean_frames(
        self, t_start: np.ndarray, heading_at: Callable[[np.ndarray], np.ndarray]
    ) -> np.ndarray:
        """(n, 24, 32) float degC: the frames :meth:`frames` renders, without their temporal
        noise and rounding, and without what does not depend on the motion: the fixed
        pattern and Ta's leak (the residuals of calibration are taken against the settled
        ambient instead of Ta's wander). For the Cramér-Rao bound: two of these at two
        speeds differ as the camera's mean frames do. Stateless: any frames, any order.
        """
        temps = self._seen(t_start, heading_at)
        settled = self.world.ambient_c + self.params.ta_self_heating_c
        self._residuals(temps, np.full(len(t_start), settled))
        return temps

    def pixel_noise_var(self) -> np.ndarray:
        """(24, 32) the variance (degC^2) of each reported pixel about its mean frame: the
        temporal noise and the rounding to 0.01 degC (uniform: 0.01^2 / 12)."""
        return np.asarray((self.params.noise_rms_c * self.gain) ** 2 + 0.01**2 / 12)

    @property
    def subpage_s(self) -> float:
        """How long one subpage takes on this sensor's clock (s)."""
        return self.params.subpage_s

    @property
    def frame_period_s(self) -> float:
        """Time from one frame's start to the next's (two subpages)."""
        return 2 * self.subpage_s

    def _residuals(self, temps: np.ndarray, ta: np.ndarray) -> None:
        """Add to the (n, 24, 32) scene temperatures what calibration leaves (here nothing;
        see :class:`thermal_odometry_cli.sim.realistic.RealisticCamera`)."""

    def _ta(self, t: np.ndarray, draws: np.ndarray) -> np.ndarray:
        p = self.params
        warm = p.ta_self_heating_c * (1.0 - 0.6 * np.exp(-np.maximum(t, 0.0) / p.ta_settle_s))
        steps = draws * p.ta_wander_c * math.sqrt(1 / p.fps / 60)
        walk = self._walk + np.cumsum(steps)
        if len(walk):
            self._walk = float(walk[-1])
        return np.asarray(self.world.ambient_c + warm + walk)


def overlap(d: np.ndarray, half: np.ndarray | float, size_half: float) -> np.ndarray:
    """Length of the overlap of the intervals ``d +- half`` (a pixel's footprint, centred
    ``d`` from a mover's centre) and ``+- size_half`` (the mover), 0 where they miss."""
    return np.asarray(
        np.clip(np.minimum(d + half, size_half) - np.maximum(d - half, -size_half), 0, None)
    )


def _interp_rows(csum: np.ndarray, at: float) -> np.ndarray:
    """Row ``at`` (fractional) of a running sum, linearly interpolated."""
    k = int(np.clip(math.floor(at), 0, csum.shape[0] - 2))
    frac = float(np.clip(at - k, 0.0, 1.0))
    return np.asarray(csum[k] * (1 - frac) + csum[k + 1] * frac)
