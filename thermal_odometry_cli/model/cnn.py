"""The paper's 4-layer CNN, made precise in DESIGN.md section 5.

conv 6 @ 5x5 (padding 2) -> ReLU -> maxpool 2 -> conv 16 @ 5x5 (padding 2) ->
ReLU -> flatten -> FC 120 -> ReLU -> FC 80 -> ReLU -> linear 1. The input is
Nf frames stacked as channels, each averaged over Nr x Nr blocks; the output
is speed / 200.
"""

from __future__ import annotations

import torch
from torch import nn

from thermal_odometry_cli.dataset.schema import COLS, ROWS

TARGET_SCALE = 200.0  # the network predicts speed / 200


def input_shape(nr: int) -> tuple[int, int]:
    """Frame size after Nr x Nr averaging (remainder dropped)."""
    return ROWS // nr, COLS // nr


class ThermalOdometryCNN(nn.Module):
    """The CNN for ``nf`` stacked frames at resolution factor ``nr``."""

    def __init__(self, nf: int = 3, nr: int = 1) -> None:
        super().__init__()
        self.nf, self.nr = nf, nr
        h, w = input_shape(nr)
        self.features = nn.Sequential(
            nn.Conv2d(nf, 6, 5, padding=2),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(6, 16, 5, padding=2),
            nn.ReLU(),
        )
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(16 * (h // 2) * (w // 2), 120),
            nn.ReLU(),
            nn.Linear(120, 80),
            nn.ReLU(),
            nn.Linear(80, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, nf, H, W) -> (B,) predicted speed / 200."""
        return self.head(self.features(x)).squeeze(-1)  # type: ignore[no-any-return]


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
