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
from semcorr.defaults import DEFAULT_TEST_YAWS
from semcorr.geometry import transform_points
from semcorr.perception.backproject import project
from semcorr.perception.features import FeatureSettings
from semcorr.perception.pipeline import CloudOptions, cloud_from_scene
from semcorr.types import Demonstration, DepthView, ObjectCloud, RegionOfInteraction, Scene


@dataclass
class NovelRegions:
    """RoI masks (H, W) bool on the novel image for manipulator (a) and manipulandum (b), with the
    matcher's scores (1.0 when given)."""

    mask_a: np.ndarray
    mask_b: np.ndarray
    score_a: float = 1.0
    score_b: float = 1.0
    source: str = "given"


def whole_object_regions(scene: Scene) -> NovelRegions:
    """The scene's whole object masks as its regions of interaction: the start of region re-estimation
    (:func:`reestimate_regions`) without a part matcher. Raises ``ValueError`` when a mask is missing."""
    if scene.mask_a is None or scene.mask_b is None:
        raise ValueError(f"scene {scene.name!r}: object masks are needed to start from the whole objects")
    return NovelRegions(scene.mask_a.copy(), scene.mask_b.copy(), source="whole")


@dataclass
class Prediction:
    """``T_goal_from_observed``: (4, 4) camera-frame motion of the manipulator. ``roi_a``/``roi_b``: the
    novel RoI clouds fed to the model (camera frame, observed pose)."""

    T_goal_from_observed: np.ndarray
    roi_a: ObjectCloud
    roi_b: ObjectCloud
    regions: NovelRegions
    info: dict[str, Any] = field(default_factory=dict)


def scene_up(scene: Scene) -> np.ndarray:
    """(3,) unit world-up direction of ``scene`` in its camera frame: the table normal, fitted on the depth
    pixels outside both object masks (:func:`~semcorr.perception.segment.table_up`). Fit it once per scene
    and pass it to :func:`transfer_regions` and :func:`predict_scene` / :func:`reestimate_regions`. Raises
    ``ValueError`` naming the scene when no table plane below the objects is found."""
    from semcorr.perception.segment import table_up

    try:
        return table_up(scene.frame, scene.intrinsics, (scene.mask_a, scene.mask_b))
    except ValueError as exc:
        raise ValueError(f"scene {scene.name!r}: cannot find the table plane for the up direction ({exc})") from exc


def transfer_regions(matcher: PartMatcher, demo: Demonstration, demo_roi: RegionOfInteraction,
                     scene: Scene, up: np.ndarray | None = None) -> NovelRegions:
    """Transfer the demo's RoI masks (first frame) onto ``scene`` with ``matcher``; both objects' masks must be
    known. A matcher with ``needs_depth`` also gets both images' depth (:class:`~semcorr.types.DepthView`),
    the demo's with its table normal ``demo_roi.up`` as up direction, the scene's with ``up`` (3,) (camera
    frame; default: :func:`scene_up`). Raises ``ValueError`` when a transferred region misses its object."""
    if scene.mask_a is None or scene.mask_b is None:
        raise ValueError(f"scene {scene.name!r}: object masks are needed to transfer the regions of interaction")
    depth_kwargs = {}
    if matcher.needs_depth:
        depth_kwargs = {"demo_depth": DepthView(demo.frames[0].depth, demo.intrinsics, demo_roi.up),
                        "novel_depth": DepthView(scene.frame.depth, scene.intrinsics,
                                                 scene_up(scene) if up is None else np.asarray(up, np.float64))}
    out = []
    for role, roi_mask, demo_obj, novel_obj in (
        ("manipulator", demo_roi.mask_a, demo.mask_a, scene.mask_a),
        ("manipulandum", demo_roi.mask_b, demo.mask_b, scene.mask_b),
    ):
        match = matcher.match(demo.frames[0].color, roi_mask, scene.frame.color, demo_obj, novel_obj, **depth_kwargs)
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
    up: np.ndarray | None = None,
    yaws: int = DEFAULT_TEST_YAWS,
) -> Prediction:
    """Predict ``T_goal_from_observed`` for ``scene`` with a trained ``CrossPoseModule``.

    Features are computed with ``backbone`` (None: geometry only) on the same crop rule as for the
    demonstrations (each object cropped around its own mask), so they live in the space the model was
    trained on. ``up``: (3,)
    world-up direction in the camera frame (default: the scene's table normal, :func:`scene_up`, as for the
    demonstrations).
    ``yaws``: test-time yaw augmentation of the model (``CrossPoseModule.predict_transform``; 1 = off; the
    project's default, :data:`semcorr.defaults.DEFAULT_TEST_YAWS`, when not given).
    """
    expected = int(getattr(module, "feature_dim", 0))
    got = 0 if backbone is None else int(backbone.feature_dim)
    if expected != got:
        trained = module.hparams.get("backbone", "?") if hasattr(module, "hparams") else "?"
        raise ValueError(
            f"the checkpoint expects {expected}-dimensional features (trained with backbone {trained!r}) but "
            f"the scene's backbone gives {got}; use the backbone the model was trained with"
        )
    crop_a = [scene.mask_a] if scene.mask_a is not None else None
    crop_b = [scene.mask_b] if scene.mask_b is not None else None
    roi_a = cloud_from_scene(scene, regions.mask_a, backbone, feature_settings, feature_cache_dir, cloud_options, crop_a)
    roi_b = cloud_from_scene(scene, regions.mask_b, backbone, feature_settings, feature_cache_dir, cloud_options, crop_b)
    if up is None:
        up = scene_up(scene)
    T = module.predict_transform(roi_a.points, roi_a.features, roi_b.points, roi_b.features, up=up, yaws=yaws)
    return Prediction(np.asarray(T, np.float64), roi_a, roi_b, regions,
                      {"roi_points_a": len(roi_a), "roi_points_b": len(roi_b),
                       "up": [float(x) for x in np.asarray(up).ravel()], "yaws": int(yaws)})


