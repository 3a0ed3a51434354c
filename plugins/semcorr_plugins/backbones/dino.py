"""DINO ViT-S/8 — the paper's backbone (timm ``vit_small_patch8_224.dino``).

Its weights are not available offline: pass ``weights=PATH`` (a timm/DINO state dict, ``.safetensors``
or torch file), or have them in the Hugging Face hub cache (read without network), or allow one
download with ``download=True``. ``dinov2_vits14`` is the backbone that works offline.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from semcorr_plugins.backbones.vit import (
    MissingWeightsError,
    ViTBackbone,
    create_timm_vit,
    file_weights_id,
    load_strict,
    read_state_dict,
)

TIMM_NAME = "vit_small_patch8_224.dino"
HF_REPO = "timm/vit_small_patch8_224.dino"
HF_FILES = ("model.safetensors", "pytorch_model.bin")


def hub_cached_weights() -> Path | None:
    """The timm hub checkpoint from the local Hugging Face cache, or None (never touches the network)."""
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:  # pragma: no cover - timm depends on huggingface_hub
        return None
    for filename in HF_FILES:
        found = try_to_load_from_cache(HF_REPO, filename)
        if isinstance(found, str) and Path(found).is_file():
            return Path(found)
    return None


class DinoViTS8(ViTBackbone):
    """DINO ViT-S/8 descriptors (C = 384, patch 8) as in Amir et al. and AffCorrs.

    Defaults follow that literature: ``stride=4`` (overlapping patches; 224² → 55×55 cells),
    ``layer=9`` (0-based block index), ``facet="key"``. Weights, first found wins: ``weights=PATH``;
    the local Hugging Face cache of ``timm/vit_small_patch8_224.dino``; with ``download=True`` a timm
    download. ``pretrained=False`` builds seeded random weights — for tests and timing only.
    """

    def __init__(
        self,
        layer: int = 9,
        facet: str = "key",
        stride: int = 4,
        weights: str | None = None,
        pretrained: bool = True,
        download: bool = False,
    ) -> None:
        who = type(self).__name__
        if weights is not None:
            vit = create_timm_vit(TIMM_NAME, empty=True)
            load_strict(vit, read_state_dict(weights, who), str(weights), who)
            weights_id = file_weights_id(weights)
        elif not pretrained:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                vit = create_timm_vit(TIMM_NAME)
            weights_id = "random-init-seed0"
        else:
            cached = hub_cached_weights()
            if cached is not None:
                vit = create_timm_vit(TIMM_NAME, empty=True)
                load_strict(vit, read_state_dict(cached, who), str(cached), who)
                weights_id = "hf:" + HF_REPO
            elif download:
                import timm

                vit = timm.create_model(TIMM_NAME, pretrained=True, num_classes=0)
                weights_id = "hf:" + HF_REPO
            else:
                raise MissingWeightsError(
                    f"{who}: the DINO ViT-S/8 weights ({HF_REPO}) are not on this machine. Either download "
                    f"them once on a connected machine with `python -c \"import timm; timm.create_model("
                    f"'{TIMM_NAME}', pretrained=True)\"` (fills the Hugging Face cache, which is then read "
                    f"offline) or pass weights=PATH to a saved state dict (.safetensors/.pth), or allow the "
                    f"download here with download=True. The backbone `dinov2_vits14` works fully offline."
                )
        super().__init__(vit, layer, facet, stride)
        self._weights_id = weights_id

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        # random weights are an explicit test-only choice; stride 8 keeps the test cheap
        return {"pretrained": False, "stride": 8}

    def config(self) -> dict[str, Any]:
        return {**super().config(), "model": TIMM_NAME, "weights": self._weights_id}
