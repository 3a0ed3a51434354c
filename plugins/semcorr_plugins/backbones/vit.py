"""Dense descriptors from a timm ``VisionTransformer``: one block's "key"/"query"/"value" facet or token.

Shared by the DINO ViT-S/8 and DINOv2 ViT-S/14 plugins. Following the correspondence literature
(Amir et al., "Deep ViT Features as Dense Visual Descriptors"), the patch-embedding convolution may run
with a stride smaller than the patch size (overlapping patches, a denser grid); the position embeddings
are then interpolated (bicubic) to the new grid. Only the blocks up to the chosen one are evaluated.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from semcorr.contracts.backbone import Backbone

FACETS = ("key", "query", "value", "token")


class MissingWeightsError(FileNotFoundError):
    """Pretrained weights are not available on this machine (the message says how to get them)."""


def validate_images(images: Any, patch_size: int, who: str) -> None:
    """Raise ``ValueError`` unless ``images`` is a float (B, 3, H, W) tensor in [0, 1] with H, W ≥ patch."""
    if not isinstance(images, torch.Tensor):
        raise ValueError(f"{who}: images must be a torch.Tensor (B, 3, H, W), got {type(images).__name__}")
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"{who}: images must have shape (B, 3, H, W) RGB, got {tuple(images.shape)}")
    if not images.is_floating_point():
        raise ValueError(
            f"{who}: images must be float RGB in [0, 1], got dtype {images.dtype}; "
            "convert uint8 images with images.float() / 255"
        )
    if images.shape[2] < patch_size or images.shape[3] < patch_size:
        raise ValueError(
            f"{who}: images are {images.shape[2]}×{images.shape[3]} pixels, smaller than one "
            f"{patch_size}×{patch_size} patch; resize them up"
        )
    if images.numel() and (images.min() < -1e-3 or images.max() > 1.0 + 1e-3):
        raise ValueError(
            f"{who}: image values must lie in [0, 1] (got [{float(images.min()):.3g}, "
            f"{float(images.max()):.3g}]); pass unnormalised RGB / 255 — the backbone normalises itself"
        )


def check_layer_facet(layer: int, facet: str, depth: int, who: str) -> None:
    """Raise ``ValueError`` for a layer outside ``[0, depth)`` or an unknown facet."""
    if isinstance(layer, bool) or not isinstance(layer, int) or not 0 <= layer < depth:
        raise ValueError(f"{who}: layer must be an int in [0, {depth - 1}] (0-based block index), got {layer!r}")
    if facet not in FACETS:
        raise ValueError(f"{who}: facet must be one of {', '.join(FACETS)}, got {facet!r}")


def check_stride(stride: int, patch_size: int, who: str) -> None:
    if isinstance(stride, bool) or not isinstance(stride, int) or not 1 <= stride <= patch_size:
        raise ValueError(f"{who}: stride must be an int in [1, {patch_size}] (patch size), got {stride!r}")


def interpolate_pos_embed(
    patch_pos: torch.Tensor, old_grid: tuple[int, int], new_grid: tuple[int, int]
) -> torch.Tensor:
    """Resample patch position embeddings (1, gh*gw, C) on ``old_grid`` to (1, h*w, C) on ``new_grid``.

    Bicubic, ``align_corners=False``, no antialiasing (as DINO/DINOv2 and their ONNX export do).
    """
    if tuple(old_grid) == tuple(new_grid):
        return patch_pos
    dim = patch_pos.shape[-1]
    grid = patch_pos.reshape(1, old_grid[0], old_grid[1], dim).permute(0, 3, 1, 2)
    grid = F.interpolate(grid.float(), size=tuple(new_grid), mode="bicubic", align_corners=False)
    return grid.to(patch_pos.dtype).permute(0, 2, 3, 1).reshape(1, new_grid[0] * new_grid[1], dim)


class ViTFacetExtractor(nn.Module):
    """Runs a timm ``VisionTransformer`` (class token, absolute position embeddings) with a chosen
    patch-embedding stride and returns per-patch descriptors of chosen blocks and facets.

    ``facet``: "key"/"query"/"value" — that projection of block ``layer``'s attention input (all heads
    concatenated, C = embed dim); "token" — the block's output tokens. The class token is dropped.
    """

    def __init__(self, vit: nn.Module, stride: int) -> None:
        super().__init__()
        if getattr(vit, "num_prefix_tokens", 1) != 1 or getattr(vit, "no_embed_class", False) or vit.cls_token is None:
            raise ValueError("ViTFacetExtractor supports ViTs with exactly one class token and no registers")
        self.vit = vit
        self.patch_size = int(vit.patch_embed.patch_size[0])
        self.stride = int(stride)
        self.embed_dim = int(vit.embed_dim)
        self.depth = len(vit.blocks)
        self.pos_grid = tuple(int(g) for g in vit.patch_embed.grid_size)

    def grid_size(self, height: int, width: int) -> tuple[int, int]:
        return ((height - self.patch_size) // self.stride + 1, (width - self.patch_size) // self.stride + 1)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised (B, 3, H, W) → tokens (B, 1 + h*w, C) with class token and position embeddings."""
        proj = self.vit.patch_embed.proj
        patches = F.conv2d(x, proj.weight, proj.bias, stride=self.stride)  # (B, C, h, w)
        h, w = patches.shape[-2:]
        patches = patches.flatten(2).transpose(1, 2)  # (B, h*w, C)
        pos = self.vit.pos_embed
        patch_pos = interpolate_pos_embed(pos[:, 1:], self.pos_grid, (h, w))
        cls = (self.vit.cls_token + pos[:, :1]).expand(x.shape[0], -1, -1)
        tokens = torch.cat([cls, patches + patch_pos], dim=1)
        return self.vit.norm_pre(self.vit.pos_drop(tokens))

    def forward_facets(
        self, x: torch.Tensor, wanted: Iterable[tuple[int, str]]
    ) -> dict[tuple[int, str], torch.Tensor]:
        """Normalised (B, 3, H, W) → {(layer, facet): (B, C, h, w)} for every requested pair."""
        wanted = set(wanted)
        if not wanted:
            return {}
        for layer, facet in wanted:
            check_layer_facet(layer, facet, self.depth, type(self).__name__)
        h, w = self.grid_size(x.shape[-2], x.shape[-1])
        last = max(layer for layer, _ in wanted)
        tokens = self.embed(x)
        out: dict[tuple[int, str], torch.Tensor] = {}
        for index, block in enumerate(self.vit.blocks[: last + 1]):
            facets = [f for (layer, f) in wanted if layer == index and f != "token"]
            if facets:
                qkv = block.attn.qkv(block.norm1(tokens))  # (B, N, 3C): q | k | v, heads concatenated
                q, k, v = qkv.chunk(3, dim=-1)
                named = {"query": q, "key": k, "value": v}
                for facet in facets:
                    out[(index, facet)] = named[facet]
                if index == last and (index, "token") not in wanted:
                    break  # the rest of the last block is not needed
            tokens = block(tokens)
            if (index, "token") in wanted:
                out[(index, "token")] = tokens
        return {
            key: value[:, 1:].reshape(value.shape[0], h, w, value.shape[-1]).permute(0, 3, 1, 2).contiguous()
            for key, value in out.items()
        }

    def forward(self, x: torch.Tensor, layer: int, facet: str) -> torch.Tensor:
        return self.forward_facets(x, [(layer, facet)])[(layer, facet)]


