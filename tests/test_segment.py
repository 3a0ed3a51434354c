"""Unsupervised novel-scene masks (plane removal + DBSCAN) and role assignment against a demonstration."""

from __future__ import annotations

import numpy as np
import pytest

from semcorr.perception.backproject import backproject
from semcorr.perception.segment import (SegmentSettings, assign_roles, backbone_features_fn, fit_table_plane,
                                        plane_cluster, segment_scene, set_similarity)
from semcorr.types import Intrinsics, RGBDFrame

#: measured on make_pour_scene(test mugs 0, 1), seeds 0–7, with and without depth noise: min IoU 0.92
IOU_FLOOR = 0.9


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.fixture(scope="module")
def mugs(tmp_path_factory):
    from semcorr.sim.assets import generate_mugs

    return generate_mugs("test", 2, 0, tmp_path_factory.mktemp("assets"))


@pytest.fixture(scope="module")
def scenes(mugs):
    from semcorr.sim.demos import make_pour_scene

    return [make_pour_scene(mugs[0], mugs[1], seed) for seed in (1, 2)]


def _synthetic_frame(objects=((0.0, 0.0),), shape=(120, 160)):
    """Table plane at Z = 1 m (camera looking straight down) with 6 cm boxes standing 5 cm tall on it."""
    h, w = shape
    intr = Intrinsics(fx=150.0, fy=150.0, cx=w / 2 - 0.5, cy=h / 2 - 0.5, width=w, height=h)
    depth = np.ones(shape, np.float32)
    rows, cols = np.mgrid[0:h, 0:w]
    x, y = (cols - intr.cx) / intr.fx, (rows - intr.cy) / intr.fy  # at Z = 1 and (near enough) Z = 0.95
    masks = []
    for cx, cy in objects:
        m = (np.abs(x - cx) < 0.03) & (np.abs(y - cy) < 0.03)
        depth[m] = 0.95
        masks.append(m)
    return RGBDFrame(np.zeros((h, w, 3), np.uint8), depth), intr, masks


def test_fit_table_plane_orientation():
    frame, intr, _ = _synthetic_frame(objects=())
    pts, _ = backproject(frame.depth, intr)
    plane = fit_table_plane(pts)
    assert np.allclose(plane[:3], [0, 0, -1], atol=1e-3) and np.isclose(plane[3], 1.0, atol=1e-3)
    # height above the table is positive towards the camera
    assert np.array([0, 0, 0.9]) @ plane[:3] + plane[3] == pytest.approx(0.1, abs=1e-3)


def test_table_up_matches_the_simulated_world_up(scenes):
    """The table normal seen by the camera is the world's +z expressed in the camera frame (within 1°)."""
    from semcorr.perception.segment import table_up

    for scene in scenes:
        up = table_up(scene.frame, scene.intrinsics, (scene.mask_a, scene.mask_b))
        T_wc = np.asarray(scene.meta["T_world_from_camera"])
        truth = T_wc[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        assert np.degrees(np.arccos(np.clip(up @ truth, -1, 1))) < 1.0


def test_fit_table_plane_finds_the_dominant_plane_among_clutter_as_open3d_does():
    """RANSAC in NumPy: a noisy table with boxes and stray points on it gives the table (within 0.2° of the
    truth and of open3d's segment_plane); the same seed gives the same plane."""
    import open3d as o3d

    rng = np.random.default_rng(4)
    n_true = np.array([0.1, -0.8, -0.6]) / np.linalg.norm([0.1, -0.8, -0.6])
    basis = np.linalg.svd(n_true[None])[2][1:]  # two directions in the plane
    table = rng.uniform(-0.4, 0.4, (40_000, 2)) @ basis + 0.9 * -n_true + rng.normal(0, 0.001, (40_000, 1)) * n_true
    clutter = rng.uniform(-0.2, 0.2, (15_000, 3)) + 0.8 * -n_true
    points = np.concatenate([table, clutter])
    settings = SegmentSettings()
    plane = fit_table_plane(points, settings)
    assert np.degrees(np.arccos(min(1.0, abs(plane[:3] @ n_true)))) < 0.2 and plane[3] > 0
    assert plane[:3] @ n_true > 0 and np.isclose(plane[3], 0.9, atol=2e-3)  # camera (origin) on the + side
    np.testing.assert_array_equal(plane, fit_table_plane(points, settings))
    o3d.utility.random.seed(0)
    ref, _ = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).segment_plane(
        settings.plane_distance, settings.ransac_n, settings.ransac_iterations)
    ref = np.asarray(ref) / np.linalg.norm(np.asarray(ref)[:3])
    assert np.degrees(np.arccos(min(1.0, abs(plane[:3] @ ref[:3])))) < 0.2


def test_table_up_rejects_a_plane_above_the_objects():
    from semcorr.perception.segment import table_up

    frame, intr, masks = _synthetic_frame()
    up = table_up(frame, intr, masks)
    np.testing.assert_allclose(up, [0, 0, -1], atol=1e-3)
    # "objects" behind the plane (farther than the table) cannot stand on it
    depth = frame.depth.copy()
    depth[masks[0]] = 1.05
    with pytest.raises(ValueError, match="not below the objects"):
        table_up(RGBDFrame(frame.color, depth), intr, masks)


