"""Mutual-nearest-neighbour part matcher: the plain baseline for :mod:`.affcorrs`.

Same cropping and backbone handling as AffCorrs. Each novel object cell is matched (cosine) to its nearest
demo cell over the demo object (the whole demo crop when no demo object mask is given); it is selected when
that neighbour lies in the demo part and, with ``mutual=True``, when the part cell's own nearest novel cell
is within ``mutual_radius`` cells of it. Selected cells are resampled to pixels (bilinear, ≥ 0.5), restricted
to the novel object mask. No clustering, no CRF. Empty result → ``PartMatch(empty mask, 0.0)``.
``score`` = mean cosine similarity of the selected cells to their neighbours, clipped to [0, 1].
"""

from __future__ import annotations

from typing import Any

import torch

from semcorr.types import PartMatch
from semcorr_plugins.part_matchers.affcorrs import BackboneMatcherBase, cells_to_image


class NearestNeighborMatcher(BackboneMatcherBase):
    """Baseline: forward nearest neighbour into the demo part, optionally confirmed by the backward match."""

    def __init__(self, backbone: str = "dinov2_vits14", backbone_kwargs: dict | None = None, input_size: int = 224,
                 margin: float = 0.15, mutual: bool = True, mutual_radius: int = 1, device: str | None = None) -> None:
        super().__init__(backbone, backbone_kwargs, input_size, margin, device)
        if isinstance(mutual_radius, bool) or not isinstance(mutual_radius, int) or mutual_radius < 0:
            raise ValueError(f"NearestNeighborMatcher: mutual_radius must be an int >= 0 (cells), got {mutual_radius!r}")
        self.mutual, self.mutual_radius = bool(mutual), mutual_radius

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"backbone": "tiny_test", "input_size": 64}

    def config(self) -> dict[str, Any]:
        return {**super().config(), "mutual": self.mutual, "mutual_radius": self.mutual_radius}

    def match(self, demo_image, demo_roi_mask, novel_image, demo_object_mask=None, novel_object_mask=None,
              demo_depth=None, novel_depth=None) -> PartMatch:
        """``demo_depth`` / ``novel_depth``: only for a backbone that builds its input from the depth."""
        pair = self.prepare(demo_image, demo_roi_mask, novel_image, demo_object_mask, novel_object_mask,
                            demo_depth, novel_depth)
        C = pair.demo_feats.shape[-1]
        h2, w2 = pair.novel_fg.shape
        demo, novel = pair.demo_feats.reshape(-1, C), pair.novel_feats.reshape(-1, C)
        dev = demo.device
        demo_ok = torch.from_numpy((pair.demo_part | pair.demo_rest).reshape(-1)).to(dev)
        is_part = torch.from_numpy(pair.demo_part.reshape(-1)).to(dev)
        fg = torch.from_numpy(pair.novel_fg.reshape(-1)).to(dev)
        sim = novel @ demo.T  # (h2*w2, h1*w1)
        sim = sim.masked_fill(~demo_ok[None], -2.0).masked_fill(~fg[:, None], -2.0)
        best_sim, nn_demo = sim.max(dim=1)
        chosen = fg & is_part[nn_demo]
        if self.mutual:
            nn_novel = sim.argmax(dim=0)  # each demo cell's nearest novel cell
            back = nn_novel[nn_demo]
            rows, cols = torch.arange(h2 * w2, device=dev) // w2, torch.arange(h2 * w2, device=dev) % w2
            dist = torch.maximum((back // w2 - rows).abs(), (back % w2 - cols).abs())
            chosen &= dist <= self.mutual_radius
        cells = chosen.float().reshape(h2, w2).cpu().numpy()
        H, W = novel_image.shape[:2]
        mask = cells_to_image(cells, pair.novel_crop, self.backbone.patch_size, self.backbone.stride, (H, W)) >= 0.5
        if pair.novel_mask is not None:
            mask &= pair.novel_mask
        if not mask.any():
            return self.empty(novel_image)
        score = float(best_sim[chosen].mean().clamp(0.0, 1.0)) if chosen.any() else 0.0
        return PartMatch(mask, score)
