"""Camera, rendering (depth/masks/intrinsics consistency), body poses, demonstrations and scenes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from semcorr.sim.assets import generate_mug, generate_rack
from semcorr.sim.demos import (DemoConfig, asset_from_meta, make_pour_demo, make_pour_scene, make_rack_demo, trajectory,
                               write_records)
from semcorr.geometry import transform_points
from semcorr.sim.world import Camera, SimWorld
from semcorr.types import Intrinsics


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    cache = tmp_path_factory.mktemp("assets")
    return {"a": generate_mug("train", 0, 0, cache), "b": generate_mug("test", 0, 0, cache),
            "rack": generate_rack(0, 0, cache), "cache": cache}


def backproject(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Independent reference for the tests: (H, W, 3) camera-frame points (metres) of a z-depth image (H, W); invalid pixels give z = 0."""
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    z = np.asarray(depth, np.float64)
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=-1)


def _pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_camera_geometry():
    cam = Camera.table_view(distance=0.9, elevation_deg=45, azimuth_deg=-90, target=(0.1, 0.0, 0.05))
    T = cam.T_world_from_camera
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3)) and np.isclose(np.linalg.det(T[:3, :3]), 1)
    z = T[:3, 2]
    to_target = np.array([0.1, 0, 0.05]) - T[:3, 3]
    assert np.allclose(z, to_target / np.linalg.norm(to_target))  # optical axis hits the target
    assert np.isclose(np.linalg.norm(to_target), 0.9) and np.isclose(np.degrees(np.arcsin(-z[2])), 45)
    assert T[2, 1] < 0  # image y (down) points down in the world
    K = cam.intrinsics
    f = 240 / np.tan(np.radians(45 / 2))
    assert K.fx == pytest.approx(f, rel=1e-5) and K.fy == pytest.approx(f, rel=1e-5)
    assert (K.cx, K.cy, K.width, K.height) == (319.5, 239.5, 640, 480)
    with pytest.raises(ValueError, match="coincide"):
        Camera.look_at([0, 0, 1], [0, 0, 1])


def test_depth_buffer_to_metric():
    cam = Camera.table_view(near=0.1, far=2.0)
    for z in (0.1, 0.5, 1.7):
        d = (1 / 0.1 - 1 / z) / (1 / 0.1 - 1 / 2.0)  # OpenGL non-linear depth of z-distance z
        assert cam.depth_from_buffer(np.array([[d]]))[0, 0] == pytest.approx(z, rel=1e-5)
    assert cam.depth_from_buffer(np.array([[1.0]]))[0, 0] == 0  # nothing hit


@pytest.mark.parametrize("azimuth,elevation", [(-90, 45), (-50, 38), (-120, 55)])
def test_masks_depth_and_backprojection_hit_the_surface(assets, azimuth, elevation):
    cam = Camera.table_view(distance=0.85, elevation_deg=elevation, azimuth_deg=azimuth)
    T_a = _pose([0, 0, 0.7], [-0.08, 0.03, 0.0])
    T_b = _pose([0.3, -0.2, 0.4], [0.1, -0.02, 0.06])  # tilted, floating
    with SimWorld() as world:
        ids = world.add_object(assets["a"], T_a), world.add_object(assets["b"], T_b)
        out = world.render(cam)
    assert out.color.shape == (480, 640, 3) and out.color.dtype == np.uint8
    assert out.depth.dtype == np.float32 and out.segmentation.shape == (480, 640)
    pts = backproject(out.depth, out.intrinsics)
    for uid, asset, T in zip(ids, (assets["a"], assets["b"]), (T_a, T_b)):
        mask = out.mask(uid)
        assert mask.sum() > 1000
        assert (out.depth[mask] > 0).all()  # mask pixels have valid depth
        in_obj = transform_points(np.linalg.inv(T), transform_points(cam.T_world_from_camera, pts[mask]))
        mesh = trimesh.load(asset.mesh_path, force="mesh")
        surface = trimesh.sample.sample_surface_even(mesh, 60000, seed=0)[0]
        dist, _ = cKDTree(surface).query(in_obj)
        assert np.percentile(dist, 95) < 0.003 and dist.max() < 0.006, (np.percentile(dist, 95), dist.max())
    # table pixels lie on z = 0
    table = out.mask(world.table)
    assert table.sum() > 10000
    z_world = transform_points(cam.T_world_from_camera, pts[table])[:, 2]
    assert np.abs(z_world).max() < 0.003


