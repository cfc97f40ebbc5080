"""Physically valid augmentation of training windows (``todo train --augment``).

Not the paper's recipe, so off by default. Every transform maps a window the
simulated camera could have recorded onto another it could have recorded,
with the label it would then carry (for a real camera, to the extent that its
readings are linear in the scene's temperature: docs/training.md):

- **Mixing two scenes.** Rendering is linear in the scene: the lens footprint,
  the motion blur over each subpage's integration and the chess sampling are
  all averages of the scene's temperature. So ``cos(a) * x1 + sin(a) * x2`` of
  two windows *with the same speed* is a window of the scene
  ``cos(a) * s1 + sin(a) * s2`` at that speed, with the same noise level
  (``cos^2 + sin^2 = 1``). ``a`` drawn from the whole circle also inverts
  scenes (hot for cold), which is equally valid. Half the windows are mixed
  with a window of their speed drawn from all of them (itself, one time in
  their number: that only rescales it); the other half, and every window
  that is the only one of its speed, keep their own scene, with its sign
  flipped half the time.
- **Mirroring the window, label negated.** The scene then moves the other
  way. The mirror must leave the subpages where they are, so that the one
  measured second is still the one displaced along the motion: in chess
  readout that is the 180-degree turn, (r, c) to (23 - r, 31 - c), which keeps
  the parity of r + c (a mirror of one axis alone would swap the subpages);
  in interleaved readout (subpages are alternate rows) it is the left-right
  mirror, which keeps every row.

What it does not do: shift or crop (the CNN's fully connected layers are
tied to position), or mix windows of different speeds.

All draws come from the run's seeded generator, once per epoch on the CPU,
so a run is as deterministic with augmentation as without; the transforms
run on the model's device, a batch at a time, with no per-sample Python work.
Windows are normalised before (per-window mean removed, one scale), and the
transforms keep each window's mean at zero.
"""

from __future__ import annotations

import math
from typing import Any

from thermal_odometry_cli.mlx90640 import mirror_dims


class Augmenter:
    """Draws and applies the augmentation for one training set.

    Args:
        y: (N,) the training labels (any scale; windows are paired by equal label).
        reading_pattern: The sensor's (the manifest's ``sensor.reading_pattern``).
    """

    def __init__(self, y: Any, reading_pattern: str = "chess") -> None:
        import torch

        self.dims = mirror_dims(reading_pattern)
        _, group = torch.unique(y.cpu(), return_inverse=True)
        counts = torch.bincount(group)
        # the windows grouped by label; each window's group is order[start : start + size]
        order = torch.argsort(group, stable=True)
        self.start = (torch.cumsum(counts, 0) - counts)[group]
        self.size = counts[group]
        self.order = order.to(y.device)
        self._device = y.device

    def plan(self, n: int, gen: Any) -> dict[str, Any]:
        """One epoch's draws for the ``n`` windows (indexed by window, not by batch slot)."""
        import torch

        u = torch.rand(4, n, generator=gen, dtype=torch.float64)
        # a window of the same label (itself, 1 in size times: that only rescales it)
        partner = self.start + (u[0] * self.size).long().clamp_max(self.size - 1)
        mix = (u[1] < 0.5) & (self.size > 1)
        angle = torch.where(mix, u[2] * 2 * math.pi, torch.where(u[2] < 0.5, 0.0, math.pi))
        d = self._device
        return {
            "partner": partner.to(d),
            "a": torch.cos(angle).float().to(d),
            "b": torch.where(mix, torch.sin(angle), 0.0).float().to(d),
            "turn": (u[3] < 0.5).to(d),
        }

    def apply(self, x: Any, y: Any, idx: Any, plan: dict[str, Any]) -> tuple[Any, Any]:
        """The augmented batch for windows ``idx`` of ``x`` (N, nf, H, W) and ``y`` (N,)."""
        import torch

        shape = (-1, 1, 1, 1)
        other = self.order[plan["partner"][idx]]
        xb = plan["a"][idx].view(shape) * x[idx] + plan["b"][idx].view(shape) * x[other]
        turn = plan["turn"][idx]
        xb = torch.where(turn.view(shape), xb.flip(self.dims), xb)
        yb = torch.where(turn, -y[idx], y[idx])
        return xb.contiguous(memory_format=torch.channels_last), yb
