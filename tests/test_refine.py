"""Collision-free pose refinement: penetration detection, the shortest push-out translation and its cap."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from semcorr.refine import RefineSettings, estimate_normals, median_spacing, penetration, refine_pose


def sphere(n: int, radius: float, centre) -> np.ndarray:
    """(n, 3) near-uniform points on a sphere surface (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5 ** 0.5) * i
    d = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    return d * radius + np.asarray(centre, float)


def plane_patch(z: float = 0.8, half: float = 0.1, n: int = 81) -> np.ndarray:
    """Square patch of the plane Z = z (camera frame), facing the camera at the origin."""
    g = np.linspace(-half, half, n)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def box_cloud(half=(0.05, 0.05, 0.05), n: int = 20000):
    """Surface points and exact outward normals of an axis-aligned box centred at the origin."""
    import trimesh

    mesh = trimesh.creation.box(extents=2 * np.asarray(half))
    pts, face = trimesh.sample.sample_surface_even(mesh, n, seed=0)
    return np.asarray(pts), mesh.face_normals[face], np.asarray(half)


def box_sdf(points, half):
    q = np.abs(points) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_sphere_pushed_into_plane_minimal_motion():
    """A 3 cm sphere 1 cm behind a camera-facing plane (estimated normals) is pushed back ≈ 1 cm + margin."""
    settings = RefineSettings()
    a = sphere(2000, 0.03, [0, 0, 0.8 - 0.03 + 0.01])
    res = refine_pose(np.eye(4), a, plane_patch(), None, settings)
    assert res.applied and res.converged and res.iterations >= 1
    assert res.penetration_before == pytest.approx(0.01, abs=5e-4)
    assert res.penetration_after < settings.tolerance
    direction = res.correction / np.linalg.norm(res.correction)
    assert direction @ [0, 0, -1] > 0.999  # along the plane normal, towards the camera
    assert 0.01 <= np.linalg.norm(res.correction) <= 2 * (0.01 + settings.margin)
    moved = a + res.correction
    assert moved[:, 2].max() <= 0.8 + settings.tolerance  # independent check: all on the camera side
    assert np.allclose(res.T_refined[:3, 3], res.correction) and np.allclose(res.T_refined[:3, :3], np.eye(3))


def test_non_colliding_pose_is_unchanged():
    a_start = sphere(500, 0.02, [0, 0, 0])
    T_pred = pose([0.3, -0.2, 0.5], [0.01, -0.02, 0.8 - 0.02 - 0.005])  # 5 mm in front of the plane
    res = refine_pose(T_pred, a_start, plane_patch())
    assert not res.applied and res.iterations == 0 and res.converged
    assert np.array_equal(res.T_refined, T_pred) and res.T_refined is not T_pred
    assert np.array_equal(res.correction, np.zeros(3)) and res.penetration_before == 0.0


def test_general_pose_keeps_rotation_and_pushes_out_of_box():
    pts_b, nrm_b, half = box_cloud()
    a_start = sphere(1500, 0.02, [0, 0, 0]) + [0.3, 0.1, -0.2]  # observed somewhere else
    T_pred = pose([0.1, 0.7, -0.4], [0, 0, 0])
    T_pred[:3, 3] = [0.01, -0.005, half[2] + 0.02 - 0.01] - T_pred[:3, :3] @ [0.3, 0.1, -0.2]  # 1 cm into the top
    res = refine_pose(T_pred, a_start, pts_b, nrm_b)
    moved = a_start @ res.T_refined[:3, :3].T + res.T_refined[:3, 3]
    assert res.converged and np.allclose(res.T_refined[:3, :3], T_pred[:3, :3])
    assert box_sdf(moved, half).min() >= -RefineSettings().tolerance
    assert res.correction @ [0, 0, 1] / np.linalg.norm(res.correction) > 0.99
    assert np.linalg.norm(res.correction) <= 2 * (0.01 + RefineSettings().margin)


def test_box_edge_contact_is_resolved():
    """Pushed diagonally into an edge: contacts on two faces; the result must clear both."""
    pts_b, nrm_b, half = box_cloud()
    d = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    a = sphere(1500, 0.02, np.array([half[0], 0, half[2]]) + d * (0.02 - 0.006))
    assert box_sdf(a, half).min() < -0.003
    res = refine_pose(np.eye(4), a, pts_b, nrm_b)
    assert res.converged and box_sdf(a + res.correction, half).min() >= -RefineSettings().tolerance
    assert np.linalg.norm(res.correction) <= 2 * (0.006 + RefineSettings().margin)


