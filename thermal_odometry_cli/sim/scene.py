"""Thermal worlds: 360 deg panoramic temperature fields of the paper's four environments.

A :class:`World` is what the camera on the servo can see from one spot: a
static panorama (azimuth 0..360 deg, elevation -40..+40 deg, enough for the
110 x 75 deg lens) on a 0.25 deg grid, in degC, plus a few *movers* (people
walking) that move on their own, so that not all image motion is the camera's.

Azimuth increases counter-clockwise seen from above, like the servo angle.

Clutter follows the paper's Table 1:

- ``lab`` (low): walls near ambient with faint gradients, a few warm
  instruments, ceiling lights, a cool window.
- ``dining`` and ``kitchen`` (medium): tables, lamps, seated people, windows,
  a radiator; in the kitchen a stove with hot plates, an oven and a fridge.
- ``garden`` (high): sky far colder than the ground above a tree line,
  foliage texture, sunlit walls, paving, people.

Acquisitions of one environment share its layout (the same room) but differ in
camera position (objects shift and change apparent size), heading, time of
day, ambient temperature and which people are where. Everything is
deterministic from the seeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from thermal_odometry_cli.errors import SimulationError

AZ_STEP_DEG = 0.25
EL_MAX_DEG = 40.0
AZ_CELLS = round(360 / AZ_STEP_DEG)
EL_CELLS = round(2 * EL_MAX_DEG / AZ_STEP_DEG) + 1


def azimuths() -> np.ndarray:
    """Cell centres in azimuth (deg), increasing counter-clockwise."""
    return np.arange(AZ_CELLS) * AZ_STEP_DEG


def elevations() -> np.ndarray:
    """Cell centres in elevation (deg), top row first (+40 .. -40)."""
    return EL_MAX_DEG - np.arange(EL_CELLS) * AZ_STEP_DEG


@dataclass(frozen=True)
class Mover:
    """A warm body that walks back and forth on its own.

    Its centre azimuth is ``az_deg + amplitude_deg * sin(2 pi t / period_s + phase)``.
    """

    az_deg: float
    el_deg: float
    width_deg: float
    height_deg: float
    temp_c: float
    amplitude_deg: float
    period_s: float
    phase: float

    def azimuth(self, t: np.ndarray) -> np.ndarray:
        return self.az_deg + self.amplitude_deg * np.sin(2 * np.pi * t / self.period_s + self.phase)


@dataclass
class World:
    """What the camera can see from one place.

    Attributes:
        panorama: (EL_CELLS, AZ_CELLS) float32 degC; row 0 is +40 deg elevation.
        movers: People (or anything) that move on their own.
        ambient_c: Air temperature, which the sensor's own temperature follows.
        params: How it was generated (for the manifest).
    """

    panorama: np.ndarray
    movers: tuple[Mover, ...] = ()
    ambient_c: float = 22.0
    params: dict[str, Any] = field(default_factory=dict)


# --- painting helpers ------------------------------------------------------


def _fractal(
    rng: np.random.Generator, beta: float, shape: tuple[int, int] = (EL_CELLS, AZ_CELLS)
) -> np.ndarray:
    """Unit-variance noise with a 1/f^beta spectrum, periodic in azimuth."""
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    f = np.sqrt(fx**2 + fy**2)
    f[0, 0] = np.inf
    spec = np.fft.rfft2(white) / f ** (beta / 2)
    out = np.fft.irfft2(spec, s=shape)
    return np.asarray((out - out.mean()) / (out.std() + 1e-12))


def _az_distance(az: np.ndarray, centre: float) -> np.ndarray:
    """Signed angular distance (deg) from ``centre``, wrapped to [-180, 180)."""
    return (az - centre + 180.0) % 360.0 - 180.0


def _soft_box(
    az_c: float, el_c: float, width: float, height: float, edge: float = 0.5
) -> np.ndarray:
    """Coverage (0..1) of an axis-aligned box with soft edges (deg)."""
    az = _az_distance(azimuths(), az_c)[None, :]
    el = (elevations() - el_c)[:, None]

    def ramp(d: np.ndarray, half: float) -> np.ndarray:
        return np.asarray(np.clip((half - np.abs(d)) / edge + 0.5, 0.0, 1.0))

    return np.asarray(ramp(az, width / 2) * ramp(el, height / 2))


def _soft_ellipse(
    az_c: float, el_c: float, width: float, height: float, edge: float = 0.5
) -> np.ndarray:
    az = _az_distance(azimuths(), az_c)[None, :] / (width / 2)
    el = (elevations() - el_c)[:, None] / (height / 2)
    r = np.sqrt(az**2 + el**2)
    scale = edge / max(min(width, height) / 2, 1e-6)
    return np.asarray(np.clip((1.0 - r) / scale + 0.5, 0.0, 1.0))


def _paint(pano: np.ndarray, mask: np.ndarray, temp: float | np.ndarray) -> None:
    pano *= 1.0 - mask
    pano += mask * temp


def _person(pano: np.ndarray, az: float, el: float, scale: float, temp: float) -> None:
    """A seated or standing person: a head and a cooler (clothed) torso."""
    _paint(pano, _soft_ellipse(az, el - 6 * scale, 9 * scale, 14 * scale), temp - 4.0)
    _paint(pano, _soft_ellipse(az, el + 3 * scale, 4 * scale, 5.5 * scale), temp)


# --- the environments ------------------------------------------------------


@dataclass(frozen=True)
class Placement:
    """Where the camera stands in the environment for one acquisition."""

    heading_deg: float
    shift_deg: float  # objects shift in azimuth by up to this much
    zoom: float  # apparent size factor (closer > 1)
    hour: float  # local time of day
    ambient_c: float
    people: int

    def at(self, rng: np.random.Generator, az: float) -> float:
        """An object's azimuth seen from this placement."""
        return float((az + self.heading_deg + rng.uniform(-self.shift_deg, self.shift_deg)) % 360)


