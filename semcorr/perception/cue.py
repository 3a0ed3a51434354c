"""The region of interaction as a per-point cue: the whole object cloud keeps its shape and is told, point by
point, which part interacts (``objects="cue"``, :data:`semcorr.defaults.OBJECTS`).

The cue is one more feature channel after the backbone's (or the only one, geometry only): 1.0 on the points
whose pixel lies in the region's 2-D mask, 0.0 elsewhere. Training marks the points of the demonstration's
region of interaction (eq 1–3), the points a region model trains on; prediction marks the part matcher's
transferred masks (or their re-estimation at the predicted pose), so the model sees the same kind of input in
both.
"""

from __future__ import annotations

import numpy as np

from semcorr.types import ObjectCloud

#: feature channels the cue adds
CUE_CHANNELS = 1


def region_cue(cloud: ObjectCloud, mask: np.ndarray) -> np.ndarray:
    """(N,) float32: 1.0 where point i's pixel ``cloud.pixels[i]`` lies in ``mask`` ((H, W) bool), else 0.0.
    ``ValueError`` when a pixel falls outside the mask's image."""
    mask = np.asarray(mask, bool)
    if mask.ndim != 2:
        raise ValueError(f"region_cue: mask must be (H, W), got shape {mask.shape}")
    pix = np.asarray(cloud.pixels, np.int64).reshape(-1, 2)
    if len(pix) and (pix.min() < 0 or pix[:, 0].max() >= mask.shape[0] or pix[:, 1].max() >= mask.shape[1]):
        raise ValueError(f"region_cue: the cloud's pixels reach outside the {mask.shape} mask; the mask must "
                         "come from the same image as the cloud")
    return mask[pix[:, 0], pix[:, 1]].astype(np.float32)


def pixel_mask(pixels: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask, True exactly at ``pixels`` ((N, 2) ``(row, col)``, e.g. a region cloud's)."""
    mask = np.zeros(shape, bool)
    pix = np.asarray(pixels, np.int64).reshape(-1, 2)
    mask[pix[:, 0], pix[:, 1]] = True
    return mask


def with_region_cue(cloud: ObjectCloud, mask: np.ndarray) -> ObjectCloud:
    """``cloud`` with the cue of ``mask`` (:func:`region_cue`) appended as its last feature column:
    (N, C) features → (N, C + 1); points and pixels unchanged."""
    cue = region_cue(cloud, mask)[:, None]
    feats = np.asarray(cloud.features, np.float32)
    return ObjectCloud(cloud.points, cloud.pixels, np.concatenate([feats, cue], axis=1))


def backbone_channels(feature_dim: int, objects: str) -> int:
    """The backbone's share of a model's ``feature_dim`` input channels: all of them, less the cue's for a
    model trained with the region cue (``objects == "cue"``)."""
    return int(feature_dim) - (CUE_CHANNELS if objects == "cue" else 0)
