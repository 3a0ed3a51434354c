"""Behavioural contract checks for ``semcorr.backbones`` plugins, and hand-annotated keypoint images.

:func:`check_backbone` runs on any :class:`~semcorr.contracts.Backbone` instance (cheap: a few small
images); given the factory it was built with, it also builds more instances to check determinism across
instances and that ``config()`` tells apart every setting that changes the features (the feature cache
is keyed by it). :func:`keypoint_images` loads test photos that ship with scikit-image / matplotlib together with
part keypoints annotated by hand, for semantic checks and ``benchmarks/backbone_layers.py``.
"""

from __future__ import annotations

import enum
import inspect
import itertools
import json
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from semcorr.contracts.backbone import Backbone


def _sizes(backbone: Backbone) -> list[tuple[int, int]]:
    """Two non-square image sizes that are not multiples of the patch size or the stride."""
    p, s = backbone.patch_size, backbone.stride
    first = (p + 3 * s + max(1, s // 2), p + 5 * s + 1)
    second = (p + 4 * s + 1, p + 2 * s + max(1, s - 1))
    return [(h + (h % p == 0), w + (w % p == 0)) for h, w in (first, second)]


def check_backbone(
    backbone: Backbone, factory: Callable[..., Backbone] | None = None, kwargs: Mapping[str, Any] | None = None
) -> None:
    """Assert the behaviour the :class:`Backbone` contract promises. Raises ``AssertionError``.

    With ``factory`` (the plugin's class or factory function) and ``kwargs`` (the arguments ``backbone``
    was built with), also: a second instance built with the same arguments gives the same features and
    the same ``config()``, and every variant of the arguments (:func:`config_variants`) that changes the
    features changes ``config()`` too. ``semcorr plugins check`` and :func:`semcorr.testing.check_plugin`
    pass both.
    """
    name = type(backbone).__name__
    assert isinstance(backbone, Backbone), f"{name} is not a semcorr Backbone"
    C = backbone.feature_dim
    _config_key(backbone, name)  # must be JSON-serialisable (cache keys)
    was_training = backbone.training
    backbone.eval()
    try:
        generator = torch.Generator().manual_seed(0)
        device = _device_of(backbone)
        for H, W in _sizes(backbone):
            images = torch.rand(2, backbone.in_channels, H, W, generator=generator).to(device)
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
            assert torch.allclose(feats, again, atol=1e-5 * scale, rtol=0), (
                f"{name}: not deterministic in eval mode: the same images gave different features twice"
            )
            assert torch.allclose(single, feats[1:], atol=1e-4 * scale, rtol=0), (
                f"{name}: image 1's features change when computed in a batch (batch dependence)"
            )
            spread = (feats[0] - feats[1]).abs().max()
            assert spread > 1e-4 * scale, f"{name}: features do not depend on the image"
        # runs under inference_mode too and needs no gradient-carrying input
        with torch.inference_mode():
            out = backbone(torch.rand(1, backbone.in_channels, *_sizes(backbone)[0], generator=generator).to(device))
        assert out.shape[1] == C, f"{name}: inference_mode output has {out.shape[1]} channels, expected {C}"
        _check_input_image(backbone, name)
        if factory is not None:
            _check_instances(backbone, factory, dict(kwargs or {}), name)
    finally:
        backbone.train(was_training)


def _check_input_image(backbone: Backbone, name: str) -> None:
    """``input_image`` of a small frame (a tilted plane at about 0.8 m) is (H, W, in_channels) uint8."""
    from semcorr.types import Intrinsics

    h, w = 24, 32
    color = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = (0.8 + 0.002 * np.arange(w, dtype=np.float32))[None, :].repeat(h, axis=0)
    intrinsics = Intrinsics(40.0, 40.0, w / 2, h / 2, w, h)
    image = backbone.input_image(color.copy(), depth, intrinsics) if backbone.needs_depth \
        else backbone.input_image(color.copy())
    assert isinstance(image, np.ndarray) and image.dtype == np.uint8, (
        f"{name}: input_image must return a uint8 array, got {type(image).__name__} {getattr(image, 'dtype', '')}")
    assert image.shape == (h, w, backbone.in_channels), (
        f"{name}: input_image of a {h}×{w} frame is {image.shape}, expected ({h}, {w}, {backbone.in_channels})")


# --------------------------------------------------------------------- determinism and config() coverage
@dataclass(frozen=True)
class Variant:
    """Settings to try instead of the tested ones: ``candidates`` are keyword-argument overrides, tried in
    order until one builds (an automatic variant that builds in no form is skipped; a declared one must
    build)."""

    label: str
    candidates: tuple[dict[str, Any], ...]
    declared: bool


def _device_of(backbone: Backbone) -> torch.device:
    tensors = itertools.chain(backbone.parameters(), backbone.buffers())
    return next((t.device for t in tensors), torch.device("cpu"))


def _config_key(backbone: Backbone, name: str) -> str:
    """``config()`` as the feature cache serialises it (sorted JSON)."""
    config = backbone.config()
    try:
        return json.dumps(config, sort_keys=True)
    except TypeError as exc:
        raise AssertionError(f"{name}: config() must be JSON-serialisable (it keys the feature cache): {exc}") from None


def _features(backbone: Backbone, images: torch.Tensor) -> torch.Tensor:
    backbone.eval()
    with torch.no_grad():
        return backbone(images.to(_device_of(backbone))).float().cpu()


def _differ(a: torch.Tensor, b: torch.Tensor, tolerance: float) -> bool:
    if a.shape != b.shape:
        return True
    scale = max(float(a.abs().max()), float(b.abs().max())) + 1e-6
    return not torch.allclose(a, b, atol=tolerance * scale, rtol=0)


def _parameters(factory: Callable[..., Any]) -> list[inspect.Parameter]:
    try:
        signature = inspect.signature(factory, eval_str=True)
    except Exception:  # noqa: BLE001 - unresolvable annotations: fall back to the raw ones
        try:
            signature = inspect.signature(factory)
        except (TypeError, ValueError):
            return []
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return [p for p in signature.parameters.values() if p.kind in kinds]


def _alternatives(value: Any, annotation: Any) -> list[Any]:
    """Cheap other values of one argument: numbers nudged, other members of a ``Literal`` or ``Enum``.
    Flags, strings and objects are left alone (they may mean a download or a file): declare those."""
    if typing.get_origin(annotation) is typing.Literal:
        return [v for v in typing.get_args(annotation) if v != value]
    if isinstance(value, enum.Enum):
        return [m for m in type(value) if m is not value]
    if isinstance(value, bool):
        return []
    if isinstance(value, int):
        return [value + 1, value - 1]
    if isinstance(value, float):
        return [value * 2, value / 2] if value else [0.5, -0.5]
    return []


def config_variants(factory: Callable[..., Any], kwargs: Mapping[str, Any] | None = None) -> list[Variant]:
    """The variants the suite builds to check ``config()`` coverage: every entry of the factory's
    ``contract_variants()`` (declared), then one per numeric / ``Literal`` / ``Enum`` argument of its
    signature that no declared variant sets (automatic: ``n + 1`` or else ``n - 1``, ``x * 2`` or else
    ``x / 2``, another allowed value)."""
    kwargs = dict(kwargs or {})
    declared = getattr(factory, "contract_variants", None)
    entries = declared() if callable(declared) else list(declared or [])
    variants = []
    for entry in entries:
        if not isinstance(entry, Mapping) or not entry:
            raise AssertionError(f"contract_variants() must return a list of non-empty kwargs dicts, got {entry!r}")
        label = ", ".join(f"{k}={v!r}" for k, v in entry.items())
        variants.append(Variant(label, (dict(entry),), True))
    covered = {k for entry in entries for k in entry}
    for param in _parameters(factory):
        if param.name in covered:
            continue
        value = kwargs.get(param.name, param.default)
        if value is inspect.Parameter.empty:
            continue
        options = tuple({param.name: v} for v in _alternatives(value, param.annotation))
        if options:
            variants.append(Variant(param.name, options, False))
    return variants


def _check_instances(backbone: Backbone, factory: Callable[..., Backbone], kwargs: dict[str, Any], name: str) -> None:
    shown = ", ".join(f"{k}={v!r}" for k, v in kwargs.items()) or "no arguments"
    H, W = _sizes(backbone)[0]
    images = torch.rand(2, backbone.in_channels, H, W, generator=torch.Generator().manual_seed(1))
    reference = _features(backbone, images)
    reference_key = _config_key(backbone, name)

    try:
        twin = factory(**kwargs).to(_device_of(backbone))
    except Exception as exc:  # noqa: BLE001 - reported as a contract failure
        raise AssertionError(f"{name}: building a second instance ({shown}) fails: {type(exc).__name__}: {exc}") from exc
    twin_feats = _features(twin, images)
    if _differ(twin_feats, reference, 1e-5):
        gap = (twin_feats - reference).abs().max() if twin_feats.shape == reference.shape else "shape"
        raise AssertionError(
            f"{name}: two instances built with the same arguments ({shown}) give different features for the same "
            f"images (largest difference {gap}). Make construction deterministic: draw random weights from a "
            f"seeded generator (torch.Generator().manual_seed(seed), with the seed a constructor argument in "
            f"config()) or load fixed weights."
        )
    twin_key = _config_key(twin, name)
    assert twin_key == reference_key, (
        f"{name}: two instances built with the same arguments ({shown}) report different config(): "
        f"{reference_key} vs {twin_key}. config() keys the feature cache, so it must hold the settings only "
        f"(no object ids, temporary paths or times), or the cache never hits."
    )
    del twin

    for variant in config_variants(factory, kwargs):
        built = None
        for overrides in variant.candidates:
            try:
                other = factory(**{**kwargs, **overrides}).to(_device_of(backbone))
                built = (overrides, other, _features(other, images))
                break
            except Exception as exc:  # noqa: BLE001 - an automatic guess may simply be invalid
                if variant.declared:
                    raise AssertionError(
                        f"{name}: its contract_variants() entry {overrides} does not build or run on {H}×{W} "
                        f"images: {type(exc).__name__}: {exc}"
                    ) from exc
        if built is None:
            continue
        overrides, other, feats = built
        if not _differ(feats, reference, 1e-4):
            continue  # this setting does not change the output: config() may leave it out
        if _config_key(other, name) == reference_key:
            keys = list(overrides)
            was = ", ".join(f"{k}={_setting(factory, kwargs, k)}" for k in keys)
            now = ", ".join(f"{k}={v!r}" for k, v in overrides.items())
            example = ", ".join(f'"{k}": self.{k}' for k in keys)
            raise AssertionError(
                f"{name}: built with {now} instead of {was}, it gives different features but the same "
                f"config() {reference_key}. config() keys the feature cache (semcorr.perception.features), "
                f"so the cache would return one setting's features for the other. Add "
                f"{' and '.join(repr(k) for k in keys)} to config(), e.g. "
                f"`def config(self): return {{**super().config(), {example}}}`."
            )
        del other


def _setting(factory: Callable[..., Any], kwargs: Mapping[str, Any], key: str) -> str:
    """How argument ``key`` was set for the tested instance, for messages."""
    if key in kwargs:
        return repr(kwargs[key])
    for param in _parameters(factory):
        if param.name == key and param.default is not inspect.Parameter.empty:
            return repr(param.default)
    return "(its default)"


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