def inner_corner(n: int = 61):
    """An L-shaped B seen from its open side: floor top z = 0 (x in [0, 0.1]) with normal +z and wall face
    x = 0 (z in [0, 0.1]) with normal +x; B fills x < 0 or z < 0."""
    g, y = np.meshgrid(np.linspace(0, 0.1, n), np.linspace(-0.05, 0.05, n))
    floor = np.stack([g.ravel(), y.ravel(), np.zeros(g.size)], axis=1)
    wall = np.stack([np.zeros(g.size), y.ravel(), g.ravel()], axis=1)
    normals = np.vstack([np.tile([0.0, 0.0, 1.0], (g.size, 1)), np.tile([1.0, 0.0, 0.0], (g.size, 1))])
    return np.vstack([floor, wall]), normals


def test_inner_corner_needs_the_combined_direction():
    """A sphere pushed 3 mm into the wall and 8 mm into the floor of an inner corner: neither face normal alone
    clears it and the depth-weighted mean normal (mostly +z) needs ≈ 2 cm; the shortest exit is the constructed
    push reversed, (3, 0, 8) mm (8.5 mm, less the tolerance, plus the margin)."""
    b, n = inner_corner()
    a = sphere(2000, 0.02, [0.02 - 0.003, 0, 0.02 - 0.008])
    settings = RefineSettings()
    res = refine_pose(np.eye(4), a, b, n, settings)
    assert res.applied and res.resolved and res.iterations == 1
    moved = a + res.correction
    assert moved[:, 0].min() >= -settings.tolerance and moved[:, 2].min() >= -settings.tolerance  # out of both
    constructed = np.array([0.003, 0.0, 0.008])
    assert res.correction @ constructed / (np.linalg.norm(res.correction) * np.linalg.norm(constructed)) > 0.995
    length = np.linalg.norm(constructed)
    assert length - settings.tolerance <= res.distance <= length + settings.margin + 5e-4


def test_correction_is_capped_and_reported_unresolved():
    """1.5 cm behind a wide plane needs ≈ 1.6 cm; with an 8 mm cap A moves at most 8 mm (least penetrating pose
    within the cap, or the original pose with keep_partial=False) and the result says unresolved."""
    a = sphere(1500, 0.03, [0, 0, 0.8 - 0.03 + 0.015])
    capped = RefineSettings(max_correction=0.008)
    res = refine_pose(np.eye(4), a, plane_patch(), None, capped)
    assert not res.resolved and res.applied
    assert res.distance <= capped.max_correction + 1e-9 and res.distance > 0.5 * capped.max_correction
    assert res.penetration_before == pytest.approx(0.015, abs=5e-4)
    assert res.penetration_after == pytest.approx(0.015 - res.distance, abs=1e-3) and res.n_penetrating_after > 0
    record = res.to_json()
    assert record["resolved"] is False and record["max_correction_m"] == 0.008
    assert record["penetration_after_m"] > 0 and record["correction_distance_m"] == pytest.approx(res.distance)
    kept = refine_pose(np.eye(4), a, plane_patch(), None, RefineSettings(max_correction=0.008, keep_partial=False))
    assert not kept.resolved and not kept.applied and np.array_equal(kept.T_refined, np.eye(4))
    assert kept.penetration_after == pytest.approx(kept.penetration_before)
    free = refine_pose(np.eye(4), a, plane_patch())  # the default cap (5 cm) clears it
    default = RefineSettings()
    assert free.resolved and 0.015 - default.tolerance <= free.distance <= 0.015 + default.margin + 5e-4


def test_up_direction_is_a_candidate():
    """A sphere in an inner corner pushed 8 mm into the floor only (1 mm off the wall): with up = +z the
    shortest exit is straight up; a wrong up (into B) is dropped, never followed."""
    b, n = inner_corner()
    a = sphere(2000, 0.02, [0.021, 0, 0.012])
    res = refine_pose(np.eye(4), a, b, n, up=[0, 0, 2.0])
    assert res.resolved and res.correction @ [0, 0, 1] / res.distance > 0.99
    assert res.distance <= 0.008 + RefineSettings().margin + 5e-4
    down = refine_pose(np.eye(4), a, b, n, up=[0, 0, -1.0])
    assert down.resolved and down.correction[2] > 0


