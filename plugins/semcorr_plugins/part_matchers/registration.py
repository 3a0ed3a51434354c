"""Registration part matcher: transfer the demo's region in 3-D, by aligning the demo object to the novel one.

AffCorrs (:mod:`.affcorrs`) matches the region by appearance. On objects whose texture says nothing about their
parts (the benchmark's random image textures), appearance cannot tell the lip opposite a mug's handle from the
rest of its rim. This matcher uses the depth instead:

1. Both objects are back-projected from their masks (statistical outlier removal) and expressed in a
   gravity-aligned frame (z = the image's up direction: :class:`~semcorr.types.DepthView` ``up``, else the table
   normal fitted to the depth), with the origin at the object's bottom (1st height percentile) below the median
   of its horizontal position, and lengths divided by its height (1st–99th percentile). The normalisation
   absorbs the size difference between two instances of a category.
2. Rotation hypotheses (``rotations="upright"``: ``n_yaw`` turns about the up direction, for objects standing on
   the table; ``"any"``: the 24 rotations of the cube group, each with ``n_yaw / 4`` turns about up) start a
   scaled point-to-point ICP (open3d, correspondences within ``icp_distance`` normalised units) of the demo
   object onto the novel one. The hypothesis with the lowest symmetric chamfer cost (distances truncated at
   ``truncation``: either view may show surface the other does not) wins.
3. The demo region's points, moved by that alignment, select the novel object's points within ``radius``
   (normalised units); their pixels, dilated by ``dilation``, are the transferred mask (inside the novel object
   mask). ``score``: the share of both clouds that the alignment explains (points within ``truncation`` of the
   other cloud), in [0, 1]. No novel point near the region → ``PartMatch(empty mask, 0.0)``.

Needs depth for both images (``needs_depth``) and both object masks (``needs_object_masks``). No backbone, no
learned weights. About 0.5 s per match on the benchmark's mugs (2-core CPU, ``rotations="upright"``; "any": 5.7 s).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from semcorr.contracts import PartMatcher
from semcorr.perception.backproject import object_cloud, pixels_to_mask
from semcorr.types import DepthView, PartMatch, RGBDFrame
from semcorr_plugins.part_matchers.affcorrs import check_image, check_mask

ROTATIONS = ("upright", "any")
EPS = 1e-9


def gravity_frame(up: np.ndarray) -> np.ndarray:
    """(3, 3) rotation ``R_gravity_from_camera`` whose third row is the unit ``up`` (3,) (camera frame)."""
    z = np.asarray(up, np.float64).reshape(3)
    z = z / max(float(np.linalg.norm(z)), EPS)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def normalise(points: np.ndarray, R_gravity_from_camera: np.ndarray) -> np.ndarray:
    """Camera-frame ``points`` (N, 3) metres → gravity-aligned, bottom-centred, height-normalised (N, 3)."""
    q = np.asarray(points, np.float64) @ R_gravity_from_camera.T
    z0, z1 = np.percentile(q[:, 2], [1.0, 99.0])
    centre = np.array([*np.median(q[:, :2], axis=0), z0])
    return (q - centre) / max(float(z1 - z0), 1e-4)


def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_hypotheses(rotations: str, n_yaw: int) -> np.ndarray:
    """(K, 3, 3) start rotations: ``n_yaw`` turns about z ("upright"), or the 24 cube rotations each composed
    with ``max(1, n_yaw // 4)`` turns about z in [0°, 90°) ("any")."""
    if rotations == "upright":
        return np.stack([_yaw(2 * np.pi * k / n_yaw) for k in range(n_yaw)])
    from scipy.spatial.transform import Rotation

    cube = Rotation.create_group("O").as_matrix()
    turns = max(1, n_yaw // 4)
    return np.stack([_yaw(0.5 * np.pi * k / turns) @ R for R in cube for k in range(turns)])


class RegistrationMatcher(PartMatcher):
    """Transfer the demo region through a 3-D alignment of the two objects (module docstring)."""

    needs_depth = True
    needs_object_masks = True

    def __init__(self, rotations: str = "upright", n_yaw: int = 24, icp_distance: float = 0.15,
                 icp_iterations: int = 50, truncation: float = 0.1, radius: float = 0.06, dilation: int = 1,
                 max_points: int = 1500, seed: int = 0) -> None:
        if rotations not in ROTATIONS:
            raise ValueError(f"RegistrationMatcher: rotations must be one of {ROTATIONS}, got {rotations!r}")
        for name, value, low in (("n_yaw", n_yaw, 1), ("icp_iterations", icp_iterations, 1),
                                 ("dilation", dilation, 0), ("max_points", max_points, 32)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"RegistrationMatcher: {name} must be an int >= {low}, got {value!r}")
        for name, value in (("icp_distance", icp_distance), ("truncation", truncation), ("radius", radius)):
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"RegistrationMatcher: {name} must be a positive number (object heights), "
                                 f"got {value!r}")
        self.rotations, self.n_yaw = rotations, n_yaw
        self.icp_distance, self.icp_iterations = float(icp_distance), icp_iterations
        self.truncation, self.radius, self.dilation = float(truncation), float(radius), dilation
        self.max_points, self.seed = max_points, int(seed)

    def config(self) -> dict[str, Any]:
        return {"rotations": self.rotations, "n_yaw": self.n_yaw, "icp_distance": self.icp_distance,
                "icp_iterations": self.icp_iterations, "truncation": self.truncation, "radius": self.radius,
                "dilation": self.dilation, "max_points": self.max_points, "seed": self.seed}

    # ------------------------------------------------------------------------------------------ inputs
    @staticmethod
    def _view(view: Any, image: np.ndarray, what: str) -> DepthView:
        if not isinstance(view, DepthView):
            raise ValueError(f"RegistrationMatcher.match: {what} is required, a semcorr.types.DepthView (depth in "
                             f"metres and intrinsics of the image), got {type(view).__name__}")
        depth = np.asarray(view.depth)
        if depth.shape != image.shape[:2]:
            raise ValueError(f"RegistrationMatcher.match: {what}.depth has shape {depth.shape}, but its image is "
                             f"{image.shape[:2]} (H, W); pass the depth aligned with the image")
        return view

    @staticmethod
    def _up(view: DepthView, image: np.ndarray, mask: np.ndarray, what: str) -> np.ndarray:
        if view.up is not None:
            up = np.asarray(view.up, np.float64).reshape(-1)
            if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) < 1e-6:
                raise ValueError(f"RegistrationMatcher.match: {what}.up must be a finite non-zero (3,) direction, "
                                 f"got {view.up!r}")
            return up
        from semcorr.perception.segment import table_up

        try:
            return table_up(RGBDFrame(image, np.asarray(view.depth, np.float32)), view.intrinsics, (mask,))
        except ValueError as exc:
            raise ValueError(f"RegistrationMatcher.match: no up direction in {what} and no table plane in its depth "
                             f"({exc}); give DepthView.up") from exc

    @staticmethod
    def _cloud(view: DepthView, mask: np.ndarray, what: str):
        cloud = object_cloud(np.asarray(view.depth, np.float32), view.intrinsics, mask)
        if len(cloud) < 32:
            raise ValueError(f"RegistrationMatcher.match: {what} has only {len(cloud)} points with valid depth "
                             "(at least 32 are needed); check the mask and the depth's units (metres)")
        return cloud

    def _subsample(self, points: np.ndarray) -> np.ndarray:
        if len(points) <= self.max_points:
            return points
        rng = np.random.default_rng(self.seed)
        return points[np.sort(rng.choice(len(points), self.max_points, replace=False))]

    # ---------------------------------------------------------------------------------------- matching
    def align(self, src: np.ndarray, dst: np.ndarray, hypotheses: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
        """Best (4, 4) similarity moving normalised ``src`` (N, 3) onto normalised ``dst`` (M, 3), and its
        truncated symmetric chamfer cost (normalised units). ``hypotheses``: (K, 3, 3) start rotations
        (default :func:`rotation_hypotheses` of the matcher's settings)."""
        import open3d as o3d
        from scipy.spatial import cKDTree

        reg = o3d.pipelines.registration

        def cloud(p):
            pc = o3d.geometry.PointCloud()
            pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(p, np.float64))
            return pc

        s, d = cloud(src), cloud(dst)
        tree_dst = cKDTree(dst)
        estimation = reg.TransformationEstimationPointToPoint(with_scaling=True)
        criteria = reg.ICPConvergenceCriteria(max_iteration=self.icp_iterations)
        best_T, best_cost = np.eye(4), np.inf
        if hypotheses is None:
            hypotheses = rotation_hypotheses(self.rotations, self.n_yaw)
        for R in hypotheses:
            T0 = np.eye(4)
            T0[:3, :3] = R  # about the bottom centre: the origin of both normalised frames
            T = np.asarray(reg.registration_icp(s, d, self.icp_distance, T0, estimation, criteria).transformation)
            if not np.all(np.isfinite(T)) or abs(np.linalg.det(T[:3, :3])) < 1e-6:
                T = T0  # ICP collapsed (no correspondences within icp_distance): score the start itself
            moved = src @ T[:3, :3].T + T[:3, 3]
            cost = (np.minimum(tree_dst.query(moved)[0], self.truncation).mean()
                    + np.minimum(cKDTree(moved).query(dst)[0], self.truncation).mean())
            if cost < best_cost:
                best_T, best_cost = T, float(cost)
        return best_T, best_cost

    def match(self, demo_image, demo_roi_mask, novel_image, demo_object_mask=None, novel_object_mask=None,
              demo_depth: DepthView | None = None, novel_depth: DepthView | None = None, *,
              hypotheses: np.ndarray | None = None) -> PartMatch:
        """The contract's match; ``hypotheses``: (K, 3, 3) start rotations between the two gravity-aligned
        frames instead of the matcher's own (e.g. the true one, for a bound)."""
        from scipy.spatial import cKDTree

        demo_image = check_image(demo_image, "RegistrationMatcher.match: demo_image")
        novel_image = check_image(novel_image, "RegistrationMatcher.match: novel_image")
        roi = check_mask(demo_roi_mask, demo_image, "RegistrationMatcher.match: demo_roi_mask", "demo_image",
                         allow_none=False)
        demo_obj = check_mask(demo_object_mask, demo_image, "RegistrationMatcher.match: demo_object_mask",
                              "demo_image", allow_none=False)
        novel_obj = check_mask(novel_object_mask, novel_image, "RegistrationMatcher.match: novel_object_mask",
                               "novel_image", allow_none=False)
        demo_view = self._view(demo_depth, demo_image, "demo_depth")
        novel_view = self._view(novel_depth, novel_image, "novel_depth")
        demo_cloud = self._cloud(demo_view, demo_obj | roi, "the demo object (demo_object_mask | demo_roi_mask)")
        novel_cloud = self._cloud(novel_view, novel_obj, "the novel object (novel_object_mask)")
        in_roi = roi[demo_cloud.pixels[:, 0], demo_cloud.pixels[:, 1]]
        if not in_roi.any():
            raise ValueError("RegistrationMatcher.match: no pixel of demo_roi_mask has valid depth on the demo "
                             "object; mark the region on the object's visible surface")
        src = normalise(demo_cloud.points, gravity_frame(self._up(demo_view, demo_image, demo_obj, "demo_depth")))
        dst = normalise(novel_cloud.points, gravity_frame(self._up(novel_view, novel_image, novel_obj,
                                                                    "novel_depth")))
        T, _ = self.align(self._subsample(src), self._subsample(dst), hypotheses)
        moved = src @ T[:3, :3].T + T[:3, 3]
        near_region = cKDTree(moved[in_roi]).query(dst)[0] < self.radius
        mask = pixels_to_mask(novel_cloud.pixels[near_region], novel_image.shape[:2], self.dilation) & novel_obj
        if not mask.any():
            return PartMatch(np.zeros(novel_image.shape[:2], bool), 0.0)
        explained = 0.5 * (float(np.mean(cKDTree(dst).query(moved)[0] < self.truncation))
                           + float(np.mean(cKDTree(moved).query(dst)[0] < self.truncation)))
        return PartMatch(mask, float(np.clip(explained, 0.0, 1.0)))
