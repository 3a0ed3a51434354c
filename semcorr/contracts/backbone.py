"""Contract for ``semcorr.backbones``: dense image feature extractors."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from semcorr.contracts.base import Contract, positive_int


class Backbone(Contract, nn.Module, ABC):
    """Dense per-patch image descriptors.

    ``forward(images)``: ``images`` (B, 3, H, W) float RGB in [0, 1] (the backbone applies its own
    ``mean``/``std`` normalisation) → (B, C, h, w) float features, ``C == feature_dim``,
    ``(h, w) == grid_size(H, W)``.

    What the image is comes from :meth:`input_image`: the frame's colour by default; a backbone may build its
    input from the depth as well (``needs_depth``; e.g. a shaded-depth rendering) and take ``in_channels``
    = 3·k channels (k images side by side in the channel axis, each RGB-like in [0, 1]).

    Geometry of the feature grid, in pixels: cell ``(i, j)`` sees the ``patch_size × patch_size`` window
    whose top-left pixel is ``(i * stride, j * stride)``; its centre in continuous image coordinates is
    ``(i * stride + patch_size / 2, j * stride + patch_size / 2)`` (see :meth:`cell_centres`).
    H and W should be ≥ ``patch_size``; pixels past the last full window are ignored.
    """

    kind: ClassVar[str] = "backbone"

    #: descriptor length C
    feature_dim: int
    #: side of the square window one cell sees, pixels
    patch_size: int
    #: pixels between neighbouring cells
    stride: int
    #: per-channel RGB normalisation applied inside ``forward``
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    #: channels ``forward`` takes (3 · the number of images :meth:`input_image` stacks)
    in_channels: int = 3
    #: whether :meth:`input_image` needs the frame's depth and intrinsics
    needs_depth: bool = False

    def __init__(self) -> None:
        nn.Module.__init__(self)

    @abstractmethod
    def forward(self, images: torch.Tensor) -> torch.Tensor:  # (B,3,H,W) -> (B,C,h,w)
        ...

    def input_image(self, color: np.ndarray, depth: np.ndarray | None = None, intrinsics: Any = None) -> np.ndarray:
        """(H, W, in_channels) uint8 image this backbone runs on, from a frame's ``color`` (H, W, 3) uint8 RGB and,
        when ``needs_depth``, its ``depth`` (H, W) metres and ``intrinsics`` (:class:`semcorr.types.Intrinsics`).
        Default: ``color`` itself."""
        return color

    def grid_size(self, height: int, width: int) -> tuple[int, int]:
        """(h, w) of the feature grid for an image of ``height × width`` pixels."""
        return ((height - self.patch_size) // self.stride + 1, (width - self.patch_size) // self.stride + 1)

    def cell_centres(self, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Continuous pixel coordinates of cell centres: rows (h,) and cols (w,)."""
        h, w = self.grid_size(height, width)
        rows = torch.arange(h, dtype=torch.float32) * self.stride + self.patch_size / 2
        cols = torch.arange(w, dtype=torch.float32) * self.stride + self.patch_size / 2
        return rows, cols

    def normalise(self, images: torch.Tensor) -> torch.Tensor:
        """Apply ``mean``/``std`` to (B, 3, H, W) images in [0, 1]."""
        mean = torch.tensor(self.mean, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
        return (images - mean) / std

    def check_instance(self) -> list[str]:
        problems = positive_int(getattr(self, "feature_dim", None), "feature_dim")
        problems += positive_int(getattr(self, "patch_size", None), "patch_size")
        problems += positive_int(getattr(self, "stride", None), "stride")
        channels = getattr(self, "in_channels", None)
        if not (isinstance(channels, int) and channels > 0 and channels % 3 == 0):
            problems.append(f"in_channels must be a positive multiple of 3, got {channels!r}")
        for attr in ("mean", "std"):
            value = getattr(self, attr, None)
            if not (isinstance(value, (tuple, list)) and len(value) == 3):
                problems.append(f"{attr} must be a sequence of 3 floats, got {value!r}")
        return problems

    def config(self) -> dict[str, Any]:
        return {"feature_dim": self.feature_dim, "patch_size": self.patch_size, "stride": self.stride}
