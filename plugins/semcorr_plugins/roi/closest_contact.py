"""Region of interaction by closest approach (paper section IV-A, eq 1–3)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from semcorr.contracts import RoIEstimator
from semcorr.geometry import transform_points
from semcorr.perception.backproject import pixels_to_mask
from semcorr.types import ObjectCloud, RegionOfInteraction


def closest_approach(points_a: np.ndarray, points_b: np.ndarray, trajectory_a: np.ndarray) -> tuple[int, int, int, np.ndarray]:
    """Eq 1–2: frame ``int`` minimising ``d(T_t P^A, P^B)`` and the closest pair there.

    ``points_a`` (N, 3), ``points_b`` (M, 3) camera frame, metres, first frame; ``trajectory_a`` (T, 4, 4).
    Returns ``(int, index_a, index_b, distances)`` with ``distances`` (T,) the per-frame eq-1 distance.
    Uses a KD-tree on B; each frame's query is bounded by the best distance so far (first minimum wins).
    """
    tree_b = cKDTree(points_b)
    n_frames = trajectory_a.shape[0]
    dists = np.full(n_frames, np.inf)
    best = (np.inf, 0, 0, 0)
    for t in range(n_frames):
        moved = transform_points(trajectory_a[t], points_a)
        d, j = tree_b.query(moved, k=1)
        i = int(np.argmin(d))
        dists[t] = d[i]
        if d[i] < best[0]:
            best = (float(d[i]), t, i, int(j[i]))
    return best[1], best[2], best[3], dists


class ClosestContact(RoIEstimator):
    """RoI = the points within ``d_thres`` metres of the closest point pair at the interaction frame.

    ``d_thres``: RoI radius, metres. ``min_points``: fewer RoI points on either object is an error.
    ``mask_dilation``: radius in pixels of the disc the 2-D RoI masks are dilated by (fills holes between
    back-projected pixels).
    """

    def __init__(self, d_thres: float = 0.03, min_points: int = 32, mask_dilation: int = 2) -> None:
        if not (np.isfinite(d_thres) and d_thres > 0):
            raise ValueError(f"d_thres must be a positive distance in metres, got {d_thres!r}")
        if int(min_points) < 1:
            raise ValueError(f"min_points must be >= 1, got {min_points!r}")
        self.d_thres = float(d_thres)
        self.min_points = int(min_points)
        self.mask_dilation = int(mask_dilation)

    def config(self) -> dict[str, Any]:
        return {"d_thres": self.d_thres, "min_points": self.min_points, "mask_dilation": self.mask_dilation}

    def _region(self, tree: cKDTree, centre: np.ndarray, n_total: int, what: str) -> np.ndarray:
        idx = np.sort(np.asarray(tree.query_ball_point(centre, r=self.d_thres), dtype=np.int64))
        if idx.size < self.min_points:
            if n_total < self.min_points:
                hint = f"the whole object has only {n_total} points; lower min_points or use denser depth"
            else:
                d_k = math.ceil(tree.query(centre, k=self.min_points)[0][-1] * 1e4) / 1e4  # rounded up
                hint = f"try d_thres >= {d_k:.4f} m (gives {self.min_points} points) or lower min_points"
            raise ValueError(f"region of interaction too small: {idx.size} points of the {what} within "
                             f"d_thres={self.d_thres} m of the closest point (min_points={self.min_points}); {hint}")
        return idx

    def estimate(self, cloud_a: ObjectCloud, cloud_b: ObjectCloud, trajectory_a: np.ndarray,
                 image_shape: tuple[int, int]) -> RegionOfInteraction:
        traj = np.asarray(trajectory_a, dtype=np.float64)
        if traj.ndim != 3 or traj.shape[1:] != (4, 4) or traj.shape[0] < 1:
            raise ValueError(f"trajectory_a must be (T, 4, 4) with T >= 1, got shape {traj.shape}")
        if len(cloud_a) == 0 or len(cloud_b) == 0:
            raise ValueError(f"empty cloud: manipulator has {len(cloud_a)} points, manipulandum {len(cloud_b)}")
        pa = np.asarray(cloud_a.points, dtype=np.float64)
        pb = np.asarray(cloud_b.points, dtype=np.float64)
        t_int, i, j, _ = closest_approach(pa, pb, traj)
        T_int = traj[t_int]
        p_int_a = transform_points(T_int, pa[i : i + 1])[0]
        p_int_b = pb[j]
        # eq 3 on A: distances are rigid-invariant, so query the first-frame cloud at T_int^-1 p_int^A = pa[i]
        idx_a = self._region(cKDTree(pa), pa[i], len(pa), "manipulator")
        idx_b = self._region(cKDTree(pb), p_int_b, len(pb), "manipulandum")
        roi_a, roi_b = cloud_a.subset(idx_a), cloud_b.subset(idx_b)
        return RegionOfInteraction(
            a=roi_a,
            b=roi_b,
            T_goal_from_start=T_int.copy(),
            mask_a=pixels_to_mask(roi_a.pixels, image_shape, self.mask_dilation),
            mask_b=pixels_to_mask(roi_b.pixels, image_shape, self.mask_dilation),
            interaction_frame=int(t_int),
            closest_pair=np.stack([p_int_a, p_int_b]).astype(np.float64),
            d_thres=self.d_thres,
        )