def refine_prediction(prediction: Prediction, points_a: np.ndarray, points_b: np.ndarray,
                      up: np.ndarray | None = None, settings: Any = None) -> Any:
    """Collision-free refinement (:func:`semcorr.refine.refine_pose`) of ``prediction`` in place, with the
    full observed clouds ``points_a`` (N, 3) / ``points_b`` (M, 3) (camera frame, metres); returns the
    :class:`~semcorr.refine.RefineResult`. ``up``: (3,) world-up in the camera frame, an extra push
    direction (default: ``prediction.info["up"]`` when present); ``settings``: a ``RefineSettings``."""
    from semcorr.refine import RefineSettings, refine_pose

    if up is None and prediction.info.get("up") is not None:
        up = np.asarray(prediction.info["up"], np.float64)
    refined = refine_pose(prediction.T_goal_from_observed, points_a, points_b,
                          settings=settings if settings is not None else RefineSettings(), up=up)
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


def reestimate_regions(
    module: Any,
    scene: Scene,
    regions: NovelRegions,
    roi_estimator: Any,
    backbone: Backbone | None,
    iterations: int = 1,
    feature_cache_dir: Any = None,
    up: np.ndarray | None = None,
    clouds: tuple[ObjectCloud, ObjectCloud] | None = None,
    yaws: int = DEFAULT_TEST_YAWS,
) -> tuple[Prediction, list[dict[str, Any]]]:
    """Predict, then re-estimate the regions of interaction at the predicted pose and predict again.

    The RoI of a demonstration is where the objects come within ``d_thres`` at the interaction pose (eq 1–3);
    on a novel scene the transferred regions are only a guess of it. After each prediction the RoI
    estimator is applied to the whole observed clouds with the predicted motion (as in the demonstration,
    A at its observed pose and at the predicted goal), giving regions consistent with that prediction, and
    the model predicts again from them, ``iterations`` times (0 = a single prediction). Returns the last
    prediction and, per round, the overlap (IoU, 2-D masks) between the regions used and the re-estimated
    ones: near 1 means the prediction reproduces its own input regions. ``clouds``: the scene's whole
    observed clouds (A, B) when the caller has them already (else they are back-projected here). ``yaws``:
    test-time yaw augmentation of every prediction (:func:`predict_scene`).
    """
    if iterations < 0:
        raise ValueError(f"reestimate_regions: iterations must be >= 0, got {iterations}")
    pred = predict_scene(module, scene, regions, backbone, feature_cache_dir=feature_cache_dir, up=up, yaws=yaws)
    rounds: list[dict[str, Any]] = []
    if iterations == 0:
        pred.info["reestimation"] = rounds
        return pred, rounds
    up = np.asarray(pred.info["up"], np.float64)  # the table plane is fitted once, not every round
    full_a, full_b = clouds or (cloud_from_scene(scene, scene.mask_a, None), cloud_from_scene(scene, scene.mask_b, None))
    for _ in range(iterations):
        roi = roi_estimator.estimate(full_a, full_b, np.stack([np.eye(4), pred.T_goal_from_observed]),
                                     scene.frame.depth.shape)
        mask_a, mask_b = roi.mask_a & scene.mask_a, roi.mask_b & scene.mask_b
        rounds.append({"iou_a": mask_iou(mask_a, pred.regions.mask_a), "iou_b": mask_iou(mask_b, pred.regions.mask_b),
                       "points_a": int(mask_a.sum()), "points_b": int(mask_b.sum())})
        if mask_a.sum() < 32 or mask_b.sum() < 32:  # the prediction left the objects apart: keep it
            break
        new = NovelRegions(mask_a, mask_b, regions.score_a, regions.score_b, source=f"{regions.source}+reestimated")
        pred = predict_scene(module, scene, new, backbone, feature_cache_dir=feature_cache_dir, up=up, yaws=yaws)
    pred.info["reestimation"] = rounds
    return pred, rounds


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0
