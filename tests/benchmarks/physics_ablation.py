"""What each realistic effect costs the phase-correlation baseline (and trained runs): one
acquisition rendered with every effect, then with each one turned off in turn.

Run on demand (not part of the test suite; about 20 s per acquisition and variant):

    python -m tests.benchmarks.physics_ablation [--seed 0] [--acquisitions lab-04,garden-01]
        [--run RUNS/shift/nf3-nr1/fold-13 ...]

Each acquisition of the ``paper`` preset (its length there) is rendered under the
realistic physics as ``todo simulate`` renders it, and again with one effect off (the
sensor's draw, the mount's or the servo's set to the ideal value, or the world built
without its realistic additions), and under the ideal physics. The raw baseline
(no lens remap, no gain) is scored on the windows of Nf=3 consecutive frames of one
constant-speed segment, as ``todo baseline`` scores them. Then each effect alone
("only: X off" renders X *on* and every other effect off), and the mount's roll and
pitch each off alone. Each ``--run`` (a run directory, Nf=3, Nr=1) is scored as trained
on the same windows of each rendering: the cost of each effect to a learned model, beside
the baseline's. A run that trained on one of the acquisitions (the renderings are its
world) is refused: give its fold's held-out run. Prints a markdown table for
docs/results.md. The numbers are simulated.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import torch

from thermal_odometry_cli.dataset.schema import ENVIRONMENTS
from thermal_odometry_cli.evaluation.baseline import window_speeds
from thermal_odometry_cli.evaluation.estimators import predict
from thermal_odometry_cli.model.checkpoint import load_model, read_run_info
from thermal_odometry_cli.sim import physics, presets, scene
from thermal_odometry_cli.sim.presets import PRESETS, AcquisitionSim, SimulateConfig

NF = 3

OFF: dict[str, tuple[dict[str, Any], dict[str, Any], bool, bool]] = {
    # name: (sensor fields set to ideal, mount fields set to ideal, servo errors, world additions)
    "all effects": ({}, {}, True, True),
    "lens projection off (equal-angle)": (
        {"projection": "equal-angle", "k1": 0.0, "k2": 0.0},
        {},
        True,
        True,
    ),
    "lens blur off": ({"blur_px": 0.0}, {}, True, True),
    "pointing error off": ({"pointing_az_deg": 0.0, "pointing_el_deg": 0.0}, {}, True, True),
    "mount tilt off": ({}, {"roll_deg": 0.0, "pitch_deg": 0.0}, True, True),
    "axis offset off (no parallax)": ({}, {"axis_offset_m": 0.0}, True, True),
    "residuals off (non-uniformity, stripes, chess)": (
        {"nonuniformity": 0.0, "stripe_c": 0.0, "chess_c": 0.0},
        {},
        True,
        True,
    ),
    "clock error off": ({"clock_error": 0.0}, {}, True, True),
    "servo errors off": ({}, {}, False, True),
    "world additions off (ideal world)": ({}, {}, True, False),
}


PARTS: dict[str, tuple[dict[str, Any], dict[str, Any], bool, bool]] = {
    # parts of an effect of OFF, each off alone (not among the "only" renderings)
    "mount roll off": ({}, {"roll_deg": 0.0}, True, True),
    "mount pitch off": ({}, {"pitch_deg": 0.0}, True, True),
}


def _only(name: str) -> tuple[dict[str, Any], dict[str, Any], bool, bool]:
    """Every effect off but ``name``'s."""
    sensor: dict[str, Any] = {}
    mount: dict[str, Any] = {}
    for other, (s, m, _, _) in OFF.items():
        if other != name:
            sensor.update(s)
            mount.update(m)
    return sensor, mount, name == "servo errors off", name == "world additions off (ideal world)"


