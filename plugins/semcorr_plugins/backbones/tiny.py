"""A tiny deterministic conv backbone for unit tests of code that consumes features. Never a default."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from semcorr.contracts.backbone import Backbone
from semcorr_plugins.backbones.vit import validate_images


class TinyTestBackbone(Backbone):
    """FOR TESTS ONLY: patch conv (3 → ``feature_dim``, ``patch_size`` window, ``stride``) + GELU + 1×1 conv,
    with fixed random weights drawn from ``seed``. Fast (sub-millisecond on small images); not semantic.
    """

    def __init__(self, feature_dim: int = 16, patch_size: int = 8, stride: int = 8, seed: int = 0) -> None:
        super().__init__()
        for name, value in (("feature_dim", feature_dim), ("patch_size", patch_size), ("stride", stride)):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"TinyTestBackbone: {name} must be a positive int, got {value!r}")
        self.feature_dim, self.patch_size, self.stride, self.seed = feature_dim, patch_size, stride, seed
        self.patch = nn.Conv2d(3, feature_dim, kernel_size=patch_size, stride=stride)
        self.mix = nn.Conv2d(feature_dim, feature_dim, kernel_size=1)
        generator = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for param in self.parameters():
                param.copy_(torch.randn(param.shape, generator=generator) / max(1.0, param[0].numel() ** 0.5))
        self.requires_grad_(False)
        self.eval()

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) RGB in [0, 1] → (B, feature_dim, h, w)."""
        validate_images(images, self.patch_size, type(self).__name__)
        return self.mix(torch.nn.functional.gelu(self.patch(self.normalise(images))))

    def config(self) -> dict[str, Any]:
        return {**super().config(), "model": "tiny_conv", "seed": self.seed}
