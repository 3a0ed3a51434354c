"""Depth-camera noise for the simulated views: axial Gaussian noise that grows with the square of the range, as
a structured-light or stereo camera's does. Off in the benchmark unless asked for (``--depth-noise``)."""

from __future__ import annotations

import dataclasses
from typing import TypeVar

import numpy as np

from semcorr.types import Demonstration, RGBDFrame, Scene

T = TypeVar("T", Demonstration, Scene)


def noisy_depth(depth: np.ndarray, sigma_at_1m: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 copy of ``depth`` (metres; 0 / non-finite = no reading, kept as is) with independent
    Gaussian noise of standard deviation ``sigma_at_1m · z²`` (metres) added to every valid reading ``z``."""
    if not (np.isfinite(sigma_at_1m) and sigma_at_1m >= 0):
        raise ValueError(f"noisy_depth: sigma_at_1m must be a non-negative number of metres, got {sigma_at_1m!r}")
    out = np.array(depth, dtype=np.float32, copy=True)
    valid = np.isfinite(out) & (out > 0)
    z = out[valid].astype(np.float64)
    out[valid] = np.maximum(z + rng.standard_normal(z.shape) * sigma_at_1m * z * z, 1e-4).astype(np.float32)
    return out


def with_depth_noise(item: T, sigma_at_1m: float, seed: int) -> T:
    """A copy of a :class:`Demonstration` (every frame) or :class:`Scene` whose depth carries :func:`noisy_depth`
    noise drawn from ``seed``; colour, masks and poses are shared. ``sigma_at_1m == 0`` returns ``item``."""
    if sigma_at_1m == 0:
        return item
    rng = np.random.default_rng(seed)
    if isinstance(item, Demonstration):
        frames = [RGBDFrame(f.color, noisy_depth(f.depth, sigma_at_1m, rng)) for f in item.frames]
        return dataclasses.replace(item, frames=frames)
    if isinstance(item, Scene):
        return dataclasses.replace(item, frame=RGBDFrame(item.frame.color,
                                                         noisy_depth(item.frame.depth, sigma_at_1m, rng)))
    raise TypeError(f"with_depth_noise: expected a Demonstration or a Scene, got {type(item).__name__}")
