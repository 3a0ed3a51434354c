"""RGB-D → points: back-projection, projection, depth validity and outlier removal.

Pinhole convention (OpenCV): the centre of integer pixel ``(v, u)`` = ``(row, col)`` projects to image
coordinates ``(x, y) = (u, v)`` of the camera matrix ``K``, i.e. a camera-frame point ``(X, Y, Z)`` (metres,
x right, y down, z forward) lands on ``u = fx X / Z + cx``, ``v = fy Y / Z + cy``. In semcorr's continuous
image coordinates (:mod:`semcorr.types`, pixel ``k`` spans ``[k, k + 1)``) that point is at ``(v + 0.5, u + 0.5)``.

Every filter returns the indices it keeps, so points, pixels and features stay aligned.
"""

from __future__ import annotations

import numpy as np

from semcorr.types import Intrinsics, ObjectCloud

#: default accepted depth range, metres
MIN_DEPTH = 0.05
MAX_DEPTH = 10.0


def valid_depth(depth: np.ndarray, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH) -> np.ndarray:
    """(..., H, W) bool: finite depth (metres) in ``[min_depth, max_depth]``; 0 and NaN are invalid."""
    depth = np.asarray(depth)
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0) & (depth >= min_depth) & (depth <= max_depth)


def backproject(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    mask: np.ndarray | None = None,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> tuple[np.ndarray, np.ndarray]:
    """Lift the valid pixels of a depth image to 3-D.

    ``depth``: (H, W) metres; ``mask``: optional (H, W) bool selecting pixels. Returns ``points`` (N, 3)
    float32 in the camera frame (metres) and ``pixels`` (N, 2) int32 ``(row, col)``, in row-major pixel order.
    Invalid depth (0, NaN, inf, outside ``[min_depth, max_depth]``) is dropped.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    keep = valid_depth(depth, min_depth, max_depth)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise ValueError(f"mask shape {mask.shape} does not match depth shape {depth.shape}")
        keep &= mask.astype(bool)
    rows, cols = np.nonzero(keep)
    z = depth[rows, cols].astype(np.float64)
    x = (cols - intrinsics.cx) * z / intrinsics.fx
    y = (rows - intrinsics.cy) * z / intrinsics.fy
    points = np.stack([x, y, z], axis=-1).astype(np.float32)
    pixels = np.stack([rows, cols], axis=-1).astype(np.int32)
    return points, pixels


def project(points, intrinsics: Intrinsics, eps: float = 1e-9):
    """Project camera-frame points (..., 3) metres (numpy or torch) to (..., 2) continuous ``(row, col)``
    in K's coordinates (round to get the integer pixel). Points with ``Z <= eps`` give non-finite values."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    if isinstance(points, np.ndarray):
        valid = z > eps
        z_safe = np.where(valid, z, 1.0)
        out = np.stack([intrinsics.fy * y / z_safe + intrinsics.cy, intrinsics.fx * x / z_safe + intrinsics.cx], -1)
        out[~valid] = np.nan
        return out
    import torch

    valid = z > eps
    z_safe = torch.where(valid, z, torch.ones_like(z))
    out = torch.stack([intrinsics.fy * y / z_safe + intrinsics.cy, intrinsics.fx * x / z_safe + intrinsics.cx], -1)
    return torch.where(valid[..., None], out, torch.full_like(out, float("nan")))


def pixels_to_mask(pixels: np.ndarray, shape: tuple[int, int], dilation: int = 0) -> np.ndarray:
    """(H, W) bool mask with the given (N, 2) ``(row, col)`` pixels set, dilated by a disc of radius
    ``dilation`` pixels (fills the holes between sparse points). Out-of-image pixels are ignored."""
    import cv2

    h, w = int(shape[0]), int(shape[1])
    mask = np.zeros((h, w), dtype=np.uint8)
    pixels = np.asarray(pixels).reshape(-1, 2).astype(np.int64)
    inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < h) & (pixels[:, 1] >= 0) & (pixels[:, 1] < w)
    mask[pixels[inside, 0], pixels[inside, 1]] = 1
    if dilation > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilation + 1, 2 * dilation + 1))
        mask = cv2.dilate(mask, kernel)
    return mask.astype(bool)


def statistical_outlier_index(points: np.ndarray, nb_neighbors: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """Indices (K,) int64, ascending, of the points (N, 3) kept by statistical outlier removal, the rule of
    open3d's ``remove_statistical_outlier``: a point's score is its mean distance to its ``nb_neighbors``
    nearest points (itself included, at distance 0); a point is kept when its score is positive and below
    the mean score plus ``std_ratio`` sample standard deviations. A k-d tree (SciPy), no open3d import."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    n = points.shape[0]
    if n <= nb_neighbors:
        return np.arange(n, dtype=np.int64)
    dist, _ = cKDTree(points).query(points, k=int(nb_neighbors))
    score = dist.mean(axis=1)
    valid = score > 0
    if valid.sum() < 2:
        return np.flatnonzero(valid).astype(np.int64)
    mean = score[valid].mean()
    std = np.sqrt(((score[valid] - mean) ** 2).sum() / (valid.sum() - 1))
    return np.flatnonzero(valid & (score < mean + std_ratio * std)).astype(np.int64)


def object_cloud(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    mask: np.ndarray,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
    remove_outliers: bool = True,
    nb_neighbors: int = 20,
    std_ratio: float = 2.0,
) -> ObjectCloud:
    """Masked points of one object as an :class:`ObjectCloud` with no features (C = 0): back-projection,
    depth range, then statistical outlier removal (points and pixels stay aligned)."""
    points, pixels = backproject(depth, intrinsics, mask, min_depth, max_depth)
    cloud = ObjectCloud(points, pixels, np.zeros((len(points), 0), dtype=np.float32))
    if remove_outliers and len(cloud):
        cloud = cloud.subset(statistical_outlier_index(points, nb_neighbors, std_ratio))
    return cloud