@pytest.fixture(scope="module")
def mug_cloud(tmp_path_factory):
    import trimesh

    from semcorr.sim.assets import generate_mug

    asset = generate_mug("train", 0, 0, tmp_path_factory.mktemp("assets"), texture=False, decompose=False)
    mesh = trimesh.load(asset.mesh_path, force="mesh", process=False)
    pts, face = trimesh.sample.sample_surface(mesh, 30000, seed=0)
    return mesh, np.asarray(pts), mesh.face_normals[face], asset.params


def _mug_signed_distance(mesh, points):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


@pytest.mark.parametrize("push", [0.003, 0.01])
def test_sphere_pushed_into_mug_wall(mug_cloud, push):
    """Mug frame (z up, handle +x): a 2 cm sphere pushed into the outer wall at -x, by less / more than
    the wall is thick (≈ 5 mm), ends outside the watertight mesh (open3d signed distance)."""
    mesh, pts, nrm, params = mug_cloud
    zc = 0.5 * params["height"]
    band = (np.abs(pts[:, 1]) < 0.002) & (np.abs(pts[:, 2] - zc) < 0.002) & (pts[:, 0] < 0)
    x_wall = pts[band, 0].min()
    a = sphere(1500, 0.02, [x_wall - 0.02 + push, 0, zc])
    assert _mug_signed_distance(mesh, a).min() < -min(push, params["wall"]) * 0.4  # really inside the wall
    settings = RefineSettings()
    res = refine_pose(np.eye(4), a, pts, nrm, settings)
    assert res.applied and res.converged
    assert _mug_signed_distance(mesh, a + res.correction).min() >= -settings.tolerance
    assert res.correction @ [-1, 0, 0] / np.linalg.norm(res.correction) > 0.95  # radially out of the wall
    assert np.linalg.norm(res.correction) <= 2 * (push + settings.margin)


def test_penetration_depth_and_lateral_gate():
    b = plane_patch()
    n = np.tile([0.0, 0.0, -1.0], (len(b), 1))
    pts = np.array([[0.0, 0.0, 0.805],     # 5 mm behind the plane
                    [0.0, 0.0, 0.795],     # 5 mm in front
                    [0.0, 0.0, 0.8005],    # within tolerance
                    [0.11, 0.0, 0.805],    # behind the plane level, 1 cm beside the patch
                    [0.0, 0.0, 0.85]])     # deeper than contact_radius: not detected
    pen = penetration(pts, b, n)
    assert pen.depth[0] == pytest.approx(0.005) and pen.depth[1] == 0.0
    assert pen.penetrating.tolist() == [True, False, False, False, False]
    assert median_spacing(b) == pytest.approx(0.0025)


def test_estimated_normals_face_the_camera():
    nrm = estimate_normals(plane_patch())
    assert np.allclose(nrm, [0, 0, -1], atol=1e-6)


def test_bad_inputs_raise_clear_errors():
    b = plane_patch()
    a = sphere(100, 0.02, [0, 0, 0.79])
    with pytest.raises(ValueError, match="points_a_start is empty"):
        refine_pose(np.eye(4), np.zeros((0, 3)), b)
    with pytest.raises(ValueError, match="points_b is empty"):
        refine_pose(np.eye(4), a, np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"points_b must be \(N, 3\)"):
        refine_pose(np.eye(4), a, b[:, :2])
    with pytest.raises(ValueError, match="non-finite"):
        refine_pose(np.eye(4), np.vstack([a, [np.nan, 0, 0]]), b)
    with pytest.raises(ValueError, match="T_pred must be a finite"):
        refine_pose(np.eye(3), a, b)
    with pytest.raises(ValueError, match="not rigid"):
        refine_pose(np.diag([2.0, 1, 1, 1]), a, b)
    with pytest.raises(ValueError, match="normals_b must be"):
        refine_pose(np.eye(4), a, b, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="zero or non-finite"):
        refine_pose(np.eye(4), a, b, np.zeros_like(b))
    with pytest.raises(ValueError, match="at least 3"):
        refine_pose(np.eye(4), a, b[:2])
    with pytest.raises(ValueError, match="contact_radius"):
        RefineSettings(contact_radius=0.0)
    with pytest.raises(ValueError, match="max_iterations"):
        RefineSettings(max_iterations=0)
    with pytest.raises(ValueError, match="up must be a finite nonzero"):
        refine_pose(np.eye(4), a, b, up=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="up must be"):
        refine_pose(np.eye(4), a, b, up=[0.0, 1.0])


