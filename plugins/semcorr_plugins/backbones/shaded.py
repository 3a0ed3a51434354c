"""Any backbone on a shaded rendering of the frame's depth: features that see shape, not paint.

``shaded_depth`` wraps a registered RGB backbone. Its input image is the view's own depth, back-projected,
its surface normals lit by a light at the camera, grey (:func:`semcorr.perception.shading.shaded_depth`):
the same mug under any texture gives the same image, so handles, rims and walls get the same descriptors
on mugs of another family. ``image="rgb+shaded"`` runs the wrapped backbone on the colour image and on the
shaded one and puts the two descriptors side by side (twice the channels).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch

from semcorr.contracts.backbone import Backbone
from semcorr.defaults import DEFAULT_BACKBONE
from semcorr_plugins.backbones.wrapping import checked_shading, wrapped_rgb_backbone

IMAGES = ("shaded", "rgb+shaded")


class ShadedDepthBackbone(Backbone):
    """``backbone`` (a registered RGB backbone, built with ``backbone_kwargs``) run on the shaded depth of each
    view (``image="shaded"``), or on the colour image and the shaded depth, features concatenated
    (``"rgb+shaded"``). ``smooth_px`` / ``smooth_m``: the bilateral smoothing of the depth before its normals
    are taken (spatial sigma in pixels, range sigma in metres; ``smooth_px=0`` = raw depth)."""

    needs_depth = True

    def __init__(
        self,
        backbone: str = DEFAULT_BACKBONE,
        backbone_kwargs: dict[str, Any] | None = None,
        image: Literal["shaded", "rgb+shaded"] = "shaded",
        smooth_px: float = 2.0,
        smooth_m: float = 0.01,
    ) -> None:
        super().__init__()
        if image not in IMAGES:
            raise ValueError(f"ShadedDepthBackbone: image must be one of {', '.join(IMAGES)}, got {image!r}")
        self._shading = checked_shading(smooth_px, smooth_m, "ShadedDepthBackbone")
        self.inner, self.backbone_name = wrapped_rgb_backbone(backbone, backbone_kwargs, "ShadedDepthBackbone")
        self.image = image
        self.copies = 1 if image == "shaded" else 2
        self.in_channels = 3 * self.copies
        self.feature_dim = self.inner.feature_dim * self.copies
        self.patch_size, self.stride = self.inner.patch_size, self.inner.stride
        self.mean, self.std = self.inner.mean, self.inner.std

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"backbone": "tiny_test"}

    def input_image(self, color: np.ndarray, depth: np.ndarray | None = None, intrinsics: Any = None) -> np.ndarray:
        """(H, W, 3) grey shaded depth, or (H, W, 6) colour then shaded depth for ``"rgb+shaded"``."""
        if depth is None or intrinsics is None:
            raise ValueError("shaded_depth backbone: the frame's depth and intrinsics are needed to shade it")
        shaded = self._shading(depth, intrinsics)
        return shaded if self.copies == 1 else np.concatenate([np.asarray(color, np.uint8), shaded], axis=-1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3 · copies, H, W) in [0, 1] → (B, feature_dim, h, w): the wrapped backbone on each 3-channel
        image, features side by side."""
        if images.ndim != 4 or images.shape[1] != self.in_channels:
            raise ValueError(f"ShadedDepthBackbone ({self.image}): images must be (B, {self.in_channels}, H, W), "
                             f"got {tuple(images.shape)}")
        chunks = images.split(3, dim=1)
        return torch.cat([self.inner(chunk.contiguous()) for chunk in chunks], dim=1)

    def config(self) -> dict[str, Any]:
        return {**super().config(), "model": "shaded_depth", "image": self.image, **self._shading.config(),
                "backbone": self.backbone_name, "backbone_config": self.inner.config()}
