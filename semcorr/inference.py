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
from semcorr.errors import InputError
from semcorr.geometry import transform_points
from semcorr.perception.backproject import project
from semcorr.perception.cue import CUE_CHANNELS, with_region_cue
from semcorr.perception.features import FeatureSettings
from semcorr.perception.pipeline import CloudOptions, cloud_from_scene
from semcorr.timing import stage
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
    (:func:`reestimate_regions`) without a part matcher. Raises :class:`~semcorr.errors.InputError` (a
    ``ValueError``) when a mask is missing."""
    if scene.mask_a is None or scene.mask_b is None:
        raise InputError(f"scene {scene.name!r}: object masks are needed to start from the whole objects")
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
        raise InputError(f"scene {scene.name!r}: cannot find the table plane for the up direction ({exc})") from exc


def transfer_regions(matcher: PartMatcher, demo: Demonstration, demo_roi: RegionOfInteraction,
                     scene: Scene, up: np.ndarray | None = None) -> NovelRegions:
    """Transfer the demo's RoI masks (first frame) onto ``scene`` with ``matcher``; both objects' masks must be
    known. A matcher with ``needs_depth`` also gets both images' depth (:class:`~semcorr.types.DepthView`),
    the demo's with its table normal ``demo_roi.up`` as up direction, the scene's with ``up`` (3,) (camera
    frame; default: :func:`scene_up`). Raises ``ValueError`` when a transferred region misses its object."""
    if scene.mask_a is None or scene.mask_b is None:
        raise InputError(f"scene {scene.name!r}: object masks are needed to transfer the regions of interaction")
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
            raise InputError(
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
    max_points: int | None = None,
) -> Prediction:
    """Predict ``T_goal_from_observed`` for ``scene`` with a trained ``CrossPoseModule``.

    Features are computed with ``backbone`` (None: geometry only) on the same crop rule as for the
    demonstrations (each object cropped around its own mask), so they live in the space the model was
    trained on. ``up``: (3,)
    world-up direction in the camera frame (default: the scene's table normal, :func:`scene_up`, as for the
    demonstrations).
    ``yaws``: test-time yaw augmentation of the model (``CrossPoseModule.predict_transform``; 1 = off; the
    project's default, :data:`semcorr.defaults.DEFAULT_TEST_YAWS`, when not given). ``max_points``: the
    model sees at most that many points per region (:func:`spread_subset`: evenly spaced in pixel order,
    deterministic), e.g. the training's ``num_points``; None (default) = all of them. The prediction's
    ``roi_a``/``roi_b`` stay the whole regions. A model trained with the region cue (``objects="cue"``) is
    given the whole objects (the scene's masks) with ``regions`` as its cue channel
    (:func:`semcorr.perception.cue.with_region_cue`); ``max_points`` then counts the whole objects' points.
    """
    hparams = getattr(module, "hparams", {})
    cue = hparams.get("objects") == "cue"
    expected = int(getattr(module, "feature_dim", 0))
    got = (0 if backbone is None else int(backbone.feature_dim)) + (CUE_CHANNELS if cue else 0)
    if expected != got:
        trained = hparams.get("backbone", "?")
        raise InputError(
            f"the checkpoint expects {expected}-dimensional features (trained with backbone {trained!r}"
            f"{', plus the region cue' if cue else ''}) but the scene's backbone gives {got}; use the backbone "
            "the model was trained with"
        )
    crop_a = [scene.mask_a] if scene.mask_a is not None else None
    crop_b = [scene.mask_b] if scene.mask_b is not None else None
    with stage("features"):
        if cue:  # the whole objects, told which points the regions hold
            if scene.mask_a is None or scene.mask_b is None:
                raise InputError(f"scene {scene.name!r}: object masks are needed for a model trained on the whole "
                                 "objects with a region cue (objects: cue)")
            whole_a = cloud_from_scene(scene, scene.mask_a, backbone, feature_settings, feature_cache_dir,
                                       cloud_options, crop_a)
            whole_b = cloud_from_scene(scene, scene.mask_b, backbone, feature_settings, feature_cache_dir,
                                       cloud_options, crop_b)
            in_a, in_b = with_region_cue(whole_a, regions.mask_a), with_region_cue(whole_b, regions.mask_b)
            roi_a, roi_b = whole_a.subset(in_a.features[:, -1] > 0), whole_b.subset(in_b.features[:, -1] > 0)
        else:
            roi_a = cloud_from_scene(scene, regions.mask_a, backbone, feature_settings, feature_cache_dir,
                                     cloud_options, crop_a)
            roi_b = cloud_from_scene(scene, regions.mask_b, backbone, feature_settings, feature_cache_dir,
                                     cloud_options, crop_b)
            in_a, in_b = roi_a, roi_b
        if up is None:
            up = scene_up(scene)
    if max_points is not None:
        in_a, in_b = spread_subset(in_a, max_points), spread_subset(in_b, max_points)
    T = module.predict_transform(in_a.points, in_a.features, in_b.points, in_b.features, up=up, yaws=yaws)
    return Prediction(np.asarray(T, np.float64), roi_a, roi_b, regions,
                      {"roi_points_a": len(roi_a), "roi_points_b": len(roi_b),
                       "up": [float(x) for x in np.asarray(up).ravel()], "yaws": int(yaws),
                       "model_points": [len(in_a), len(in_b)]})


def spread_subset(cloud: ObjectCloud, n: int) -> ObjectCloud:
    """At most ``n`` points of ``cloud``, evenly spaced in its row order (back-projection's pixel order, so
    spread over the region's image area); the cloud itself when it has no more. ``n`` ≥ 1."""
    if n < 1:
        raise InputError(f"max_points must be >= 1, got {n}")
    if len(cloud) <= n:
        return cloud
    return cloud.subset(np.unique(np.linspace(0, len(cloud) - 1, n).round().astype(np.int64)))


def prediction_record(prediction: Prediction, regions: NovelRegions, refinement: dict[str, Any] | None) -> dict[str, Any]:
    """The fields of ``prediction.json`` that every predicting command writes: the pose (camera frame), the
    region sizes, the first regions' source and scores (``regions``), the re-estimation rounds, the test-time
    yaws, the points the model saw per region (``model_points``: all of them unless ``max_points``) and the
    refinement applied (``refinement``: its JSON, None when off)."""
    return {
        "T_goal_from_observed": prediction.T_goal_from_observed.tolist(),
        "frame": "camera (OpenCV: x right, y down, z forward), metres",
        "roi_points": {"manipulator": len(prediction.roi_a), "manipulandum": len(prediction.roi_b)},
        "regions": {"source": prediction.regions.source, "score_manipulator": regions.score_a,
                    "score_manipulandum": regions.score_b},
        "reestimation": prediction.info.get("reestimation", []),
        "test_yaws": prediction.info["yaws"],
        **({"model_points": dict(zip(("manipulator", "manipulandum"), prediction.info["model_points"]))}
           if "model_points" in prediction.info else {}),
        "refinement": refinement,
    }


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


#: saturated colours the picture may draw in (RGB); each drawing takes the one farthest from the scene's
#: own colours and from the drawings chosen before it
PICTURE_PALETTE = ((255, 0, 255), (0, 255, 255), (255, 255, 0), (0, 255, 0), (255, 40, 40), (60, 110, 255),
                   (255, 140, 0))
#: the least CIE Lab distance (OpenCV's 8-bit scale) between two drawings' colours: no red next to orange
MIN_DRAWING_CONTRAST = 90.0


def _lab(rgb: np.ndarray) -> np.ndarray:
    import cv2

    arr = np.asarray(rgb, np.uint8).reshape(-1, 1, 3)
    return cv2.cvtColor(arr, cv2.COLOR_RGB2LAB).reshape(-1, 3).astype(np.float32)


def picture_colours(image: np.ndarray, masks: list[np.ndarray | None], n: int = 3) -> list[tuple[int, int, int]]:
    """``n`` colours of :data:`PICTURE_PALETTE` for the drawings on ``image`` (H, W, 3) RGB, chosen in turn
    to be farthest (CIE Lab) from the image's colours (its pixels and, weighted the same, those of
    ``masks``: the objects) and from the colours chosen before: a drawing is never mistaken for a scene
    object."""
    rng = np.random.default_rng(0)
    pixels = image.reshape(-1, 3)
    samples = [pixels[rng.integers(0, len(pixels), min(len(pixels), 4000))]]
    for m in masks:
        if m is not None and np.asarray(m).any():
            inside = image[np.asarray(m, bool)]
            samples.append(inside[rng.integers(0, len(inside), min(len(inside), 2000))])
    scene_lab = [_lab(x) for x in samples]
    palette = _lab(np.asarray(PICTURE_PALETTE))
    # robust distance to the nearest scene colour: 2nd percentile of the distances, per sample set
    far = [min(float(np.percentile(np.linalg.norm(lab - palette[k], axis=1), 2)) for lab in scene_lab)
           for k in range(len(palette))]
    chosen: list[int] = []
    for _ in range(min(n, len(PICTURE_PALETTE))):
        free = [k for k in range(len(palette)) if k not in chosen]
        distinct = [k for k in free if all(np.linalg.norm(palette[k] - palette[c]) >= MIN_DRAWING_CONTRAST
                                           for c in chosen)]
        chosen.append(max(distinct or free, key=lambda k: far[k]))
    return [PICTURE_PALETTE[k] for k in chosen]


def _legend(canvas: np.ndarray, rows: list[tuple[str, tuple[int, int, int], str]], title: str,
            avoid: np.ndarray) -> None:
    """Draw a legend box into ``canvas`` (in place): ``title``, then one row per ``(label, colour, kind)``
    with a swatch of the drawing (``kind``: "fill" a dark-outlined blob, "line" an outline). The
    box goes to the image corner that covers the fewest pixels of ``avoid`` (H, W bool)."""
    import cv2

    h, w = canvas.shape[:2]
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, float(np.clip(w / 1400.0, 0.3, 0.6))
    thick = 1
    (_, th), _ = cv2.getTextSize("Ag", font, scale, thick)
    line_h, pad, sw = int(th * 2.0), max(4, th // 2), int(th * 2.2)
    labels = ([title] if title else []) + [r[0] for r in rows]
    tw = max(cv2.getTextSize(t, font, scale, thick)[0][0] for t in labels)
    box_w = min(w, pad * 3 + sw + tw)
    box_h = min(h, pad * 2 + line_h * len(labels))
    corners = [(0, 0), (w - box_w, 0), (0, h - box_h), (w - box_w, h - box_h)]
    x0, y0 = min(corners, key=lambda c: int(avoid[c[1]:c[1] + box_h, c[0]:c[0] + box_w].sum()))
    region = canvas[y0:y0 + box_h, x0:x0 + box_w]
    region[:] = (region * 0.25).astype(np.uint8)  # a dark, mostly opaque panel
    cv2.rectangle(canvas, (x0, y0), (x0 + box_w - 1, y0 + box_h - 1), (200, 200, 200), 1)
    y = y0 + pad + th
    if title:
        cv2.putText(canvas, title, (x0 + pad, y), font, scale, (255, 255, 255), thick, cv2.LINE_AA)
        y += line_h
    for label, colour, kind in rows:
        cx, cy = x0 + pad + sw // 2, y - th // 2
        if kind == "fill":
            cv2.circle(canvas, (cx, cy), th // 2 + 2, (20, 20, 20), -1)
            cv2.circle(canvas, (cx, cy), th // 2, colour, -1)
        else:
            cv2.rectangle(canvas, (cx - sw // 2 + 1, cy - th // 2), (cx + sw // 2 - 1, cy + th // 2), colour, 2)
        cv2.putText(canvas, label, (x0 + pad * 2 + sw, y), font, scale, (255, 255, 255), thick, cv2.LINE_AA)
        y += line_h


def _silhouette(points: np.ndarray, scene: Scene, radius: int, colour: tuple[int, int, int] | None = None):
    """Points (N, 3, camera frame) splatted onto the image: (mask (H, W) uint8 with small gaps closed,
    (H, W, 3) fill in ``colour`` shaded by depth, nearer brighter, or None without colour); None when no
    point lies in front of the camera."""
    import cv2

    h, w = scene.frame.depth.shape
    points = points[points[:, 2] > 1e-3]
    if not len(points):
        return None
    uv = np.rint(np.asarray(project(points, scene.intrinsics))).astype(int)  # (N, 2) row, col
    z = points[:, 2]
    keep = (uv[:, 0] >= -radius) & (uv[:, 0] < h + radius) & (uv[:, 1] >= -radius) & (uv[:, 1] < w + radius)
    uv, z = uv[keep], z[keep]
    if not len(z):
        return None
    silhouette = np.zeros((h, w), np.uint8)
    fill = np.zeros((h, w, 3), np.uint8) if colour is not None else None
    shade = 1.0 - 0.35 * (z - z.min()) / max(float(z.max() - z.min()), 1e-6)
    for i in np.argsort(-z):  # far first: nearer points are painted over them
        centre = (int(uv[i, 1]), int(uv[i, 0]))
        cv2.circle(silhouette, centre, radius, 1, -1)
        if fill is not None:
            cv2.circle(fill, centre, radius, tuple(int(v * shade[i]) for v in colour), -1)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    closed = cv2.morphologyEx(silhouette, cv2.MORPH_CLOSE, k)
    if fill is not None:
        holes = (closed > 0) & (silhouette == 0)  # gaps between points: the colour of their neighbourhood
        if holes.any():
            fill[holes] = cv2.dilate(fill, k)[holes]
    return closed, fill


def draw_prediction(
    scene: Scene,
    prediction: Prediction,
    points_a: np.ndarray,
    text: str = "",
) -> np.ndarray:
    """(H, W, 3) uint8 RGB picture of a prediction, with a legend drawn into it.

    On the dimmed novel image: the manipulator's points ``points_a`` (N, 3, camera frame, observed pose)
    moved to the predicted pose, as a filled silhouette with a dark outline, shaded by depth (nearer is
    brighter); the transferred (or re-estimated) regions of interaction outlined on both objects; and the
    manipulator's region outlined again where the prediction carries it (where it meets the manipulandum). The
    three colours are saturated ones picked far from the image's own colours (:func:`picture_colours`), so
    no drawing looks like a scene object. The legend names each drawing and the regions' source, under
    ``text`` (e.g. the scene's name) as its title, in the corner that hides the least of the objects."""
    import cv2

    image = np.ascontiguousarray(scene.frame.color)
    h, w = image.shape[:2]
    regions = prediction.regions
    c_pred, c_roi_a, c_roi_b = picture_colours(image, [scene.mask_a, scene.mask_b, regions.mask_a, regions.mask_b])
    canvas = (image * 0.55).astype(np.uint8)
    avoid = np.zeros((h, w), bool)
    for m in (scene.mask_a, scene.mask_b, regions.mask_a, regions.mask_b):
        if m is not None:
            avoid |= np.asarray(m, bool)

    T = prediction.T_goal_from_observed
    radius = max(1, int(round(max(h, w) / 320)))
    moved = _silhouette(transform_points(T, np.asarray(points_a, np.float64)), scene, radius, c_pred)
    if moved is not None:
        closed, fill = moved
        inside = closed > 0
        canvas[inside] = fill[inside]
        contours, _ = cv2.findContours(closed, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(canvas, contours, -1, (15, 15, 15), max(2, radius + 1))
        avoid |= inside
    for mask, colour in ((regions.mask_a, c_roi_a), (regions.mask_b, c_roi_b)):
        contours, _ = cv2.findContours(np.asarray(mask, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(canvas, contours, -1, (15, 15, 15), 4)  # dark rim: the outline reads on any colour
        cv2.drawContours(canvas, contours, -1, colour, 2)
    moved_roi = _silhouette(transform_points(T, np.asarray(prediction.roi_a.points, np.float64)), scene, radius)
    if moved_roi is not None:  # the manipulator's region, carried to the goal with it
        contours, _ = cv2.findContours(moved_roi[0], cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(canvas, contours, -1, (15, 15, 15), 4)
        cv2.drawContours(canvas, contours, -1, c_roi_a, 2, lineType=cv2.LINE_AA)

    source = regions.source
    rows = [("predicted manipulator (goal pose)", c_pred, "fill"),
            (f"manipulator region ({source}), seen and at goal", c_roi_a, "line"),
            (f"manipulandum region ({source})", c_roi_b, "line")]
    _legend(canvas, rows, text, avoid)
    return canvas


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
    max_points: int | None = None,
) -> tuple[Prediction, list[dict[str, Any]]]:
    """Predict, then re-estimate the regions of interaction at the predicted pose and predict again.

    The RoI of a demonstration is where the objects come within ``d_thres`` at the interaction pose (eq 1–3);
    on a novel scene the transferred regions are only a guess of it. After each prediction the RoI
    estimator is applied to the whole observed clouds with the predicted motion (as in the demonstration,
    A at its observed pose and at the predicted goal), giving regions consistent with that prediction, and
    the model predicts again from them, ``iterations`` times (0 = a single prediction). Returns the last
    prediction and, per round, the overlap (IoU, 2-D masks) between the regions used and the re-estimated
    ones: near 1 means the prediction reproduces its own input regions. ``clouds``: the scene's whole
    observed clouds (A, B) when the caller has them already (else they are back-projected here). ``yaws``,
    ``max_points``: of every prediction (:func:`predict_scene`).
    """
    if iterations < 0:
        raise ValueError(f"reestimate_regions: iterations must be >= 0, got {iterations}")
    pred = predict_scene(module, scene, regions, backbone, feature_cache_dir=feature_cache_dir, up=up, yaws=yaws,
                         max_points=max_points)
    rounds: list[dict[str, Any]] = []
    if iterations == 0:
        pred.info["reestimation"] = rounds
        return pred, rounds
    up = np.asarray(pred.info["up"], np.float64)  # the table plane is fitted once, not every round
    full_a, full_b = clouds or (cloud_from_scene(scene, scene.mask_a, None), cloud_from_scene(scene, scene.mask_b, None))
    for _ in range(iterations):
        with stage("re-estimation"):
            roi = roi_estimator.estimate(full_a, full_b, np.stack([np.eye(4), pred.T_goal_from_observed]),
                                         scene.frame.depth.shape)
            mask_a, mask_b = roi.mask_a & scene.mask_a, roi.mask_b & scene.mask_b
        rounds.append({"iou_a": mask_iou(mask_a, pred.regions.mask_a), "iou_b": mask_iou(mask_b, pred.regions.mask_b),
                       "points_a": int(mask_a.sum()), "points_b": int(mask_b.sum())})
        if mask_a.sum() < 32 or mask_b.sum() < 32:  # the prediction left the objects apart: keep it
            break
        new = NovelRegions(mask_a, mask_b, regions.score_a, regions.score_b, source=f"{regions.source}+reestimated")
        pred = predict_scene(module, scene, new, backbone, feature_cache_dir=feature_cache_dir, up=up, yaws=yaws,
                             max_points=max_points)
    pred.info["reestimation"] = rounds
    return pred, rounds


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0
