"""An image of a depth map's shape, with no texture: the back-projected surface's normals lit by a light at the
camera (Lambertian "head-light" shading), grey.

A backbone run on this image describes handles, rims and walls, not the paint on them, so its descriptors
transfer to objects of another texture (``docs/shaded-depth-features.md``). Pure NumPy / OpenCV, one frame
at a time; pixel ``(v, u)`` is back-projected through its centre ``(v + 0.5, u + 0.5)`` as in
:mod:`semcorr.perception.backproject`.
"""

from __future__ import annotations

import hashlib

import numpy as np

from semcorr.perception.backproject import MAX_DEPTH, MIN_DEPTH, valid_depth
from semcorr.types import Intrinsics

#: grey level of the pixels with no valid depth (background, holes)
BACKGROUND = 0
#: grey level of a surface seen edge-on; one facing the camera is 255
AMBIENT = 0.1


def smooth_depth(depth: np.ndarray, valid: np.ndarray, sigma_px: float, sigma_m: float) -> np.ndarray:
    """(H, W) float32 depth smoothed by an edge-preserving bilateral filter: spatial ``sigma_px`` pixels,
    range ``sigma_m`` metres (neighbours across a depth step larger than a few ``sigma_m`` are not mixed in).
    Invalid pixels stay as they were; ``sigma_px <= 0`` returns a copy."""
    out = np.array(depth, dtype=np.float32, copy=True)
    if sigma_px <= 0:
        return out
    import cv2

    filled = np.where(valid, out, 0.0).astype(np.float32)
    diameter = int(2 * np.ceil(2 * sigma_px) + 1)
    smoothed = cv2.bilateralFilter(filled, diameter, float(sigma_m), float(sigma_px))
    out[valid] = smoothed[valid]
    return out


def pixel_rays(intrinsics: Intrinsics, height: int, width: int) -> np.ndarray:
    """(H, W, 3) float32 ray of each pixel's centre at unit depth, camera frame: ``((u + 0.5 - cx) / fx,
    (v + 0.5 - cy) / fy, 1)``; the pixel's point at depth ``z`` is ``z`` times it."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    return np.stack([(u + 0.5 - intrinsics.cx) / intrinsics.fx, (v + 0.5 - intrinsics.cy) / intrinsics.fy,
                     np.ones_like(u)], axis=-1)


def surface_normals(depth: np.ndarray, intrinsics: Intrinsics, valid: np.ndarray,
                    eps: float = 1e-12, rays: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) unit normals in the camera frame (x right, y down, z forward), turned towards the camera, from
    central differences of the back-projected points; zero where a pixel or one of its four neighbours has no
    valid depth. ``rays``: :func:`pixel_rays` of the image, when the caller has them."""
    rays = pixel_rays(intrinsics, *depth.shape) if rays is None else rays
    z = np.where(valid, depth, np.nan).astype(np.float32)
    points = rays * z[..., None]
    d_du = np.gradient(points, axis=1)
    d_dv = np.gradient(points, axis=0)
    n = np.cross(d_du, d_dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = np.isfinite(norm[..., 0]) & (norm[..., 0] > eps)
    n = np.where(ok[..., None], n / np.maximum(norm, eps), 0.0)
    towards = np.sum(n * np.nan_to_num(points), axis=-1) > 0  # pointing away from the camera: flip
    n[towards] *= -1.0
    return n.astype(np.float32)


def shaded_depth(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    smooth_px: float = 2.0,
    smooth_m: float = 0.01,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> np.ndarray:
    """(H, W, 3) uint8 grey image of ``depth`` (H, W) metres (0 / NaN invalid): each valid pixel is
    ``255 · (AMBIENT + (1 - AMBIENT) · max(0, n · l))`` with ``n`` its surface normal and ``l`` the unit vector
    from the point to the camera; pixels with no valid depth (or no normal) are ``BACKGROUND``. The depth is
    first smoothed (:func:`smooth_depth`, ``smooth_px`` pixels, ``smooth_m`` metres; 0 = off), since normals
    from raw sensor depth are noisy."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"shaded_depth: depth must be (H, W) metres, got shape {depth.shape}")
    if (intrinsics.height, intrinsics.width) != depth.shape:
        raise ValueError(f"shaded_depth: depth is {depth.shape[0]}x{depth.shape[1]} but the intrinsics are for "
                         f"{intrinsics.height}x{intrinsics.width} images")
    valid = valid_depth(depth, min_depth, max_depth)
    rays = pixel_rays(intrinsics, *depth.shape)
    n = surface_normals(smooth_depth(depth, valid, smooth_px, smooth_m), intrinsics, valid, rays=rays)
    to_camera = -rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    lit = np.clip(np.sum(n * to_camera, axis=-1), 0.0, 1.0)
    has_normal = np.any(n != 0, axis=-1) & valid
    grey = np.where(has_normal, 255.0 * (AMBIENT + (1.0 - AMBIENT) * lit), BACKGROUND)
    grey = np.clip(np.round(grey), 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=-1)


class LastShading:
    """:func:`shaded_depth` of the last view asked for, kept by its depth and intrinsics: both objects of a view
    (one crop each) and every round on that view share one shading. ``smooth_px`` / ``smooth_m`` as
    :func:`shaded_depth`'s."""

    def __init__(self, smooth_px: float = 2.0, smooth_m: float = 0.01) -> None:
        self.smooth_px, self.smooth_m = float(smooth_px), float(smooth_m)
        self._last: tuple[tuple, np.ndarray] | None = None

    def __call__(self, depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """(H, W, 3) uint8 shaded depth of ``depth`` (H, W) metres; the caller's copy to change."""
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        key = (hashlib.sha1(depth.data).hexdigest(), depth.shape, repr(intrinsics))
        if self._last is None or self._last[0] != key:
            self._last = (key, shaded_depth(depth, intrinsics, self.smooth_px, self.smooth_m))
        return self._last[1].copy()

    def config(self) -> dict[str, float]:
        """The smoothing, for a wrapper's ``config()`` (and so its feature-cache key)."""
        return {"smooth_px": self.smooth_px, "smooth_m": self.smooth_m}
