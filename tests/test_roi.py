import numpy as np
import pytest

from semcorr.perception.features import FeatureCache, FeatureSettings
from semcorr.perception.pipeline import CloudOptions, cloud_from_scene, process_demonstration
from semcorr.registry import create_backbone, create_roi_estimator, create_tracker
from semcorr.testing import check_plugin
from semcorr.testing.roi_estimators import constructed_case
from semcorr.types import ObjectCloud, Scene
from semcorr_plugins.roi.closest_contact import ClosestContact, closest_approach


def test_contract_suite():
    check_plugin("roi_estimators", "closest_contact")


def _cloud(points):
    points = np.asarray(points, np.float32)
    n = len(points)
    return ObjectCloud(points, np.stack([np.arange(n), np.arange(n)], -1).astype(np.int32),
                       np.eye(n, 4, dtype=np.float32))


def test_eq_1_to_3_on_constructed_clouds():
    # A: a 5x5 grid (1 cm spacing) on the plane x = 0; B: the same grid on x = 0.3
    g = np.stack(np.meshgrid(np.arange(5) * 0.01, np.arange(5) * 0.01), -1).reshape(-1, 2)
    a = _cloud(np.c_[np.zeros(25), g])
    b = _cloud(np.c_[np.full(25, 0.3), g + 0.005])
    traj = np.repeat(np.eye(4)[None], 4, 0)
    traj[:, 0, 3] = [0.0, 0.1, 0.25, 0.2]  # A approaches to 5 cm at frame 2, then backs off
    t, i, j, dists = closest_approach(a.points.astype(float), b.points.astype(float), traj)
    assert t == 2
    np.testing.assert_allclose(dists, np.hypot([0.3, 0.2, 0.05, 0.1], np.hypot(0.005, 0.005)), atol=1e-6)
    est = ClosestContact(d_thres=0.0115, min_points=2)
    roi = est.estimate(a, b, traj, (30, 30))
    assert roi.interaction_frame == 2
    np.testing.assert_allclose(roi.T_goal_from_start, traj[2])
    # closest pair: A's point (0, y, z) moved by 0.25 in x, B's point at distance 5 cm in x and 7 mm diagonal
    pa, pb = roi.closest_pair
    assert pa[0] == pytest.approx(0.25) and pb[0] == pytest.approx(0.3)
    assert np.linalg.norm(pb[1:] - pa[1:]) == pytest.approx(np.hypot(0.005, 0.005), abs=1e-6)
    # eq 3: the RoI of A is its points (at the interaction pose) within d_thres of p_int^A, at frame-0 pose
    moved_a = a.points + np.array([0.25, 0, 0], np.float32)
    expect_a = np.nonzero(np.linalg.norm(moved_a - pa, axis=1) <= 0.0115)[0]
    expect_b = np.nonzero(np.linalg.norm(b.points - pb, axis=1) <= 0.0115)[0]
    np.testing.assert_array_equal(roi.a.points, a.points[expect_a])
    np.testing.assert_array_equal(roi.a.features, a.features[expect_a])
    np.testing.assert_array_equal(roi.b.points, b.points[expect_b])
    assert 2 <= len(expect_a) < 25 and 2 <= len(expect_b) < 25
    assert roi.mask_a.shape == (30, 30) and roi.mask_a[roi.a.pixels[:, 0], roi.a.pixels[:, 1]].all()
    assert roi.d_thres == 0.0115


def test_too_few_points_error_names_counts_and_threshold():
    a, b, traj, _, _ = constructed_case()
    est = create_roi_estimator("closest_contact", d_thres=0.004, min_points=32)
    with pytest.raises(ValueError, match=r"too small: \d+ points of the manipulator within d_thres=0.004 m") as exc:
        est.estimate(a, b, traj, (240, 320))
    msg = str(exc.value)
    suggested = float(msg.split("try d_thres >= ")[1].split(" m")[0])
    # the suggested threshold does give min_points points
    roi = ClosestContact(d_thres=suggested, min_points=32).estimate(a, b, traj, (240, 320))
    assert len(roi.a) >= 32 and len(roi.b) >= 32
    with pytest.raises(ValueError, match="whole object has only 3 points"):
        est.estimate(a.subset(np.arange(3)), b, traj, (240, 320))
    with pytest.raises(ValueError, match=r"\(T, 4, 4\)"):
        est.estimate(a, b, traj[:, :3], (240, 320))
    with pytest.raises(ValueError, match="d_thres must be a positive"):
        ClosestContact(d_thres=-1.0)