def test_perception_backprojection_agrees(assets):
    perception = pytest.importorskip("semcorr.perception.backproject")
    cam = Camera.table_view()
    with SimWorld() as world:
        uid = world.add_object(assets["a"], np.eye(4))
        out = world.render(cam)
    ours = backproject(out.depth, out.intrinsics)[out.mask(uid)]
    theirs, pixels = perception.backproject(out.depth, out.intrinsics, out.mask(uid))
    assert len(theirs) == len(ours) and np.abs(theirs - ours).max() < 1e-5
    # and projecting the object's origin lands inside its silhouette's bounding box
    origin_cam = transform_points(cam.T_camera_from_world, np.zeros((1, 3)))
    row, col = perception.project(origin_cam, out.intrinsics)[0]
    rows, cols = np.nonzero(out.mask(uid))
    assert rows.min() - 3 <= row <= rows.max() + 3 and cols.min() <= col <= cols.max()


def test_depth_noise_is_seeded():
    cam = Camera.table_view()
    with SimWorld() as world:
        clean = world.render(cam).depth
        n1 = world.render(cam, depth_noise_std=0.002, rng=np.random.default_rng(0)).depth
        n2 = world.render(cam, depth_noise_std=0.002, rng=np.random.default_rng(0)).depth
        with pytest.raises(ValueError, match="rng"):
            world.render(cam, depth_noise_std=0.002)
    valid = clean > 0
    assert np.array_equal(n1, n2) and np.array_equal(n1 > 0, valid)
    err = (n1 - clean)[valid] / clean[valid] ** 2
    assert 0.0015 < err.std() < 0.0025


def test_body_pose_roundtrip_with_centre_of_mass(assets):
    T = _pose([0.4, -0.3, 1.2], [0.05, 0.1, 0.2])
    with SimWorld() as world:
        uid = world.add_object(assets["a"], T, dynamic=True)
        assert np.allclose(world.pose(uid), T, atol=1e-6)
        T2 = _pose([0, 0.2, 0], [0, 0, 0.3])
        world.set_pose(uid, T2)
        assert np.allclose(world.pose(uid), T2, atol=1e-6)


def test_trajectory_endpoints_and_lift():
    T0, T1 = _pose([0, 0, 0], [0, 0, 0]), _pose([0, 1.0, 0], [0.2, 0, 0.1])
    traj = trajectory(T0, T1, 9, lift=0.1)
    assert traj.shape == (9, 4, 4) and np.allclose(traj[0], T0) and np.allclose(traj[-1], T1)
    assert traj[4, 2, 3] == pytest.approx(0.05 + 0.1)
    with pytest.raises(ValueError):
        trajectory(T0, T1, 1, 0.1)