def _indoor_base(rng: np.random.Generator, p: Placement, texture: float) -> np.ndarray:
    el = elevations()[:, None]
    # Warm air under the ceiling, a cooler floor, faint structure in the walls.
    pano = p.ambient_c + 0.03 * el + texture * _fractal(rng, 3.0)
    pano = pano + 0.3 * texture * _fractal(rng, 1.6)
    pano[el[:, 0] < -25, :] -= 1.0
    return np.asarray(pano)


def _windows(
    rng: np.random.Generator, pano: np.ndarray, p: Placement, n: int, layout: np.random.Generator
) -> None:
    outside = 8.0 + 10.0 * math.sin(math.pi * (p.hour - 6) / 12) if 6 < p.hour < 18 else 6.0
    for _ in range(n):
        az = p.at(rng, layout.uniform(0, 360))
        w, h = layout.uniform(20, 45) * p.zoom, layout.uniform(18, 30) * p.zoom
        glass = p.ambient_c + 0.4 * (outside - p.ambient_c)
        _paint(pano, _soft_box(az, 8, w + 3, h + 3), p.ambient_c - 1.0)  # frame
        _paint(pano, _soft_box(az, 8, w, h), glass)


def _lab(rng: np.random.Generator, layout: np.random.Generator, p: Placement) -> np.ndarray:
    pano = _indoor_base(rng, p, texture=0.25)
    for _ in range(4):  # warm instruments on benches
        az = p.at(rng, layout.uniform(0, 360))
        w, h = layout.uniform(4, 12) * p.zoom, layout.uniform(3, 8) * p.zoom
        _paint(
            pano, _soft_box(az, layout.uniform(-18, -5), w, h), p.ambient_c + layout.uniform(6, 18)
        )
    for _ in range(3):  # ceiling lights
        az = p.at(rng, layout.uniform(0, 360))
        _paint(pano, _soft_box(az, 34, 10 * p.zoom, 3), p.ambient_c + layout.uniform(8, 14))
    _windows(rng, pano, p, 1, layout)
    return pano


def _room(
    rng: np.random.Generator, layout: np.random.Generator, p: Placement, kitchen: bool
) -> np.ndarray:
    pano = _indoor_base(rng, p, texture=0.5)
    for _ in range(3):  # tables: slightly cool tops, legs
        az = p.at(rng, layout.uniform(0, 360))
        w = layout.uniform(18, 35) * p.zoom
        _paint(pano, _soft_box(az, -14, w, 3.0), p.ambient_c - 1.5)
        for side in (-1, 1):
            _paint(pano, _soft_box(az + side * w * 0.42, -26, 1.5, 20), p.ambient_c - 0.8)
    for _ in range(2):  # lamps
        az = p.at(rng, layout.uniform(0, 360))
        _paint(
            pano,
            _soft_ellipse(az, layout.uniform(10, 30), 4 * p.zoom, 4 * p.zoom),
            p.ambient_c + layout.uniform(15, 35),
        )
    az = p.at(rng, layout.uniform(0, 360))  # radiator
    _paint(
        pano,
        _soft_box(az, -20, 25 * p.zoom, 10 * p.zoom),
        p.ambient_c + 20 + layout.uniform(-5, 10),
    )
    _windows(rng, pano, p, 2, layout)
    if kitchen:
        az = p.at(rng, layout.uniform(0, 360))  # stove with hot plates
        _paint(pano, _soft_box(az, -12, 30 * p.zoom, 4), p.ambient_c + 8)
        for k in range(4):
            if layout.uniform() < 0.7:
                plate = az + (k - 1.5) * 7 * p.zoom
                _paint(
                    pano, _soft_ellipse(plate, -11, 5 * p.zoom, 2.5), float(layout.uniform(60, 180))
                )
        az2 = (az + layout.uniform(-40, 40)) % 360  # oven door
        _paint(
            pano,
            _soft_box(az2, -25, 22 * p.zoom, 14 * p.zoom),
            p.ambient_c + layout.uniform(15, 35),
        )
        az3 = p.at(rng, layout.uniform(0, 360))  # fridge: cool front, warm grille
        _paint(pano, _soft_box(az3, -5, 22 * p.zoom, 55), p.ambient_c - 4)
        _paint(pano, _soft_box(az3, -33, 20 * p.zoom, 4), p.ambient_c + 9)
    return pano


