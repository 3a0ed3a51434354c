"""Per-point image descriptors: run a :class:`~semcorr.contracts.Backbone` on the first colour frame and
sample its feature map at each point's pixel.

Pixel mapping (continuous image coordinates of :mod:`semcorr.types`, pixel ``k`` spans ``[k, k + 1)``):

1. Optional crop ``(top, left, bottom, right)`` (integer bounds, bottom/right exclusive) around the union of
   the object masks, enlarged by ``crop_margin`` × its longer side on every side and clipped to the image.
2. The crop is resized (bilinear, antialiased, half-pixel centres) to ``input_size`` ``(H', W')``:
   ``y' = (y - top) · H' / (bottom - top)``, ``x' = (x - left) · W' / (right - left)``. ``H'`` and ``W'`` are
   chosen as ``patch_size + k · stride`` so the feature grid covers the whole input, with the longer side
   close to ``image_size``.
3. Cell ``(i, j)`` of the backbone's grid sits at :meth:`Backbone.cell_centres`; a point at integer pixel
   ``(v, u)`` (centre ``(v + 0.5, u + 0.5)``) gets the bilinear interpolation of the four surrounding cells
   (clamped at the border), then L2 normalisation.

Feature maps are cached on disk keyed by the image content, the backbone's name and ``config()``, the
settings and the crop (see :class:`FeatureCache`).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from semcorr.contracts import Backbone
from semcorr.paths import atomic_write_bytes, cache_root
from semcorr.types import ObjectCloud

log = logging.getLogger(__name__)

CACHE_FORMAT = 1


@dataclass(frozen=True)
class FeatureSettings:
    """How the image is prepared for the backbone.

    ``crop``: crop around the union of the object masks (else the whole image). ``crop_margin``: fraction
    of the box's longer side added on each side. ``image_size``: target longer side in pixels of the image
    fed to the backbone (None = keep the crop's size).
    """

    crop: bool = True
    crop_margin: float = 0.15
    image_size: int | None = 224

    def config(self) -> dict[str, Any]:
        return asdict(self)


def crop_box(masks: Sequence[np.ndarray] | None, shape: tuple[int, int], settings: FeatureSettings) -> tuple[int, int, int, int]:
    """(top, left, bottom, right) pixel bounds (bottom/right exclusive) of the region fed to the backbone."""
    h, w = int(shape[0]), int(shape[1])
    if not settings.crop or not masks:
        return (0, 0, h, w)
    union = np.zeros((h, w), dtype=bool)
    for m in masks:
        if m is not None:
            union |= np.asarray(m, dtype=bool)
    if not union.any():
        raise ValueError("feature crop: the object masks are empty; pass masks that mark the objects or "
                         "FeatureSettings(crop=False)")
    rows, cols = np.nonzero(union)
    top, bottom, left, right = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    pad = int(math.ceil(settings.crop_margin * max(bottom - top, right - left)))
    return (max(0, top - pad), max(0, left - pad), min(h, bottom + pad), min(w, right + pad))


def input_size(crop_hw: tuple[int, int], backbone: Backbone, image_size: int | None) -> tuple[int, int]:
    """(H', W'): each side ``patch_size + k * stride``, longer side ≈ ``image_size`` (crop size if None)."""
    ch, cw = crop_hw
    scale = 1.0 if image_size is None else image_size / max(ch, cw)
    p, s = backbone.patch_size, backbone.stride

    def fit(n: float) -> int:
        return p + s * max(0, int(round((n - p) / s)))

    return fit(ch * scale), fit(cw * scale)


def sample_feature_map(
    fmap: torch.Tensor,
    coords: torch.Tensor,
    cell_rows: torch.Tensor,
    cell_cols: torch.Tensor,
) -> torch.Tensor:
    """Bilinearly sample a feature grid at continuous image coordinates.

    ``fmap``: (B, C, h, w); ``coords``: (B, N, 2) continuous ``(row, col)`` pixels of the image the grid was
    computed on; ``cell_rows`` (h,) / ``cell_cols`` (w,): evenly spaced cell centres in the same coordinates
    (:meth:`Backbone.cell_centres`). Returns (B, N, C); coordinates beyond the outer cell centres take the
    border cells' values. Cell centres map to ``grid_sample`` coordinates −1…1 (``align_corners=True``).
    """
    b, c, h, w = fmap.shape
    if cell_rows.numel() != h or cell_cols.numel() != w:
        raise ValueError(f"feature map grid {h}x{w} does not match the cell centres {cell_rows.numel()}x{cell_cols.numel()}")

    def to_grid(x: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
        n = centres.numel()
        if n == 1:
            return torch.zeros_like(x)
        step = (centres[-1] - centres[0]) / (n - 1)
        return 2.0 * (x - centres[0]) / (step * (n - 1)) - 1.0

    coords = coords.to(fmap.dtype)
    gy = to_grid(coords[..., 0], cell_rows.to(coords))
    gx = to_grid(coords[..., 1], cell_cols.to(coords))
    grid = torch.stack([gx, gy], dim=-1).unsqueeze(2)  # (B, N, 1, 2), x first
    out = F.grid_sample(fmap, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out[..., 0].transpose(1, 2)  # (B, N, C)


@dataclass
class FeatureMap:
    """A backbone feature grid and the mapping from original-image pixels onto it.

    ``features``: (C, h, w) float32 (un-normalised backbone output); ``box``: crop (top, left, bottom, right);
    ``input_hw``: (H', W') of the resized crop; ``cell_rows``/``cell_cols``: cell centres in input pixels.
    """

    features: torch.Tensor
    box: tuple[int, int, int, int]
    input_hw: tuple[int, int]
    cell_rows: torch.Tensor
    cell_cols: torch.Tensor

    @property
    def feature_dim(self) -> int:
        return int(self.features.shape[0])

    def input_coords(self, pixels: np.ndarray) -> torch.Tensor:
        """(N, 2) integer ``(row, col)`` original pixels → (N, 2) continuous coordinates of their centres
        in the backbone's input image."""
        top, left, bottom, right = self.box
        px = torch.as_tensor(np.asarray(pixels, dtype=np.float64)).reshape(-1, 2)
        rows = (px[:, 0] + 0.5 - top) * (self.input_hw[0] / (bottom - top))
        cols = (px[:, 1] + 0.5 - left) * (self.input_hw[1] / (right - left))
        return torch.stack([rows, cols], dim=-1).float()

    def sample(self, pixels: np.ndarray, eps: float = 1e-12) -> np.ndarray:
        """(N, C) float32 unit-norm descriptors at (N, 2) integer ``(row, col)`` pixels."""
        if len(pixels) == 0:
            return np.zeros((0, self.feature_dim), dtype=np.float32)
        coords = self.input_coords(pixels)[None].to(self.features.device)
        feats = sample_feature_map(self.features[None].float(), coords, self.cell_rows, self.cell_cols)[0]
        return F.normalize(feats, dim=-1, eps=eps).cpu().numpy().astype(np.float32)


def backbone_name(backbone: Backbone) -> str:
    """Registry name of the backbone (``plugin_name``) or its class path."""
    name = getattr(backbone, "plugin_name", None)
    return name or f"{type(backbone).__module__}.{type(backbone).__qualname__}"


class FeatureCache:
    """Feature maps on disk, one ``<sha256>.npy`` per key, written atomically.

    ``cache_dir`` defaults to ``semcorr.paths.cache_root() / "features"``. ``hits``/``misses`` count lookups.
    An unreadable entry counts as a miss and is replaced.
    """

    def __init__(self, cache_dir: str | os.PathLike | None = None) -> None:
        self.dir = Path(cache_dir) if cache_dir is not None else cache_root() / "features"
        self.hits = 0
        self.misses = 0

    @staticmethod
    def _image_digest(image: np.ndarray) -> str:
        image = np.ascontiguousarray(image)
        return hashlib.sha256(image.tobytes() + repr((image.shape, str(image.dtype))).encode()).hexdigest()

    @staticmethod
    def _spec_key(image: np.ndarray, backbone: Backbone, **fields: Any) -> str:
        spec = {"format": CACHE_FORMAT, "image": FeatureCache._image_digest(image), "backbone": backbone_name(backbone),
                "backbone_config": backbone.config(), **fields}
        return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()

    @staticmethod
    def key(image: np.ndarray, backbone: Backbone, settings: FeatureSettings, box: tuple[int, int, int, int],
            input_hw: tuple[int, int]) -> str:
        return FeatureCache._spec_key(image, backbone, settings=settings.config(), box=[int(v) for v in box],
                                      input_hw=[int(v) for v in input_hw])

    @staticmethod
    def crop_key(image: np.ndarray, backbone: Backbone, crop: dict[str, Any]) -> str:
        """Key of the descriptors a part matcher computes on one crop of ``image`` (what the backbone runs on,
        (H, W, in_channels) uint8); ``crop`` says where and at what size (JSON-able)."""
        return FeatureCache._spec_key(image, backbone, kind="part matcher crop", crop=crop)

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.npy"

    def get(self, key: str, shape: tuple[int, int, int] | None = None) -> np.ndarray | None:
        """The cached (C, h, w) float32 map, or None (a miss) when absent, unreadable or not ``shape``."""
        path = self.path(key)
        if not path.is_file():
            self.misses += 1
            return None
        try:
            arr = np.load(path, allow_pickle=False)
            if arr.ndim != 3 or arr.dtype != np.float32 or (shape is not None and arr.shape != tuple(shape)):
                raise ValueError(f"unexpected array {arr.shape} {arr.dtype}")
        except Exception as exc:  # corrupt entry: recompute and replace
            log.warning("feature cache entry %s unreadable (%s); recomputing", path, exc)
            self.misses += 1
            return None
        self.hits += 1
        return arr

    def put(self, key: str, features: np.ndarray) -> None:
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(features, dtype=np.float32), allow_pickle=False)
        atomic_write_bytes(self.path(key), buf.getvalue())


