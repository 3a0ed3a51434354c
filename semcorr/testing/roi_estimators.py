"""Behavioural contract checks for ``semcorr.roi_estimators`` plugins."""

from __future__ import annotations

import numpy as np

from semcorr.contracts import RoIEstimator
from semcorr.types import Intrinsics, ObjectCloud, RegionOfInteraction

#: camera of the constructed scene
INTRINSICS = Intrinsics(fx=500.0, fy=500.0, cx=159.5, cy=119.5, width=320, height=240)


def _sphere(n: int, radius: float, centre: np.ndarray, pole: np.ndarray) -> np.ndarray:
    """(n, 3) Fibonacci points on a sphere, the first point exactly at ``centre + radius * pole``."""
    k = np.arange(n - 1) + 0.5
    phi = np.arccos(1 - 2 * k / (n - 1))
    theta = np.pi * (1 + 5**0.5) * k
    pts = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], -1)
    pts = pts[np.abs(pts @ pole) < 0.999]  # keep the pole unique
    return np.concatenate([pole[None], pts]) * radius + centre


def _cloud(points: np.ndarray, feature_dim: int, rng: np.random.Generator) -> ObjectCloud:
    from semcorr.perception.backproject import project

    px = np.round(project(points, INTRINSICS)).astype(np.int32)
    feats = rng.normal(size=(len(points), feature_dim)).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    return ObjectCloud(points.astype(np.float32), px, feats)


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def constructed_case(n_points: int = 600, seed: int = 0):
    """Two spheres (r = 3 cm, 20 cm apart along x, 0.6 m from the camera) and a trajectory that brings A
    towards B while spinning about x. Returns ``(cloud_a, cloud_b, trajectory (T,4,4), interaction_frame,
    closest_pair (2,3))``: the closest pair is A's +x pole (moved) and B's −x pole; the gap is smallest at
    frame 3 (1 cm)."""
    rng = np.random.default_rng(seed)
    r = 0.03
    ca, cb = np.array([-0.1, 0.0, 0.6]), np.array([0.1, 0.0, 0.6])
    a = _sphere(n_points, r, ca, np.array([1.0, 0.0, 0.0]))
    b = _sphere(n_points, r, cb, np.array([-1.0, 0.0, 0.0]))
    offsets = [0.0, 0.05, 0.1, 0.13, 0.11, 0.07]
    traj = []
    for t, dx in enumerate(offsets):
        T = np.eye(4)
        T[:3, :3] = _rot_x(0.3 * t)
        T[:3, 3] = ca + np.array([dx, 0, 0]) - T[:3, :3] @ ca  # rotate about A's centre, then shift
        traj.append(T)
    traj = np.stack(traj)
    pair = np.stack([a[0] + np.array([0.13, 0, 0]), b[0]])
    return _cloud(a, 8, rng), _cloud(b, 8, rng), traj, 3, pair


def _rows_subset(sub: ObjectCloud, full: ObjectCloud, what: str) -> None:
    assert isinstance(sub, ObjectCloud), f"RoI {what} must be an ObjectCloud, got {type(sub).__name__}"
    assert len(sub) > 0, f"RoI {what} is empty"
    assert len(sub) < len(full), f"RoI {what} keeps all {len(full)} points: it is not a region"
    lookup = {tuple(p): k for k, p in enumerate(np.round(full.points.astype(np.float64), 7).tolist())}
    for k, p in enumerate(np.round(sub.points.astype(np.float64), 7).tolist()):
        src = lookup.get(tuple(p))
        assert src is not None, f"RoI {what} point {k} is not a point of the input cloud (must stay at first-frame pose)"
        assert np.array_equal(sub.pixels[k], full.pixels[src]), f"RoI {what} point {k}: pixels not aligned"
        assert np.allclose(sub.features[k], full.features[src]), f"RoI {what} point {k}: features not aligned"


def check_roi_estimator(est: RoIEstimator) -> None:
    """Assert that ``est`` behaves as a region-of-interaction estimator on a constructed two-sphere case."""
    cloud_a, cloud_b, traj, t_int, pair = constructed_case()
    shape = (INTRINSICS.height, INTRINSICS.width)
    roi = est.estimate(cloud_a, cloud_b, traj, shape)
    assert isinstance(roi, RegionOfInteraction), f"estimate must return RegionOfInteraction, got {type(roi).__name__}"
    assert roi.interaction_frame == t_int, f"interaction_frame {roi.interaction_frame}, expected {t_int} (eq 2)"
    T = np.asarray(roi.T_goal_from_start)
    assert T.shape == (4, 4) and np.allclose(T, traj[t_int], atol=1e-6), "T_goal_from_start must be trajectory[int]"
    cp = np.asarray(roi.closest_pair)
    assert cp.shape == (2, 3), f"closest_pair must be (2, 3), got {cp.shape}"
    assert np.allclose(cp, pair, atol=2e-3), f"closest_pair {cp.tolist()} expected {pair.tolist()}"
    _rows_subset(roi.a, cloud_a, "a")
    _rows_subset(roi.b, cloud_b, "b")
    # the regions are around the contact: A's RoI (moved to the interaction pose) near A's contact point
    moved = roi.a.points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    assert np.linalg.norm(moved - pair[0], axis=1).min() < 2e-3, "RoI a does not contain A's closest point"
    assert np.linalg.norm(roi.b.points - pair[1], axis=1).min() < 2e-3, "RoI b does not contain B's closest point"
    centre_a = moved.mean(0)
    centre_b = roi.b.points.mean(0)
    assert np.linalg.norm(centre_a - pair[0]) < np.linalg.norm(centre_a - (pair[0] - [0.06, 0, 0])), \
        "RoI a is not centred on the contact side of A"
    assert np.linalg.norm(centre_b - pair[1]) < np.linalg.norm(centre_b - (pair[1] + [0.06, 0, 0])), \
        "RoI b is not centred on the contact side of B"
    for name, m, c in (("mask_a", roi.mask_a, roi.a), ("mask_b", roi.mask_b, roi.b)):
        m = np.asarray(m)
        assert m.shape == shape and m.dtype == bool, f"{name} must be {shape} bool, got {m.shape} {m.dtype}"
        assert m[c.pixels[:, 0], c.pixels[:, 1]].all(), f"{name} misses pixels of its RoI points"
        assert m.sum() < 0.5 * m.size, f"{name} covers most of the image"
    # inputs are not modified
    a2, b2, _, _, _ = constructed_case()
    assert np.array_equal(a2.points, cloud_a.points) and np.array_equal(b2.points, cloud_b.points), "inputs modified"
    # degenerate input: a region too small must be a ValueError, if anything
    tiny_a, tiny_b = cloud_a.subset(np.arange(2)), cloud_b.subset(np.arange(2))
    try:
        est.estimate(tiny_a, tiny_b, traj, shape)
    except ValueError:
        pass
    except Exception as exc:  # pragma: no cover - the failure path
        raise AssertionError(f"a too-small region must raise ValueError, got {type(exc).__name__}: {exc}") from exc