@pytest.fixture(scope="module")
def synthetic():
    from semcorr.testing.trackers import synthetic_demo

    return synthetic_demo(n_frames=12, width=160, height=120, fov_deg=45.0, pour_deg=60.0, seed=1)


def test_process_demonstration_end_to_end(synthetic, tmp_path):
    backbone = create_backbone("tiny_test")
    est = create_roi_estimator("closest_contact", d_thres=0.03, min_points=16)
    roi = process_demonstration(synthetic, backbone, est, create_tracker("ground_truth"),
                                feature_cache_dir=tmp_path / "f", feature_settings=FeatureSettings(image_size=64))
    assert roi.a.features.shape == (len(roi.a), 16) and roi.b.features.shape == (len(roi.b), 16)
    np.testing.assert_allclose(np.linalg.norm(roi.a.features, axis=1), 1.0, atol=1e-5)
    assert roi.interaction_frame == synthetic.meta["interaction_frame"]
    # the RoI of A lies on A's first-frame mask and the RoI of B on B's
    assert synthetic.mask_a[roi.a.pixels[:, 0], roi.a.pixels[:, 1]].all()
    assert synthetic.mask_b[roi.b.pixels[:, 0], roi.b.pixels[:, 1]].all()
    assert len(list((tmp_path / "f").glob("*.npy"))) == 2  # one feature map per object crop
    # processing again reads both maps from the cache: same features, no new files
    again = process_demonstration(synthetic, backbone, est, create_tracker("ground_truth"),
                                  feature_cache_dir=tmp_path / "f", feature_settings=FeatureSettings(image_size=64))
    np.testing.assert_array_equal(again.a.features, roi.a.features)
    assert len(list((tmp_path / "f").glob("*.npy"))) == 2
    assert roi.up is not None and abs(np.linalg.norm(roi.up) - 1) < 1e-6
    geo = process_demonstration(synthetic, None, est, create_tracker("ground_truth"), feature_cache_dir=False)
    assert geo.a.features.shape == (len(geo.a), 0)
    np.testing.assert_array_equal(geo.a.points, roi.a.points)


def test_pipeline_errors(synthetic):
    est = create_roi_estimator("closest_contact")
    empty = np.zeros_like(synthetic.mask_a)
    empty[0, 0] = True  # the sky: no valid depth
    scene = Scene(synthetic.frames[0], synthetic.intrinsics, synthetic.mask_a, synthetic.mask_b)
    with pytest.raises(ValueError, match="overlaps no valid depth"):
        cloud_from_scene(scene, empty, None)
    few = np.zeros_like(synthetic.mask_a)
    few[np.nonzero(synthetic.mask_a)[0][:5], np.nonzero(synthetic.mask_a)[1][:5]] = True
    with pytest.raises(ValueError, match=r"only \d+ points .*min_points=32"):
        cloud_from_scene(scene, few, None)
    cloud = cloud_from_scene(scene, scene.mask_b, create_backbone("tiny_test"), FeatureSettings(image_size=64),
                             feature_cache_dir=False)
    assert cloud.features.shape == (len(cloud), 16) and len(cloud) > 100

    class BadTracker:
        def track(self, demo):
            return np.eye(4)[None]

    with pytest.raises(ValueError, match=r"expected \(12, 4, 4\)"):
        process_demonstration(synthetic, None, est, BadTracker(), cloud_options=CloudOptions())
    assert isinstance(FeatureCache(), FeatureCache)
