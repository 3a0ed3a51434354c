"""Photometric copies of a demonstration's first colour frame, for descriptors that do not key on its paint.

A model trained on one demonstration sees one texture per object; the test objects wear others. Each copy
(:func:`photometric_copy`) changes how the objects look and nothing of where they are: the same pixels are the
same surface points, so the backbone's descriptors of copy k, sampled at the training points' pixels, are
what those points would look like under other paint. Steps, each drawn from the copy's own seed:

1. *retexture* (probability ``retexture``, per object): the object's pixels get a new random texture — smooth
   colour noise at a random scale — lit by the view's shaded depth
   (:func:`semcorr.perception.shading.shaded_depth`), so the surface keeps its shading and loses its print;
2. *cut-outs*: up to ``cutouts`` rectangles inside each object's mask, each a random flat colour;
3. *colour jitter*: hue turned by a uniform angle (``hue``), saturation, brightness and contrast scaled by
   factors in their ranges;
4. *grayscale* (probability ``grayscale``) and *Gaussian blur* (probability ``blur``, sigma in
   ``blur_sigma`` pixels).

Pixels outside the masks are changed only by steps 3–4. Pure NumPy and OpenCV; the same seed gives the same
image on every machine.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np


@dataclass(frozen=True)
class PhotometricSettings:
    """How far a copy departs from the frame (see the module's steps). Ranges are (low, high)."""

    retexture: float = 0.5
    cutouts: int = 3
    hue: bool = True
    saturation: tuple[float, float] = (0.5, 1.5)
    brightness: tuple[float, float] = (0.7, 1.3)
    contrast: tuple[float, float] = (0.7, 1.3)
    grayscale: float = 0.2
    blur: float = 0.3
    blur_sigma: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self) -> None:
        for name in ("retexture", "grayscale", "blur"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"PhotometricSettings.{name} is a probability in [0, 1], got {p}")
        if self.cutouts < 0:
            raise ValueError(f"PhotometricSettings.cutouts must be >= 0, got {self.cutouts}")
        for name in ("saturation", "brightness", "contrast", "blur_sigma"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"PhotometricSettings.{name} must be (low, high) with 0 <= low <= high, got "
                                 f"{getattr(self, name)}")

    def config(self) -> dict[str, Any]:
        return asdict(self)


def random_texture(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """(height, width, 3) float32 texture in [0, 1]: colour noise on a grid of 2–16 cells a side, smoothly
    upsampled (bicubic), its contrast stretched to the full range."""
    import cv2

    cells = int(rng.integers(2, 17))
    grid = rng.random((cells, cells, 3)).astype(np.float32)
    tex = cv2.resize(grid, (max(1, width), max(1, height)), interpolation=cv2.INTER_CUBIC)
    lo, hi = tex.min(axis=(0, 1), keepdims=True), tex.max(axis=(0, 1), keepdims=True)
    return np.clip((tex - lo) / np.maximum(hi - lo, 1e-6), 0.0, 1.0)


def _box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return None
    return int(rows.min()), int(cols.min()), int(rows.max()) + 1, int(cols.max()) + 1


def photometric_copy(image: np.ndarray, seed: int | Sequence[int], masks: Sequence[np.ndarray],
                     shading: np.ndarray | None = None, settings: PhotometricSettings | None = None) -> np.ndarray:
    """(H, W, 3) uint8 copy of ``image`` (H, W, 3) uint8 RGB with the objects of ``masks`` ((H, W) bool each)
    repainted and the whole frame jittered, drawn from ``seed`` (see the module's steps). ``shading``: the view's
    shaded depth ((H, W, 3) or (H, W) uint8, :func:`~semcorr.perception.shading.shaded_depth`), which lights a
    retextured object; None skips the retexture step."""
    import cv2

    settings = settings or PhotometricSettings()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"photometric_copy: image must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    h, w = image.shape[:2]
    for k, m in enumerate(masks):
        if np.shape(m) != (h, w):
            raise ValueError(f"photometric_copy: mask {k} is {np.shape(m)}, the image {(h, w)}")
    rng = np.random.default_rng(seed)
    out = image.astype(np.float32) / 255.0
    light = None
    if shading is not None:
        light = np.asarray(shading, np.float32)
        light = (light.mean(axis=2) if light.ndim == 3 else light) / 255.0
        if light.shape != (h, w):
            raise ValueError(f"photometric_copy: shading is {light.shape}, the image {(h, w)}")
    for m in masks:
        m = np.asarray(m, bool)
        box = _box(m)
        if box is None:
            continue
        top, left, bottom, right = box
        if light is not None and rng.random() < settings.retexture:
            tex = random_texture(bottom - top, right - left, rng)
            region = m[top:bottom, left:right]
            lit = tex * light[top:bottom, left:right, None]
            out[top:bottom, left:right][region] = lit[region]
        for _ in range(int(rng.integers(0, settings.cutouts + 1))):
            bh, bw = bottom - top, right - left
            ch, cw = int(rng.integers(1, max(2, bh // 3 + 1))), int(rng.integers(1, max(2, bw // 3 + 1)))
            r0, c0 = top + int(rng.integers(0, max(1, bh - ch + 1))), left + int(rng.integers(0, max(1, bw - cw + 1)))
            patch = m[r0:r0 + ch, c0:c0 + cw]
            out[r0:r0 + ch, c0:c0 + cw][patch] = rng.random(3).astype(np.float32)
    if settings.hue:
        hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV)  # float32: H in [0, 360)
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(0.0, 360.0)) % 360.0
        hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(*settings.saturation), 0.0, 1.0)
        out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    else:
        rng.uniform(0.0, 360.0), rng.uniform(*settings.saturation)  # the same draws either way
    out = out * rng.uniform(*settings.brightness)
    mean = out.mean()
    out = (out - mean) * rng.uniform(*settings.contrast) + mean
    if rng.random() < settings.grayscale:
        out = np.repeat((out @ np.array([0.299, 0.587, 0.114], np.float32))[..., None], 3, axis=2)
    if rng.random() < settings.blur:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(*settings.blur_sigma)))
    return (np.clip(out, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


__all__ = ["PhotometricSettings", "photometric_copy", "random_texture"]
