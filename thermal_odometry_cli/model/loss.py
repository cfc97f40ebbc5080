"""The reverse Huber (berHu) loss with the batch-adaptive threshold of the paper."""

from __future__ import annotations

import torch


def berhu(pred: torch.Tensor, target: torch.Tensor, fraction: float = 0.2) -> torch.Tensor:
    """Mean reverse Huber loss.

    ``L = |e|`` where ``|e| <= c``, else ``(e^2 + c^2) / (2c)``, with
    ``c = fraction * max |e|`` over the batch, detached (no gradient through
    it). When every error is 0, c is 0 and so is the loss.

    Example:
        >>> e = berhu(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 0.0]))
        >>> round(float(e), 4)  # c = 0.2: (1 + 0.04) / 0.4 / 2 for the first, 0 for the second
        1.3
    """
    err = (pred - target).abs()
    c = (fraction * err.max()).detach()
    # c = 0 means every error is 0 and takes the |e| branch; dividing by 1
    # instead keeps the unused branch finite without a host sync on a GPU
    safe_c = torch.where(c > 0, c, torch.ones_like(c))
    quad = (err**2 + c**2) / (2 * safe_c)
    return torch.where(err <= c, err, quad).mean()
