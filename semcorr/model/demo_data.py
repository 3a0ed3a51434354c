"""Training pairs straight from recorded demonstrations: the data module ``semcorr fit`` uses.

Each demonstration directory (``docs/data-format.md``) is turned into one training pair by the
perception pipeline — back-projection, the tracker's trajectory, the RoI estimator (eq 1–3) and the
backbone's features on the RoI points — with feature maps cached on disk, so repeated runs never
recompute them. Pairs from ``.npz`` files and synthetic pairs can be mixed in (see the parent class).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any, Literal

import numpy as np

from semcorr.defaults import DEFAULT_BACKBONE, DEFAULT_ROI_ESTIMATOR, DEFAULT_TRACKER, check_objects
from semcorr.model.data import CrossPoseDataModule, TrainingPair

log = logging.getLogger(__name__)


def pair_from_roi(roi: Any, meta: dict[str, Any], later_a: np.ndarray | None = None) -> TrainingPair:
    """A :class:`TrainingPair` from a :class:`~semcorr.types.RegionOfInteraction` (``later_a``: the pair's
    field)."""
    return TrainingPair(roi.a.points, roi.a.features, roi.b.points, roi.b.features, roi.T_goal_from_start, meta=meta,
                        up=None if roi.up is None else np.asarray(roi.up, np.float64), later_a=later_a)


def interaction_view_of_a(demo: Any, roi: Any, points_a: np.ndarray) -> np.ndarray | None:
    """The manipulator as the demonstration's interaction frame shows it, moved back to its first-frame
    placement (:func:`semcorr.perception.later_view.later_view` with the region's motion; ``points_a``: the
    whole first-frame cloud), or None when that frame is the first or too little of it is found."""
    from semcorr.perception.later_view import later_view

    if not 0 < roi.interaction_frame < len(demo.frames):
        return None
    later = later_view(demo, roi.interaction_frame, roi.T_goal_from_start, points_a)
    return later if len(later) else None


def with_feature_copies(pair: TrainingPair, demo: Any, pixels: tuple[np.ndarray, np.ndarray], backbone: Any,
                        copies: int, feature_cache_dir: Any = None, cue: bool = False) -> TrainingPair:
    """``pair`` with the descriptors of ``copies`` photometric copies of ``demo``'s image at its points' pixels
    ``pixels`` (:func:`semcorr.perception.pipeline.feature_copies`); ``cue``: the pair's last channel is a region
    cue, kept as it is in every copy."""
    from semcorr.perception.pipeline import feature_copies

    fa, fb = feature_copies(demo, pixels, backbone, copies, feature_cache_dir=feature_cache_dir)
    if cue:
        fa = np.concatenate([fa, np.broadcast_to(pair.feats_a[None, :, -1:], (*fa.shape[:2], 1))], axis=2)
        fb = np.concatenate([fb, np.broadcast_to(pair.feats_b[None, :, -1:], (*fb.shape[:2], 1))], axis=2)
    return replace(pair, feats_a_copies=fa, feats_b_copies=fb)


def training_pair(demo: Any, roi: Any, objects: str, backbone: Any, meta: dict[str, Any],
                  feature_cache_dir: Any = None, feature_copies: int = 0) -> TrainingPair:
    """The training pair of demonstration ``demo`` whose region of interaction is ``roi``: the regions
    (``objects="region"``) or the whole first-frame object clouds with the same demonstrated motion and up
    direction (``"whole"``; features from ``backbone``, None = geometry only), or those whole clouds with the
    region as one more feature channel (``"cue"``: :func:`semcorr.perception.cue.with_region_cue`, marking the
    points of the region's clouds ``roi.a``/``roi.b``, as the region methods train on them). With whole clouds
    the pair's ``later_a`` is the manipulator as the interaction frame shows it (:func:`interaction_view_of_a`).
    ``feature_copies`` = K > 0 (with a backbone): the pair also holds its points' descriptors in K photometric
    copies of the demonstration's image (:func:`with_feature_copies`)."""
    if feature_copies < 0:
        raise ValueError(f"training_pair: feature_copies must be >= 0, got {feature_copies}")
    copies = feature_copies if backbone is not None else 0
    meta = {**meta, "objects": objects, **({"feature_copies": copies} if copies else {})}
    if check_objects(objects, "training_pair") in ("whole", "cue"):
        from semcorr.perception.pipeline import demo_clouds

        a, b = demo_clouds(demo, backbone, feature_cache_dir=feature_cache_dir)
        if objects == "cue":  # marked: exactly the region's points (its masks may be dilated)
            from semcorr.perception.cue import pixel_mask, with_region_cue

            a = with_region_cue(a, pixel_mask(roi.a.pixels, roi.mask_a.shape))
            b = with_region_cue(b, pixel_mask(roi.b.pixels, roi.mask_b.shape))
        roi = replace(roi, a=a, b=b)
        pair = pair_from_roi(roi, meta, later_a=interaction_view_of_a(demo, roi, a.points))
    else:
        pair = pair_from_roi(roi, meta)
    if copies:
        pair = with_feature_copies(pair, demo, (roi.a.pixels, roi.b.pixels), backbone, copies, feature_cache_dir,
                                   cue=objects == "cue")
    return pair


class DemoDataModule(CrossPoseDataModule):
    """:class:`CrossPoseDataModule` that also reads demonstration directories.

    ``demos``: demonstration directories. ``backbone`` (registry name; ``--plugin`` on the command line)
    and ``backbone_kwargs`` give the per-point features; ``geometry_only=True`` drops them (C = 0, the
    no-semantic ablation). ``roi_estimator``/``roi_kwargs`` (e.g. ``{d_thres: 0.03}`` metres) and
    ``tracker`` pick the region-of-interaction estimator and the pose tracker. ``objects``: train on the
    regions of interaction (``"region"``, the paper's method) or on the whole first-frame object clouds with
    the same demonstrated motion (``"whole"``, as TAX-Pose does; linked to the model's ``objects`` so
    ``semcorr predict`` feeds it whole objects too), or on the whole clouds with the region as a per-point cue
    (``"cue"``: one more feature channel). ``feature_cache_dir``: where feature maps are cached
    (default ``~/.cache/semcorr/features``). ``feature_copies`` = K > 0: each pair also holds its descriptors in K
    photometric copies of its demonstration's image, and training draws one of the K + 1 per sample
    (:func:`with_feature_copies`; 0 = off).
    """

    def __init__(
        self,
        demos: list[str] = [],  # noqa: B006 - jsonargparse needs a plain default
        backbone: str = DEFAULT_BACKBONE,
        backbone_kwargs: dict[str, Any] | None = None,
        geometry_only: bool = False,
        roi_estimator: str = DEFAULT_ROI_ESTIMATOR,
        roi_kwargs: dict[str, Any] | None = None,
        tracker: str = DEFAULT_TRACKER,
        objects: Literal["region", "whole", "cue"] = "region",
        feature_cache_dir: str | None = None,
        feature_copies: int = 0,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if feature_copies < 0:
            from semcorr.errors import InputError

            raise InputError(f"DemoDataModule: feature_copies must be >= 0 (0 = off), got {feature_copies} "
                             "(data.feature_copies)")
        self.feature_copies = int(feature_copies)
        self.objects = check_objects(objects, "DemoDataModule")
        self.demo_paths = list(demos)
        self.backbone_name, self.backbone_kwargs = backbone, dict(backbone_kwargs or {})
        self.geometry_only = geometry_only
        self.roi_name, self.roi_kwargs = roi_estimator, dict(roi_kwargs or {})
        self.tracker_name = tracker
        self.feature_cache_dir = feature_cache_dir
        self._demo_pairs: list[TrainingPair] | None = None

    def demo_pairs(self) -> list[TrainingPair]:
        """The demonstrations' training pairs (processed once)."""
        if self._demo_pairs is None:
            from semcorr.perception.io import load_demonstration
            from semcorr.perception.pipeline import process_demonstration
            from semcorr.registry import create_backbone, create_roi_estimator, create_tracker

            pairs: list[TrainingPair] = []
            if self.demo_paths:
                backbone = None if self.geometry_only else create_backbone(self.backbone_name, **self.backbone_kwargs)
                roi_estimator = create_roi_estimator(self.roi_name, **self.roi_kwargs)
                tracker = create_tracker(self.tracker_name)
                for path in self.demo_paths:
                    demo = load_demonstration(path)
                    roi = process_demonstration(demo, backbone, roi_estimator, tracker, self.feature_cache_dir)
                    meta = {"source": str(path), "backbone": None if backbone is None else self.backbone_name,
                            "roi_estimator": self.roi_name, "d_thres": roi.d_thres}
                    pair = training_pair(demo, roi, self.objects, backbone, meta, self.feature_cache_dir,
                                         feature_copies=self.feature_copies)
                    pairs.append(pair)
                    what = {"whole": "whole objects", "cue": "whole objects with the RoI cue"}.get(self.objects, "RoI")
                    log.info("demo %s: %s of %d + %d points", path, what, len(pair.points_a), len(pair.points_b))
            self._demo_pairs = pairs
        return self._demo_pairs

    def all_pairs(self) -> list[TrainingPair]:
        if self._pairs is None:
            extra = self._extra
            self._extra = [*self.demo_pairs(), *extra]
            try:
                return super().all_pairs()
            finally:
                self._extra = extra
        return self._pairs
