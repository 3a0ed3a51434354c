"""Perception: the demonstration / scene format, RGB-D → masked point clouds with per-point features, a
feature cache, and the demo → region-of-interaction pipeline (paper sections III, IV-A, IV-B-1)."""

from semcorr.perception.backproject import (
    backproject,
    object_cloud,
    pixels_to_mask,
    project,
    statistical_outlier_index,
    valid_depth,
)
from semcorr.perception.features import FeatureCache, FeatureMap, FeatureSettings, extract_features
from semcorr.perception.io import (
    DataFormatError,
    load_demonstration,
    load_scene,
    save_demonstration,
    save_scene,
)
from semcorr.perception.pipeline import CloudOptions, cloud_from_scene, demo_clouds, process_demonstration

__all__ = [
    "CloudOptions", "DataFormatError", "FeatureCache", "FeatureMap", "FeatureSettings", "backproject",
    "cloud_from_scene", "demo_clouds", "extract_features", "load_demonstration", "load_scene", "object_cloud",
    "pixels_to_mask", "process_demonstration", "project", "save_demonstration", "save_scene",
    "statistical_outlier_index", "valid_depth",
]