@pytest.mark.parametrize("setting", ["upright", "arbitrary"])
def test_pour_demo(assets, setting):
    demo = make_pour_demo(assets["a"], assets["b"], seed=1, config=DemoConfig(setting=setting, n_frames=5))
    assert len(demo.frames) == 5 and demo.poses_a.shape == (5, 4, 4) and demo.poses_b.shape == (5, 4, 4)
    m = demo.meta
    T_wc = np.array(m["T_world_from_camera"])
    assert np.allclose(T_wc @ demo.poses_a[0], m["T_world_from_a"]) and np.allclose(T_wc @ demo.poses_a[-1],
                                                                                    m["T_world_from_a_goal"])
    assert np.allclose(demo.poses_b, demo.poses_b[0])
    R_a = np.array(m["T_world_from_a"])[:3, :3]
    if setting == "upright":
        assert R_a[2, 2] > 1 - 1e-9
    # A rests on the table initially (lowest point just above z = 0)
    v = trimesh.load(assets["a"].mesh_path, force="mesh").vertices
    low = transform_points(np.array(m["T_world_from_a"]), v)[:, 2].min()
    assert 0 < low < 0.005
    # masks agree with the first depth frame and with the pose: mask points lie on A's surface
    K = demo.intrinsics
    pts = backproject(demo.frames[0].depth, K)[demo.mask_a]
    in_a = transform_points(np.linalg.inv(demo.poses_a[0]), pts)
    surface = trimesh.sample.sample_surface_even(trimesh.load(assets["a"].mesh_path, force="mesh"), 30000, seed=0)[0]
    assert np.percentile(cKDTree(surface).query(in_a)[0], 95) < 0.003
    assert not (demo.mask_a & demo.mask_b).any()
    # A has moved between the first and last frame
    assert np.abs(demo.frames[0].depth - demo.frames[-1].depth).max() > 0.05


def test_rack_demo_two_frames(assets):
    demo = make_rack_demo(assets["a"], assets["rack"], seed=2,
                          config=DemoConfig(setting="arbitrary", n_frames=12, render_trajectory=False))
    assert len(demo.frames) == 2 and demo.poses_a.shape == (2, 4, 4)
    assert len(demo.meta["trajectory_T_world_from_a"]) == 12 and demo.meta["peg"] >= 0
    assert demo.mask_b.sum() > 500


def test_demo_and_scene_save_load(assets, tmp_path):
    io = pytest.importorskip("semcorr.perception.io")
    demo = make_pour_demo(assets["a"], assets["b"], seed=3, config=DemoConfig(n_frames=3))
    io.save_demonstration(demo, tmp_path / "demo")
    back = io.load_demonstration(tmp_path / "demo")
    assert len(back.frames) == 3 and np.array_equal(back.mask_a, demo.mask_a)
    assert np.allclose(back.poses_a, demo.poses_a) and back.intrinsics == demo.intrinsics
    valid = demo.frames[0].depth > 0
    assert np.abs(back.frames[0].depth[valid] - demo.frames[0].depth[valid]).max() <= 0.0006  # mm PNG
    assert back.meta["task"] == "pour"
    a2 = asset_from_meta(back.meta["asset_a"])
    assert a2.geometry == assets["a"].geometry
    moved = dict(back.meta["asset_a"], mesh_path=str(tmp_path / "gone" / "mesh.obj"))  # demo on another machine
    a3 = asset_from_meta(moved, cache_dir=tmp_path / "regen")
    assert a3.mesh_path.exists() and a3.geometry == assets["a"].geometry
    scene = make_pour_scene(assets["a"], assets["b"], seed=4)
    io.save_scene(scene, tmp_path / "scene")
    s2 = io.load_scene(tmp_path / "scene")
    assert np.array_equal(s2.mask_b, scene.mask_b) and "T_world_from_a_goal" in s2.meta
    paths = write_records([scene], tmp_path / "set")
    assert paths == [tmp_path / "set" / scene.name] and io.load_scene(paths[0]).name == scene.name
    with pytest.raises(ValueError, match="Demonstration or Scene"):
        write_records([object()], tmp_path / "set")


def test_user_urdf_object_loads_and_renders():
    import os

    import pybullet_data

    from semcorr.sim.assets import user_object

    mug = user_object(os.path.join(pybullet_data.getDataPath(), "objects", "mug.urdf"))
    assert mug.is_urdf and mug.parts_path is None and mug.geometry is None
    T = _pose([0, 0, 0.5], [0.02, 0.0, 0.05])
    with SimWorld() as world:
        uid = world.add_object(mug, T)
        assert np.allclose(world.pose(uid), T, atol=1e-6)
        out = world.render(Camera.table_view())
        assert out.mask(uid).sum() > 1000
        probe = world.add_parts_probe(mug, T)  # its own collision shapes
        assert world.penetration(probe, uid) > 0.01
