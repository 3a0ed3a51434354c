"""Contract for ``semcorr.trackers``: the manipulator's pose along a demonstration."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from semcorr.contracts.base import Contract
from semcorr.types import Demonstration


class Tracker(Contract, ABC):
    """Tracks the manipulator through a demonstration.

    ``track(demo)`` → (T, 4, 4) float64 rigid transforms ``T_t`` in the camera frame, one per frame of
    ``demo.frames``, such that ``T_t @ p`` is where a manipulator point ``p`` seen in frame 0 is at
    frame t; ``T_0`` is the identity. Raises ``ValueError`` naming the frame when tracking is lost.
    """

    kind: ClassVar[str] = "tracker"

    @abstractmethod
    def track(self, demo: Demonstration) -> np.ndarray: ...
