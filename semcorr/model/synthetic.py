"""Synthetic training pairs for smoke runs and tests: two distinct random shapes with spatially smooth
random features and a random ground-truth interaction (A resting a few millimetres from B)."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from semcorr.model.data import TrainingPair


def _random_mesh(rng: np.random.Generator, kind: int, size: float) -> trimesh.Trimesh:
    """One of several primitives (box, capsule, cylinder, cone, ellipsoid), anisotropically scaled to
    about ``size`` metres."""
    if kind == 0:
        mesh = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    elif kind == 1:
        mesh = trimesh.creation.capsule(height=1.0, radius=0.4)
    elif kind == 2:
        mesh = trimesh.creation.cylinder(radius=0.5, height=1.0)
    elif kind == 3:
        mesh = trimesh.creation.cone(radius=0.5, height=1.0)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    mesh.apply_scale(size * rng.uniform(0.5, 1.0, size=3))
    mesh.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
    return mesh


def smooth_features(points: np.ndarray, feature_dim: int, rng: np.random.Generator, n_anchors: int = 12) -> np.ndarray:
    """(N, C) unit-norm features that vary smoothly over ``points`` (N, 3): a mix of Gaussian bumps
    centred on random points of the cloud, each with its own random descriptor."""
    if feature_dim == 0:
        return np.zeros((len(points), 0), np.float32)
    anchors = points[rng.choice(len(points), size=min(n_anchors, len(points)), replace=False)]
    extent = float(np.linalg.norm(points.max(0) - points.min(0)))
    sigma = max(extent / 4.0, 1e-6)
    weights = np.exp(-np.square(points[:, None, :] - anchors[None]).sum(-1) / (2 * sigma**2))  # (N, K)
    codes = rng.standard_normal((len(anchors), feature_dim))
    feats = weights @ codes
    feats /= np.linalg.norm(feats, axis=1, keepdims=True) + 1e-12
    return feats.astype(np.float32)


def _carve_fit(rng: np.random.Generator, mesh_a: trimesh.Trimesh, mesh_b: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """Place A across B's surface on a random side and subtract B: A gets a face that fits B exactly."""
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    support = mesh_b.vertices[np.argmax(mesh_b.vertices @ direction)]
    depth = rng.uniform(0.15, 0.35) * float(np.ptp(mesh_a.vertices @ direction))
    placed = mesh_a.copy()
    placed.apply_translation(support - placed.centroid + direction * (0.5 * np.ptp(mesh_a.vertices @ direction) - depth))
    try:
        carved = placed.difference(mesh_b, engine="manifold")
    except Exception:  # pragma: no cover - boolean failure: caller retries
        return None
    if carved.is_empty or not carved.is_watertight or carved.volume < 0.3 * placed.volume:
        return None
    return carved


def _sample_interaction(rng, mesh_a, mesh_b, mode, n_points, gap, roi_radius, contact):
    """Surface points of A at its goal pose and of B, restricted to the region of interaction; None when
    that region has fewer than 8 points."""
    n_sample = n_points if roi_radius is None and contact is None else max(16 * n_points, 8192)
    pts_a = trimesh.sample.sample_surface(mesh_a, n_sample, seed=int(rng.integers(2**31)))[0]
    pts_b = trimesh.sample.sample_surface(mesh_b, n_sample, seed=int(rng.integers(2**31)))[0]
    tree_b = cKDTree(pts_b)
    if mode == "touch":  # move A out along a random direction until its closest point is `gap` from B
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        lo, hi = 0.0, 1.0
        for _ in range(40):
            mid = (lo + hi) / 2
            if tree_b.query(pts_a + mid * direction)[0].min() < gap:
                lo = mid
            else:
                hi = mid
        goal_a = pts_a + hi * direction
    else:  # back A off from B by `gap` (along the line between the centroids)
        away = pts_a.mean(0) - pts_b.mean(0)
        goal_a = pts_a + gap * away / max(float(np.linalg.norm(away)), 1e-9)
    keep_a, keep_b = np.arange(len(goal_a)), np.arange(len(pts_b))
    dist_ab, nearest_b = tree_b.query(goal_a)
    if roi_radius is not None:
        i = int(np.argmin(dist_ab))
        keep_a = np.flatnonzero(np.linalg.norm(goal_a - goal_a[i], axis=1) <= roi_radius)
        keep_b = np.flatnonzero(np.linalg.norm(pts_b - pts_b[nearest_b[i]], axis=1) <= roi_radius)
    if contact is not None:
        dist_ba = cKDTree(goal_a).query(pts_b)[0]
        keep_a = keep_a[dist_ab[keep_a] <= contact]
        keep_b = keep_b[dist_ba[keep_b] <= contact]
    if len(keep_a) < 8 or len(keep_b) < 8:
        return None
    return goal_a[rng.choice(keep_a, n_points, replace=len(keep_a) < n_points)], pts_b[
        rng.choice(keep_b, n_points, replace=len(keep_b) < n_points)
    ]


