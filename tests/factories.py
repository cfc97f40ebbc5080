"""Synthetic frames for tests and benchmarks, independent of the simulator.

A smooth random thermal panorama is swept past a 32-column window at the
labelled speeds, so the data has the shape of a real recording (segments,
reversals, timestamps at the frame rate) without any physics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from thermal_odometry_cli.dataset.schema import COLS, NO_SEGMENT, ROWS, FrameBatch
from thermal_odometry_cli.dataset.writer import AcquisitionWriter, WriterConfig

SPEEDS = tuple(float(s) for s in range(20, 201, 20))
T0_NS = 1_700_000_000_000_000_000
PANORAMA_COLS = 720  # 0.5 deg per column
DEG_PER_PIXEL = 55.0 / COLS


def panorama(seed: int) -> np.ndarray:
    """A (24, 720) float field in degC: smooth background plus a few warm blobs."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 2 * np.pi, PANORAMA_COLS, endpoint=False)
    y = np.linspace(-1, 1, ROWS)[:, None]
    field = 22.0 + 1.5 * y
    for k in range(1, 6):
        field = field + rng.normal(0, 1.0 / k) * np.sin(k * x + rng.uniform(0, 2 * np.pi))
    for _ in range(4):
        cx, cy = rng.uniform(0, 2 * np.pi), rng.uniform(-0.6, 0.6)
        d = np.angle(np.exp(1j * (x - cx)))
        field = field + rng.uniform(4, 12) * np.exp(-(d**2) / 0.01 - (y - cy) ** 2 / 0.1)
    return np.asarray(field)


def synthetic_batch(
    n: int,
    *,
    seed: int = 0,
    speeds: tuple[float, ...] = SPEEDS,
    fps: float = 8.0,
    segment_frames: int = 12,
    reversal_frames: int = 2,
    first_index: int = 0,
    t0_ns: int = T0_NS,
) -> FrameBatch:
    """``n`` frames sweeping through ``speeds`` in both directions.

    Each speed gets a positive and a negative pass of ``segment_frames`` frames
    (one segment each), separated by ``reversal_frames`` unlabelled frames.
    """
    rng = np.random.default_rng(seed)
    cycle = segment_frames + reversal_frames
    k = np.arange(n)
    seg = k // cycle
    in_seg = (k % cycle) < segment_frames
    mag = np.array(speeds)[(seg // 2) % len(speeds)]
    sign = np.where(seg % 2 == 0, 1.0, -1.0)
    speed = np.where(in_seg, sign * mag, sign * mag * 0.3).astype(np.float32)
    angle = np.cumsum(speed / fps)
    pano = panorama(seed)
    cols = (angle[:, None] / 0.5 + np.arange(COLS)[None, :] * DEG_PER_PIXEL / 0.5).astype(np.int64)
    pix = pano[:, cols % PANORAMA_COLS].transpose(1, 0, 2)
    pix = pix + rng.normal(0, 0.3, pix.shape)
    return FrameBatch(
        pixels=np.rint(pix * 100).astype(np.int16),
        timestamp_ns=t0_ns + np.rint(k * 1e9 / fps).astype(np.int64),
        sensor_temp=np.full(n, 3050, np.int16) + (k // 64).astype(np.int16) % 5,
        speed_dps=speed,
        angle_deg=(angle % 180).astype(np.float32),
        segment_id=np.where(in_seg, seg, NO_SEGMENT).astype(np.int32),
        frame_index=np.arange(first_index, first_index + n, dtype=np.int64),
    )


def write_dataset(
    root: Path,
    counts: dict[str, list[int]],
    *,
    seed: int = 0,
    durable_frames: int = 8,
    simulated: bool = False,
) -> None:
    """Write one closed acquisition per entry of ``counts[environment]``."""
    config = WriterConfig(durable_frames=durable_frames)
    for env, sizes in counts.items():
        for i, n in enumerate(sizes):
            with AcquisitionWriter.create(
                root, env, speeds_dps=SPEEDS, simulated=simulated, config=config
            ) as w:
                w.append(synthetic_batch(n, seed=seed + 100 * i + len(env)))


PAPER_COUNTS = {
    # The paper's Table 1 totals, split evenly over each environment's acquisitions.
    "lab": [3029, 3029, 3028, 3028],
    "dining": [3033, 3033, 3032, 3032],
    "kitchen": [3031, 3031, 3031, 3031],
    "garden": [2533, 2532, 2532, 2532, 2532, 2532],
}
