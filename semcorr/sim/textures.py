"""Procedural random image textures (noise, stripes, blobs) for simulated objects.

Textures are plain numpy RGB images; :func:`save_texture` writes them as PNG atomically. Train and test
assets draw their textures from different seed streams (see :mod:`semcorr.sim.assets`).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from semcorr.paths import atomic_write_bytes


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) float colours in [0, 1], saturated enough to be distinguishable."""
    from matplotlib.colors import hsv_to_rgb

    hsv = np.stack([rng.random(n), rng.uniform(0.35, 1.0, n), rng.uniform(0.35, 1.0, n)], axis=1)
    return hsv_to_rgb(hsv)


def _noise(rng: np.random.Generator, size: int) -> np.ndarray:
    """(size, size) smooth noise in [0, 1] (sum of Gaussian-filtered white noise at three scales)."""
    field = sum(gaussian_filter(rng.standard_normal((size, size)), s, mode="wrap") * s for s in (2, 6, 16))
    field -= field.min()
    return field / max(float(field.max()), 1e-9)


def _stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size] / size
    angle = rng.uniform(0, np.pi)
    freq = rng.integers(3, 12)
    phase = xx * np.cos(angle) + yy * np.sin(angle)
    return 0.5 + 0.5 * np.sign(np.sin(2 * np.pi * freq * phase + rng.uniform(0, 2 * np.pi)))


def _blobs(rng: np.random.Generator, size: int) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size] / size
    out = np.zeros((size, size))
    for _ in range(rng.integers(4, 12)):
        cx, cy, r = rng.random(), rng.random(), rng.uniform(0.04, 0.2)
        d2 = np.minimum(np.abs(xx - cx), 1 - np.abs(xx - cx)) ** 2 + (yy - cy) ** 2  # wraps in u
        out = np.maximum(out, np.exp(-d2 / (2 * r * r)))
    return out


def random_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A random (size, size, 3) uint8 RGB texture: a colour-mapped mix of noise, stripes and blobs."""
    if size < 8:
        raise ValueError(f"texture size must be >= 8 pixels, got {size}")
    layers = [_noise(rng, size), _stripes(rng, size), _blobs(rng, size)]
    weights = rng.dirichlet(np.ones(3) * 0.7)
    field = sum(w * layer for w, layer in zip(weights, layers))
    field = (field - field.min()) / max(float(np.ptp(field)), 1e-9)
    colours = _palette(rng, int(rng.integers(2, 5)))
    # piecewise-linear colour map through the palette
    pos = field * (len(colours) - 1)
    lo = np.clip(np.floor(pos).astype(int), 0, len(colours) - 2) if len(colours) > 1 else np.zeros_like(pos, int)
    t = (pos - lo)[..., None]
    hi = np.minimum(lo + 1, len(colours) - 1)
    rgb = colours[lo] * (1 - t) + colours[hi] * t
    rgb += rng.normal(0, 0.02, rgb.shape)  # fine grain
    return (np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def save_texture(image: np.ndarray, path: str | Path) -> Path:
    """Write an (H, W, 3) uint8 image to ``path`` as PNG (atomically)."""
    from PIL import Image

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"texture for {path} must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return atomic_write_bytes(path, buf.getvalue())
