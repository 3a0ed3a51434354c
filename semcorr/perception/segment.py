"""Unsupervised object masks for a novel RGB-D scene and manipulator / manipulandum role assignment.

:func:`plane_cluster` back-projects every valid depth pixel (camera frame, metres), fits the dominant plane
(the table) by RANSAC, keeps the points on the camera side of it by more than
``SegmentSettings.plane_distance`` and clusters those with open3d DBSCAN. Clusters within the size limits
become (H, W) bool masks, largest first.

:func:`assign_roles` decides which candidate is the manipulator A and which the manipulandum B by comparing
per-point descriptors of each candidate with the demonstration objects' descriptors (Hungarian assignment
on the 2 × K similarity matrix). :func:`backbone_features_fn` builds the per-candidate descriptor function
from a backbone, sampling one feature map cropped around all candidates as the demo pipeline does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from semcorr.perception.backproject import MAX_DEPTH, MIN_DEPTH, backproject
from semcorr.types import Intrinsics, RGBDFrame, Scene

_TRY = ("try a smaller SegmentSettings.min_cluster_points, a larger cluster_eps (joins sparse objects), a "
        "smaller plane_distance (keeps low objects), or check that both objects are in view")


@dataclass(frozen=True)
class SegmentSettings:
    """Plane removal and clustering settings (metres unless noted).

    ``plane_distance``: RANSAC inlier distance; points closer than this to the plane (or below it) are table.
    ``plane_max_points``: the plane is fitted on at most this many random valid points (seeded), then
    applied to all. ``cluster_eps`` / ``cluster_min_points``: DBSCAN neighbourhood radius and density.
    ``min_cluster_points`` / ``max_cluster_points``: clusters outside this size (points) are dropped;
    ``max_extent``: clusters with a bounding-box diagonal above this are dropped (walls, table edges).
    """

    min_depth: float = MIN_DEPTH
    max_depth: float = MAX_DEPTH
    plane_distance: float = 0.006
    ransac_n: int = 3
    ransac_iterations: int = 500
    plane_max_points: int = 50_000
    cluster_eps: float = 0.012
    cluster_min_points: int = 10
    min_cluster_points: int = 300
    max_cluster_points: int | None = None
    max_extent: float = 0.6
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("plane_distance", "cluster_eps", "max_extent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SegmentSettings.{name} must be > 0 metres, got {getattr(self, name)}")
        for name in ("ransac_n", "ransac_iterations", "plane_max_points", "cluster_min_points", "min_cluster_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"SegmentSettings.{name} must be >= 1, got {getattr(self, name)}")


#: RANSAC scores its hypotheses on this many random points, then rescores its :data:`RANSAC_FINALISTS` best
#: on all of them
RANSAC_SCORE_POINTS = 4096
RANSAC_FINALISTS = 8


def fit_table_plane(points: np.ndarray, settings: SegmentSettings = SegmentSettings()) -> np.ndarray:
    """(4,) plane ``(a, b, c, d)`` with unit normal ``(a, b, c)``, ``a x + b y + c z + d = 0``, fitted by
    RANSAC to (N, 3) camera-frame points (metres) and oriented so the camera (origin) is on the positive
    side (``d > 0``): the signed distance ``points @ n + d`` is the height above the table.

    RANSAC (seeded by ``settings.seed``): ``ransac_iterations`` planes through ``ransac_n`` random points
    each (the least-squares plane of those points), scored by their points within ``plane_distance`` (on
    :data:`RANSAC_SCORE_POINTS` random points, then the :data:`RANSAC_FINALISTS` best on all); the answer is
    the least-squares plane of the winner's inliers. NumPy only (no
    open3d import on the prediction path)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < settings.ransac_n:
        raise ValueError(f"fit_table_plane: need (N, 3) points with N >= {settings.ransac_n}, got {points.shape}; "
                         "the depth image has too few valid pixels (check depth units and min/max_depth)")
    rng = np.random.default_rng(settings.seed)
    if len(points) > settings.plane_max_points:
        points = points[rng.choice(len(points), settings.plane_max_points, replace=False)]
    n_iter, k = int(settings.ransac_iterations), int(settings.ransac_n)
    samples = np.stack([rng.choice(len(points), k, replace=False) for _ in range(n_iter)])  # (I, k)
    normals, offsets = _lsq_planes(points[samples])  # (I, 3), (I,)
    # score every hypothesis on a random subset, then the few best on all points: the same winner for a
    # dominant plane at a fraction of the distance computations
    subset = points[rng.choice(len(points), min(len(points), RANSAC_SCORE_POINTS), replace=False)]
    counts = (np.abs(subset @ normals.T + offsets) <= settings.plane_distance).sum(axis=0)  # (I,)
    finalists = np.argsort(-counts, kind="stable")[:RANSAC_FINALISTS]
    full = (np.abs(points @ normals[finalists].T + offsets[finalists]) <= settings.plane_distance).sum(axis=0)
    best = int(finalists[int(np.argmax(full))])
    inliers = points[np.abs(points @ normals[best] + offsets[best]) <= settings.plane_distance]
    if len(inliers) >= 3:
        normal, offset = _lsq_planes(inliers[None])
        plane = np.concatenate([normal[0], offset])
    else:  # pragma: no cover - the best sample's own points are inliers
        plane = np.concatenate([normals[best], offsets[best:best + 1]])
    return plane if plane[3] >= 0 else -plane


