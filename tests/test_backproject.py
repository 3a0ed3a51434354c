import numpy as np
import pytest
import torch

from semcorr.perception.backproject import (
    backproject,
    object_cloud,
    pixels_to_mask,
    project,
    statistical_outlier_index,
    valid_depth,
)
from semcorr.types import Intrinsics

INTR = Intrinsics(fx=300.0, fy=310.0, cx=31.5, cy=23.5, width=64, height=48)


def test_backproject_known_pixel_and_round_trip():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.4, 1.2, size=(48, 64)).astype(np.float32)
    points, pixels = backproject(depth, INTR)
    assert points.shape == (48 * 64, 3) and pixels.shape == (48 * 64, 2)
    assert points.dtype == np.float32 and pixels.dtype == np.int32
    # a hand-computed pixel: (row 10, col 50)
    k = 10 * 64 + 50
    assert tuple(pixels[k]) == (10, 50)
    z = depth[10, 50]
    np.testing.assert_allclose(points[k], [(50 - 31.5) * z / 300.0, (10 - 23.5) * z / 310.0, z], rtol=1e-6)
    # round trip: projecting the points lands on the pixel they came from
    np.testing.assert_allclose(project(points.astype(np.float64), INTR), pixels, atol=1e-3)


def test_project_batched_numpy_and_torch():
    pts = np.array([[[0.1, -0.05, 1.0], [0.0, 0.0, 0.5]], [[0.0, 0.0, -1.0], [0.2, 0.1, 2.0]]])
    out = project(pts, INTR)
    assert out.shape == (2, 2, 2)
    np.testing.assert_allclose(out[0, 0], [310 * -0.05 + 23.5, 300 * 0.1 + 31.5])
    assert np.isnan(out[1, 0]).all()  # behind the camera
    out_t = project(torch.tensor(pts), INTR)
    np.testing.assert_allclose(out_t.numpy(), out, equal_nan=True)


def test_invalid_depth_dropped_and_range():
    depth = np.full((48, 64), 0.8, dtype=np.float32)
    depth[0, 0] = 0.0
    depth[0, 1] = np.nan
    depth[0, 2] = np.inf
    depth[0, 3] = 0.02  # below min_depth
    depth[0, 4] = 12.0  # above max_depth
    points, pixels = backproject(depth, INTR, min_depth=0.05, max_depth=10.0)
    assert len(points) == 48 * 64 - 5
    assert not any(tuple(p) in {(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)} for p in pixels.tolist())
    assert valid_depth(depth, 0.05, 20.0).sum() == 48 * 64 - 4
    mask = np.zeros((48, 64), bool)
    mask[10:12, 20:25] = True
    points, pixels = backproject(depth, INTR, mask)
    assert len(points) == 10 and (pixels[:, 0] >= 10).all() and (pixels[:, 1] < 25).all()
    with pytest.raises(ValueError, match="mask shape"):
        backproject(depth, INTR, mask[:10])


def test_outlier_removal_keeps_alignment():
    depth = np.full((48, 64), 1.0, dtype=np.float32)
    depth[20, 30] = 3.0  # a flying pixel far behind the plane
    mask = np.ones((48, 64), bool)
    cloud = object_cloud(depth, INTR, mask, nb_neighbors=10, std_ratio=2.0)
    assert len(cloud) == 48 * 64 - 1
    assert [20, 30] not in cloud.pixels.tolist()
    # every kept point still back-projects from its own pixel
    np.testing.assert_allclose(project(cloud.points.astype(np.float64), INTR), cloud.pixels, atol=1e-3)
    idx = statistical_outlier_index(np.zeros((5, 3)), nb_neighbors=20)
    assert idx.tolist() == [0, 1, 2, 3, 4]


def test_pixels_to_mask_dilation():
    m = pixels_to_mask(np.array([[5, 5], [100, 100]]), (20, 20), dilation=0)
    assert m.sum() == 1 and m[5, 5]
    m2 = pixels_to_mask(np.array([[5, 5]]), (20, 20), dilation=2)
    assert m2[5, 7] and m2[7, 5] and not m2[7, 7] and m2.sum() > 9


def test_statistical_outlier_removal_keeps_what_open3d_keeps():
    """The k-d tree implementation keeps exactly the points open3d's remove_statistical_outlier keeps."""
    import open3d as o3d

    from semcorr.perception.backproject import statistical_outlier_index

    rng = np.random.default_rng(0)
    surface = rng.normal(size=(3000, 3)) * [0.04, 0.04, 0.002] + [0.0, 0.0, 0.6]
    strays = rng.uniform(-0.1, 0.1, size=(60, 3)) + [0.0, 0.0, 0.6]
    points = np.concatenate([surface, strays])[rng.permutation(3060)]
    for k, ratio in ((20, 2.0), (8, 1.0)):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        _, ref = pcd.remove_statistical_outlier(nb_neighbors=k, std_ratio=ratio)
        kept = statistical_outlier_index(points, k, ratio)
        np.testing.assert_array_equal(kept, np.sort(np.asarray(ref)))
        assert 0 < len(kept) < len(points)
    assert len(statistical_outlier_index(points[:10], 20)) == 10  # fewer points than neighbours: all kept
