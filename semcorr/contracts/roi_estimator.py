"""Contract for ``semcorr.roi_estimators``: region of interaction from a demonstration."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from semcorr.contracts.base import Contract
from semcorr.types import ObjectCloud, RegionOfInteraction


class RoIEstimator(Contract, ABC):
    """Finds the parts of both objects that take part in the interaction.

    ``estimate(cloud_a, cloud_b, trajectory_a, image_shape)``:

    * ``cloud_a``/``cloud_b``: first-frame :class:`~semcorr.types.ObjectCloud` of manipulator and
      manipulandum (camera frame, metres, with pixels and features aligned);
    * ``trajectory_a``: (T, 4, 4) transforms ``T_t`` in the camera frame with ``T_t @ p`` the position
      at frame t of a manipulator point p seen in frame 0 (``T_0`` = identity);
    * ``image_shape``: (H, W) of the first frame, for the 2-D RoI masks.

    Returns a :class:`~semcorr.types.RegionOfInteraction` whose clouds are subsets of the inputs (still
    at their first-frame pose) and whose ``T_goal_from_start`` is the trajectory's transform at the
    interaction frame. Raises ``ValueError`` saying how many points were found, and which setting to
    change, when a region is too small to use.
    """

    kind: ClassVar[str] = "RoI estimator"

    @abstractmethod
    def estimate(
        self,
        cloud_a: ObjectCloud,
        cloud_b: ObjectCloud,
        trajectory_a: np.ndarray,
        image_shape: tuple[int, int],
    ) -> RegionOfInteraction: ...
