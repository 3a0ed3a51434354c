import numpy as np
import pytest

from semcorr.perception.backproject import backproject
from semcorr.registry import create_tracker
from semcorr.testing import check_plugin
from semcorr.testing.trackers import pose_errors, synthetic_demo


@pytest.fixture(scope="module")
def demo():
    return synthetic_demo(n_frames=16, width=200, height=150, pour_deg=75.0, noise_std=0.001, seed=3)


@pytest.mark.parametrize("name,kwargs", [("ground_truth", {}), ("icp", {}), ("icp", {"colored": True}),
                                         ("icp", {"pixel_step": 2})])
def test_contract_suite(name, kwargs):
    check_plugin("trackers", name, **kwargs)


def test_ground_truth_tracker(demo):
    traj = create_tracker("ground_truth").track(demo)
    np.testing.assert_allclose(traj[0], np.eye(4))
    # T_t moves a frame-0 point of A to where A's pose puts it at frame t
    p_obj = np.array([0.01, 0.02, 0.03, 1.0])
    p0 = demo.poses_a[0] @ p_obj
    for t in (5, 15):
        np.testing.assert_allclose(traj[t] @ p0, demo.poses_a[t] @ p_obj, atol=1e-9)
    no_poses = synthetic_demo(n_frames=2, width=80, height=60)
    no_poses.poses_a = None
    with pytest.raises(ValueError, match="has no manipulator poses"):
        create_tracker("ground_truth").track(no_poses)


def test_icp_tracks_without_poses(demo):
    truth = demo.poses_a @ np.linalg.inv(demo.poses_a[0])
    blind = synthetic_demo(n_frames=16, width=200, height=150, pour_deg=75.0, noise_std=0.001, seed=3)
    blind.poses_a = blind.poses_b = None  # the tracker must not need them
    traj = create_tracker("icp").track(blind)
    points, _ = backproject(demo.frames[0].depth, demo.intrinsics, demo.mask_a)
    et, er = pose_errors(traj, truth, points)
    assert et.max() < 0.004 and er.max() < 3.0, (et.max(), er.max())
    # an identity "tracker" would be far off: the check can fail
    et_id, er_id = pose_errors(np.repeat(np.eye(4)[None], len(truth), 0), truth, points)
    assert et_id[-1] > 0.05 and er_id[-1] > 30


def test_icp_reports_the_lost_frame():
    d = synthetic_demo(n_frames=6, width=120, height=90, fov_deg=40.0, pour_deg=40.0, seed=0)
    d.frames[4].depth[:] = 0.0  # sensor dropout
    with pytest.raises(ValueError, match="frame 4: tracking lost"):
        create_tracker("icp").track(d)
    d.mask_a = np.zeros_like(d.mask_a)
    d.mask_a[0, 0] = True
    with pytest.raises(ValueError, match="frame 0: only"):
        create_tracker("icp").track(d)
