"""Novel scene → predicted interaction pose (paper section IV-C), and a picture of it.

The demonstration's 2-D regions of interaction are transferred onto the novel image by a part matcher
(or given), the matched regions are lifted to 3-D points with features exactly as in training, and the
trained cross-pose model predicts ``T_goal_from_observed``: the rigid motion, in the camera frame, that
moves the manipulator from where it is seen to its interaction pose relative to the manipulandum.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from semcorr.contracts import Backbone, PartMatcher
from semcorr.geometry import transform_points
from semcorr.perception.backproject import project
from semcorr.perception.features import FeatureSettings
from semcorr.perception.pipeline import CloudOptions, cloud_from_scene
from semcorr.types import ObjectCloud, RegionOfInteraction, Scene


@dataclass
class NovelRegions:
    """RoI masks (H, W) bool on the novel image for manipulator (a) and manipulandum (b), with the
    matcher's scores (1.0 when given)."""

    mask_a: np.ndarray
    mask_b: np.ndarray
    score_a: float = 1.0
    score_b: float = 1.0
    source: str = "given"


@dataclass
class Prediction:
    """``T_goal_from_observed``: (4, 4) camera-frame motion of the manipulator. ``roi_a``/``roi_b``: the
    novel RoI clouds fed to the model (camera frame, observed pose)."""

    T_goal_from_observed: np.ndarray
    roi_a: ObjectCloud
    roi_b: ObjectCloud
    regions: NovelRegions
    info: dict[str, Any] = field(default_factory=dict)


def transfer_regions(
    matcher: PartMatcher,
    demo_image: np.ndarray,
    demo_roi: RegionOfInteraction,
    demo_masks: tuple[np.ndarray, np.ndarray],
    scene: Scene,
) -> NovelRegions:
    """Transfer the demo's RoI masks onto ``scene`` with ``matcher`` (both objects' masks must be known).
    Raises ``ValueError`` when a transferred region misses its object."""
    if scene.mask_a is None or scene.mask_b is None:
        raise ValueError(f"scene {scene.name!r}: object masks are needed to transfer the regions of interaction")
    out = []
    for role, roi_mask, demo_obj, novel_obj in (
        ("manipulator", demo_roi.mask_a, demo_masks[0], scene.mask_a),
        ("manipulandum", demo_roi.mask_b, demo_masks[1], scene.mask_b),
    ):
        match = matcher.match(demo_image, roi_mask, scene.frame.color, demo_obj, novel_obj)
        mask = np.asarray(match.mask, bool) & np.asarray(novel_obj, bool)
        if not mask.any():
            raise ValueError(
                f"scene {scene.name!r}: the part matcher {getattr(matcher, 'plugin_name', type(matcher).__name__)!r} "
                f"found no {role} region inside the {role}'s mask (score {match.score:.2f}); check the masks "
                "or try another matcher"
            )
        out.append((mask, float(match.score)))
    name = getattr(matcher, "plugin_name", type(matcher).__name__)
    return NovelRegions(out[0][0], out[1][0], out[0][1], out[1][1], source=str(name))


def predict_scene(
    module: Any,
    scene: Scene,
    regions: NovelRegions,
    backbone: Backbone | None,
    feature_settings: FeatureSettings | None = None,
    feature_cache_dir: Any = None,
    cloud_options: CloudOptions | None = None,
) -> Prediction:
    """Predict ``T_goal_from_observed`` for ``scene`` with a trained ``CrossPoseModule``.

    Features are computed with ``backbone`` (None: geometry only) on the same crop rule as for the
    demonstrations (both objects' masks), so they live in the space the model was trained on.
    """
    expected = int(getattr(module, "feature_dim", 0))
    got = 0 if backbone is None else int(backbone.feature_dim)
    if expected != got:
        trained = module.hparams.get("backbone", "?") if hasattr(module, "hparams") else "?"
        raise ValueError(
            f"the checkpoint expects {expected}-dimensional features (trained with backbone {trained!r}) but "
            f"the scene's backbone gives {got}; use the backbone the model was trained with"
        )
    crop = [m for m in (scene.mask_a, scene.mask_b) if m is not None]
    roi_a = cloud_from_scene(scene, regions.mask_a, backbone, feature_settings, feature_cache_dir, cloud_options, crop)
    roi_b = cloud_from_scene(scene, regions.mask_b, backbone, feature_settings, feature_cache_dir, cloud_options, crop)
    T = module.predict_transform(roi_a.points, roi_a.features, roi_b.points, roi_b.features)
    return Prediction(np.asarray(T, np.float64), roi_a, roi_b, regions,
                      {"roi_points_a": len(roi_a), "roi_points_b": len(roi_b)})


def refine_prediction(prediction: Prediction, points_a: np.ndarray, points_b: np.ndarray) -> Any:
    """Collision-free refinement (:func:`semcorr.refine.refine_pose`) of ``prediction`` in place, with the
    full observed clouds ``points_a`` (N, 3) / ``points_b`` (M, 3) (camera frame, metres); returns the
    :class:`~semcorr.refine.RefineResult`."""
    from semcorr.refine import refine_pose

    refined = refine_pose(prediction.T_goal_from_observed, points_a, points_b)
    prediction.T_goal_from_observed = np.asarray(refined.T_refined, np.float64)
    return refined


def draw_prediction(
    scene: Scene,
    prediction: Prediction,
    points_a: np.ndarray,
    text: str = "",
) -> np.ndarray:
    """(H, W, 3) uint8 picture: the novel image, the transferred RoIs outlined (a: orange, b: cyan), and
    the manipulator's points ``points_a`` (N, 3, camera frame, observed pose) drawn at the predicted pose,
    coloured by depth."""
    import cv2

    image = np.ascontiguousarray(scene.frame.color.copy())
    dim = (image * 0.6).astype(np.uint8)
    for mask, colour in ((prediction.regions.mask_a, (255, 150, 0)), (prediction.regions.mask_b, (0, 220, 255))):
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(dim, contours, -1, colour, 2)
    T = prediction.T_goal_from_observed
    moved = transform_points(T, points_a)
    moved = moved[moved[:, 2] > 1e-3]
    if len(moved):
        uv = project(moved, scene.intrinsics)
        uv = np.asarray(uv)
        z = moved[:, 2]
        span = max(float(z.max() - z.min()), 1e-6)
        colours = cv2.applyColorMap(((z - z.min()) / span * 255).astype(np.uint8)[:, None], cv2.COLORMAP_MAGMA)[:, 0]
        h, w = image.shape[:2]
        for (row, col), c in zip(uv, colours):
            r, cl = int(round(float(row))), int(round(float(col)))
            if 0 <= r < h and 0 <= cl < w:
                cv2.circle(dim, (cl, r), 1, tuple(int(x) for x in c[::-1]), -1)
    if text:
        cv2.putText(dim, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return dim
