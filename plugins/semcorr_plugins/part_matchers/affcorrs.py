"""AffCorrs one-shot part matcher (Hadjivelichkov et al., CoRL 2022; paper section IV-C).

Method (re-implemented from the paper's description, current libraries, CPU or GPU):

1. Both images are cropped to a square around their object (mask bounding box plus ``margin``) and resized
   to ``input_size``² before the backbone runs; descriptors are L2-normalised per cell.
2. *(ours, not in AffCorrs)* Spatial context: each cell's descriptor is extended with the object-masked mean
   descriptor of its 3×3 and 7×7 cell neighbourhoods (``context_radii`` 1, 3; ``context_weight`` 2) and
   re-normalised, so a cell is described by what surrounds it on the object (rim next to the cavity vs the
   same texture mid-wall). AffCorrs' own descriptors are per cell.
3. Cosine k-means centroids of the demo part's cells (``Q``), of the demo object's other cells (``R``) and
   of the demo background (``G``); clusters ``T`` of the novel object's cells and of its background.
4. Cyclic ("mutual") scoring of each novel cluster ``t``: *forward*, the softmax over all demo centroids of
   ``cos(t, ·) / temp_forward`` summed over ``Q`` (t looks like the part rather than the rest); *backward*,
   the softmax over novel clusters of ``cos(q, ·) / temp_backward`` summed over ``q ∈ Q`` (the part's
   centroids pick t), saturated at ``backward_share`` × the uniform share. ``p(t) = forward · backward``.
5. Cell probabilities (each novel object cell takes its nearest cluster's ``p``; background cells 0) are
   divided by their maximum and *(ours)* remapped monotonically so that about ``area_prior`` (1.5) × the
   demo part's share of the demo object lies above 0.5 (without it the max-normalised scores spread over
   half the object). They are resampled bilinearly to image pixels and a dense CRF (``pydensecrf``:
   Gaussian + bilateral terms, unaries ``-log p``; the bilateral term compares the last image the backbone
   saw: the colour image, or the shaded depth for ``shaded_depth``) gives the final mask, restricted to the
   novel object mask when one is given. A peak below ``min_peak`` or an empty CRF result → empty mask, score 0.

Measured (``benchmarks/part_matcher_iou.py --pairs 10``, one training-family demo → 10 novel test-family
pour pairs, object masks given, 2-core CPU, 0.4 s per match): mean IoU 0.146 (manipulator 0.153,
manipulandum 0.140); plain AffCorrs (``context_weight=0, area_prior=0``) 0.133; ``nearest_neighbor``
0.073; predicting the whole object 0.143 — far from a useful transfer. The 3-D ``registration`` matcher
scores 0.310 on the same pairs, and its transfer at the simulator's true rotation 0.368 (the benchmark's
``registration at the true rotation`` reference, the bound of a transfer of the demo's single view). Where
the demo view shows the RoI's side (the manipulator's handle on the same image side as in the demo) the
manipulator IoU is 0.39–0.51;
elsewhere the RoI lies on a side of the mug whose surface the demo never shows (e.g. the back rim's inner
wall instead of the lip's outer wall). The transferred regions are therefore only the starting guess of
:func:`semcorr.inference.reestimate_regions`, which re-estimates them at the predicted pose.
Tried without gain (measured on an earlier oracle whose pour side was random relative to the target's
handle): input 336², margin 0.05, layers 6/9-key/10, 32 target clusters, no CRF, the
forward softmax over cells, mirrored demo (as a second exemplar or to choose the orientation), a vertical
position term, mean distances to k-means parts as a layout descriptor (0.09–0.12), large context radii
(broader masks: B up, A down). ``area_prior=3`` scores 0.174 (A 0.155, B 0.194) only by hedging with
broader masks over the manipulandum's ambiguous side.

Shared helpers (validation, cropping, features, k-means) are also used by ``nearest_neighbor``.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from semcorr.contracts import Backbone, PartMatcher
from semcorr.registry import create_backbone
from semcorr.types import PartMatch

log = logging.getLogger(__name__)

EPS = 1e-6


# ------------------------------------------------------------------------------------------- validation
def check_image(image: Any, what: str) -> np.ndarray:
    """Return ``image`` if it is an (H, W, 3) uint8 RGB array, else raise ``ValueError``."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise ValueError(f"{what} must be an (H, W, 3) RGB numpy array, got {type(image).__name__} shape {shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"{what} must have dtype uint8 (RGB 0–255), got {image.dtype}; "
                         "convert with (image * 255).clip(0, 255).astype(np.uint8)")
    return image


