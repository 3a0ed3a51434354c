"""Contract for ``semcorr.part_matchers``: transfer a demo region onto a novel image."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from semcorr.contracts.base import Contract
from semcorr.types import PartMatch


class PartMatcher(Contract, ABC):
    """One-shot part correspondence.

    ``match(demo_image, demo_roi_mask, novel_image, demo_object_mask=None, novel_object_mask=None)``:
    images are (H, W, 3) uint8 RGB (the two may differ in size), masks (H, W) bool on their image.
    Returns a :class:`~semcorr.types.PartMatch` whose ``mask`` has the novel image's size and marks the
    region corresponding to ``demo_roi_mask``; ``score`` in [0, 1], higher = more confident.

    Matchers that work in 3-D set ``needs_depth = True`` and take two more keyword arguments,
    ``demo_depth`` and ``novel_depth`` (:class:`~semcorr.types.DepthView`: depth in metres, intrinsics and
    optionally the up direction of each image); callers pass them only to such matchers, so a 2-D matcher keeps
    the five-argument signature. A matcher may set ``needs_depth`` per instance, e.g. from a backbone that builds
    its input from the depth (``shaded_depth``). ``needs_object_masks = True``: the matcher refuses (``ValueError``) a call
    without both object masks instead of working on the whole image.
    """

    kind: ClassVar[str] = "part matcher"
    #: match() takes ``demo_depth`` / ``novel_depth`` and raises ValueError without them
    needs_depth: ClassVar[bool] = False
    #: match() raises ValueError unless both object masks are given
    needs_object_masks: ClassVar[bool] = False

    @abstractmethod
    def match(
        self,
        demo_image: np.ndarray,
        demo_roi_mask: np.ndarray,
        novel_image: np.ndarray,
        demo_object_mask: np.ndarray | None = None,
        novel_object_mask: np.ndarray | None = None,
    ) -> PartMatch: ...

    def use_descriptor_cache(self, cache: Any) -> None:
        """Where the matcher may keep what it computes of a demonstration for later processes: ``cache`` is a
        :class:`~semcorr.perception.features.FeatureCache` (``semcorr predict`` passes the user's), None for
        none. A matcher that keeps nothing ignores it (this default)."""
