"""Behavioural contract checks for ``semcorr.trackers`` plugins, and the synthetic RGB-D demonstration
they run on (a mug-like mesh pouring towards a static second mug on a table, ray-cast on the CPU with
``open3d.t.geometry.RaycastingScene``; known poses and depth)."""

from __future__ import annotations

import numpy as np

from semcorr.contracts import Tracker
from semcorr.types import Demonstration, Intrinsics, RGBDFrame


def mug_mesh(radius: float = 0.04, height: float = 0.09, wall: float = 0.005, handle: bool = True):
    """Watertight-enough mug (trimesh): revolved cup (axis +z, base at z = 0) plus a torus handle on +x."""
    import trimesh

    profile = np.array([[0.0, 0.0], [radius, 0.0], [radius, height], [radius - wall, height],
                        [radius - wall, wall], [0.0, wall]])
    parts = [trimesh.creation.revolve(profile, sections=48)]
    if handle:
        torus = trimesh.creation.torus(major_radius=0.025, minor_radius=0.006, major_sections=32, minor_sections=12)
        torus.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        torus.apply_translation([radius + 0.008, 0.0, height / 2])
        parts.append(torus)
    return trimesh.util.concatenate(parts)


def _rot(axis, angle: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle).as_matrix()


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def render_rgbd(meshes, intrinsics: Intrinsics, checker: float = 0.015):
    """Ray-cast ``meshes`` = [(vertices (V, 3) camera frame metres, faces (F, 3), rgb (3,) in [0, 1],
    local vertices (V, 3) in the object's own frame)].

    Returns ``color`` (H, W, 3) uint8 (Lambert shading × a 3-D checker texture of ``checker`` metres fixed
    to each object), ``depth`` (H, W) float32 metres (0 = no hit) and ``ids`` (H, W) int (index into
    ``meshes``, -1 = none)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for v, f, _, _ in meshes:
        scene.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
    h, w = intrinsics.height, intrinsics.width
    rows, cols = np.mgrid[0:h, 0:w]
    dirs = np.stack([(cols - intrinsics.cx) / intrinsics.fx, (rows - intrinsics.cy) / intrinsics.fy,
                     np.ones_like(rows, float)], -1)
    rays = np.concatenate([np.zeros_like(dirs), dirs], -1).reshape(-1, 6).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = hit["t_hit"].numpy().reshape(h, w)  # direction has z = 1, so t_hit is the depth
    gid = hit["geometry_ids"].numpy().reshape(h, w).astype(np.int64)
    normals = hit["primitive_normals"].numpy().reshape(h, w, 3)
    prim = hit["primitive_ids"].numpy().reshape(h, w).astype(np.int64)
    uv = hit["primitive_uvs"].numpy().reshape(h, w, 2)
    ok = np.isfinite(t_hit)
    ids = np.where(ok, gid, -1)
    depth = np.where(ok, t_hit, 0).astype(np.float32)
    light = np.array([0.3, -0.6, -0.75]) / np.linalg.norm([0.3, -0.6, -0.75])
    shade = 0.35 + 0.65 * np.abs(normals @ light)
    rgb = np.zeros((h, w, 3))
    for k, (_, f, c, local) in enumerate(meshes):
        sel = ids == k
        tri = np.asarray(local, float)[np.asarray(f)[prim[sel]]]  # (n, 3 corners, 3)
        u, v = uv[sel, 0:1], uv[sel, 1:2]
        p_local = (1 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]
        cell = np.floor(p_local / checker).astype(np.int64).sum(axis=1) % 2
        rgb[sel] = np.asarray(c)[None] * (shade[sel] * (0.6 + 0.4 * cell))[:, None]
    return (np.clip(rgb, 0, 1) * 255).round().astype(np.uint8), depth, ids


def synthetic_demo(
    n_frames: int = 12,
    width: int = 240,
    height: int = 180,
    fov_deg: float = 55.0,
    pour_deg: float = 90.0,
    spin_deg: float = 50.0,
    noise_std: float = 0.0,
    seed: int = 0,
) -> Demonstration:
    """A pouring demonstration: mug A leaves the table, moves over mug B and tilts by ``pour_deg`` about the
    world axis pointing away from the camera while turning by ``spin_deg`` about its own axis (the handle
    starts turned towards the camera; large spins hide it, which makes tracking ambiguous — the mug is
    otherwise rotationally symmetric); B and the table are static. Camera 0.6 m away, looking 30°
    down. Depth noise: Gaussian ``noise_std`` metres, then millimetre quantisation when > 0.
    ``meta["interaction_frame"]`` is the last frame (closest approach)."""
    rng = np.random.default_rng(seed)
    f = 0.5 * width / np.tan(np.deg2rad(fov_deg) / 2)
    intr = Intrinsics(f, f, (width - 1) / 2, (height - 1) / 2, width, height)
    T_cam_from_world = _pose(_rot([1, 0, 0], np.deg2rad(120)), [0.0, 0.04, 0.6])
    mug = mug_mesh()
    bowl = mug_mesh(radius=0.05, height=0.07, handle=False)
    table_v = np.array([[-0.4, -0.3, 0], [0.4, -0.3, 0], [0.4, 0.5, 0], [-0.4, 0.5, 0]], float)
    table_f = np.array([[0, 1, 2], [0, 2, 3]])
    jitter = rng.uniform(-1, 1, size=4)
    spin = np.deg2rad(spin_deg)
    spin0 = -np.pi / 2 + spin / 2 + 0.2 * jitter[0]  # handle towards the camera ± half the spin
    start = _pose(_rot([0, 0, 1], spin0), [-0.13 + 0.01 * jitter[1], 0.0, 0.0])
    lift = _pose(_rot([0, 0, 1], spin0), [-0.11, 0.0, 0.10])
    R_pour = _rot([0, 1, 0], np.deg2rad(pour_deg)) @ _rot([0, 0, 1], -np.pi / 2 - spin / 2 + 0.2 * jitter[2])
    pour = _pose(R_pour, [-0.055 + 0.005 * jitter[3], 0.0, 0.125])
    W_b = _pose(np.eye(3), [0.06, 0.0, 0.0])

    from scipy.spatial.transform import Rotation, Slerp

    keys = [start, lift, pour]
    key_t = np.array([0.0, 0.35, 1.0])
    slerp = Slerp(key_t, Rotation.from_matrix(np.stack([k[:3, :3] for k in keys])))
    s = np.linspace(0, 1, n_frames)
    s = 3 * s**2 - 2 * s**3  # smooth start and stop
    trans = np.stack([np.interp(s, key_t, [k[:3, 3][i] for k in keys]) for i in range(3)], -1)
    rots = slerp(s).as_matrix()
    poses_a = np.stack([T_cam_from_world @ _pose(R, p) for R, p in zip(rots, trans)])
    pose_b = T_cam_from_world @ W_b

    def world(v: np.ndarray, T: np.ndarray) -> np.ndarray:
        return v @ T[:3, :3].T + T[:3, 3]

    frames, ids0 = [], None
    for t in range(n_frames):
        color, depth, ids = render_rgbd(
            [(world(mug.vertices, poses_a[t]), mug.faces, (0.85, 0.3, 0.2), mug.vertices),
             (world(bowl.vertices, pose_b), bowl.faces, (0.2, 0.45, 0.85), bowl.vertices),
             (world(table_v, T_cam_from_world), table_f, (0.6, 0.6, 0.55), table_v)],
            intr,
        )
        if noise_std > 0:
            depth = np.where(depth > 0, np.round((depth + rng.normal(0, noise_std, depth.shape)) * 1000) / 1000, 0)
        frames.append(RGBDFrame(color, depth.astype(np.float32)))
        if t == 0:
            ids0 = ids
    return Demonstration(
        frames=frames, intrinsics=intr, mask_a=ids0 == 0, mask_b=ids0 == 1,
        poses_a=poses_a, poses_b=np.repeat(pose_b[None], n_frames, axis=0), name=f"synthetic_pour_{seed}",
        meta={"interaction_frame": n_frames - 1, "source": "semcorr.testing.trackers.synthetic_demo"},
    )


def pose_errors(T_est: np.ndarray, T_true: np.ndarray, points: np.ndarray | None = None):
    """Per-frame (translation error m, rotation error deg) between (T, 4, 4) trajectories. With ``points``
    (N, 3) the translation error is measured at their centroid (the object), else at the camera origin."""
    c = np.zeros(3) if points is None else np.asarray(points, float).mean(0)
    pe = T_est[:, :3, :3] @ c + T_est[:, :3, 3]
    pt = T_true[:, :3, :3] @ c + T_true[:, :3, 3]
    dR = np.einsum("tji,tjk->tik", T_est[:, :3, :3], T_true[:, :3, :3])
    cos = np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)
    return np.linalg.norm(pe - pt, axis=1), np.rad2deg(np.arccos(cos))


def mean_point_error(T_est: np.ndarray, T_true: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(T,) mean distance, metres, between ``points`` (N, 3, first frame) moved by each estimated and true
    transform (ADD): what a tracking error does to the object's points (small for spins of a symmetric
    object about its axis, unlike the rotation error)."""
    p = np.asarray(points, float)
    moved_est = np.einsum("tij,nj->tni", T_est[:, :3, :3], p) + T_est[:, None, :3, 3]
    moved_true = np.einsum("tij,nj->tni", T_true[:, :3, :3], p) + T_true[:, None, :3, 3]
    return np.linalg.norm(moved_est - moved_true, axis=-1).mean(axis=1)