def file_weights_id(path: str | os.PathLike[str]) -> str:
    """The feature-cache identity of a weights file: its name and the start of its content's SHA-256, so two
    different files of the same name never share cached features."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return f"file:{Path(path).name}:{digest.hexdigest()[:12]}"


def read_state_dict(path: str | os.PathLike, who: str) -> dict[str, torch.Tensor]:
    """Load a state dict from ``.safetensors`` or a torch checkpoint (``weights_only``), unwrapping the
    usual containers (``state_dict``/``model``/``teacher``) and ``module.``/``backbone.`` prefixes."""
    path = Path(path)
    if not path.is_file():
        raise MissingWeightsError(f"{who}: weights file {str(path)!r} does not exist; pass weights= a state-dict path")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state: Any = load_file(str(path))
    else:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - re-raised with the file name
            raise ValueError(f"{who}: cannot read weights file {str(path)!r} as a torch state dict: {exc}") from exc
    for key in ("state_dict", "model", "teacher"):
        if isinstance(state, Mapping) and key in state and isinstance(state[key], Mapping):
            state = state[key]
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{who}: weights file {str(path)!r} does not hold a state dict of tensors")
    cleaned = {}
    for key, value in state.items():
        for prefix in ("module.", "backbone."):
            if key.startswith(prefix):
                key = key[len(prefix):]
        if not key.startswith("head."):
            cleaned[key] = value
    return cleaned


def create_timm_vit(name: str, empty: bool = False) -> nn.Module:
    """``timm.create_model(name, pretrained=False, num_classes=0)``; ``empty=True`` builds it on the meta
    device (no init cost) for :func:`load_strict` to fill."""
    import timm

    if empty:
        with torch.device("meta"):
            return timm.create_model(name, pretrained=False, num_classes=0)
    return timm.create_model(name, pretrained=False, num_classes=0)


def load_strict(model: nn.Module, state: Mapping[str, torch.Tensor], source: str, who: str) -> None:
    """``load_state_dict(strict=True, assign=True)`` with a ValueError naming the file and the mismatching
    keys. ``assign`` lets ``model`` be an empty (meta-device) model from :func:`create_timm_vit`."""
    try:
        model.load_state_dict(state, strict=True, assign=True)
    except RuntimeError as exc:
        raise ValueError(
            f"{who}: weights in {source} do not fit {type(model).__name__} "
            f"(expected a timm state dict of the same architecture): {str(exc)[:800]}"
        ) from exc


class ViTBackbone(Backbone):
    """Common ``Backbone`` body for timm ViTs: normalise, extract (layer, facet) on the strided grid."""

    def __init__(self, vit: nn.Module, layer: int, facet: str, stride: int) -> None:
        super().__init__()
        who = type(self).__name__
        patch = int(vit.patch_embed.patch_size[0])
        check_stride(stride, patch, who)
        check_layer_facet(layer, facet, len(vit.blocks), who)
        vit.eval().requires_grad_(False)
        self.extractor = ViTFacetExtractor(vit, stride)
        self.layer = layer
        self.facet = facet
        self.feature_dim = self.extractor.embed_dim
        self.patch_size = patch
        self.stride = stride
        self.eval()

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) RGB in [0, 1] → (B, feature_dim, h, w), ``(h, w) == grid_size(H, W)``."""
        validate_images(images, self.patch_size, type(self).__name__)
        return self.extractor(self.normalise(images), self.layer, self.facet)

    def forward_facets(
        self, images: torch.Tensor, wanted: Iterable[tuple[int, str]]
    ) -> dict[tuple[int, str], torch.Tensor]:
        """Several (layer, facet) descriptor grids from one pass: {(layer, facet): (B, C, h, w)}."""
        validate_images(images, self.patch_size, type(self).__name__)
        return self.extractor.forward_facets(self.normalise(images), wanted)

    def config(self) -> dict[str, Any]:
        return {**super().config(), "layer": self.layer, "facet": self.facet}

    @classmethod
    def contract_variants(cls) -> list[dict[str, Any]]:
        """Every other facet: the contract suite checks that ``config()`` tells them apart."""
        import inspect

        default = cls.contract_test_kwargs().get("facet", inspect.signature(cls).parameters["facet"].default)
        return [{"facet": f} for f in FACETS if f != default]
