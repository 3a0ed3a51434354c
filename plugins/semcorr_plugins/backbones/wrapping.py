"""What the backbone wrappers (``shaded_depth``, ``photometric_mean``) share: the wrapped RGB backbone, and the
view's shading with its smoothing checked."""

from __future__ import annotations

from typing import Any

import numpy as np

from semcorr.contracts.backbone import Backbone
from semcorr.perception.shading import LastShading
from semcorr.registry import BACKBONES, create_backbone


def wrapped_rgb_backbone(backbone: str, backbone_kwargs: dict[str, Any] | None, what: str) -> tuple[Backbone, str]:
    """The registered backbone ``backbone`` built with ``backbone_kwargs``, and its canonical name; ``what`` (the
    wrapper's name) heads the error when it does not take a plain RGB image."""
    inner = create_backbone(backbone, **dict(backbone_kwargs or {}))
    if inner.needs_depth or inner.in_channels != 3:
        raise ValueError(f"{what}: the wrapped backbone {backbone!r} must take an RGB image (it takes "
                         f"{inner.in_channels} channels{', and depth' if inner.needs_depth else ''})")
    return inner, BACKBONES.canonical(backbone)


def checked_shading(smooth_px: float, smooth_m: float, what: str) -> LastShading:
    """:class:`~semcorr.perception.shading.LastShading` with the depth smoothing ``smooth_px`` (pixels) and
    ``smooth_m`` (metres), each checked to be a non-negative number (``what`` heads the error)."""
    for name, value in (("smooth_px", smooth_px), ("smooth_m", smooth_m)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value < 0:
            raise ValueError(f"{what}: {name} must be a non-negative number, got {value!r}")
    return LastShading(float(smooth_px), float(smooth_m))
