"""Collision-free refinement of a predicted manipulator pose (beyond the paper, whose predicted poses often
interpenetrate the manipulandum).

Everything is in the camera frame, metres. The manipulandum B is a point cloud (M, 3) with **outward**
unit normals: given, or estimated with open3d (:func:`estimate_normals`) and oriented **towards the
camera** — every point of a single-view cloud was seen, so its outward surface faces the camera (this is
also right inside a mug's cavity, where orienting away from the centroid would flip the inner wall).
For full (all-around) clouds pass normals, e.g. from the mesh.

Penetration (:func:`penetration`): with ``q`` the nearest B point to a point ``p`` of A and
``s = (p - q) · n``, ``p`` is behind B's surface by ``depth = -s`` when ``|p - q| < contact_radius``, ``s < 0``
and its tangential offset from ``q`` is at most ``max_lateral`` (points beside the edge of a partial cloud do
not count); it penetrates when ``depth > tolerance``. Depths beyond ``contact_radius`` are not detected, and
a point that went through a wall thinner than its depth is measured from the wall's other side: such contacts
face away from A, are not used for the push direction, and the next iterations resolve them.

Refinement (:func:`refine_pose`) translates A along the depth-weighted mean normal ``u`` of the penetrating
contacts that face A (``(centroid_A - q) · n > 0``, i.e. A's body is on the outer side of that surface; all
contacts when none do) by the smallest step that lifts every such contact above its tangent plane,
``max_i depth_i / max(u · n_i, min_cos) + margin``, and repeats until no point penetrates beyond
``tolerance`` or ``max_iterations`` is reached. Rotation is never changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class RefineSettings:
    """Refinement settings (metres).

    ``contact_radius``: farthest B point a penetrating A point may have (also the deepest detectable
    penetration). ``tolerance``: penetration up to this is contact, not collision. ``margin``: clearance
    added at every push. ``max_lateral``: largest tangential offset of a penetrating point from its nearest
    B point (None: 3 × B's median point spacing). ``min_cos``: floor of ``u · n_i`` in the step size.
    ``normal_radius`` / ``normal_max_nn``: open3d normal estimation neighbourhood; ``camera_location``:
    point (camera frame) estimated normals are oriented towards.
    """

    contact_radius: float = 0.02
    tolerance: float = 0.001
    margin: float = 0.002
    max_iterations: int = 10
    max_lateral: float | None = None
    min_cos: float = 0.3
    normal_radius: float = 0.01
    normal_max_nn: int = 30
    camera_location: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("contact_radius", "normal_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RefineSettings.{name} must be > 0 metres, got {getattr(self, name)}")
        for name in ("tolerance", "margin"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"RefineSettings.{name} must be >= 0 metres, got {getattr(self, name)}")
        if self.max_iterations < 1:
            raise ValueError(f"RefineSettings.max_iterations must be >= 1, got {self.max_iterations}")
        if not 0 < self.min_cos <= 1:
            raise ValueError(f"RefineSettings.min_cos must be in (0, 1], got {self.min_cos}")


@dataclass
class Penetration:
    """Per-point penetration of A into B: ``depth`` (N,) metres behind B's surface (0 outside),
    ``penetrating`` (N,) bool (``depth > tolerance``), ``contact`` (N, 3) nearest B point and ``normal``
    (N, 3) its outward normal."""

    depth: np.ndarray
    penetrating: np.ndarray
    contact: np.ndarray
    normal: np.ndarray

    @property
    def max_depth(self) -> float:
        return float(self.depth.max()) if self.depth.size else 0.0


@dataclass
class RefineResult:
    """``T_refined`` (4, 4) = translation(``correction``) @ ``T_pred``; ``correction`` (3,) metres, camera
    frame; max penetration depth before / after (metres); ``iterations`` pushes made; ``applied``: the pose
    was changed; ``converged``: no point penetrates beyond the tolerance afterwards."""

    T_refined: np.ndarray
    correction: np.ndarray
    penetration_before: float
    penetration_after: float
    iterations: int
    applied: bool
    converged: bool
    n_penetrating_before: int
    n_penetrating_after: int

    def to_json(self) -> dict:
        """The correction as a JSON-ready record (metres), as written into prediction files."""
        return {
            "applied": bool(self.applied), "correction_m": [float(x) for x in self.correction],
            "penetration_before_m": float(self.penetration_before),
            "penetration_after_m": float(self.penetration_after), "iterations": int(self.iterations),
            "converged": bool(self.converged),
        }


def _points(x, what: str, allow_empty: bool = False) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{what} must be (N, 3) points in metres, got shape {arr.shape}")
    if not allow_empty and len(arr) == 0:
        raise ValueError(f"{what} is empty; pass the object's points (camera frame, metres)")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} has {int((~np.isfinite(arr)).any(axis=1).sum())} non-finite rows; drop invalid "
                         "depth before refinement")
    return arr


def _transform(T, what: str = "T_pred") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"{what} must be a finite (4, 4) rigid transform, got shape {T.shape}")
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-4) and np.isclose(np.linalg.det(R), 1.0, atol=1e-4)
            and np.allclose(T[3], [0, 0, 0, 1])):
        raise ValueError(f"{what} is not rigid (rotation not orthonormal with det 1, or last row not [0, 0, 0, 1])")
    return T


def estimate_normals(points_b: np.ndarray, settings: RefineSettings = RefineSettings()) -> np.ndarray:
    """(M, 3) unit normals of (M, 3) camera-frame points (metres) by open3d (hybrid radius / k-NN PCA),
    oriented towards ``settings.camera_location`` (outward for a single-view observation)."""
    import open3d as o3d

    pts = _points(points_b, "points_b")
    if len(pts) < 3:
        raise ValueError(f"points_b has {len(pts)} points; normal estimation needs at least 3 (or pass normals_b)")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=float(settings.normal_radius),
                                                              max_nn=int(settings.normal_max_nn)))
    pcd.orient_normals_towards_camera_location(np.asarray(settings.camera_location, dtype=np.float64))
    return np.asarray(pcd.normals)


def _unit_normals(normals_b, n_points: int, eps: float = 1e-12) -> np.ndarray:
    n = np.asarray(normals_b, dtype=np.float64)
    if n.shape != (n_points, 3):
        raise ValueError(f"normals_b must be (M, 3) = {(n_points, 3)} like points_b, got {n.shape}")
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    if not np.isfinite(n).all() or (norm < 1e-6).any():
        raise ValueError("normals_b has zero or non-finite rows; pass unit outward normals or None to estimate them")
    return n / np.maximum(norm, eps)


def median_spacing(points: np.ndarray) -> float:
    """Median distance (metres) from each of (M, 3) points to its nearest other point (0 for M < 2)."""
    if len(points) < 2:
        return 0.0
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


def penetration(points_a: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray,
                settings: RefineSettings = RefineSettings(), tree: cKDTree | None = None,
                max_lateral: float | None = None) -> Penetration:
    """How far each of ``points_a`` (N, 3) lies inside B given by ``points_b`` (M, 3) and unit outward
    ``normals_b`` (M, 3) (camera frame, metres); see the module docstring for the test."""
    points_a, points_b = _points(points_a, "points_a", allow_empty=True), _points(points_b, "points_b")
    normals_b = _unit_normals(normals_b, len(points_b))
    tree = tree if tree is not None else cKDTree(points_b)
    if max_lateral is None:
        max_lateral = settings.max_lateral if settings.max_lateral is not None else 3.0 * median_spacing(points_b)
    dist, idx = tree.query(points_a, k=1, distance_upper_bound=settings.contact_radius)
    near = np.isfinite(dist)
    idx = np.where(near, idx, 0)
    q, n = points_b[idx], normals_b[idx]
    offset = points_a - q
    s = np.einsum("ij,ij->i", offset, n)
    lateral = np.linalg.norm(offset - s[:, None] * n, axis=1)
    depth = np.where(near & (s < 0) & (lateral <= max_lateral + 1e-12), -s, 0.0)
    return Penetration(depth, depth > settings.tolerance, q, n)


def refine_pose(T_pred, points_a_start, points_b, normals_b=None, settings: RefineSettings = RefineSettings()
                ) -> RefineResult:
    """Remove interpenetration of the manipulator A at its predicted pose with the manipulandum B by the
    smallest translation along the contact normals (see the module docstring).

    ``T_pred`` (4, 4) moves A's observed points ``points_a_start`` (N, 3) to the predicted goal (camera frame,
    metres; the full object cloud or its RoI). ``points_b`` (M, 3): B in the camera frame; ``normals_b``
    (M, 3) its outward normals (None: :func:`estimate_normals`). A pose without penetration beyond
    ``tolerance`` is returned unchanged (``applied`` False, zero correction).
    """
    T_pred = _transform(T_pred)
    a_start = _points(points_a_start, "points_a_start")
    pts_b = _points(points_b, "points_b")
    nrm_b = estimate_normals(pts_b, settings) if normals_b is None else _unit_normals(normals_b, len(pts_b))
    tree = cKDTree(pts_b)
    max_lateral = settings.max_lateral if settings.max_lateral is not None else 3.0 * median_spacing(pts_b)
    a = a_start @ T_pred[:3, :3].T + T_pred[:3, 3]
    first = pen = penetration(a, pts_b, nrm_b, settings, tree, max_lateral)
    correction = np.zeros(3)
    iterations = 0
    while pen.penetrating.any() and iterations < settings.max_iterations:
        sel = pen.penetrating
        centroid = (a + correction).mean(axis=0)
        facing = sel & (np.einsum("ij,ij->i", centroid - pen.contact, pen.normal) > 0)
        if facing.any():
            sel = facing
        u = (pen.depth[sel, None] * pen.normal[sel]).sum(axis=0)
        if np.linalg.norm(u) < 1e-9:  # opposing normals cancel: push away from the contacts
            u = centroid - pen.contact[sel].mean(axis=0)
        u /= max(np.linalg.norm(u), 1e-12)
        cos = np.maximum(pen.normal[sel] @ u, settings.min_cos)
        step = float((pen.depth[sel] / cos).max()) + settings.margin
        correction = correction + step * u
        iterations += 1
        pen = penetration(a + correction, pts_b, nrm_b, settings, tree, max_lateral)
    if iterations == 0:
        return RefineResult(T_pred.copy(), correction, first.max_depth, first.max_depth, 0, False, True,
                            int(first.penetrating.sum()), int(first.penetrating.sum()))
    T_refined = T_pred.copy()
    T_refined[:3, 3] += correction
    return RefineResult(T_refined, correction, first.max_depth, pen.max_depth, iterations, True,
                        not pen.penetrating.any(), int(first.penetrating.sum()), int(pen.penetrating.sum()))
