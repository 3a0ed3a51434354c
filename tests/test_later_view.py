"""``later_view``: the manipulator as a demonstration's later frame shows it, moved back to its first placement."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from semcorr.perception.backproject import object_cloud
from semcorr.perception.later_view import later_view


@pytest.fixture(scope="module")
def rack_demo(tmp_path_factory):
    """A simulated Mug-Rack demonstration (first and last frame) whose first frame hides the handle behind the
    body (the camera sees it 135° from the handle) and whose last frame shows it (89°), and the mug."""
    from semcorr.sim import DemoConfig, make_rack_demo
    from semcorr.sim.assets import generate_mug, generate_rack

    cache = tmp_path_factory.mktemp("assets")
    mug, rack = generate_mug("train", 0, 0, cache), generate_rack(0, 0, cache, n_pegs=1)
    demo = make_rack_demo(mug, rack, seed=0, config=DemoConfig(setting="upright", render_trajectory=False,
                                                              rack_placement="fixed"))
    return demo, mug


def _in_mug_frame(demo, points):
    T = np.linalg.inv(demo.poses_a[0])  # camera → the mug's first placement
    return points @ T[:3, :3].T + T[:3, 3]


def test_the_later_frame_adds_the_side_the_first_hid_and_stays_on_the_mug(rack_demo):
    demo, mug = rack_demo
    first = object_cloud(demo.frames[0].depth, demo.intrinsics, demo.mask_a).points
    T_last_from_first = demo.poses_a[-1] @ np.linalg.inv(demo.poses_a[0])
    later = later_view(demo, 1, T_last_from_first, first)
    assert later.dtype == np.float32 and later.shape[1] == 3 and len(later) > 500
    mesh = trimesh.load(mug.mesh_path, force="mesh")
    surface = cKDTree(np.asarray(trimesh.sample.sample_surface(mesh, 100_000, seed=0)[0]))
    d, _ = surface.query(_in_mug_frame(demo, later.astype(np.float64)))
    assert np.quantile(d, 0.95) < 0.004  # on the mug: neither the rack's peg nor the table came with it
    g = mug.geometry
    handle = lambda p: (np.linalg.norm(p[:, :2], axis=1) > 1.15 * g.outer_radius_top) & (p[:, 0] > 0)
    seen_first = handle(_in_mug_frame(demo, first.astype(np.float64))).sum()
    seen_later = handle(_in_mug_frame(demo, later.astype(np.float64))).sum()
    assert seen_later > 100 and seen_later > 3 * seen_first  # the handle the first frame hid (but for its edge)


def test_nothing_moved_nothing_found_and_what_moved_far_from_the_mug_is_left_out(rack_demo):
    demo, _ = rack_demo
    first = object_cloud(demo.frames[0].depth, demo.intrinsics, demo.mask_a).points
    still = replace(demo, frames=[demo.frames[0], demo.frames[0]])
    assert later_view(still, 1, np.eye(4), first).shape == (0, 3)
    T_last_from_first = demo.poses_a[-1] @ np.linalg.inv(demo.poses_a[0])
    alone = later_view(demo, 1, T_last_from_first, first)
    # something else comes 5 cm nearer in the last frame, in the image's corner far from the mug
    depth = demo.frames[1].depth.copy()
    depth[:60, :80] -= 0.05
    other = replace(demo, frames=[demo.frames[0], replace(demo.frames[1], depth=depth)])
    np.testing.assert_array_equal(later_view(other, 1, T_last_from_first, first), alone)
    assert len(later_view(other, 1, T_last_from_first, first, max_distance=2.0)) > len(alone) + 1000


def test_bad_arguments_are_named(rack_demo):
    demo, _ = rack_demo
    first = object_cloud(demo.frames[0].depth, demo.intrinsics, demo.mask_a).points
    with pytest.raises(ValueError, match="later frame"):
        later_view(demo, 0, np.eye(4), first)
    with pytest.raises(ValueError, match="T_frame_from_first"):
        later_view(demo, 1, np.eye(3), first)
    with pytest.raises(ValueError, match="points_a is empty"):
        later_view(demo, 1, np.eye(4), np.zeros((0, 3)))


def test_a_whole_object_training_pair_carries_the_later_view(rack_demo):
    """``training_pair`` with whole clouds: ``later_a`` is the interaction frame's view of the manipulator, in its
    first-frame placement; a region pair has none."""
    from semcorr.model.demo_data import training_pair
    from semcorr.perception.pipeline import process_demonstration
    from semcorr.registry import create_roi_estimator, create_tracker

    demo, _ = rack_demo
    roi = process_demonstration(demo, None, create_roi_estimator("closest_contact"), create_tracker("ground_truth"),
                                feature_cache_dir=False)
    assert roi.interaction_frame == 1
    whole = training_pair(demo, roi, "whole", None, {})
    expected = later_view(demo, 1, roi.T_goal_from_start, whole.points_a)
    np.testing.assert_array_equal(whole.later_a, expected)
    assert training_pair(demo, roi, "region", None, {}).later_a is None