def make_synthetic_pair(
    seed: int = 0,
    feature_dim: int = 16,
    n_points: int = 512,
    mode: str = "fit",
    gap: float | None = None,
    roi_radius: float | None = 0.04,
    contact: float | None = None,
) -> TrainingPair:
    """A random pair: manipulator A (≈ 6 cm) and a different, larger manipulandum B (≈ 10 cm), ``n_points``
    surface points each (metres), with smooth random features of width ``feature_dim``.

    ``mode="fit"``: A is carved by B (boolean difference) so at its goal it fits snugly onto B, like a
    cap on a bottle (``gap`` default 1 mm); ``mode="touch"``: A is pushed out of B along a random direction
    until the closest points are ``gap`` apart (default 5 mm). Like the paper's regions of interaction
    (Fig. 3) only points within ``roi_radius`` metres of the closest pair are kept (None = whole objects),
    and, when ``contact`` is given (default for "fit": gap + 3 mm), only points at most ``contact``
    metres from the other object. The returned ``points_a`` are at a random start pose and
    ``T_goal_from_start`` moves them to the goal."""
    if mode not in ("fit", "touch"):
        raise ValueError(f"make_synthetic_pair: mode must be 'fit' or 'touch', got {mode!r}")
    rng = np.random.default_rng(seed)
    gap = (0.001 if mode == "fit" else 0.005) if gap is None else gap
    if contact is None and mode == "fit":
        contact = gap + 0.003
    for _ in range(20):  # shapes whose boolean fails or whose region of interaction is tiny are redrawn
        kind_a, kind_b = rng.choice(5, size=2, replace=False)
        mesh_a, mesh_b = _random_mesh(rng, int(kind_a), 0.06), _random_mesh(rng, int(kind_b), 0.10)
        mesh_b.apply_translation(-mesh_b.centroid)
        if mode == "touch":
            mesh_a.apply_translation(-mesh_a.centroid)
        else:
            carved = _carve_fit(rng, mesh_a, mesh_b)
            if carved is None:
                continue
            mesh_a = carved
        picked = _sample_interaction(rng, mesh_a, mesh_b, mode, n_points, gap, roi_radius, contact)
        if picked is not None:
            goal_a, pts_b = picked
            break
    else:
        raise RuntimeError(
            f"make_synthetic_pair: no usable pair for seed {seed} in 20 draws; raise roi_radius/contact or use another seed"
        )
    T_start_from_goal = np.eye(4)
    T_start_from_goal[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T_start_from_goal[:3, 3] = rng.normal(0.0, 0.1, 3)
    start_a = goal_a @ T_start_from_goal[:3, :3].T + T_start_from_goal[:3, 3]
    T_goal_from_start = np.linalg.inv(T_start_from_goal)
    return TrainingPair(
        points_a=start_a.astype(np.float32),
        feats_a=smooth_features(goal_a, feature_dim, rng),
        points_b=pts_b.astype(np.float32),
        feats_b=smooth_features(pts_b, feature_dim, rng),
        T_goal_from_start=T_goal_from_start,
        meta={"source": "synthetic", "mode": mode, "seed": int(seed), "shapes": [int(kind_a), int(kind_b)]},
    )
