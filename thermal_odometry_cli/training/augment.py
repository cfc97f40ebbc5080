"""Physically valid augmentation of training windows (``todo train --augment``).

Not the paper's recipe, so off by default. Every transform maps a window the
simulated (or a real) camera could have recorded onto another it could have
recorded, with the label it would then carry:

- **Mixing two scenes.** Rendering is linear in the scene: the lens footprint,
  the motion blur over each subpage's integration and the chess sampling are
  all averages of the scene's temperature. So ``cos(a) * x1 + sin(a) * x2`` of
  two windows *with the same speed* is a window of the scene
  ``cos(a) * s1 + sin(a) * s2`` at that speed, with the same noise level
  (``cos^2 + sin^2 = 1``). ``a`` drawn from the whole circle also inverts
  scenes (hot for cold), which is equally valid. Half the windows are mixed;
  the other half keep their own scene, with its sign flipped half the time.
- **Turning the window 180 degrees, label negated.** The scene then moves the
  other way. The chess subpages stay where they were: pixel (r, c) goes to
  (23 - r, 31 - c), whose parity ``r + c`` is unchanged, so the subpage
  measured second is still the one displaced along the motion.

What it does not do: mirror one axis alone (that swaps the chess subpages'
timing, which no camera does), shift or crop (the CNN's fully connected
layers are tied to position), or mix windows of different speeds.

All draws come from the run's seeded generator, once per epoch on the CPU,
so a run is as deterministic with augmentation as without; the transforms
run on the model's device, a batch at a time, with no per-sample Python work.
Windows are normalised before (per-window mean removed, one scale), and the
transforms keep each window's mean at zero.
"""

from __future__ import annotations

import math
from typing import Any


class Augmenter:
    """Draws and applies the augmentation for one training set.

    Args:
        y: (N,) the training labels (any scale; windows are paired by equal label).
    """

    def __init__(self, y: Any) -> None:
        import torch

        _, group = torch.unique(y.cpu(), return_inverse=True)
        counts = torch.bincount(group)
        self.order = torch.argsort(group, stable=True)  # windows grouped by label
        self.start = (torch.cumsum(counts, 0) - counts)[group]  # each window's group
        self.size = counts[group]
        self._device = y.device
        self.order = self.order.to(y.device)

    def plan(self, n: int, gen: Any) -> dict[str, Any]:
        """One epoch's draws for the ``n`` windows (indexed by window, not by batch slot)."""
        import torch

        u = torch.rand(4, n, generator=gen, dtype=torch.float64)
        partner = self.start + (u[0] * self.size).long().clamp_max(self.size - 1)
        mix = u[1] < 0.5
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
        xb = torch.where(turn.view(shape), xb.flip((-2, -1)), xb)
        yb = torch.where(turn, -y[idx], y[idx])
        return xb.contiguous(memory_format=torch.channels_last), yb
