"""A plain-PyTorch Vision Transformer with timm's ``VisionTransformer`` layout, for prediction start-up.

``import timm`` registers every model family it knows and imports torchvision: about 2.5 s on a 2-core
machine, longer than everything else a prediction does. The ViTs semcorr runs offline are the plain
pre-norm kind (class token, absolute position embeddings, optional LayerScale), which take a page of
``torch.nn``. :class:`VisionTransformer` here has the same parameter names and forward computation as
timm's (``patch_embed.proj``, ``cls_token``, ``pos_embed``, ``blocks.{i}.norm1/attn.qkv/attn.proj/ls1.gamma/
norm2/mlp.fc1/mlp.fc2/ls2.gamma``, ``norm``), so a timm state dict loads into it strictly, and the attributes
:class:`~semcorr_plugins.backbones.vit.ViTFacetExtractor` reads (``patch_embed.patch_size``,
``patch_embed.grid_size``, ``embed_dim``, ``blocks``, ``norm_pre``, ``pos_drop``, ``num_prefix_tokens``).
``tests/test_backbones.py`` checks its facets against timm's model with the same weights.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class ViTConfig:
    """The architecture of a plain ViT: ``img_size`` the pretraining resolution (square; it fixes the
    position-embedding grid), ``patch_size``, ``embed_dim``, ``depth`` blocks of ``num_heads`` heads,
    MLP width ``mlp_ratio × embed_dim``, LayerScale ``layer_scale`` (timm's ``init_values`` not None),
    LayerNorm ``eps``."""

    img_size: int
    patch_size: int
    embed_dim: int = 384
    depth: int = 12
    num_heads: int = 6
    mlp_ratio: float = 4.0
    layer_scale: bool = False
    qkv_bias: bool = True
    eps: float = 1e-6


#: timm's names of the ViTs this module builds, with their architectures
CONFIGS: dict[str, ViTConfig] = {
    "vit_small_patch14_dinov2": ViTConfig(img_size=518, patch_size=14, layer_scale=True),
    "vit_small_patch8_224.dino": ViTConfig(img_size=224, patch_size=8),
    "vit_small_patch8_224": ViTConfig(img_size=224, patch_size=8),
}


class PatchEmbed(nn.Module):
    """The patch projection ``proj`` (a strided convolution) with timm's ``patch_size``/``grid_size``."""

    def __init__(self, img_size: int, patch_size: int, embed_dim: int) -> None:
        super().__init__()
        self.patch_size = (patch_size, patch_size)
        self.grid_size = (img_size // patch_size, img_size // patch_size)
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) → (B, h*w, C) patch tokens."""
        return self.proj(x).flatten(2).transpose(1, 2)


class LayerScale(nn.Module):
    """Per-channel scale ``x * gamma`` (CaiT / DINOv2)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Attention(nn.Module):
    """Multi-head self-attention with one ``qkv`` projection (q | k | v, heads concatenated) and ``proj``."""

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"Attention: embed_dim {dim} must be divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, C) → (B, N, C)."""
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, C // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (B, heads, N, C / heads)
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class Mlp(nn.Module):
    """``fc2(GELU(fc1(x)))``."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block: ``x + ls1(attn(norm1(x)))``, then ``x + ls2(mlp(norm2(x)))``."""

    def __init__(self, cfg: ViTConfig) -> None:
        super().__init__()
        dim = cfg.embed_dim
        self.norm1 = nn.LayerNorm(dim, eps=cfg.eps)
        self.attn = Attention(dim, cfg.num_heads, cfg.qkv_bias)
        self.ls1 = LayerScale(dim) if cfg.layer_scale else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=cfg.eps)
        self.mlp = Mlp(dim, int(dim * cfg.mlp_ratio))
        self.ls2 = LayerScale(dim) if cfg.layer_scale else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class VisionTransformer(nn.Module):
    """A plain ViT (class token, absolute position embeddings, no head) with timm's parameter names.

    ``forward`` (B, 3, H, W) normalised images at the pretraining size → (B, 1 + h*w, C) final tokens
    (after ``norm``); other sizes and strides go through
    :class:`~semcorr_plugins.backbones.vit.ViTFacetExtractor`, which reads the blocks directly."""

    num_prefix_tokens = 1
    no_embed_class = False

    def __init__(self, cfg: ViTConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed_dim = cfg.embed_dim
        self.patch_embed = PatchEmbed(cfg.img_size, cfg.patch_size, cfg.embed_dim)
        grid = self.patch_embed.grid_size
        self.cls_token = nn.Parameter(torch.zeros(1, 1, cfg.embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + grid[0] * grid[1], cfg.embed_dim))
        self.pos_drop = nn.Identity()
        self.norm_pre = nn.Identity()
        self.blocks = nn.Sequential(*(Block(cfg) for _ in range(cfg.depth)))
        self.norm = nn.LayerNorm(cfg.embed_dim, eps=cfg.eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.patch_embed(x)
        cls = self.cls_token.expand(x.shape[0], -1, -1)
        tokens = torch.cat([cls, tokens], dim=1) + self.pos_embed
        return self.norm(self.blocks(self.norm_pre(self.pos_drop(tokens))))


def create_vit(name: str, empty: bool = False) -> VisionTransformer:
    """The ViT of timm name ``name`` (a key of :data:`CONFIGS`), randomly initialised, or with
    ``empty=True`` on the meta device (no memory, no init cost) for ``load_state_dict(assign=True)``."""
    if name not in CONFIGS:
        raise ValueError(f"create_vit: no plain ViT named {name!r}; known: {', '.join(CONFIGS)}")
    if empty:
        with torch.device("meta"):
            return VisionTransformer(CONFIGS[name])
    return VisionTransformer(CONFIGS[name])


__all__ = ["CONFIGS", "VisionTransformer", "ViTConfig", "create_vit"]
