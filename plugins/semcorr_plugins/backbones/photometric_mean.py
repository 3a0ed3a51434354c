"""Any backbone's descriptors averaged over photometric copies of its input: paint matters less, everywhere.

``photometric_mean`` wraps a registered RGB backbone. For each crop it is given, it runs the wrapped backbone on
the crop itself and on ``copies`` photometric copies of it (:func:`semcorr.perception.photometric.photometric_copy`:
the crop retextured with random colour noise lit by the view's shaded depth, cut-outs, hue / saturation /
brightness / contrast, grayscale, blur), and returns the mean of the ``copies + 1`` descriptor maps. What the
copies share is where the surfaces are and how they are lit, not their print, so the mean descriptor leans on
shape. Unlike the training-time copies (``feature_copies``), it acts on every image — the demonstrations and
the new scenes alike — so a model sees the same kind of descriptor in training and prediction.

Copy k of every crop is drawn from the seed ``[seed, k]``: the same crop gives the same descriptors on every
run (the feature cache keeps them). The copies know no object masks (a backbone sees only its crop), so a
retexture repaints the whole crop, objects and table alike, which the shading still tells apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from semcorr.contracts.backbone import Backbone
from semcorr.defaults import DEFAULT_BACKBONE
from semcorr.perception.photometric import PhotometricSettings, photometric_copy
from semcorr_plugins.backbones.wrapping import checked_shading, wrapped_rgb_backbone


class PhotometricMeanBackbone(Backbone):
    """``backbone`` (a registered RGB backbone, built with ``backbone_kwargs``) averaged over the crop and
    ``copies`` photometric copies of it. ``photometric``: :class:`~semcorr.perception.photometric.PhotometricSettings`
    fields (how far a copy departs; its defaults otherwise). ``seed``: copy k is drawn from ``[seed, k]``.
    ``smooth_px`` / ``smooth_m``: the depth's bilateral smoothing before the shading that lights a retextured copy
    (as :func:`~semcorr.perception.shading.shaded_depth`)."""

    needs_depth = True
    #: the colour crop, then the view's shaded depth (grey) that lights a retextured copy
    in_channels = 6

    def __init__(
        self,
        backbone: str = DEFAULT_BACKBONE,
        backbone_kwargs: dict[str, Any] | None = None,
        copies: int = 8,
        seed: int = 0,
        photometric: dict[str, Any] | None = None,
        smooth_px: float = 2.0,
        smooth_m: float = 0.01,
    ) -> None:
        super().__init__()
        if isinstance(copies, bool) or not isinstance(copies, int) or copies < 1:
            raise ValueError(f"PhotometricMeanBackbone: copies must be an integer >= 1, got {copies!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"PhotometricMeanBackbone: seed must be a non-negative integer, got {seed!r}")
        self._shading = checked_shading(smooth_px, smooth_m, "PhotometricMeanBackbone")
        try:
            self.photometric = PhotometricSettings(**dict(photometric or {}))
        except TypeError as exc:
            fields = ", ".join(PhotometricSettings.__dataclass_fields__)
            raise ValueError(f"PhotometricMeanBackbone: photometric takes the fields {fields} ({exc})") from None
        self.inner, self.backbone_name = wrapped_rgb_backbone(backbone, backbone_kwargs, "PhotometricMeanBackbone")
        self.copies, self.seed = int(copies), int(seed)
        self.feature_dim = self.inner.feature_dim
        self.patch_size, self.stride = self.inner.patch_size, self.inner.stride
        self.mean, self.std = self.inner.mean, self.inner.std

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"backbone": "tiny_test", "copies": 2}

    def input_image(self, color: np.ndarray, depth: np.ndarray | None = None, intrinsics: Any = None) -> np.ndarray:
        """(H, W, 6): the colour image, then the view's grey shaded depth."""
        if depth is None or intrinsics is None:
            raise ValueError("photometric_mean backbone: the frame's depth and intrinsics are needed to light its "
                             "retextured copies")
        return np.concatenate([np.asarray(color, np.uint8), self._shading(depth, intrinsics)], axis=-1)

    def copy_images(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 6, H, W) colour + shading in [0, 1] → (B, copies, 3, H, W): each colour crop's photometric copies."""
        if images.ndim != 4 or images.shape[1] != self.in_channels:
            raise ValueError(f"PhotometricMeanBackbone: images must be (B, {self.in_channels}, H, W), got "
                             f"{tuple(images.shape)}")
        out = []
        for image in images.detach().float().clamp(0, 1).cpu():
            hwc = (image.permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
            rgb, shading = np.ascontiguousarray(hwc[..., :3]), np.ascontiguousarray(hwc[..., 3:])
            whole = np.ones(rgb.shape[:2], dtype=bool)
            copies = [photometric_copy(rgb, [self.seed, k], [whole], shading, self.photometric)
                      for k in range(self.copies)]
            out.append(torch.from_numpy(np.stack(copies)).permute(0, 3, 1, 2).float() / 255.0)
        return torch.stack(out).to(device=images.device, dtype=images.dtype)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 6, H, W) colour + shading in [0, 1] → (B, feature_dim, h, w): the wrapped backbone's mean over each
        crop's colour image (as given, not re-quantised) and its ``copies`` photometric copies."""
        copies = self.copy_images(images)  # (B, K, 3, H, W)
        versions = torch.cat([images[:, None, :3], copies], dim=1)  # (B, K + 1, 3, H, W)
        B, V = versions.shape[:2]
        feats = self.inner(versions.flatten(0, 1).contiguous())  # (B · (K + 1), C, h, w)
        return feats.unflatten(0, (B, V)).mean(dim=1)

    def config(self) -> dict[str, Any]:
        return {**super().config(), "model": "photometric_mean", "copies": self.copies, "seed": self.seed,
                "photometric": self.photometric.config(), **self._shading.config(),
                "backbone": self.backbone_name, "backbone_config": self.inner.config()}