def check_tracker(tracker: Tracker, max_translation: float = 0.01, max_rotation_deg: float = 5.0) -> None:
    """Assert that ``tracker`` follows the manipulator of a small synthetic demo: (T, 4, 4) float rigid
    transforms, T_0 = I, within ``max_translation`` metres (at the object's centroid) and
    ``max_rotation_deg`` of the truth on every frame, and the demo is left unchanged."""
    demo = synthetic_demo(n_frames=12, width=160, height=120, fov_deg=45.0, pour_deg=60.0, seed=1)
    depth0 = demo.frames[0].depth.copy()
    traj = tracker.track(demo)
    assert isinstance(traj, np.ndarray), f"track must return a numpy array, got {type(traj).__name__}"
    n = len(demo.frames)
    assert traj.shape == (n, 4, 4), f"track returned shape {traj.shape}, expected ({n}, 4, 4)"
    assert np.issubdtype(traj.dtype, np.floating), f"track returned dtype {traj.dtype}, expected float64"
    assert np.isfinite(traj).all(), "trajectory has NaN/inf"
    assert np.allclose(traj[0], np.eye(4), atol=1e-6), "T_0 must be the identity"
    R = traj[:, :3, :3]
    assert np.allclose(np.einsum("tji,tjk->tik", R, R), np.eye(3), atol=1e-5), "rotations are not orthonormal"
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-5), "rotations must have det +1"
    assert np.allclose(traj[:, 3], [0, 0, 0, 1]), "last row of every transform must be [0, 0, 0, 1]"
    truth = demo.poses_a @ np.linalg.inv(demo.poses_a[0])
    from semcorr.perception.backproject import backproject

    pts, _ = backproject(demo.frames[0].depth, demo.intrinsics, demo.mask_a)
    et, er = pose_errors(traj, truth, pts)
    worst = int(np.argmax(et / max_translation + er / max_rotation_deg))
    assert et.max() <= max_translation and er.max() <= max_rotation_deg, (
        f"tracking error too large: frame {worst} is off by {et[worst] * 1000:.1f} mm / {er[worst]:.2f} deg "
        f"(limits {max_translation * 1000:.0f} mm / {max_rotation_deg} deg)")
    assert np.array_equal(demo.frames[0].depth, depth0), "track modified the demonstration"