@pytest.mark.parametrize("kwargs, field", [
    ({"max_correction": 0.0}, "max_correction"), ({"max_correction": float("nan")}, "max_correction"),
    ({"max_correction": -0.01}, "max_correction"), ({"search_step": 0.0}, "search_step"),
    ({"search_step": 0.06}, "search_step"), ({"search_tol": 0.003}, "search_tol"),
    ({"max_lateral": 0.0}, "max_lateral"), ({"margin": -0.001}, "margin"), ({"tolerance": -1e-3}, "tolerance"),
])
def test_bad_settings_raise(kwargs, field):
    with pytest.raises(ValueError, match=f"RefineSettings.{field}"):
        RefineSettings(**kwargs)


@pytest.mark.slow  # pybullet scenes (≈ 3 s)
def test_sim_pour_scene_observed_clouds(tmp_path):
    """Single-view clouds of a rendered Mug-Pour scene, B's normals estimated (towards the camera): the oracle
    pour pose is left unchanged; the same pose lowered 4 cm into B is pushed out of B's mesh."""
    import trimesh

    from semcorr.perception.backproject import object_cloud
    from semcorr.sim.assets import generate_mugs
    from semcorr.sim.demos import make_pour_scene

    mug_a, mug_b = generate_mugs("test", 2, 0, tmp_path, texture=False, decompose=False)
    mesh_b = trimesh.load(mug_b.mesh_path, force="mesh", process=False)
    for seed in (0, 1):
        scene = make_pour_scene(mug_a, mug_b, seed)
        meta = {k: np.array(v) for k, v in scene.meta.items() if k.startswith("T_world")}
        T_camera_from_world = np.linalg.inv(meta["T_world_from_camera"])
        T_goal_from_start = (T_camera_from_world @ meta["T_world_from_a_goal"] @ np.linalg.inv(meta["T_world_from_a"])
                             @ meta["T_world_from_camera"])
        a = object_cloud(scene.frame.depth, scene.intrinsics, scene.mask_a).points
        b = object_cloud(scene.frame.depth, scene.intrinsics, scene.mask_b).points
        T_world_down = np.eye(4)
        T_world_down[2, 3] = -0.04
        T_pred = T_camera_from_world @ T_world_down @ meta["T_world_from_camera"] @ T_goal_from_start

        mesh_b_cam = mesh_b.copy().apply_transform(T_camera_from_world @ meta["T_world_from_b"])
        sdf = lambda T: _mug_signed_distance(mesh_b_cam, a @ T[:3, :3].T + T[:3, 3]).min()  # noqa: E731
        oracle = refine_pose(T_goal_from_start, a, b)
        assert not oracle.applied and np.array_equal(oracle.T_refined, T_goal_from_start)
        assert sdf(T_pred) < -0.002  # really inside B's wall
        res = refine_pose(T_pred, a, b)
        assert res.applied and res.converged and sdf(res.T_refined) >= -RefineSettings().tolerance
        assert np.linalg.norm(res.correction) < 0.06


def test_estimated_normals_agree_with_open3d_and_face_the_camera():
    """PCA normals of the radius/k-NN neighbourhood, oriented to the camera: open3d's hybrid estimate."""
    import open3d as o3d

    rng = np.random.default_rng(1)
    theta, h = rng.uniform(0, np.pi, 2000), rng.uniform(-0.05, 0.05, 2000)  # the camera-facing half of a cylinder
    pts = np.stack([0.04 * np.cos(theta), h, 0.6 - 0.04 * np.sin(theta)], axis=1)
    settings = RefineSettings()
    normals = estimate_normals(pts, settings)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=settings.normal_radius,
                                                              max_nn=settings.normal_max_nn))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    agree = (normals * np.asarray(pcd.normals)).sum(axis=1)
    assert agree.min() > 0.999
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert ((normals * -pts).sum(axis=1) > 0).all()  # towards the camera at the origin
    lonely = estimate_normals(np.array([[0.0, 0.0, 0.5], [1.0, 0.0, 0.5], [0.0, 1.0, 0.5]]), settings)
    np.testing.assert_allclose(lonely[0], [0.0, 0.0, -1.0], atol=1e-9)  # no neighbours: towards the camera
