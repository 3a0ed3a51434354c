"""Model-free manipulator tracking with open3d ICP (point-to-plane by default, coloured ICP optional).

Stands in for the paper's tracker, BundleTrack [35] (CUDA only). Per frame t:

1. predict the pose (constant velocity from the two previous frames; the previous pose is a second
   hypothesis, used when it fits clearly better);
2. segment the manipulator: back-project the depth image and keep the points within ``segment_radius`` of
   the object model moved to the predicted pose, dropping points on the known static background (a per-pixel
   depth map of the first frame outside ``mask_a``, completed as the manipulator uncovers it — the camera is
   assumed fixed);
3. register the segmented points to the model with robust (Tukey) ICP from the prediction: a fine pass first,
   a coarse-then-fine pass only when the fine fit is poor (and kept only when clearly better), because a wide
   correspondence basin lets newly visible surfaces drag a symmetric object along its symmetry.

The model is the first frame's manipulator cloud (in frame-0 camera coordinates) plus keyframes: every
``keyframe_every`` frames, or when less than ``keyframe_fitness`` of a frame's points found a model point,
the registered frame is merged in (voxel-downsampled) so newly visible surfaces are tracked. Every frame is
registered against this model, which contains the first frame, so drift is bounded (keyframe guard) rather
than accumulated frame to frame. Measured drift: ``benchmarks/tracker_drift.py``. Known limit: a nearly
rotationally symmetric object spinning fast about its axis with no visible asymmetric part (handle hidden)
is ambiguous to geometry and drifts about that axis.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from semcorr.contracts import Tracker
from semcorr.geometry import transform_points
from semcorr.perception.backproject import backproject, statistical_outlier_index
from semcorr.types import Demonstration


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out



def _orthonormalise(T: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(T[:3, :3])
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, -1] *= -1
        R = u @ vt
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, T[:3, 3]
    return out


#: a coloured-ICP refinement is kept only if its fitness (inlier fraction) is at most this much lower than the
#: point-to-plane fit it started from, and its inlier RMSE at most this fraction higher
COLOR_FITNESS_DROP = 0.01
COLOR_RMSE_GROWTH = 0.02


class ICPTracker(Tracker):
    """Frame-to-model ICP tracker with keyframes (see the module docstring; stands in for BundleTrack).

    Distances are metres. ``voxel``: down-sampling of model and frames; ``segment_radius``: how far from
    the predicted model a depth point may be to count as manipulator; ``static_radius``: points this close
    in depth to the known static background are dropped (0 disables); ``background_distance``: frame points
    this far from the registered manipulator teach the background where it was unknown;
    ``coarse_distance``/``fine_distance``: ICP correspondence limits; ``colored``: coloured ICP (open3d,
    ``lambda_geometric`` weight of geometry) refines each fine point-to-plane fit, kept only where it fits the
    geometry no worse;
    ``keyframe_every``/``keyframe_fitness``: when frames are merged into the model; ``new_surface_distance``:
    merge only frame points farther than this from the model (0 = merge all, voxel-averaged);
    ``min_points``: fewer segmented points → tracking lost (ValueError naming the frame); ``min_fitness``:
    fraction of points with a model correspondence below which tracking is lost; ``pixel_step``: use every
    k-th row and column of frames after the first (speed on large images; the points are voxel-downsampled
    anyway); None = ``max(1, width // 320)``.
    """

    def __init__(
        self,
        voxel: float = 0.003,
        segment_radius: float = 0.02,
        static_radius: float = 0.004,
        background_distance: float = 0.01,
        coarse_distance: float = 0.015,
        fine_distance: float = 0.005,
        iterations: int = 30,
        colored: bool = False,
        lambda_geometric: float = 0.968,
        keyframe_every: int = 5,
        keyframe_fitness: float = 0.85,
        new_surface_distance: float = 0.0,
        min_points: int = 50,
        min_fitness: float = 0.3,
        min_depth: float = 0.05,
        max_depth: float = 10.0,
        pixel_step: int | None = None,
    ) -> None:
        self.voxel = float(voxel)
        self.segment_radius = float(segment_radius)
        self.static_radius = float(static_radius)
        self.background_distance = float(background_distance)
        self.coarse_distance = float(coarse_distance)
        self.fine_distance = float(fine_distance)
        self.iterations = int(iterations)
        self.colored = bool(colored)
        self.lambda_geometric = float(lambda_geometric)
        self.keyframe_every = int(keyframe_every)
        self.keyframe_fitness = float(keyframe_fitness)
        self.new_surface_distance = float(new_surface_distance)
        self.min_points = int(min_points)
        self.min_fitness = float(min_fitness)
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)
        if pixel_step is not None and int(pixel_step) < 1:
            raise ValueError(f"pixel_step must be >= 1 or None, got {pixel_step!r}")
        self.pixel_step = None if pixel_step is None else int(pixel_step)

    def config(self) -> dict[str, Any]:
        return dict(vars(self))

    # ------------------------------------------------------------------ helpers
    def _pcd(self, points: np.ndarray, colors: np.ndarray, normals: bool):
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
        pcd = pcd.voxel_down_sample(self.voxel)
        if normals:
            pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * self.voxel, max_nn=30))
        return pcd

    def _icp(self, source, target, init: np.ndarray, distance: float, colored: bool = False):
        """Point-to-plane ICP from ``init``; with ``colored``, coloured ICP then refines that fit, and its
        result is kept only when it fits the geometry no worse (:data:`COLOR_FITNESS_DROP`,
        :data:`COLOR_RMSE_GROWTH`): shading that changes as the object turns biases the colour term."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        crit = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=self.iterations)
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=distance))
        geometric = reg.registration_icp(source, target, distance, init, est, crit)
        if not colored:
            return geometric
        est = reg.TransformationEstimationForColoredICP(lambda_geometric=self.lambda_geometric,
                                                        kernel=reg.TukeyLoss(k=distance))
        try:
            refined = reg.registration_colored_icp(source, target, distance, geometric.transformation, est, crit)
        except RuntimeError:  # open3d raises when no point has a correspondence
            return geometric
        # open3d's fitness / inlier RMSE are geometric for either estimator, measured at the returned transform
        if (refined.fitness >= geometric.fitness - COLOR_FITNESS_DROP
                and refined.inlier_rmse <= geometric.inlier_rmse * (1 + COLOR_RMSE_GROWTH)):
            return refined
        return geometric

    def _register(self, demo, t, pts, px, on_bg, model, model_pts, T_init):
        """Segment frame t around the model at ``T_init`` and register it; None if too few points."""
        near = cKDTree(transform_points(T_init, model_pts)).query(pts, k=1, distance_upper_bound=self.segment_radius)[0]
        keep = np.isfinite(near) & ~on_bg
        if keep.sum() < self.min_points:
            return None
        color_t = demo.frames[t].color[px[keep, 0], px[keep, 1]] / 255.0
        source = self._pcd(pts[keep], color_t, normals=self.colored)
        init = _inv(T_init)  # frame t → frame-0 model
        fine = self._icp(source, model, init, self.fine_distance, colored=self.colored)
        if fine.fitness >= self.keyframe_fitness:
            return fine, source
        # poor fit: widen the basin; keep the wider result only if clearly better (a wide basin also lets
        # newly visible surfaces drag a symmetric object along its symmetry)
        coarse = self._icp(source, model, init, self.coarse_distance)
        refit = self._icp(source, model, coarse.transformation, self.fine_distance, colored=self.colored)
        return (refit if refit.fitness > fine.fitness + 0.05 else fine), source

    # ------------------------------------------------------------------ tracking
    def track(self, demo: Demonstration) -> np.ndarray:
        intr = demo.intrinsics
        n = len(demo.frames)
        depth0 = demo.frames[0].depth
        pts0, px0 = backproject(depth0, intr, demo.mask_a, self.min_depth, self.max_depth)
        if len(pts0) < self.min_points:
            raise ValueError(f"demo {demo.name!r} frame 0: only {len(pts0)} valid depth points in mask_a "
                             f"(need {self.min_points}); check the mask and the depth")
        keep0 = statistical_outlier_index(pts0)
        col0 = demo.frames[0].color[px0[keep0, 0], px0[keep0, 1]] / 255.0
        model = self._pcd(pts0[keep0], col0, normals=True)
        model_pts = np.asarray(model.points)
        # per-pixel depth of the static scene (camera is fixed); unknown (inf) where A hid it in frame 0
        background = np.where(np.asarray(demo.mask_a, bool), np.inf, depth0).astype(np.float64)
        background[~np.isfinite(background) & ~np.asarray(demo.mask_a, bool)] = np.inf
        grid = None  # every pixel_step-th pixel of the frames (the first frame's model uses all of them)
        step = self.pixel_step or max(1, intr.width // 320)
        if step > 1:
            grid = np.zeros(depth0.shape, bool)
            grid[::step, ::step] = True
        traj = np.repeat(np.eye(4)[None], n, axis=0)
        since_key = 0
        for t in range(1, n):
            T_prev = traj[t - 1]
            T_pred = T_prev if t < 2 else (T_prev @ _inv(traj[t - 2])) @ T_prev
            pts, px = backproject(demo.frames[t].depth, intr, grid, self.min_depth, self.max_depth)
            on_bg = np.zeros(len(pts), bool)
            if self.static_radius > 0:
                on_bg = np.abs(pts[:, 2] - background[px[:, 0], px[:, 1]]) < self.static_radius
            best = None
            # hypotheses: constant velocity, then no motion (recovers from sudden changes of velocity)
            for T_init in (T_pred, T_prev) if t >= 2 else (T_pred,):
                found = self._register(demo, t, pts, px, on_bg, model, model_pts, T_init)
                # the no-motion hypothesis must be clearly better: on a cylinder seen side-on, sliding along
                # the axis fits as well, and the prediction is the better guess
                if found is not None and (best is None or found[0].fitness > best[0].fitness + 0.1):
                    best = found
                if best is not None and best[0].fitness >= self.keyframe_fitness:
                    break
            if best is None:
                raise ValueError(f"demo {demo.name!r} frame {t}: tracking lost — fewer than {self.min_points} "
                                 f"depth points within segment_radius={self.segment_radius} m of the predicted "
                                 "manipulator; try a larger segment_radius")
            fine, source = best
            if fine.fitness < self.min_fitness:
                raise ValueError(f"demo {demo.name!r} frame {t}: tracking lost — ICP fitness {fine.fitness:.2f} "
                                 f"< min_fitness={self.min_fitness} (too few points match the model)")
            model_from_t = _orthonormalise(np.asarray(fine.transformation))
            traj[t] = _inv(model_from_t)
            # points far from the registered manipulator reveal static background where it was unknown
            d_model = cKDTree(transform_points(traj[t], model_pts)).query(pts, k=1)[0]
            far = d_model > self.background_distance
            unknown = ~np.isfinite(background[px[:, 0], px[:, 1]])
            learn = far & unknown
            background[px[learn, 0], px[learn, 1]] = pts[learn, 2]
            since_key += 1
            if since_key >= self.keyframe_every or fine.fitness < self.keyframe_fitness:
                # add only new surface, so the parts already modelled (first frame first) stay as they are
                new_pts = transform_points(model_from_t, np.asarray(source.points))
                fresh = cKDTree(model_pts).query(new_pts, k=1)[0] > self.new_surface_distance
                merged = np.concatenate([model_pts, new_pts[fresh]])
                colors = np.concatenate([np.asarray(model.colors), np.asarray(source.colors)[fresh]])
                model = self._pcd(merged, colors, normals=True)
                model_pts = np.asarray(model.points)
                since_key = 0
        return traj