def _garden(rng: np.random.Generator, layout: np.random.Generator, p: Placement) -> np.ndarray:
    az = azimuths()
    el = elevations()[:, None]
    sun = max(0.0, math.sin(math.pi * (p.hour - 6) / 12))
    sky = -28.0 + 6.0 * layout.uniform() - 6.0 * sun + 5.0 * np.clip(el / 40, 0, 1)
    ground = p.ambient_c + 8.0 * sun + 2.5 * _fractal(rng, 2.2)
    # The tree line: a rough skyline between +2 and +22 deg elevation.
    skyline = (
        10.0
        + 6.0 * _fractal(rng, 2.0, (1, AZ_CELLS))[0]
        + 4.0 * np.sin(np.radians(az) * 3 + layout.uniform(0, 6))
    )
    foliage = p.ambient_c - 2.0 + 3.0 * sun + 3.5 * _fractal(rng, 1.4) + 1.5 * _fractal(rng, 0.6)
    above = el > skyline[None, :]
    horizon = el < -2.0
    pano = np.where(above, sky + 1.5 * _fractal(rng, 2.5), foliage)
    pano = np.where(horizon, ground, pano)
    for _ in range(2):  # sunlit walls with windows
        a = p.at(rng, layout.uniform(0, 360))
        w, h = layout.uniform(30, 60) * p.zoom, layout.uniform(15, 25) * p.zoom
        wall = p.ambient_c + 4 + 18 * sun * layout.uniform(0.5, 1.0)
        _paint(pano, _soft_box(a, 2, w, h), wall)
        for k in range(2):
            _paint(pano, _soft_box(a + (k - 0.5) * w * 0.45, 4, 5 * p.zoom, 6 * p.zoom), wall - 12)
    for _ in range(3):  # paving slabs and a bench, warmed by the sun
        a = p.at(rng, layout.uniform(0, 360))
        _paint(
            pano, _soft_box(a, -30, layout.uniform(15, 40) * p.zoom, 10), p.ambient_c + 14 * sun + 2
        )
    return np.asarray(pano)


def _placement(env: str, rng: np.random.Generator) -> Placement:
    outdoor = env == "garden"
    hour = float(rng.uniform(8, 19))
    ambient = float(rng.uniform(12, 27) if outdoor else rng.uniform(19.5, 24.5))
    return Placement(
        heading_deg=float(rng.uniform(0, 360)),
        shift_deg=6.0,
        zoom=float(rng.uniform(0.8, 1.25)),
        hour=hour,
        ambient_c=ambient,
        people=int(rng.integers(0, 2) if env == "lab" else rng.integers(1, 4)),
    )


def build_world(environment: str, layout_seed: int, acquisition_seed: int) -> World:
    """The world of one acquisition.

    Args:
        environment: ``lab``, ``dining``, ``kitchen`` or ``garden``.
        layout_seed: Fixes the environment's layout (the same room for every
            acquisition of it).
        acquisition_seed: Fixes where the camera stands, when, and the people.

    Raises:
        SimulationError: for an environment the simulator has no model of.
    """
    rng = np.random.default_rng(acquisition_seed)
    layout = np.random.default_rng(layout_seed)
    p = _placement(environment, rng)
    if environment == "lab":
        pano = _lab(rng, layout, p)
    elif environment in ("dining", "kitchen"):
        pano = _room(rng, layout, p, kitchen=environment == "kitchen")
    elif environment == "garden":
        pano = _garden(rng, layout, p)
    else:
        raise SimulationError(f"the simulator has no model of environment {environment!r}")
    # Seated people are part of the panorama; walking ones are movers.
    seated = rng.integers(0, p.people + 1)
    for _ in range(seated):
        _person(pano, float(rng.uniform(0, 360)), -8.0, p.zoom, float(rng.uniform(31, 34)))
    movers = tuple(
        Mover(
            az_deg=float(rng.uniform(0, 360)),
            el_deg=float(rng.uniform(-6, 0)),
            width_deg=float(rng.uniform(7, 12) * p.zoom),
            height_deg=float(rng.uniform(28, 40) * p.zoom),
            temp_c=float(rng.uniform(29, 33)),
            amplitude_deg=float(rng.uniform(5, 25)),
            period_s=float(rng.uniform(8, 30)),
            phase=float(rng.uniform(0, 2 * np.pi)),
        )
        for _ in range(int(p.people - seated))
    )
    params = {
        "environment": environment,
        "heading_deg": round(p.heading_deg, 3),
        "zoom": round(p.zoom, 4),
        "hour": round(p.hour, 3),
        "ambient_c": round(p.ambient_c, 3),
        "seated_people": int(seated),
        "walking_people": len(movers),
    }
    return World(
        panorama=pano.astype(np.float32), movers=movers, ambient_c=p.ambient_c, params=params
    )