def test_plane_cluster_synthetic_boxes():
    frame, intr, gt = _synthetic_frame(objects=((-0.12, 0.0), (0.12, 0.05)))
    masks = plane_cluster(frame, intr, SegmentSettings(min_cluster_points=50, cluster_eps=0.02))
    assert len(masks) == 2
    for m in masks:
        assert max(iou(m, g) for g in gt) > 0.95
    # a tiny cluster is dropped by size
    assert plane_cluster(frame, intr, SegmentSettings(min_cluster_points=10_000)) == []


@pytest.mark.slow  # pybullet scenes (≈ 7 s set-up)
def test_plane_cluster_matches_sim_ground_truth(scenes):
    for scene in scenes:
        masks = plane_cluster(scene.frame, scene.intrinsics)
        assert len(masks) == 2, f"{scene.name}: {len(masks)} clusters"
        best_a = max(iou(m, scene.mask_a) for m in masks)
        best_b = max(iou(m, scene.mask_b) for m in masks)
        assert best_a >= IOU_FLOOR and best_b >= IOU_FLOOR, (scene.name, best_a, best_b)
        assert not (masks[0] & masks[1]).any()


@pytest.mark.slow  # pybullet scenes (≈ 7 s set-up)
def test_assign_roles_with_colour_features(scenes):
    """Descriptors = pixel colour; demo = the same mugs in another scene (other layout and camera)."""
    demo, scene = scenes
    candidates = plane_cluster(scene.frame, scene.intrinsics)

    def colour(frame, intr, mask):
        _, pix = backproject(frame.depth, intr, mask)
        rgb = frame.color[pix[:, 0], pix[:, 1]].astype(np.float32) / 255.0
        return np.concatenate([rgb - 0.5, np.full((len(rgb), 1), 0.1, np.float32)], axis=1)

    fa = colour(demo.frame, demo.intrinsics, demo.mask_a)
    fb = colour(demo.frame, demo.intrinsics, demo.mask_b)
    fn = lambda m: colour(scene.frame, scene.intrinsics, m)  # noqa: E731
    roles = assign_roles(candidates, fn, fa, fb)
    assert iou(roles.mask_a, scene.mask_a) >= IOU_FLOOR and iou(roles.mask_b, scene.mask_b) >= IOU_FLOOR
    assert roles.similarity.shape == (2, 2) and roles.margin > 0
    swapped = assign_roles(candidates, fn, fb, fa)  # swapping the demo's roles swaps the answer
    assert (swapped.index_a, swapped.index_b) == (roles.index_b, roles.index_a)


@pytest.mark.slow  # pybullet scenes (≈ 7 s set-up)
def test_segment_scene_with_tiny_backbone(scenes):
    from semcorr.registry import create_backbone

    backbone = create_backbone("tiny_test")
    demo, scene = scenes
    demo_fn = backbone_features_fn(demo.frame, demo.intrinsics, [demo.mask_a, demo.mask_b], backbone)
    fa, fb = demo_fn(demo.mask_a), demo_fn(demo.mask_b)
    assert fa.shape[1] == backbone.feature_dim and np.allclose(np.linalg.norm(fa, axis=1), 1, atol=1e-4)
    out = segment_scene(scene, backbone, fa, fb)
    assert iou(out.mask_a, scene.mask_a) >= IOU_FLOOR and iou(out.mask_b, scene.mask_b) >= IOU_FLOOR
    assert out.meta["segmentation"]["n_candidates"] == 2


def test_set_similarity():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 8))
    assert set_similarity(a, a) == pytest.approx(1.0)
    assert set_similarity(a, -a) < set_similarity(a, a)


def test_too_few_objects_is_a_clear_error():
    frame, intr, gt = _synthetic_frame(objects=((0.0, 0.0),))
    settings = SegmentSettings(min_cluster_points=50, cluster_eps=0.02)
    candidates = plane_cluster(frame, intr, settings)
    assert len(candidates) == 1
    f = np.ones((10, 4), np.float32)
    msg = r"found 1 object cluster.*without the objects the demo has.*min_cluster_points"
    with pytest.raises(ValueError, match=msg):
        assign_roles(candidates, lambda m: f, f, f)
    with pytest.raises(ValueError, match="found 0 object cluster"):
        assign_roles([], lambda m: f, f, f)


def test_bad_inputs():
    frame, intr, gt = _synthetic_frame(objects=((-0.12, 0.0), (0.12, 0.05)))
    f = np.ones((10, 4), np.float32)
    with pytest.raises(ValueError, match="demo_features_a must be"):
        assign_roles(gt, lambda m: f, np.zeros((0, 4)), f)
    with pytest.raises(ValueError, match="same backbone"):
        assign_roles(gt, lambda m: np.ones((10, 3)), f, f)
    with pytest.raises(ValueError, match="frame.depth must be"):
        plane_cluster(RGBDFrame(frame.color, frame.depth[None]), intr)
    with pytest.raises(ValueError, match="too few valid pixels"):
        plane_cluster(RGBDFrame(frame.color, np.zeros_like(frame.depth)), intr)
    with pytest.raises(ValueError, match="cluster_eps must be > 0"):
        SegmentSettings(cluster_eps=0.0)
