"""Plain data types shared by every stage (``sim/ → perception/ → model/ → bench/``).

Conventions used throughout semcorr:

* Lengths are metres, image coordinates are pixels, angles are radians unless a name says ``_deg``.
* Points live in the **camera frame** of the recording camera (x right, y down, z forward, OpenCV).
* A 4×4 transform named ``T_x_from_y`` maps coordinates in frame ``y`` to frame ``x``.
* Pixel ``(row, col)`` = ``(v, u)``; integer pixel ``(v, u)`` has its centre at ``(v + 0.5, u + 0.5)``
  in continuous image coordinates.
* "A" is the manipulator (the object that moves), "B" the manipulandum (static).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera intrinsics in pixels for an image of ``width × height`` pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """(3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class RGBDFrame:
    """One aligned colour + depth frame.

    ``color``: (H, W, 3) uint8 RGB. ``depth``: (H, W) float32 metres, 0 or NaN where invalid.
    """

    color: np.ndarray
    depth: np.ndarray


@dataclass
class Demonstration:
    """A recorded interaction from one camera.

    ``frames[0]`` is the initial frame; ``mask_a``/``mask_b`` are (H, W) bool masks of the manipulator
    and the manipulandum in that frame. ``poses_a``, when known (simulation), is (T, 4, 4)
    ``T_camera_from_A`` for every frame; ``poses_b`` likewise for the manipulandum.
    """

    frames: list[RGBDFrame]
    intrinsics: Intrinsics
    mask_a: np.ndarray
    mask_b: np.ndarray
    poses_a: np.ndarray | None = None
    poses_b: np.ndarray | None = None
    name: str = "demo"
    meta: dict = field(default_factory=dict)


@dataclass
class Scene:
    """A novel scene: one RGB-D frame with optional object masks (None = find them unsupervised)."""

    frame: RGBDFrame
    intrinsics: Intrinsics
    mask_a: np.ndarray | None = None
    mask_b: np.ndarray | None = None
    name: str = "scene"
    meta: dict = field(default_factory=dict)


@dataclass
class ObjectCloud:
    """Points of one object with aligned per-point data.

    ``points``: (N, 3) float32, camera frame, metres. ``pixels``: (N, 2) int32 ``(row, col)`` of the
    pixel each point was back-projected from. ``features``: (N, C) float32 unit-norm descriptors, C may be
    0 (geometry only). Row i of every array describes the same point.
    """

    points: np.ndarray
    pixels: np.ndarray
    features: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def subset(self, index: np.ndarray) -> "ObjectCloud":
        """The cloud restricted to ``index`` (bool mask or integer indices), arrays kept aligned."""
        return ObjectCloud(self.points[index], self.pixels[index], self.features[index])


@dataclass
class RegionOfInteraction:
    """The output of demo processing, i.e. one training pair for a cross-pose model.

    ``a``/``b``: RoI clouds of manipulator / manipulandum at their **first-frame** poses (camera frame).
    ``T_goal_from_start``: (4, 4) rigid transform in the camera frame that moves the manipulator from its
    first-frame pose to its interaction pose. ``mask_a``/``mask_b``: (H, W) bool 2-D RoI masks in the
    first frame. ``interaction_frame``: index of the frame of closest approach (eq 2).
    ``closest_pair``: (2, 3) the closest points (A at the interaction pose, B), metres. ``up``: (3,) unit
    world-up direction in the camera frame (the table normal), or None when unknown.
    """

    a: ObjectCloud
    b: ObjectCloud
    T_goal_from_start: np.ndarray
    mask_a: np.ndarray
    mask_b: np.ndarray
    interaction_frame: int
    closest_pair: np.ndarray
    d_thres: float
    up: np.ndarray | None = None


@dataclass(frozen=True)
class DepthView:
    """The depth behind a part matcher's image, for matchers that work in 3-D (``PartMatcher.needs_depth``).

    ``depth``: (H, W) metres, aligned with the image (0 or non-finite = no reading); ``intrinsics``: the
    image's pinhole intrinsics (pixels); ``up``: (3,) world-up direction in this camera's frame (e.g. the table
    normal), or None for the matcher to estimate it."""

    depth: np.ndarray
    intrinsics: Intrinsics
    up: np.ndarray | None = None


@dataclass
class PartMatch:
    """A 2-D region transferred onto a novel image: (H, W) bool ``mask`` and a ``score`` in [0, 1]."""

    mask: np.ndarray
    score: float