def check_mask(mask: Any, image: np.ndarray, what: str, image_name: str, allow_none: bool = True,
               allow_empty: bool = False) -> np.ndarray | None:
    """``mask`` as an (H, W) bool array matching ``image``; ``ValueError`` on a wrong shape or an empty mask."""
    if mask is None:
        if allow_none:
            return None
        raise ValueError(f"{what} is required: an (H, W) bool mask on {image_name}")
    mask = np.asarray(mask)
    if mask.shape != image.shape[:2]:
        raise ValueError(f"{what} has shape {mask.shape}, but {image_name} is {image.shape[:2]} (H, W); "
                         f"pass a mask of the same size as {image_name}")
    mask = mask.astype(bool)
    if not allow_empty and not mask.any():
        raise ValueError(f"{what} is empty (no True pixel); mark the region on {image_name}")
    return mask


# ---------------------------------------------------------------------------------------------- crops
@dataclass(frozen=True)
class SquareCrop:
    """Square window of ``side`` pixels with top-left pixel ``(row0, col0)`` of the original image (may extend
    past the border), resized to ``size × size``."""

    row0: float
    col0: float
    side: float
    size: int

    @property
    def scale(self) -> float:
        """Crop pixels per original pixel."""
        return self.size / self.side

    def to_crop_matrix(self) -> np.ndarray:
        """(2, 3) affine mapping crop pixel indices (x, y) to original pixel indices (u, v) (pixel centres)."""
        s = self.scale
        return np.array([[1 / s, 0.0, 0.5 / s + self.col0 - 0.5], [0.0, 1 / s, 0.5 / s + self.row0 - 0.5]])

    def warp(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        """``image`` (H, W[, C]) → the crop (size, size[, C]); borders replicate the edge."""
        return cv2.warpAffine(image, self.to_crop_matrix(), (self.size, self.size),
                              flags=interpolation | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def square_crop(mask: np.ndarray | None, shape: tuple[int, int], margin: float, size: int) -> SquareCrop:
    """Square crop around the bounding box of ``mask`` (whole image when None), each side grown by
    ``margin`` × the box's longer side."""
    H, W = shape
    if mask is None or not mask.any():
        r0, r1, c0, c1 = 0, H, 0, W
    else:
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    side = max(r1 - r0, c1 - c0) * (1.0 + 2.0 * margin)
    side = max(side, 8.0)
    return SquareCrop((r0 + r1) / 2 - side / 2, (c0 + c1) / 2 - side / 2, float(side), int(size))


def cells_to_image_matrix(crop: SquareCrop, patch: int, stride: int) -> np.ndarray:
    """(2, 3) affine mapping original pixel indices (u, v) to feature-cell indices (j, i) of the crop.
    Cell i's centre lies at crop coordinate ``i * stride + patch / 2`` (Backbone contract)."""
    s = crop.scale
    return np.array([[s / stride, 0.0, ((0.5 - crop.col0) * s - patch / 2) / stride],
                     [0.0, s / stride, ((0.5 - crop.row0) * s - patch / 2) / stride]])


def cells_to_image(values: np.ndarray, crop: SquareCrop, patch: int, stride: int, shape: tuple[int, int],
                   outside: float = 0.0) -> np.ndarray:
    """Bilinearly resample (h, w) per-cell ``values`` of a crop onto the original (H, W) image; pixels outside
    the crop get ``outside``, pixels between the last cell centre and the crop edge the edge value."""
    H, W = shape
    M = cells_to_image_matrix(crop, patch, stride)
    out = cv2.warpAffine(values.astype(np.float32), M, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REPLICATE)
    inside = cv2.warpAffine(np.ones((crop.size, crop.size), np.float32), crop.to_crop_matrix(), (W, H),
                            flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # to_crop_matrix maps crop → image forward, so `inside` marks the crop's footprint
    out[inside < 0.5] = outside
    return out


def cell_fractions(mask: np.ndarray, crop: SquareCrop, patch: int, stride: int) -> np.ndarray:
    """(h, w) fraction of each feature cell's window covered by ``mask`` (H, W) bool, after cropping."""
    warped = crop.warp(mask.astype(np.float32), cv2.INTER_LINEAR)
    t = torch.from_numpy(warped)[None, None]
    return F.avg_pool2d(t, kernel_size=patch, stride=stride)[0, 0].numpy()


# ------------------------------------------------------------------------------------------- features
def backbone_device(backbone: Backbone) -> torch.device:
    return next((p.device for p in backbone.parameters()), torch.device("cpu"))


@torch.no_grad()
def crop_features(backbone: Backbone, image: np.ndarray, crop: SquareCrop) -> torch.Tensor:
    """(h, w, C) unit-norm descriptors of the crop of ``image`` (H, W, ``backbone.in_channels``) uint8 (the
    backbone's :meth:`~semcorr.contracts.Backbone.input_image`), on the backbone's device."""
    chunks = [np.ascontiguousarray(image[..., k: k + 3]) for k in range(0, image.shape[-1], 3)]
    if crop.scale < 1:  # anti-alias before shrinking (warpAffine has no area interpolation)
        chunks = [cv2.GaussianBlur(c, (0, 0), sigmaX=0.5 / crop.scale) for c in chunks]
    rgb = np.concatenate([crop.warp(c, cv2.INTER_LINEAR) for c in chunks], axis=-1)
    device = backbone_device(backbone)
    x = torch.from_numpy(np.ascontiguousarray(rgb)).to(device).permute(2, 0, 1)[None].float() / 255.0
    was_training = backbone.training
    backbone.eval()
    try:
        feats = backbone(x)[0]
    finally:
        backbone.train(was_training)
    return F.normalize(feats.permute(1, 2, 0).float(), dim=-1, eps=EPS)


def cosine_kmeans(x: torch.Tensor, k: int, iters: int = 30, seed: int = 0) -> torch.Tensor:
    """Spherical k-means of unit vectors ``x`` (N, C): (min(k, N), C) unit centroids.

    k-means++ initialisation (cosine distance) from a CPU generator seeded with ``seed`` → deterministic."""
    n = x.shape[0]
    if n == 0 or k <= 0:
        return x.new_zeros((0, x.shape[1]))
    k = max(1, min(int(k), n))
    gen = torch.Generator().manual_seed(seed)
    idx = [int(torch.randint(n, (1,), generator=gen))]
    dist = (1 - x @ x[idx[0]]).clamp_min(0)
    for _ in range(1, k):
        w = dist.double().cpu() + 1e-12
        nxt = int(torch.multinomial(w / w.sum(), 1, generator=gen))
        idx.append(nxt)
        dist = torch.minimum(dist, (1 - x @ x[nxt]).clamp_min(0))
    centroids = x[idx].clone()
    for _ in range(iters):
        labels = (x @ centroids.T).argmax(dim=1)
        sums = torch.zeros_like(centroids).index_add_(0, labels, x)
        counts = torch.bincount(labels, minlength=k)
        new = torch.where((counts > 0)[:, None], F.normalize(sums, dim=1, eps=EPS), centroids)
        if torch.allclose(new, centroids, atol=1e-6):
            break
        centroids = new
    return centroids


def select(frac: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """Cells with ``frac >= threshold``; if none, the cells with the largest non-zero fraction."""
    chosen = frac >= threshold
    if not chosen.any() and frac.max() > 0:
        chosen = frac >= 0.5 * frac.max()
    return chosen


@dataclass
class PreparedPair:
    """Descriptors and cell masks of a (demo, novel) pair, plus what is needed to map cells back to pixels."""

    demo_feats: torch.Tensor  # (h1, w1, C)
    novel_feats: torch.Tensor  # (h2, w2, C)
    demo_part: np.ndarray  # (h1, w1) bool
    demo_rest: np.ndarray  # (h1, w1) bool: demo object minus part
    demo_bg: np.ndarray  # (h1, w1) bool
    novel_fg: np.ndarray  # (h2, w2) bool
    novel_crop: SquareCrop
    novel_mask: np.ndarray | None  # (H, W) bool or None
    #: (H, W, 3) uint8: the last image the backbone saw of the novel view (the colour image for an RGB backbone,
    #: the shaded depth for shaded_depth): what the CRF's colour term compares
    novel_view: np.ndarray | None = None


#: demonstration crops whose descriptors a matcher keeps (both objects of a few demonstrations)
DEMO_FEATURES_KEPT = 8


class BackboneMatcherBase(PartMatcher):
    """Backbone handling, input validation and cropping shared by the part matchers in this package."""

    def __init__(self, backbone: str = "dinov2_vits14", backbone_kwargs: dict | None = None, input_size: int = 224,
                 margin: float = 0.15, device: str | None = None) -> None:
        if isinstance(input_size, bool) or not isinstance(input_size, int) or input_size <= 0:
            raise ValueError(f"{type(self).__name__}: input_size must be a positive int (pixels), got {input_size!r}")
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"{type(self).__name__}: margin must be a non-negative fraction, got {margin!r}")
        self.backbone_name = backbone
        self.backbone_kwargs = dict(backbone_kwargs or {})
        self.backbone: Backbone = create_backbone(backbone, **self.backbone_kwargs)
        #: a backbone that builds its input from the depth (e.g. shaded_depth) makes the matcher take the depth
        self.needs_depth = bool(self.backbone.needs_depth)
        if device is not None:
            self.backbone.to(torch.device(device))
        if input_size < self.backbone.patch_size:
            raise ValueError(f"{type(self).__name__}: input_size {input_size} is smaller than the backbone's patch "
                             f"({self.backbone.patch_size} pixels)")
        self.input_size = input_size
        self.margin = float(margin)
        self._demo_features: dict[tuple, torch.Tensor] = {}  # the demo's crop descriptors, by content
        self.descriptor_cache: Any = None  # a FeatureCache on disk for them as well (use_descriptor_cache)

    def use_descriptor_cache(self, cache: Any) -> None:
        """Keep the demonstration's crop descriptors in ``cache`` (a :class:`~semcorr.perception.features.FeatureCache`)
        as well, so that a new process matching against the same demonstration skips their backbone passes
        (``semcorr predict`` does this); None: in this process's memory only (the default)."""
        self.descriptor_cache = cache

    def demo_features(self, image: np.ndarray, crop: SquareCrop) -> torch.Tensor:
        """:func:`crop_features` of the demonstration image, remembered by its content and crop: every novel
        scene matched against one demonstration reuses them (half the backbone passes of a match). The last
        :data:`DEMO_FEATURES_KEPT` entries are kept; with a :meth:`use_descriptor_cache` the disk is asked
        before the backbone runs, and told after."""
        import hashlib

        key = (hashlib.sha1(np.ascontiguousarray(image).data).hexdigest(), image.shape, crop)
        feats = self._demo_features.pop(key, None)
        if feats is None:
            feats = self._cached_crop_features(image, crop)
        self._demo_features[key] = feats  # most recent last
        while len(self._demo_features) > DEMO_FEATURES_KEPT:
            self._demo_features.pop(next(iter(self._demo_features)))
        return feats

    def _cached_crop_features(self, image: np.ndarray, crop: SquareCrop) -> torch.Tensor:
        cache = self.descriptor_cache
        if cache is None:
            return crop_features(self.backbone, image, crop)
        key = cache.crop_key(image, self.backbone, asdict(crop))
        h, w = self.backbone.grid_size(crop.size, crop.size)
        stored = cache.get(key, (h, w, self.backbone.feature_dim))
        if stored is not None:
            return torch.from_numpy(stored).to(backbone_device(self.backbone))
        feats = crop_features(self.backbone, image, crop)
        try:
            cache.put(key, feats.cpu().numpy())
        except OSError as exc:  # a read-only or full cache folder costs the next process time, nothing else
            log.warning("could not keep the demonstration's descriptors in %s (%s)", cache.dir, exc.strerror or exc)
        return feats

    def check_instance(self) -> list[str]:
        if not isinstance(getattr(self, "backbone", None), Backbone):
            return [f"backbone must be a semcorr Backbone, got {type(getattr(self, 'backbone', None)).__name__}"]
        return []

    def config(self) -> dict[str, Any]:
        return {"backbone": self.backbone_name, "backbone_config": self.backbone.config(),
                "input_size": self.input_size, "margin": self.margin}

    def backbone_image(self, image: np.ndarray, depth: Any, what: str) -> np.ndarray:
        """What the backbone runs on for ``image``: its :meth:`~semcorr.contracts.Backbone.input_image`, from
        ``depth`` (a :class:`~semcorr.types.DepthView`) when the backbone needs it."""
        if not self.backbone.needs_depth:
            return self.backbone.input_image(image)
        if depth is None:
            raise ValueError(f"{type(self).__name__}.match: its backbone {self.backbone_name!r} builds its input from "
                             f"the depth; pass {what}_depth (a DepthView of the {what} image)")
        if np.shape(depth.depth) != image.shape[:2]:
            raise ValueError(f"{type(self).__name__}.match: {what}_depth is {np.shape(depth.depth)}, the {what} image "
                             f"{image.shape[:2]}")
        return self.backbone.input_image(image, np.asarray(depth.depth), depth.intrinsics)

    def prepare(self, demo_image, demo_roi_mask, novel_image, demo_object_mask, novel_object_mask,
                demo_depth=None, novel_depth=None) -> PreparedPair:
        """Validate inputs, crop both images around their objects and run the backbone (on what its
        ``input_image`` makes of each image and, for a backbone that needs it, of its depth)."""
        who = type(self).__name__
        demo_image = check_image(demo_image, f"{who}.match: demo_image")
        novel_image = check_image(novel_image, f"{who}.match: novel_image")
        roi = check_mask(demo_roi_mask, demo_image, f"{who}.match: demo_roi_mask", "demo_image", allow_none=False)
        demo_obj = check_mask(demo_object_mask, demo_image, f"{who}.match: demo_object_mask", "demo_image")
        novel_obj = check_mask(novel_object_mask, novel_image, f"{who}.match: novel_object_mask", "novel_image")
        p, s = self.backbone.patch_size, self.backbone.stride
        demo_crop = square_crop(roi if demo_obj is None else (roi | demo_obj), demo_image.shape[:2], self.margin,
                                self.input_size)
        novel_crop = square_crop(novel_obj, novel_image.shape[:2], self.margin, self.input_size)
        part = select(cell_fractions(roi, demo_crop, p, s))
        if demo_obj is not None:
            obj_frac = cell_fractions(demo_obj | roi, demo_crop, p, s)
            rest = (obj_frac >= 0.5) & ~part
            bg = (obj_frac < 0.1) & ~part
        else:
            rest = ~part
            bg = np.zeros_like(part)
        if novel_obj is not None:
            fg = select(cell_fractions(novel_obj, novel_crop, p, s))
        else:
            fg = np.ones(self.backbone.grid_size(self.input_size, self.input_size), bool)
        novel_in = self.backbone_image(novel_image, novel_depth, "novel")
        return PreparedPair(self.demo_features(self.backbone_image(demo_image, demo_depth, "demo"), demo_crop),
                            crop_features(self.backbone, novel_in, novel_crop),
                            part, rest, bg, fg, novel_crop, novel_obj, np.ascontiguousarray(novel_in[..., -3:]))

    def empty(self, novel_image: np.ndarray) -> PartMatch:
        return PartMatch(np.zeros(novel_image.shape[:2], bool), 0.0)


def context_descriptors(feats: torch.Tensor, mask: np.ndarray, radii: tuple[int, ...], weight: float) -> torch.Tensor:
    """Descriptors with spatial context within the object: (h, w, C) unit cells → (h, w, C · (1 + len(radii)))
    unit cells ``[f, weight · pool_r(f) …]``, where ``pool_r`` is the unit-normalised mean of the object's cells
    (``mask`` (h, w) bool) in the (2r + 1)² window around each cell (zero where the window holds none)."""
    if not radii or weight <= 0:
        return feats
    obj = torch.from_numpy(np.ascontiguousarray(mask)).to(feats.device, feats.dtype)[None, None]
    x = feats.permute(2, 0, 1)[None] * obj
    parts = [feats]
    for r in radii:
        k = 2 * int(r) + 1
        num = F.avg_pool2d(x, k, stride=1, padding=int(r), count_include_pad=False)
        den = F.avg_pool2d(obj, k, stride=1, padding=int(r), count_include_pad=False)
        pooled = num / den.clamp_min(EPS)
        parts.append(weight * F.normalize(pooled[0].permute(1, 2, 0), dim=-1, eps=EPS))
    return F.normalize(torch.cat(parts, dim=-1), dim=-1, eps=EPS)


def rescale_to_share(cells: np.ndarray, fg: np.ndarray, share: float) -> np.ndarray:
    """Remap (h, w) cell probabilities in [0, 1] piecewise-linearly (monotone) so that the top ``share`` of the
    ``fg`` (h, w) bool cells lie at or above 0.5 and the rest below: the value ``t`` at that quantile maps to
    0.5, ``[t, 1] → [0.5, 1]``, ``[0, t) → [0, 0.5)``. ``share`` is a fraction in (0, 1]."""
    values = np.sort(cells[fg])[::-1]
    if values.size == 0:
        return cells
    t = float(values[min(values.size - 1, max(0, int(round(share * values.size)) - 1))])
    t = min(max(t, EPS), 1.0 - EPS)
    return np.where(cells >= t, 0.5 + 0.5 * (cells - t) / (1.0 - t), 0.5 * cells / t).astype(np.float32)


# ------------------------------------------------------------------------------------------------- CRF
def dense_crf(image: np.ndarray, prob: np.ndarray, iterations: int = 5, gauss_sxy: float = 3.0,
              gauss_compat: float = 3.0, bilateral_sxy: float = 5.0, bilateral_srgb: float = 13.0,
              bilateral_compat: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Two-label dense CRF on ``image`` (H, W, 3) uint8 with foreground probability ``prob`` (H, W) in [0, 1].
    Returns the (H, W) bool MAP labelling and the (H, W) foreground marginal."""
    import pydensecrf.densecrf as dcrf

    H, W = prob.shape
    p = np.clip(prob.astype(np.float32), EPS, 1 - EPS)
    unary = -np.log(np.stack([1 - p, p]).reshape(2, -1))
    crf = dcrf.DenseCRF2D(W, H, 2)
    crf.setUnaryEnergy(np.ascontiguousarray(unary, dtype=np.float32))
    crf.addPairwiseGaussian(sxy=gauss_sxy, compat=gauss_compat)
    crf.addPairwiseBilateral(sxy=bilateral_sxy, srgb=bilateral_srgb, rgbim=np.ascontiguousarray(image),
                             compat=bilateral_compat)
    q = np.asarray(crf.inference(int(iterations)), dtype=np.float32).reshape(2, H, W)
    return q[1] > q[0], q[1]


def bbox_slices(mask: np.ndarray, pad: int) -> tuple[slice, slice]:
    """Row/column slices of the bounding box of ``mask`` grown by ``pad`` pixels, clipped to the image."""
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    H, W = mask.shape
    return (slice(max(0, rows[0] - pad), min(H, rows[-1] + 1 + pad)),
            slice(max(0, cols[0] - pad), min(W, cols[-1] + 1 + pad)))


class AffCorrsMatcher(BackboneMatcherBase):
    """AffCorrs one-shot part matcher (module docstring). Empty result → ``PartMatch(empty mask, 0.0)``.

    ``n_part_clusters`` / ``n_rest_clusters`` / ``n_demo_bg_clusters``: k-means centroids of the demo part,
    the rest of the demo object and the demo background; ``n_target_clusters`` / ``n_target_bg_clusters``:
    clusters of the novel object and background (each capped by the number of cells). ``temp_forward`` /
    ``temp_backward``: softmax temperatures (cosine units). ``backward_share``: backward support saturates at
    this fraction of the uniform share. ``forward_over_cells``: the forward softmax runs over the demo's cells
    (mass on the part's cells, as AffCorrs' ``P_ts``) instead of its centroids. ``normalise``: cell
    probabilities are divided by their maximum (the best-matching region becomes certain) unless that
    maximum is below ``min_peak`` (then: no match). ``threshold``: minimum cell probability for the mask when
    ``crf`` is False. ``crf_params``: keyword arguments of :func:`dense_crf`. ``score`` = the peak cell
    probability times the mean CRF foreground marginal over the mask. ``context_radii`` / ``context_weight``:
    every cell's descriptor is extended with the object-masked mean descriptor of its (2r + 1)² neighbourhood
    for each radius r (feature cells), weighted by ``context_weight`` (:func:`context_descriptors`; ``()`` or 0
    → plain AffCorrs descriptors). ``area_prior``: after normalising, the cell probabilities are remapped
    (:func:`rescale_to_share`) so that about ``area_prior`` × the demo part's share of the demo object's cells
    lies above 0.5 before the CRF (0 → off; meaningful when ``demo_object_mask`` is given).
    """

    def __init__(
        self,
        backbone: str = "dinov2_vits14",
        backbone_kwargs: dict | None = None,
        input_size: int = 224,
        margin: float = 0.15,
        n_part_clusters: int = 4,
        n_rest_clusters: int = 8,
        n_demo_bg_clusters: int = 4,
        n_target_clusters: int = 16,
        n_target_bg_clusters: int = 4,
        temp_forward: float = 0.05,
        temp_backward: float = 0.1,
        backward_share: float = 0.5,
        crf: bool = True,
        crf_iterations: int = 5,
        crf_params: dict | None = None,
        threshold: float = 0.5,
        normalise: bool = True,
        forward_over_cells: bool = False,
        min_peak: float = 0.05,
        context_radii: tuple[int, ...] | list[int] = (1, 3),
        context_weight: float = 2.0,
        area_prior: float = 1.5,
        seed: int = 0,
        device: str | None = None,
    ) -> None:
        super().__init__(backbone, backbone_kwargs, input_size, margin, device)
        for name in ("n_part_clusters", "n_rest_clusters", "n_demo_bg_clusters", "n_target_clusters",
                     "n_target_bg_clusters"):
            value = locals()[name]
            low = 1 if name in ("n_part_clusters", "n_target_clusters") else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"AffCorrsMatcher: {name} must be an int >= {low}, got {value!r}")
        for name in ("temp_forward", "temp_backward", "backward_share"):
            value = locals()[name]
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"AffCorrsMatcher: {name} must be a positive number, got {value!r}")
        radii = tuple(context_radii) if isinstance(context_radii, (list, tuple)) else (None,)
        if any(isinstance(r, bool) or not isinstance(r, int) or r < 1 for r in radii):
            raise ValueError(f"AffCorrsMatcher: context_radii must be ints >= 1 (feature cells), got {context_radii!r}")
        if not (np.isfinite(context_weight) and context_weight >= 0):
            raise ValueError(f"AffCorrsMatcher: context_weight must be a non-negative number, got {context_weight!r}")
        if not (np.isfinite(area_prior) and area_prior >= 0):
            raise ValueError(f"AffCorrsMatcher: area_prior must be a non-negative factor (0 = off), got {area_prior!r}")
        if not 0 < threshold < 1:
            raise ValueError(f"AffCorrsMatcher: threshold must lie in (0, 1), got {threshold!r}")
        self.n_part_clusters, self.n_rest_clusters = n_part_clusters, n_rest_clusters
        self.n_demo_bg_clusters = n_demo_bg_clusters
        self.n_target_clusters, self.n_target_bg_clusters = n_target_clusters, n_target_bg_clusters
        self.temp_forward, self.temp_backward = float(temp_forward), float(temp_backward)
        self.backward_share = float(backward_share)
        self.crf, self.crf_iterations = bool(crf), int(crf_iterations)
        self.crf_params = dict(crf_params or {})
        self.threshold = float(threshold)
        self.normalise, self.min_peak = bool(normalise), float(min_peak)
        self.forward_over_cells = bool(forward_over_cells)
        self.context_radii, self.context_weight = radii, float(context_weight)
        self.area_prior = float(area_prior)
        self.seed = int(seed)

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"backbone": "tiny_test", "input_size": 64}

    def config(self) -> dict[str, Any]:
        return {**super().config(), "n_part_clusters": self.n_part_clusters, "n_rest_clusters": self.n_rest_clusters,
                "n_demo_bg_clusters": self.n_demo_bg_clusters, "n_target_clusters": self.n_target_clusters,
                "n_target_bg_clusters": self.n_target_bg_clusters, "temp_forward": self.temp_forward,
                "temp_backward": self.temp_backward, "backward_share": self.backward_share, "crf": self.crf,
                "crf_iterations": self.crf_iterations, "crf_params": self.crf_params, "threshold": self.threshold,
                "normalise": self.normalise, "forward_over_cells": self.forward_over_cells, "min_peak": self.min_peak,
                "context_radii": list(self.context_radii), "context_weight": self.context_weight,
                "area_prior": self.area_prior, "seed": self.seed}

    def cell_probabilities(self, pair: PreparedPair) -> np.ndarray:
        """(h2, w2) probability that each novel cell belongs to the demo part (cyclic cluster scoring)."""
        demo_feats = context_descriptors(pair.demo_feats, pair.demo_part | pair.demo_rest, self.context_radii,
                                         self.context_weight)
        novel_feats = context_descriptors(pair.novel_feats, pair.novel_fg, self.context_radii, self.context_weight)
        C = demo_feats.shape[-1]
        demo, novel = demo_feats.reshape(-1, C), novel_feats.reshape(-1, C)
        dev = demo.device

        def m(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a.reshape(-1)).to(dev)

        Q = cosine_kmeans(demo[m(pair.demo_part)], self.n_part_clusters, seed=self.seed)
        R = cosine_kmeans(demo[m(pair.demo_rest)], self.n_rest_clusters, seed=self.seed + 1)
        G = cosine_kmeans(demo[m(pair.demo_bg)], self.n_demo_bg_clusters, seed=self.seed + 2)
        fg = m(pair.novel_fg)
        T = cosine_kmeans(novel[fg], self.n_target_clusters, seed=self.seed + 3)
        Tb = cosine_kmeans(novel[~fg], self.n_target_bg_clusters, seed=self.seed + 4)
        demo_centroids = torch.cat([Q, R, G])
        target = torch.cat([T, Tb])
        nq, nt = Q.shape[0], T.shape[0]
        sim = target @ demo_centroids.T  # (|T| + |Tb|, |Q| + |R| + |G|)
        if self.forward_over_cells:  # AffCorrs' P_ts: softmax over demo cells, mass on the part's cells
            used = m(pair.demo_part | pair.demo_rest | pair.demo_bg)
            part = m(pair.demo_part)[used]
            forward = torch.softmax(target @ demo[used].T / self.temp_forward, dim=1)[:, part].sum(dim=1)
        else:
            forward = torch.softmax(sim / self.temp_forward, dim=1)[:, :nq].sum(dim=1)
        backward_mass = torch.softmax(sim[:, :nq] / self.temp_backward, dim=0).sum(dim=1)
        backward = (backward_mass / (self.backward_share * nq / max(nt, 1))).clamp(max=1.0)
        score = (forward * backward)[:nt]  # background clusters never match
        cells = torch.zeros(novel.shape[0], device=dev)
        if nt:
            cells[fg] = score[(novel[fg] @ T.T).argmax(dim=1)]
        return cells.reshape(pair.novel_fg.shape).cpu().numpy()

    def match(self, demo_image, demo_roi_mask, novel_image, demo_object_mask=None, novel_object_mask=None,
              demo_depth=None, novel_depth=None) -> PartMatch:
        """``demo_depth`` / ``novel_depth``: only for a backbone that builds its input from the depth."""
        pair = self.prepare(demo_image, demo_roi_mask, novel_image, demo_object_mask, novel_object_mask,
                            demo_depth, novel_depth)
        cells = self.cell_probabilities(pair)
        peak = float(cells.max())
        if peak < self.min_peak:
            return self.empty(novel_image)
        if self.normalise:
            cells = cells / peak
        if self.area_prior > 0:  # the part keeps about its demo share of the object (times area_prior)
            demo_share = pair.demo_part.sum() / max(int((pair.demo_part | pair.demo_rest).sum()), 1)
            cells = rescale_to_share(cells, pair.novel_fg, min(1.0, self.area_prior * float(demo_share)))
        H, W = novel_image.shape[:2]
        prob = cells_to_image(cells, pair.novel_crop, self.backbone.patch_size, self.backbone.stride, (H, W))
        prob = np.clip(prob, 0.0, 1.0)
        if pair.novel_mask is not None:
            prob[~pair.novel_mask] = 0.0
        if self.crf:
            region = pair.novel_mask if pair.novel_mask is not None else np.ones((H, W), bool)
            rs, cs = bbox_slices(region, pad=4)
            mask = np.zeros((H, W), bool)
            marginal = np.zeros((H, W), np.float32)
            view = pair.novel_view if pair.novel_view is not None else novel_image
            mask[rs, cs], marginal[rs, cs] = dense_crf(np.ascontiguousarray(view[rs, cs]), prob[rs, cs],
                                                       self.crf_iterations, **self.crf_params)
        else:
            mask, marginal = prob >= self.threshold, prob
        if pair.novel_mask is not None:
            mask &= pair.novel_mask
        if not mask.any():
            return self.empty(novel_image)
        return PartMatch(mask, float(np.clip(peak * marginal[mask].mean(), 0.0, 1.0)))