def _lsq_planes(groups: np.ndarray, eps: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares planes of point groups (G, K, 3), K ≥ 3: unit normals (G, 3) (the direction of least
    spread) and offsets (G,), ``n · p + d = 0``. A degenerate group (collinear points) gets some unit normal
    through its points."""
    centre = groups.mean(axis=1)  # (G, 3)
    centred = groups - centre[:, None]
    cov = np.einsum("gki,gkj->gij", centred, centred)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    normal = vecs[..., 0]
    normal = normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), eps)
    return normal, -(normal * centre).sum(axis=-1)


def table_up(frame: RGBDFrame, intrinsics: Intrinsics, exclude: Sequence[np.ndarray | None] = (),
             settings: SegmentSettings = SegmentSettings()) -> np.ndarray:
    """(3,) unit world-up direction in the camera frame: the normal of the table plane (RANSAC on the
    depth pixels outside the ``exclude`` masks), pointing to the camera's side. Objects stand on the table,
    so their points must lie above it: a ValueError says so when most points of the excluded masks are
    below the fitted plane (the dominant plane is not the support, e.g. a wall)."""
    depth = np.asarray(frame.depth)
    if depth.ndim != 2:
        raise ValueError(f"table_up: frame.depth must be (H, W) metres, got shape {depth.shape}")
    keep = np.ones(depth.shape, dtype=bool)
    objects = np.zeros(depth.shape, dtype=bool)
    for mask in exclude:
        if mask is not None:
            keep &= ~np.asarray(mask, bool)
            objects |= np.asarray(mask, bool)
    points, _ = backproject(depth, intrinsics, keep, settings.min_depth, settings.max_depth)
    plane = fit_table_plane(points, settings)
    if objects.any():
        obj_points, _ = backproject(depth, intrinsics, objects, settings.min_depth, settings.max_depth)
        if len(obj_points) and np.median(obj_points @ plane[:3] + plane[3]) < 0:
            raise ValueError("table_up: the dominant plane of the depth image is not below the objects (no "
                             "visible table?); give the up direction explicitly")
    return plane[:3].copy()


def plane_cluster(frame: RGBDFrame, intrinsics: Intrinsics, settings: SegmentSettings = SegmentSettings()
                  ) -> list[np.ndarray]:
    """Object candidate masks of a frame with no masks: table-plane removal + DBSCAN.

    Returns a list of (H, W) bool masks, one per cluster above the table with
    ``min_cluster_points <= size <= max_cluster_points`` and extent ``<= max_extent``, largest first
    (may be empty). A mask holds exactly the pixels of its cluster's points (table-contact pixels within
    ``plane_distance`` of the plane are left out).
    """
    import open3d as o3d

    depth = np.asarray(frame.depth)
    if depth.ndim != 2:
        raise ValueError(f"plane_cluster: frame.depth must be (H, W) metres, got shape {depth.shape}")
    points, pixels = backproject(depth, intrinsics, None, settings.min_depth, settings.max_depth)
    plane = fit_table_plane(points, settings)
    above = points.astype(np.float64) @ plane[:3] + plane[3] > settings.plane_distance
    pts, pix = points[above], pixels[above]
    if len(pts) == 0:
        return []
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    labels = np.asarray(pcd.cluster_dbscan(float(settings.cluster_eps), int(settings.cluster_min_points)))
    masks: list[tuple[int, np.ndarray]] = []
    for label in np.unique(labels[labels >= 0]):
        sel = labels == label
        n = int(sel.sum())
        if n < settings.min_cluster_points or (settings.max_cluster_points is not None
                                               and n > settings.max_cluster_points):
            continue
        if np.linalg.norm(np.ptp(pts[sel], axis=0)) > settings.max_extent:
            continue
        mask = np.zeros(depth.shape, dtype=bool)
        mask[pix[sel, 0], pix[sel, 1]] = True
        masks.append((n, mask))
    masks.sort(key=lambda item: -item[0])
    return [m for _, m in masks]


@dataclass(frozen=True)
class RoleAssignment:
    """Which candidate is the manipulator (``index_a``) and which the manipulandum (``index_b``).

    ``similarity``: (2, K) mean best-match cosine similarity of each candidate's descriptors to demo A (row 0)
    and demo B (row 1). ``margin``: assignment score minus the swapped assignment's (0 = ambiguous).
    """

    mask_a: np.ndarray
    mask_b: np.ndarray
    index_a: int
    index_b: int
    similarity: np.ndarray
    margin: float


def _unit(features: np.ndarray, what: str, eps: float = 1e-12) -> np.ndarray:
    f = np.asarray(features, dtype=np.float32)
    if f.ndim != 2 or f.shape[0] == 0 or f.shape[1] == 0:
        raise ValueError(f"assign_roles: {what} must be (N, C) descriptors with N, C > 0, got shape {f.shape}")
    return f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), eps)


def _subsample(f: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return f if len(f) <= n else f[rng.choice(len(f), n, replace=False)]


def set_similarity(features: np.ndarray, reference: np.ndarray) -> float:
    """Mean over the rows of ``features`` (N, C) of the best cosine similarity to any row of ``reference``
    (M, C): how well one object's descriptors are explained by another's (in [-1, 1])."""
    return float((_unit(features, "features") @ _unit(reference, "reference").T).max(axis=1).mean())


def _require_two(candidates: Sequence[np.ndarray]) -> None:
    if len(candidates) < 2:
        raise ValueError(f"assign_roles: found {len(candidates)} object cluster(s), the demo has two objects "
                         f"(manipulator and manipulandum) — a scene without the objects the demo has? {_TRY}")


def assign_roles(
    candidates: Sequence[np.ndarray],
    scene_features_fn: Callable[[np.ndarray], np.ndarray],
    demo_features_a: np.ndarray,
    demo_features_b: np.ndarray,
    max_points: int = 1024,
    seed: int = 0,
) -> RoleAssignment:
    """Pick the manipulator and manipulandum among candidate masks by descriptor similarity to the demo.

    ``scene_features_fn(mask)`` gives (N, C) per-point descriptors of one candidate (e.g.
    :func:`backbone_features_fn`); ``demo_features_a`` / ``demo_features_b``: (N_a, C) / (N_b, C) descriptors of
    the demonstration's manipulator / manipulandum (same backbone). Each set is subsampled (seeded) to at
    most ``max_points``; the (2, K) matrix of :func:`set_similarity` is assigned with the Hungarian method
    (scipy ``linear_sum_assignment``), maximising total similarity.
    """
    from scipy.optimize import linear_sum_assignment

    candidates = list(candidates)
    _require_two(candidates)
    rng = np.random.default_rng(seed)
    ref = [_subsample(_unit(demo_features_a, "demo_features_a"), max_points, rng),
           _subsample(_unit(demo_features_b, "demo_features_b"), max_points, rng)]
    if ref[0].shape[1] != ref[1].shape[1]:
        raise ValueError(f"assign_roles: demo_features_a has C={ref[0].shape[1]}, demo_features_b C={ref[1].shape[1]}; "
                         "compute both with the same backbone")
    sim = np.zeros((2, len(candidates)))
    for k, mask in enumerate(candidates):
        f = _unit(scene_features_fn(mask), f"scene_features_fn(candidate {k})")
        if f.shape[1] != ref[0].shape[1]:
            raise ValueError(f"assign_roles: candidate {k} descriptors have C={f.shape[1]}, the demo's "
                             f"C={ref[0].shape[1]}; use the same backbone and settings for scene and demo")
        f = _subsample(f, max_points, rng)
        sim[:, k] = [set_similarity(f, r) for r in ref]
    rows, cols = linear_sum_assignment(sim, maximize=True)
    ia, ib = int(cols[list(rows).index(0)]), int(cols[list(rows).index(1)])
    margin = float(sim[0, ia] + sim[1, ib] - sim[0, ib] - sim[1, ia])
    return RoleAssignment(np.asarray(candidates[ia], bool), np.asarray(candidates[ib], bool), ia, ib, sim, margin)


def backbone_features_fn(frame: RGBDFrame, intrinsics: Intrinsics, candidates: Sequence[np.ndarray], backbone,
                         feature_settings=None, cache=None,
                         min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH
                         ) -> Callable[[np.ndarray], np.ndarray]:
    """``mask -> (N, C)`` unit descriptors of the mask's valid-depth pixels, sampled from a feature map of
    ``backbone`` computed on ``frame.color`` cropped around that mask, as demonstrations crop each object
    (see :func:`semcorr.perception.features.extract_features`; ``cache``: a FeatureCache or None).
    ``candidates`` are checked to be masks of the frame."""
    from semcorr.perception.features import extract_features

    for k, mask in enumerate(candidates):
        if np.shape(mask) != np.shape(frame.depth):
            raise ValueError(f"backbone_features_fn: candidate {k} has shape {np.shape(mask)}, the frame "
                             f"{np.shape(frame.depth)}")

    def features(mask: np.ndarray) -> np.ndarray:
        fmap = extract_features(frame.color, backbone, [np.asarray(mask, bool)], feature_settings, cache,
                                depth=frame.depth, intrinsics=intrinsics)
        _, pixels = backproject(frame.depth, intrinsics, mask, min_depth, max_depth)
        return fmap.sample(pixels)

    return features


def segment_scene(scene: Scene, backbone, demo_features_a: np.ndarray, demo_features_b: np.ndarray,
                  settings: SegmentSettings = SegmentSettings(), feature_settings=None, cache=None) -> Scene:
    """``scene`` with ``mask_a`` / ``mask_b`` found unsupervised (:func:`plane_cluster` +
    :func:`assign_roles` with ``backbone`` descriptors); ``meta["segmentation"]`` keeps the scores."""
    candidates = plane_cluster(scene.frame, scene.intrinsics, settings)
    _require_two(candidates)  # before running the backbone
    fn = backbone_features_fn(scene.frame, scene.intrinsics, candidates, backbone, feature_settings, cache,
                              settings.min_depth, settings.max_depth)
    roles = assign_roles(candidates, fn, demo_features_a, demo_features_b, seed=settings.seed)
    meta = {**scene.meta, "segmentation": {"method": "plane_cluster", "n_candidates": len(candidates),
                                           "similarity": roles.similarity.tolist(), "margin": roles.margin}}
    return Scene(scene.frame, scene.intrinsics, roles.mask_a, roles.mask_b, scene.name, meta)
