"""Demonstration → region of interaction with per-point features; novel scene → object cloud.

Components come in as instances (build them with ``semcorr.registry.create_*``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from semcorr.contracts import Backbone, RoIEstimator, Tracker
from semcorr.perception.backproject import MAX_DEPTH, MIN_DEPTH, object_cloud
from semcorr.perception.features import FeatureCache, FeatureSettings, attach_features, extract_features
from semcorr.types import Demonstration, Intrinsics, ObjectCloud, RegionOfInteraction, RGBDFrame, Scene


@dataclass(frozen=True)
class CloudOptions:
    """Back-projection and filtering settings: depth range (metres) and statistical outlier removal."""

    min_depth: float = MIN_DEPTH
    max_depth: float = MAX_DEPTH
    remove_outliers: bool = True
    nb_neighbors: int = 20
    std_ratio: float = 2.0
    #: fewer points than this after filtering is an error
    min_points: int = 32


def _cache(arg) -> FeatureCache | None:
    if arg is False:
        return None
    if isinstance(arg, FeatureCache):
        return arg
    return FeatureCache(arg)  # None → default folder


def _cloud(frame: RGBDFrame, intr: Intrinsics, mask: np.ndarray | None, what: str, opts: CloudOptions) -> ObjectCloud:
    if mask is None:
        raise ValueError(f"{what}: no mask given; a mask (H, W) bool of the object is needed")
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != frame.depth.shape:
        raise ValueError(f"{what}: mask shape {mask.shape} does not match the depth image {frame.depth.shape}")
    n_mask = int(mask.sum())
    cloud = object_cloud(frame.depth, intr, mask, opts.min_depth, opts.max_depth, opts.remove_outliers,
                         opts.nb_neighbors, opts.std_ratio)
    if len(cloud) == 0:
        raise ValueError(f"{what}: the mask ({n_mask} pixels) overlaps no valid depth in "
                         f"[{opts.min_depth}, {opts.max_depth}] m; check the mask, the depth scale or the range")
    if len(cloud) < opts.min_points:
        raise ValueError(f"{what}: only {len(cloud)} points after back-projection and outlier removal "
                         f"(mask has {n_mask} pixels, min_points={opts.min_points}); use a larger mask or "
                         "higher-resolution depth, or lower CloudOptions.min_points")
    return cloud


def _features(frame: RGBDFrame, intrinsics: Intrinsics, clouds: list[ObjectCloud], masks: list[np.ndarray],
              backbone: Backbone | None, settings: FeatureSettings | None, cache: FeatureCache | None
              ) -> list[ObjectCloud]:
    if backbone is None:
        return clouds
    fmap = extract_features(frame.color, backbone, masks, settings, cache, depth=frame.depth, intrinsics=intrinsics)
    return [attach_features(c, fmap) for c in clouds]


def demo_clouds(
    demo: Demonstration,
    backbone: Backbone | None = None,
    feature_settings: FeatureSettings | None = None,
    feature_cache_dir=None,
    cloud_options: CloudOptions | None = None,
) -> tuple[ObjectCloud, ObjectCloud]:
    """First-frame clouds of manipulator and manipulandum with features (C = 0 when ``backbone`` is None).

    Each object's features come from its own crop (its mask's box plus margin, resized to the backbone's
    input), so an object fills the backbone's view whatever its distance and the other object's place."""
    opts = cloud_options or CloudOptions()
    frame = demo.frames[0]
    a = _cloud(frame, demo.intrinsics, demo.mask_a, f"demo {demo.name!r} manipulator (mask_a)", opts)
    b = _cloud(frame, demo.intrinsics, demo.mask_b, f"demo {demo.name!r} manipulandum (mask_b)", opts)
    cache = _cache(feature_cache_dir) if backbone is not None else None
    (a,) = _features(frame, demo.intrinsics, [a], [demo.mask_a], backbone, feature_settings, cache)
    (b,) = _features(frame, demo.intrinsics, [b], [demo.mask_b], backbone, feature_settings, cache)
    return a, b


def feature_copies(
    demo: Demonstration,
    pixels: tuple[np.ndarray, np.ndarray],
    backbone: Backbone,
    copies: int,
    photometric=None,
    feature_settings: FeatureSettings | None = None,
    feature_cache_dir=None,
) -> tuple[np.ndarray, np.ndarray]:
    """The backbone's descriptors of ``copies`` photometric copies of the demonstration's first colour frame
    (:func:`semcorr.perception.photometric.photometric_copy`, with ``photometric`` settings; copy k drawn from the
    seed ``[crc32(demo.name), k]``, the same on every run, so the feature cache keeps them), sampled at the
    manipulator's and the manipulandum's points ``pixels`` ((N, 2) and (M, 2) (row, col) of the first frame),
    each object cropped around its own mask as :func:`demo_clouds` does: (copies, N, C) and (copies, M, C)."""
    import zlib

    from semcorr.perception.photometric import photometric_copy
    from semcorr.perception.shading import shaded_depth

    frame = demo.frames[0]
    masks = (np.asarray(demo.mask_a, bool), np.asarray(demo.mask_b, bool))
    shading = shaded_depth(frame.depth, demo.intrinsics)
    cache = _cache(feature_cache_dir)
    base = zlib.crc32(demo.name.encode())
    out: tuple[list[np.ndarray], list[np.ndarray]] = ([], [])
    for k in range(int(copies)):
        image = photometric_copy(frame.color, [base, k], masks, shading, photometric)
        for side, (mask, px) in enumerate(zip(masks, pixels)):
            fmap = extract_features(image, backbone, [mask], feature_settings, cache, depth=frame.depth,
                                    intrinsics=demo.intrinsics)
            out[side].append(fmap.sample(np.asarray(px)))
    C = int(backbone.feature_dim)
    return tuple(np.stack(o).astype(np.float32) if o else np.zeros((0, len(px), C), np.float32)  # type: ignore[return-value]
                 for o, px in zip(out, pixels))


def process_demonstration(
    demo: Demonstration,
    backbone: Backbone | None,
    roi_estimator: RoIEstimator,
    tracker: Tracker,
    feature_cache_dir=None,
    feature_settings: FeatureSettings | None = None,
    cloud_options: CloudOptions | None = None,
    estimate_up: bool = True,
) -> RegionOfInteraction:
    """Demonstration → :class:`RegionOfInteraction` (RoI clouds with features, first-frame pose).

    ``feature_cache_dir``: folder for cached feature maps (None = ``cache_root()/"features"``, False = no
    cache, or a :class:`FeatureCache`). The tracker's trajectory is checked to be (T, 4, 4) with T = frames.
    ``estimate_up``: fill ``up`` with the table normal of the first frame (:func:`~semcorr.perception.segment.table_up`).
    """
    a, b = demo_clouds(demo, backbone, feature_settings, feature_cache_dir, cloud_options)
    traj = np.asarray(tracker.track(demo), dtype=np.float64)
    if traj.shape != (len(demo.frames), 4, 4):
        raise ValueError(f"tracker {getattr(tracker, 'plugin_name', type(tracker).__name__)} returned shape "
                         f"{traj.shape}; expected ({len(demo.frames)}, 4, 4), one transform per frame")
    roi = roi_estimator.estimate(a, b, traj, demo.frames[0].depth.shape)
    if estimate_up:
        from semcorr.perception.segment import table_up

        try:
            up = table_up(demo.frames[0], demo.intrinsics, (demo.mask_a, demo.mask_b))
        except ValueError as exc:
            raise ValueError(f"demonstration {demo.name!r}: cannot find the table plane for the up direction "
                             f"({exc}); pass estimate_up=False to train in the camera frame") from exc
        roi = dataclasses.replace(roi, up=up)
    return roi


def cloud_from_scene(
    scene: Scene,
    mask: np.ndarray | None,
    backbone: Backbone | None,
    feature_settings: FeatureSettings | None = None,
    feature_cache_dir=None,
    cloud_options: CloudOptions | None = None,
    crop_masks: list[np.ndarray] | None = None,
) -> ObjectCloud:
    """Masked cloud of one object of a novel scene with features sampled as for demonstrations.
    ``crop_masks`` (default ``[mask]``) set the feature crop; for a part of an object (an RoI) pass the
    whole object's mask, as demonstrations crop each object around its own mask."""
    opts = cloud_options or CloudOptions()
    cloud = _cloud(scene.frame, scene.intrinsics, mask, f"scene {scene.name!r}", opts)
    cache = _cache(feature_cache_dir) if backbone is not None else None
    (cloud,) = _features(scene.frame, scene.intrinsics, [cloud], crop_masks or [np.asarray(mask, bool)], backbone,
                         feature_settings, cache)
    return cloud
