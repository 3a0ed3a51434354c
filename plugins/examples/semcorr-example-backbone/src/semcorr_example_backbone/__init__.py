"""Example third-party backbone for semcorr: hand-made colour + gradient descriptors per patch.

It needs no weights, so it is handy on machines without any pretrained model, and it shows everything a
plugin has to provide: a :class:`semcorr.contracts.Backbone` subclass, declared in ``pyproject.toml``
under ``[project.entry-points."semcorr.backbones"]``.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from semcorr.contracts import Backbone


class ColourGradientBackbone(Backbone):
    """Per-patch descriptor: mean normalised RGB, its spread, and a soft histogram of gradient angles.

    ``forward``: (B, 3, H, W) RGB in [0, 1] → (B, 6 + bins, h, w), one cell per ``patch_size`` window
    every ``stride`` pixels.
    """

    mean = (0.5, 0.5, 0.5)
    std = (0.25, 0.25, 0.25)

    def __init__(self, patch_size: int = 8, stride: int = 4, bins: int = 8) -> None:
        super().__init__()
        if bins < 2:
            raise ValueError(f"bins must be >= 2, got {bins}")
        self.patch_size, self.stride, self.bins = patch_size, stride, bins
        self.feature_dim = 6 + bins
        centres = torch.arange(bins, dtype=torch.float32) * (2 * torch.pi / bins)
        self.register_buffer("centres", centres, persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = self.normalise(images)
        pool = dict(kernel_size=self.patch_size, stride=self.stride)
        mean = F.avg_pool2d(x, **pool)
        spread = (F.avg_pool2d(x * x, **pool) - mean * mean).clamp_min(0).sqrt()
        grey = x.mean(dim=1, keepdim=True)
        gx = F.pad(grey[..., :, 1:] - grey[..., :, :-1], (0, 1, 0, 0))
        gy = F.pad(grey[..., 1:, :] - grey[..., :-1, :], (0, 0, 0, 1))
        magnitude = torch.sqrt(gx * gx + gy * gy + 1e-12)
        angle = torch.atan2(gy, gx) % (2 * torch.pi)
        similarity = torch.cos(angle - self.centres.view(1, -1, 1, 1)).clamp_min(0) ** 4
        hist = F.avg_pool2d(similarity * magnitude, **pool)
        return torch.cat([mean, spread, hist], dim=1)

    def config(self) -> dict[str, Any]:
        return {**super().config(), "bins": self.bins}
