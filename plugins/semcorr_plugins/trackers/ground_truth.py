"""Tracker that reads the manipulator's recorded poses (simulation or motion capture)."""

from __future__ import annotations

import numpy as np

from semcorr.contracts import Tracker
from semcorr.types import Demonstration


class GroundTruthTracker(Tracker):
    """``T_t = poses_a[t] @ inv(poses_a[0])`` from ``demo.poses_a`` (T_camera_from_A per frame)."""

    def track(self, demo: Demonstration) -> np.ndarray:
        if demo.poses_a is None:
            raise ValueError(f"demo {demo.name!r} has no manipulator poses (demo.json \"poses.manipulator\"); "
                             "the ground_truth tracker needs them — use the 'icp' tracker for real recordings")
        poses = np.asarray(demo.poses_a, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or poses.shape[0] != len(demo.frames):
            raise ValueError(f"demo {demo.name!r}: poses_a has shape {poses.shape}, expected "
                             f"({len(demo.frames)}, 4, 4) (one T_camera_from_A per frame)")
        traj = poses @ np.linalg.inv(poses[0])
        traj[0] = np.eye(4)
        traj[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
        return traj
