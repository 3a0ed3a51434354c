"""Behavioural contract checks for ``semcorr.backbones`` plugins, and hand-annotated keypoint images.

:func:`check_backbone` runs on any :class:`~semcorr.contracts.Backbone` instance (cheap: a few small
images). :func:`keypoint_images` loads test photos that ship with scikit-image / matplotlib together with
part keypoints annotated by hand, for semantic checks and ``benchmarks/backbone_layers.py``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch

from semcorr.contracts.backbone import Backbone


def _sizes(backbone: Backbone) -> list[tuple[int, int]]:
    """Two non-square image sizes that are not multiples of the patch size or the stride."""
    p, s = backbone.patch_size, backbone.stride
    first = (p + 3 * s + max(1, s // 2), p + 5 * s + 1)
    second = (p + 4 * s + 1, p + 2 * s + max(1, s - 1))
    return [(h + (h % p == 0), w + (w % p == 0)) for h, w in (first, second)]


def check_backbone(backbone: Backbone) -> None:
    """Assert the behaviour the :class:`Backbone` contract promises. Raises ``AssertionError``."""
    name = type(backbone).__name__
    assert isinstance(backbone, Backbone), f"{name} is not a semcorr Backbone"
    C = backbone.feature_dim
    json.dumps(backbone.config())  # must be JSON-serialisable (cache keys)
    was_training = backbone.training
    backbone.eval()
    try:
        generator = torch.Generator().manual_seed(0)
        device = next((p.device for p in backbone.parameters()), torch.device("cpu"))
        for H, W in _sizes(backbone):
            images = torch.rand(2, 3, H, W, generator=generator).to(device)
            before = images.clone()
            with torch.no_grad():
                feats = backbone(images)
            expected = (2, C, *backbone.grid_size(H, W))
            assert isinstance(feats, torch.Tensor), f"{name}: forward returned {type(feats).__name__}"
            assert tuple(feats.shape) == expected, (
                f"{name}: {H}×{W} images gave {tuple(feats.shape)}, expected {expected}"
            )
            assert feats.is_floating_point(), f"{name}: features have dtype {feats.dtype}"
            assert torch.isfinite(feats).all(), f"{name}: non-finite features for {H}×{W} images"
            assert torch.equal(images, before), f"{name}: forward modified its input in place"
            rows, cols = backbone.cell_centres(H, W)
            assert (len(rows), len(cols)) == expected[2:], f"{name}: cell_centres disagree with grid_size"
            assert float(rows[-1]) <= H and float(cols[-1]) <= W, f"{name}: cell centres outside the image"
            with torch.no_grad():
                again = backbone(images)
                single = backbone(images[1:])
            scale = float(feats.abs().max()) + 1e-6
            assert torch.allclose(feats, again, atol=1e-5 * scale, rtol=0), f"{name}: not deterministic in eval mode"
            assert torch.allclose(single, feats[1:], atol=1e-4 * scale, rtol=0), (
                f"{name}: image 1's features change when computed in a batch (batch dependence)"
            )
            spread = (feats[0] - feats[1]).abs().max()
            assert spread > 1e-4 * scale, f"{name}: features do not depend on the image"
        # runs under inference_mode too and needs no gradient-carrying input
        with torch.inference_mode():
            out = backbone(torch.rand(1, 3, *_sizes(backbone)[0], generator=generator).to(device))
        assert out.shape[1] == C, f"{name}: inference_mode output has {out.shape[1]} channels, expected {C}"
    finally:
        backbone.train(was_training)


# --------------------------------------------------------------------- annotated keypoint images
@dataclass(frozen=True)
class KeypointImage:
    """An RGB image (H, W, 3) uint8 with named part keypoints as continuous (row, col) pixels."""

    name: str
    category: str
    image: np.ndarray
    keypoints: dict[str, tuple[float, float]]


#: name → (category, loader, square crop box (col0, row0, col1, row1), {part: (col, row)} in the full image),
#: annotated by hand on 4× zoomed crops. "left"/"right" are image sides (all faces are frontal).
_ANNOTATIONS = {
    "astronaut": ("human", "skimage:astronaut", (124, 40, 324, 240), {
        "left_eye": (204, 101), "right_eye": (246, 102), "nose": (226, 126), "mouth": (224, 145), "chin": (224, 176),
        "left_mouth_corner": (200, 141), "right_mouth_corner": (251, 139),
    }),
    "grace_hopper": ("human", "mpl:grace_hopper.jpg", (150, 120, 390, 360), {
        "left_eye": (221, 189), "right_eye": (304, 186), "nose": (270, 246), "mouth": (270, 276), "chin": (260, 326),
        "left_mouth_corner": (230, 279), "right_mouth_corner": (304, 276),
    }),
    "chelsea": ("cat", "skimage:chelsea", (90, 0, 390, 300), {
        "left_eye": (172, 115), "right_eye": (315, 130), "nose": (260, 245),
    }),
}


def _load(source: str) -> np.ndarray:
    kind, _, what = source.partition(":")
    if kind == "skimage":
        import skimage.data

        return np.asarray(getattr(skimage.data, what)())
    import matplotlib.cbook
    from PIL import Image

    with Image.open(matplotlib.cbook.get_sample_data(what)) as img:
        return np.asarray(img.convert("RGB"))


def keypoint_images(
    size: int = 224, names: tuple[str, ...] = ("astronaut", "grace_hopper", "chelsea")
) -> list[KeypointImage]:
    """Hand-annotated face crops resized to ``size × size``: two human faces and a cat's.

    Needs scikit-image (test extra) and matplotlib. Keypoints are scaled with the crop.
    """
    from PIL import Image

    out = []
    for name in names:
        category, source, (c0, r0, c1, r1), points = _ANNOTATIONS[name]
        crop = Image.fromarray(_load(source)).crop((c0, r0, c1, r1)).resize((size, size), Image.BICUBIC)
        sx, sy = size / (c1 - c0), size / (r1 - r0)
        kps = {part: ((row - r0 + 0.5) * sy, (col - c0 + 0.5) * sx) for part, (col, row) in points.items()}
        out.append(KeypointImage(name, category, np.asarray(crop), kps))
    return out


def image_tensor(images: list[np.ndarray]) -> torch.Tensor:
    """(H, W, 3) uint8 arrays of one size → (B, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0


def descriptors_at(feats: torch.Tensor, backbone: Backbone, height: int, width: int,
                   points: list[tuple[float, float]]) -> torch.Tensor:
    """(C, h, w) features → (K, C) descriptors of the cells whose centres are nearest to ``points``
    (continuous (row, col) pixels of a ``height × width`` image)."""
    rows, cols = backbone.cell_centres(height, width)
    r = torch.tensor([p[0] for p in points]).sub(rows[:, None]).abs().argmin(0)
    c = torch.tensor([p[1] for p in points]).sub(cols[:, None]).abs().argmin(0)
    return feats[:, r.to(feats.device), c.to(feats.device)].T


def transfer_keypoints(feats_a: torch.Tensor, feats_b: torch.Tensor, backbone: Backbone, size: tuple[int, int],
                       points_a: list[tuple[float, float]]) -> torch.Tensor:
    """Nearest-neighbour (cosine) transfer of ``points_a`` from image A to B; both (C, h, w) grids of
    ``size`` = (H, W) images. Returns (K, 2) predicted (row, col) pixels in B (cell centres)."""
    desc = torch.nn.functional.normalize(descriptors_at(feats_a, backbone, *size, points_a), dim=1)
    grid = torch.nn.functional.normalize(feats_b.flatten(1), dim=0)  # (C, h*w)
    best = (desc @ grid).argmax(1).cpu()
    rows, cols = backbone.cell_centres(*size)
    w = len(cols)
    return torch.stack([rows[best // w], cols[best % w]], dim=1)