def _score(batch: Any, fov_x: float, fps: float, runs: list[Any]) -> list[float]:
    """The RMSE (deg/s) of the raw baseline, then of each ``(model, scale)`` in ``runs``, on
    the windows of NF frames of one constant-speed segment."""
    seg = batch.segment_id
    start = np.flatnonzero(
        (seg[: -NF + 1] >= 0) & (seg[: -NF + 1] == seg[NF - 1 :]) & (seg[: -NF + 1] == seg[1:-1])
    )
    pixels = batch.pixels.astype(np.float64) / 100.0
    y = batch.speed_dps[start + NF - 1].astype(np.float64)
    ests = [window_speeds(pixels, start, NF, fov_x, fps)]
    if runs:
        x = np.stack([pixels[start + j] for j in range(NF)], axis=1).astype(np.float32)
        ests += [predict(model, scale, x).astype(np.float64) for model, scale in runs]
    return [float(np.sqrt(np.mean((e - y) ** 2))) for e in ests]


def _render(config: SimulateConfig, env: str, index: int, frames: int, name: str) -> Any:
    only = name.startswith("only: ")
    sensor_off, mount_off, servo_on, world_on = (
        _only(name[6:]) if only else OFF.get(name) or PARTS[name]
    )
    saved = physics.draw_mount, scene.build_world
    sensor = config.sensor_draw()
    assert sensor is not None
    servo = config.servo_draw() if servo_on else None
    world = saved[1] if world_on else lambda *a, physics, **k: saved[1](*a, **k)
    with (
        mock.patch.object(presets, "draw_mount", lambda *a: replace(saved[0](*a), **mount_off)),
        mock.patch.object(presets, "build_world", world),
    ):
        cfg = replace(config)
        object.__setattr__(cfg, "sensor_draw", lambda: replace(sensor, **sensor_off))
        object.__setattr__(cfg, "servo_draw", lambda: servo)
        return AcquisitionSim(cfg, env, index, frames).batch()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--acquisitions", default="lab-04,garden-01")
    ap.add_argument("--run", type=Path, action="append", default=[], help="a run directory")
    args = ap.parse_args()
    torch.set_num_threads(1)
    runs = [load_model(d / "checkpoint.pt") for d in args.run]
    acqs = args.acquisitions.split(",")
    for d in args.run:
        info = read_run_info(d) or {}
        if (info.get("recipe", {}).get("nf"), info.get("recipe", {}).get("nr")) != (NF, 1):
            raise SystemExit(f"{d} is not an Nf={NF}, Nr=1 run")
        trained = set(info.get("train_acquisitions", [])) & set(acqs)
        if trained:
            raise SystemExit(f"{d} trained on {', '.join(sorted(trained))}: give a held-out run")
    config = SimulateConfig(preset="paper", seed=args.seed)
    ideal = SimulateConfig(preset="paper", seed=args.seed, physics="ideal")
    fov_x, fps = config.sensor.fov_deg[0], config.sensor.fps
    table: dict[str, list[list[float]]] = {}
    for acq in acqs:
        env, _, idx = acq.partition("-")
        index = int(idx)
        frames = PRESETS["paper"][env][index - 1]
        assert env in ENVIRONMENTS
        names = [*OFF, *PARTS, *(f"only: {n}" for n in OFF if n != "all effects")]
        for name in names:
            table.setdefault(name, []).append(
                _score(_render(config, env, index, frames, name), fov_x, fps, runs)
            )
        table.setdefault("ideal physics", []).append(
            _score(AcquisitionSim(ideal, env, index, frames).batch(), fov_x, fps, runs)
        )
    who = ["raw baseline", *(str(d) for d in args.run)]
    heads = [f"{a}: {w} RMSE (deg/s)" for a in acqs for w in who]
    print("| rendered with | " + " | ".join(heads) + " |")
    print("|---|" + "---|" * len(heads))
    for name, vals in table.items():
        if name.startswith("only: "):  # "only: lens blur off" renders the blur alone
            name = "only the " + name[6:].split(" off")[0] + " (every other effect off)"
        print(f"| {name} | " + " | ".join(f"{x:.2f}" for v in vals for x in v) + " |")


if __name__ == "__main__":
    main()
