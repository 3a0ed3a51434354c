"""Collision-free refinement of a predicted manipulator pose (beyond the paper, whose predicted poses often
interpenetrate the manipulandum).

Everything is in the camera frame, metres. The manipulandum B is a point cloud (M, 3) with **outward**
unit normals: given, or estimated by PCA of the neighbours (:func:`estimate_normals`) and oriented
**towards the camera** — every point of a single-view cloud was seen, so its outward surface faces the camera (this is
also right inside a mug's cavity, where orienting away from the centroid would flip the inner wall).
For full (all-around) clouds pass normals, e.g. from the mesh.

Penetration (:func:`penetration`): with ``q`` the nearest B point to a point ``p`` of A and
``s = (p - q) · n``, ``p`` is behind B's surface by ``depth = -s`` when ``|p - q| < contact_radius``, ``s < 0``
and its tangential offset from ``q`` is at most ``max_lateral`` (points beside the edge of a partial cloud do
not count); it penetrates when ``depth > tolerance``. Depths beyond ``contact_radius`` are not detected.

Refinement (:func:`refine_pose`) looks for the **shortest translation** that leaves no point penetrating.
Candidate directions, from the penetrating contacts that face A (``(centroid_A - q) · n > 0``; all contacts
when none do): their depth-weighted mean normal ``u``; the direction of the smallest translation lifting every
contact above its tangent plane (``n_i · c >= depth_i``, a small QP: right for contacts on several faces,
e.g. an inner corner); B's ``up`` direction when given; the deepest contact's normal; and the principal axes
(± both signs) of the depth-weighted normals' second-moment matrix;
a direction opposing ``u`` (``d · u < 0``, which would push A through B's surface) is dropped. All
directions are searched together along their rays in ``search_step`` steps; the first step at which some
direction is free of penetration is refined by bisection (to ``search_tol``) and ``margin`` is added. The
whole correction never exceeds ``max_correction``: when no direction clears within it, the least
penetrating sampled pose is taken if it reduces the depth and the search repeats from there (at most
``max_iterations`` rounds); if it still penetrates, the result says ``resolved = False`` with the remaining
depth. Rotation is never changed; a pose that does not penetrate is returned unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from semcorr.defaults import DEFAULT_REFINE_CONTACT_RADIUS


@dataclass(frozen=True)
class RefineSettings:
    """Refinement settings (metres).

    ``contact_radius``: farthest B point a penetrating A point may have (also the deepest detectable
    penetration). ``tolerance``: penetration up to this is contact, not collision. ``margin``: clearance
    added to the clearing step. ``max_correction``: longest total correction (the interaction is lost
    beyond it). ``search_step`` / ``search_tol``: ray sampling step and bisection resolution.
    ``max_iterations``: search rounds (more than one only while no direction clears within the cap).
    ``keep_partial``: when unresolved, keep the least penetrating pose found (False: the original pose).
    ``max_lateral``: largest tangential offset of a penetrating point from its nearest B point (None: 3 × B's
    median point spacing). ``normal_radius`` / ``normal_max_nn``: normal estimation neighbourhood (the
    points within the radius, at most that many); ``camera_location``: point (camera frame) estimated normals are oriented towards.
    """

    contact_radius: float = DEFAULT_REFINE_CONTACT_RADIUS
    tolerance: float = 0.001
    margin: float = 0.002
    max_correction: float = 0.05
    search_step: float = 0.002
    search_tol: float = 1e-4
    max_iterations: int = 3
    keep_partial: bool = True
    max_lateral: float | None = None
    normal_radius: float = 0.01
    normal_max_nn: int = 30
    camera_location: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("contact_radius", "normal_radius", "max_correction", "search_step", "search_tol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"RefineSettings.{name} must be a finite value > 0 metres, got {value}")
        for name in ("tolerance", "margin"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"RefineSettings.{name} must be >= 0 metres, got {getattr(self, name)}")
        if self.search_step > self.max_correction:
            raise ValueError(f"RefineSettings.search_step ({self.search_step} m) must not exceed max_correction "
                             f"({self.max_correction} m); lower search_step")
        if self.search_tol > self.search_step:
            raise ValueError(f"RefineSettings.search_tol ({self.search_tol} m) must not exceed search_step "
                             f"({self.search_step} m)")
        if self.max_iterations < 1:
            raise ValueError(f"RefineSettings.max_iterations must be >= 1, got {self.max_iterations}")
        if self.max_lateral is not None and not self.max_lateral > 0:
            raise ValueError(f"RefineSettings.max_lateral must be > 0 metres or None (auto), got {self.max_lateral}")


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
    frame, ``|correction| <= max_correction``; max penetration depth before / after (metres); ``iterations``
    search rounds that moved A; ``applied``: the pose was changed; ``resolved``: no point penetrates beyond
    the tolerance afterwards; ``direction``: the candidate of the last move (``"mean_normal"``,
    ``"tangent_planes"``, ``"up"``, ``"deepest_normal"``, ``"principal{k}{+|-}"``; ``""`` when not moved)."""

    T_refined: np.ndarray
    correction: np.ndarray
    penetration_before: float
    penetration_after: float
    iterations: int
    applied: bool
    resolved: bool
    n_penetrating_before: int
    n_penetrating_after: int
    direction: str = ""
    max_correction: float = float("nan")

    @property
    def converged(self) -> bool:
        """Alias of ``resolved`` (older name)."""
        return self.resolved

    @property
    def distance(self) -> float:
        """|correction| (metres)."""
        return float(np.linalg.norm(self.correction))

    def to_json(self) -> dict:
        """The correction as a JSON-ready record (metres), as written into prediction files."""
        return {
            "applied": bool(self.applied), "resolved": bool(self.resolved),
            "correction_m": [float(x) for x in self.correction], "correction_distance_m": self.distance,
            "max_correction_m": float(self.max_correction), "direction": self.direction,
            "penetration_before_m": float(self.penetration_before),
            "penetration_after_m": float(self.penetration_after), "iterations": int(self.iterations),
            "n_penetrating_before": int(self.n_penetrating_before),
            "n_penetrating_after": int(self.n_penetrating_after),
            "converged": bool(self.resolved),  # older name of "resolved", kept for readers of old files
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


def _direction(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    norm = float(np.linalg.norm(v)) if v.shape == (3,) and np.isfinite(v).all() else 0.0
    if norm < 1e-9:
        raise ValueError(f"{what} must be a finite nonzero (3,) direction in the camera frame, got {v.tolist()}")
    return v / norm


def estimate_normals(points_b: np.ndarray, settings: RefineSettings = RefineSettings()) -> np.ndarray:
    """(M, 3) unit normals of (M, 3) camera-frame points (metres): per point, the direction of least spread
    (PCA) of its at most ``normal_max_nn`` nearest points within ``normal_radius`` (itself included; open3d's
    hybrid search), oriented towards ``settings.camera_location`` (outward for a single-view observation). A
    point with fewer than 3 such neighbours gets the direction to the camera."""
    pts = _points(points_b, "points_b")
    if len(pts) < 3:
        raise ValueError(f"points_b has {len(pts)} points; normal estimation needs at least 3 (or pass normals_b)")
    k = min(int(settings.normal_max_nn), len(pts))
    dist, idx = cKDTree(pts).query(pts, k=k, distance_upper_bound=float(settings.normal_radius))
    found = np.isfinite(dist)  # (M, k): neighbours within the radius (the rest are padded with M)
    count = found.sum(axis=1)
    neigh = pts[np.where(found, idx, 0)] * found[..., None]  # (M, k, 3), zeros where none
    centre = neigh.sum(axis=1) / np.maximum(count, 1)[:, None]
    centred = (neigh - centre[:, None]) * found[..., None]
    cov = np.einsum("mki,mkj->mij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[..., 0]
    to_camera = np.asarray(settings.camera_location, dtype=np.float64) - pts
    few = count < 3
    if few.any():
        normals[few] = to_camera[few] / np.maximum(np.linalg.norm(to_camera[few], axis=1, keepdims=True), 1e-12)
    flip = (normals * to_camera).sum(axis=1) < 0
    normals[flip] *= -1.0
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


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


def _penetration(points_a, points_b, normals_b, tree, settings: RefineSettings, max_lateral: float) -> Penetration:
    dist, idx = tree.query(points_a, k=1, distance_upper_bound=settings.contact_radius)
    near = np.isfinite(dist)
    idx = np.where(near, idx, 0)
    q, n = points_b[idx], normals_b[idx]
    offset = points_a - q
    s = np.einsum("ij,ij->i", offset, n)
    lateral = np.linalg.norm(offset - s[:, None] * n, axis=1)
    depth = np.where(near & (s < 0) & (lateral <= max_lateral + 1e-12), -s, 0.0)
    return Penetration(depth, depth > settings.tolerance, q, n)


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
    return _penetration(points_a, points_b, normals_b, tree, settings, max_lateral)


def candidate_directions(pen: Penetration, centroid_a: np.ndarray, up: np.ndarray | None = None
                         ) -> list[tuple[str, np.ndarray]]:
    """(name, unit (3,) direction) candidates to push A out of B from its penetrating contacts ``pen``
    (see the module docstring); ``centroid_a`` (3,) A's centroid, ``up`` (3,) unit or None. Camera frame."""
    sel = pen.penetrating
    facing = sel & (np.einsum("ij,ij->i", centroid_a - pen.contact, pen.normal) > 0)
    if facing.any():
        sel = facing
    w, n = pen.depth[sel], pen.normal[sel]
    u = (w[:, None] * n).sum(axis=0)
    if np.linalg.norm(u) < 1e-6 * max(float(w.sum()), 1e-12):  # opposing normals cancel: away from the contacts
        u = centroid_a - pen.contact[sel].mean(axis=0)
    if np.linalg.norm(u) < 1e-12:
        u = n[np.argmax(w)]
    u_hat = u / np.linalg.norm(u)
    raw = [("mean_normal", u_hat)]
    c = _tangent_plane_lift(n, w)
    if c is not None:
        raw.append(("tangent_planes", c))
    if up is not None:
        raw.append(("up", up))
    raw.append(("deepest_normal", n[np.argmax(w)]))
    _, vecs = np.linalg.eigh((w[:, None, None] * n[:, :, None] * n[:, None, :]).sum(axis=0))
    for k in range(3):
        e = vecs[:, 2 - k]  # largest eigenvalue first
        raw += [(f"principal{k}+", e), (f"principal{k}-", -e)]
    out: list[tuple[str, np.ndarray]] = []
    for name, d in raw:
        d = d / max(np.linalg.norm(d), 1e-12)
        if d @ u_hat < -1e-6 or any(d @ e > 0.999 for _, e in out):  # into B, or a duplicate
            continue
        out.append((name, d))
    return out


def _tangent_plane_lift(normals: np.ndarray, depths: np.ndarray, bin_size: float = 0.1) -> np.ndarray | None:
    """(3,) smallest translation ``c`` with ``n_i · c >= depth_i`` for every contact (lifts each penetrating
    point above its tangent plane; a 3-variable QP by SLSQP on the deepest contact per normal bin of
    ``bin_size``), or None when infeasible (e.g. opposing walls) or degenerate. Metres, camera frame."""
    from scipy.optimize import minimize

    keys = np.round(normals / bin_size).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    deepest = np.full(inverse.max() + 1, -1.0)
    np.maximum.at(deepest, inverse, depths)
    pick = np.flatnonzero(depths == deepest[inverse])
    N, d = normals[pick], depths[pick]
    x0 = N[np.argmax(d)] * d.max()
    res = minimize(lambda c: c @ c, x0, jac=lambda c: 2 * c, method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda c: N @ c - d, "jac": lambda c: N}],
                   options={"maxiter": 100, "ftol": 1e-12})
    c = np.asarray(res.x, dtype=np.float64)
    if not (res.success and np.isfinite(c).all() and np.linalg.norm(c) > 1e-9
            and (N @ c - d).min() > -1e-3 * max(d.max(), 1e-9)):
        return None
    return c


def _reach(c: np.ndarray, d: np.ndarray, cap: float) -> float:
    """Largest t >= 0 with |c + t d| <= cap (d unit)."""
    b = float(c @ d)
    disc = b * b - float(c @ c) + cap * cap
    return max(0.0, -b + np.sqrt(max(disc, 0.0)))


def refine_pose(T_pred, points_a_start, points_b, normals_b=None, settings: RefineSettings = RefineSettings(),
                up=None) -> RefineResult:
    """Remove interpenetration of the manipulator A at its predicted pose with the manipulandum B by the
    shortest translation within ``settings.max_correction`` (see the module docstring).

    ``T_pred`` (4, 4) moves A's observed points ``points_a_start`` (N, 3) to the predicted goal (camera frame,
    metres; the full object cloud or its RoI). ``points_b`` (M, 3): B in the camera frame; ``normals_b``
    (M, 3) its outward normals (None: :func:`estimate_normals`). ``up`` (3,): B's up direction (against
    gravity) in the camera frame, an extra candidate direction (None: unknown). A pose without penetration
    beyond ``tolerance`` is returned unchanged (``applied`` False, zero correction).
    """
    T_pred = _transform(T_pred)
    a_start = _points(points_a_start, "points_a_start")
    pts_b = _points(points_b, "points_b")
    up = None if up is None else _direction(up, "up")
    nrm_b = estimate_normals(pts_b, settings) if normals_b is None else _unit_normals(normals_b, len(pts_b))
    tree = cKDTree(pts_b)
    max_lateral = settings.max_lateral if settings.max_lateral is not None else 3.0 * median_spacing(pts_b)
    a = a_start @ T_pred[:3, :3].T + T_pred[:3, 3]
    centroid = a.mean(axis=0)
    cap = settings.max_correction
    # a point d0 from B can be in contact after a shift c only if d0 - |c| < contact_radius: keep A sorted by
    # d0 and test the prefix that can be (exact, and far cheaper for short shifts)
    d0, _ = tree.query(a, k=1, distance_upper_bound=cap + settings.contact_radius)
    order = np.argsort(d0)
    a, d0 = a[order], d0[order]

    def measure(c: np.ndarray) -> tuple[Penetration, tuple[float, float]]:
        n = int(np.searchsorted(d0, settings.contact_radius + float(np.linalg.norm(c)) + 1e-9, side="right"))
        pen = _penetration(a[:n] + c, pts_b, nrm_b, tree, settings, max_lateral)
        return pen, (pen.max_depth, float(pen.depth.sum()))

    pen, score = measure(np.zeros(3))
    first_depth, first_count = score[0], int(pen.penetrating.sum())
    if first_count == 0:
        return RefineResult(T_pred.copy(), np.zeros(3), first_depth, first_depth, 0, False, True, 0, 0,
                            max_correction=cap)
    correction, iterations, direction = np.zeros(3), 0, ""
    while pen.penetrating.any() and iterations < settings.max_iterations:
        cands = [(name, d, _reach(correction, d, cap))
                 for name, d in candidate_directions(pen, centroid + correction, up)]
        best_partial = (score, correction, "")
        cleared = None
        t_prev, t = 0.0, 0.0
        while cleared is None and cands:
            t_prev, t = t, t + settings.search_step
            alive = []
            for name, d, reach in cands:
                tt = min(t, reach)
                p, sample_score = measure(correction + tt * d)
                if not p.penetrating.any():
                    cleared = cleared or []
                    cleared.append((name, d, min(t_prev, reach), tt, reach))
                elif tt < reach:
                    alive.append((name, d, reach))
                if sample_score < best_partial[0]:
                    best_partial = (sample_score, correction + tt * d, name)
            cands = alive
        iterations += 1
        if cleared is not None:
            steps = []
            for name, d, lo, hi, reach in cleared:  # bisection: lo penetrates, hi is clear
                while hi - lo > settings.search_tol:
                    mid = 0.5 * (lo + hi)
                    if measure(correction + mid * d)[0].penetrating.any():
                        lo = mid
                    else:
                        hi = mid
                step = min(hi + settings.margin, reach)
                if measure(correction + step * d)[0].penetrating.any():
                    step = hi
                steps.append((step, name, d))
            step, direction, d = min(steps, key=lambda item: item[0])
            correction = correction + step * d
            pen, score = measure(correction)
            break
        if not best_partial[2] or not best_partial[0] < score:  # no sampled pose penetrates less: stop
            iterations -= 1
            break
        score, correction, direction = best_partial
        pen, _ = measure(correction)
    resolved = not pen.penetrating.any()
    if not resolved and not settings.keep_partial:
        correction, iterations, direction = np.zeros(3), 0, ""
        pen, score = measure(correction)
    applied = bool(np.any(correction != 0))
    T_refined = T_pred.copy()
    T_refined[:3, 3] += correction
    return RefineResult(T_refined, correction, first_depth, pen.max_depth, iterations, applied, resolved,
                        first_count, int(pen.penetrating.sum()), direction, cap)
