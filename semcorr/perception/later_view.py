"""The manipulator as a later frame of a demonstration shows it: more of its surface than the first frame's view.

A demonstration's camera stands still and only the manipulator A moves, so in a later frame A is where the
depth came nearer the camera than in the first frame (whatever was behind it stayed where it was), close to
where A's first-frame cloud went by the tracked motion. Those points, moved back by that motion, lie on A in its
first-frame placement: the side of A the first frame did not see (a mug's handle hidden behind its body, say)
joins the side it did. Only the first frame's masks are needed (``docs/data-format.md``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from semcorr.perception.backproject import backproject, statistical_outlier_index, valid_depth
from semcorr.types import Demonstration

#: nearer than the first frame by at least this (metres): A now covers what was behind it
MIN_CHANGE = 0.01
#: at most this far (metres) from A's first-frame cloud moved by the tracked motion: A's unseen side is near it
MAX_DISTANCE = 0.03
#: fewer points than this in the later frame: nothing is returned
MIN_POINTS = 32


def later_view(demo: Demonstration, frame: int, T_frame_from_first: np.ndarray, points_a: np.ndarray, *,
               min_change: float = MIN_CHANGE, max_distance: float = MAX_DISTANCE,
               min_points: int = MIN_POINTS) -> np.ndarray:
    """(K, 3) float32 points of the manipulator seen in ``demo.frames[frame]``, moved back to its first-frame
    placement (camera frame, metres); (0, 3) when fewer than ``min_points`` are found.

    ``T_frame_from_first`` (4, 4): the manipulator's tracked motion from the first frame to ``frame`` (camera
    frame; e.g. a region of interaction's ``T_goal_from_start`` for its ``interaction_frame``); ``points_a``
    (N, 3): its first-frame cloud. A later pixel is the manipulator's where its valid depth is at least
    ``min_change`` metres nearer than the first frame's there (or the first frame had none) and its point lies
    within ``max_distance`` metres of ``points_a`` moved by the motion; statistical outliers among those are
    dropped. The
    camera must stand still and nothing else move in between (a hand holding the object would be kept where it
    is near it)."""
    if not 0 < frame < len(demo.frames):
        raise ValueError(f"later_view: frame must be a later frame in [1, {len(demo.frames) - 1}], got {frame}")
    T = np.asarray(T_frame_from_first, np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"later_view: T_frame_from_first must be a finite (4, 4) transform, got shape {T.shape}")
    if min_change <= 0 or max_distance <= 0:
        raise ValueError(f"later_view: min_change and max_distance must be > 0 metres, got {min_change}, "
                         f"{max_distance}")
    points_a = np.asarray(points_a, np.float64).reshape(-1, 3)
    if len(points_a) == 0:
        raise ValueError("later_view: points_a is empty; the first frame's cloud of the manipulator is needed")
    first = np.asarray(demo.frames[0].depth, np.float64)
    later = np.asarray(demo.frames[frame].depth, np.float64)
    with np.errstate(invalid="ignore"):
        nearer = valid_depth(later) & (~valid_depth(first) | (later < first - min_change))
    empty = np.zeros((0, 3), np.float32)
    if nearer.sum() < min_points:
        return empty
    points, _ = backproject(later, demo.intrinsics, nearer)
    moved = points_a @ T[:3, :3].T + T[:3, 3]
    d, _ = cKDTree(moved).query(points.astype(np.float64), k=1)
    keep = points[d <= max_distance].astype(np.float64)
    if len(keep) < min_points:
        return empty
    keep = keep[statistical_outlier_index(keep)]
    T_inv = np.linalg.inv(T)
    return (keep @ T_inv[:3, :3].T + T_inv[:3, 3]).astype(np.float32)
