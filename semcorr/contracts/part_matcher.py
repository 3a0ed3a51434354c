"""Contract for ``semcorr.part_matchers``: transfer a demo region onto a novel image."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from semcorr.contracts.base import Contract
from semcorr.types import PartMatch


class PartMatcher(Contract, ABC):
    """One-shot part correspondence.

    ``match(demo_image, demo_roi_mask, novel_image, demo_object_mask=None, novel_object_mask=None)``:
    images are (H, W, 3) uint8 RGB (the two may differ in size), masks (H, W) bool on their image.
    Returns a :class:`~semcorr.types.PartMatch` whose ``mask`` has the novel image's size and marks the
    region corresponding to ``demo_roi_mask``; ``score`` in [0, 1], higher = more confident.
    """

    kind: ClassVar[str] = "part matcher"

    @abstractmethod
    def match(
        self,
        demo_image: np.ndarray,
        demo_roi_mask: np.ndarray,
        novel_image: np.ndarray,
        demo_object_mask: np.ndarray | None = None,
        novel_object_mask: np.ndarray | None = None,
    ) -> PartMatch: ...