def _module_device(module: torch.nn.Module) -> torch.device:
    for t in list(module.parameters()) + list(module.buffers()):
        return t.device
    return torch.device("cpu")


def extract_features(
    image: np.ndarray,
    backbone: Backbone,
    masks: Sequence[np.ndarray] | None = None,
    settings: FeatureSettings | None = None,
    cache: FeatureCache | None = None,
    depth: np.ndarray | None = None,
    intrinsics: Any = None,
) -> FeatureMap:
    """Run ``backbone`` on ``image`` (H, W, 3) uint8 RGB — or on what its :meth:`~Backbone.input_image` makes of
    it and of ``depth`` (H, W) metres and ``intrinsics`` (needed when ``backbone.needs_depth``) — cropped
    around ``masks`` and resized as ``settings`` say, and return the :class:`FeatureMap` (from ``cache``
    when it has it)."""
    settings = settings or FeatureSettings()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    frame_hw = image.shape[:2]
    if backbone.needs_depth:
        if depth is None or intrinsics is None:
            raise ValueError(f"backbone {backbone_name(backbone)} builds its input from the depth image: pass the "
                             "frame's depth and intrinsics to extract_features")
        image = backbone.input_image(image, np.asarray(depth), intrinsics)
    else:
        image = backbone.input_image(image)
    channels = backbone.in_channels
    if not isinstance(image, np.ndarray) or image.shape != (*frame_hw, channels) or image.dtype != np.uint8:
        raise ValueError(f"backbone {backbone_name(backbone)}: input_image returned {image.shape} {image.dtype}; its "
                         f"contract says (H, W, {channels}) uint8 for an (H, W) frame")
    box = crop_box(masks, image.shape[:2], settings)
    top, left, bottom, right = box
    hw = input_size((bottom - top, right - left), backbone, settings.image_size)
    cell_rows, cell_cols = backbone.cell_centres(*hw)
    key = FeatureCache.key(image, backbone, settings, box, hw) if cache is not None else None
    cached = cache.get(key, (backbone.feature_dim, cell_rows.numel(), cell_cols.numel())) if cache is not None else None
    if cached is not None:
        return FeatureMap(torch.from_numpy(cached), box, hw, cell_rows, cell_cols)

    device = _module_device(backbone)
    x = torch.from_numpy(np.ascontiguousarray(image[top:bottom, left:right])).to(device)
    x = x.permute(2, 0, 1)[None].float() / 255.0  # (1, in_channels, h, w)
    if tuple(x.shape[-2:]) != hw:
        x = F.interpolate(x, size=hw, mode="bilinear", align_corners=False, antialias=True).clamp(0, 1)
    was_training = backbone.training
    backbone.eval()
    try:
        with torch.inference_mode():
            out = backbone(x)
    finally:
        backbone.train(was_training)
    expected = (1, backbone.feature_dim, cell_rows.numel(), cell_cols.numel())
    if tuple(out.shape) != expected:
        raise ValueError(f"backbone {backbone_name(backbone)} returned {tuple(out.shape)} for a {hw} input; "
                         f"its contract says {expected} (feature_dim, grid_size)")
    feats = out[0].detach().float().cpu().contiguous()
    if cache is not None:
        cache.put(key, feats.numpy())
    return FeatureMap(feats, box, hw, cell_rows, cell_cols)


def attach_features(cloud: ObjectCloud, fmap: FeatureMap) -> ObjectCloud:
    """``cloud`` with ``features`` (N, C) sampled from ``fmap`` at its pixels (points/pixels unchanged)."""
    return ObjectCloud(cloud.points, cloud.pixels, fmap.sample(cloud.pixels))
