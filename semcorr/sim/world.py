"""PyBullet session, bodies, camera and rendering.

One :class:`SimWorld` is one DIRECT pybullet client (no GUI), so evaluations never share state; use it as a
context manager. World frame: z up, metres, the table top is the plane z = 0.

Camera conventions: :class:`Camera` holds ``T_world_from_camera`` in the OpenCV convention (x right,
y down, z forward). Intrinsics are computed from the OpenGL projection matrix in the OpenCV pixel
convention used by :mod:`semcorr.perception.backproject`: the centre of integer pixel ``(v, u)`` is hit by
camera-frame points with ``u = fx x / z + cx``, ``v = fy y / z + cy`` (so ``cx = W/2 − 0.5`` for a centred
frustum). Depth images are metric z-depth (along the optical axis), 0 where nothing was hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
import functools
from scipy.spatial.transform import Rotation

from semcorr.sim.assets import ObjectAsset, RackParams, rack_params, rotation_z_to
from semcorr.types import Intrinsics

# OpenCV camera (x right, y down, z forward) -> OpenGL camera (x right, y up, z backward)
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


class DirectClient:
    """A pybullet DIRECT connection whose methods get ``physicsClientId`` bound (like
    ``pybullet_utils.BulletClient``, without its shared-memory probe and console noise)."""

    def __init__(self):
        self.id = p.connect(p.DIRECT)
        if self.id < 0:  # pragma: no cover
            raise RuntimeError("pybullet could not open a DIRECT client")

    def __getattr__(self, name):
        attr = getattr(p, name)
        if callable(attr):
            return functools.partial(attr, physicsClientId=self.id)
        return attr

    def disconnect(self) -> None:
        if self.id >= 0:
            p.disconnect(physicsClientId=self.id)
            self.id = -1


# ------------------------------------------------------------------------------------------- poses
def pose_to_matrix(position, quaternion_xyzw) -> np.ndarray:
    """(4, 4) transform from a position (3,) and a pybullet quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quaternion_xyzw, float)).as_matrix()
    T[:3, 3] = position
    return T


def matrix_to_pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    """(position, quaternion xyzw) of a (4, 4) rigid transform."""
    T = np.asarray(T, float)
    if T.shape != (4, 4):
        raise ValueError(f"expected a (4, 4) transform, got shape {T.shape}")
    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


# ------------------------------------------------------------------------------------------ camera
@dataclass(frozen=True)
class Camera:
    """A pinhole camera: OpenCV-convention ``T_world_from_camera`` (4, 4), image size, vertical field of
    view in degrees and near/far clipping planes in metres."""

    T_world_from_camera: np.ndarray
    width: int = 640
    height: int = 480
    fov_y_deg: float = 45.0
    near: float = 0.05
    far: float = 3.0

    @classmethod
    def look_at(cls, eye, target, up=(0.0, 0.0, 1.0), **kwargs) -> "Camera":
        """Camera at ``eye`` looking at ``target`` (world frame, metres), image-up roughly along ``up``."""
        eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
        z = target - eye
        if np.linalg.norm(z) < 1e-9:
            raise ValueError("Camera.look_at: eye and target coincide")
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("Camera.look_at: viewing direction is parallel to 'up'")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
        return cls(T, **kwargs)

    @classmethod
    def table_view(cls, distance: float = 0.9, elevation_deg: float = 45.0, azimuth_deg: float = -90.0,
                   target=(0.0, 0.0, 0.06), **kwargs) -> "Camera":
        """Camera ``distance`` m from ``target``, looking down at ``elevation_deg``; ``azimuth_deg`` is the
        direction from the target to the camera about +z from +x (−90°: camera on the −y side)."""
        el, az = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        eye = np.asarray(target, float) + distance * direction
        return cls.look_at(eye, target, **kwargs)

    @classmethod
    def random_table_view(cls, rng: np.random.Generator, **kwargs) -> "Camera":
        """A realistic random table view: 0.8–1.0 m away, 38–55° elevation, azimuth −90° ± 30°."""
        return cls.table_view(distance=rng.uniform(0.8, 1.0), elevation_deg=rng.uniform(38, 55),
                              azimuth_deg=-90 + rng.uniform(-30, 30), **kwargs)

    @property
    def T_camera_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_from_camera)

    def view_matrix(self) -> list[float]:
        """pybullet view matrix (OpenGL, column-major 16 floats)."""
        T_gl_from_world = _CV_TO_GL @ self.T_camera_from_world
        return T_gl_from_world.T.reshape(-1).tolist()

    def projection_matrix(self) -> list[float]:
        return list(p.computeProjectionMatrixFOV(self.fov_y_deg, self.width / self.height, self.near, self.far))

    @property
    def intrinsics(self) -> Intrinsics:
        """Intrinsics read off the projection matrix (see the module docstring for the pixel convention)."""
        P = np.asarray(self.projection_matrix()).reshape(4, 4).T  # row-major
        W, H = self.width, self.height
        # NDC x = P00 X/Z - P02 (Z forward); pixel u spans NDC [2u/W - 1, 2(u+1)/W - 1], centre at u + 0.5
        return Intrinsics(fx=float(P[0, 0] * W / 2), fy=float(P[1, 1] * H / 2),
                          cx=float(W / 2 * (1 - P[0, 2]) - 0.5), cy=float(H / 2 * (1 + P[1, 2]) - 0.5),
                          width=W, height=H)

    def depth_from_buffer(self, buffer: np.ndarray) -> np.ndarray:
        """Metric z-depth (H, W) float32 from the OpenGL depth buffer in [0, 1]; 0 at the far plane."""
        d = np.asarray(buffer, np.float64)
        z = self.far * self.near / np.maximum(self.far - (self.far - self.near) * d, 1e-12)
        z[d >= 1.0 - 1e-7] = 0.0
        return z.astype(np.float32)


@dataclass
class RenderResult:
    """One rendered view: ``color`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres (0 = none),
    ``segmentation`` (H, W) int32 body id (−1 = background), camera ``intrinsics`` and pose."""

    color: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    intrinsics: Intrinsics
    T_world_from_camera: np.ndarray

    def mask(self, body_id: int) -> np.ndarray:
        """(H, W) bool visible-pixel mask of ``body_id``."""
        return self.segmentation == body_id


# ------------------------------------------------------------------------------------------- world
TABLE_HALF = (1.0, 1.0, 0.02)


class SimWorld:
    """One pybullet DIRECT client with a table (top at z = 0) and helpers for our assets.

    Body poses are always the *object frame* (the mesh frame, e.g. the mug's bottom centre), not pybullet's
    centre-of-mass frame; :meth:`pose` / :meth:`set_pose` convert.
    """

    def __init__(self, timestep: float = 1.0 / 240.0, gravity: float = -9.81, table: bool = True):
        self.client = DirectClient()
        self.client.setGravity(0, 0, gravity)
        self.client.setTimeStep(timestep)
        self.timestep = timestep
        self._textures: dict[str, int] = {}
        self._com: dict[int, np.ndarray] = {}  # body -> T_object_from_com
        self.table = self.add_table() if table else None

    # lifecycle
    def close(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # bodies
    def add_table(self, rgba=(0.55, 0.42, 0.3, 1.0)) -> int:
        c = self.client
        col = c.createCollisionShape(p.GEOM_BOX, halfExtents=TABLE_HALF)
        vis = c.createVisualShape(p.GEOM_BOX, halfExtents=TABLE_HALF, rgbaColor=rgba)
        body = c.createMultiBody(0, col, vis, basePosition=[0, 0, -TABLE_HALF[2]])
        c.changeDynamics(body, -1, lateralFriction=0.6)
        return body

    def _texture(self, path) -> int:
        key = str(path)
        if key not in self._textures:
            self._textures[key] = self.client.loadTexture(key)
        return self._textures[key]

    def add_object(self, asset: ObjectAsset, T_world_from_object: np.ndarray, *, dynamic: bool = False,
                   collision: bool = True, mass: float | None = None, rgba=(0.85, 0.85, 0.85, 1.0)) -> int:
        """Add ``asset`` at ``T_world_from_object`` (4, 4).

        ``dynamic``: a movable body with the asset's convex parts (required) and ``mass`` (default: the mug
        geometry's mass, else 0.3 kg), its centre of mass the mug geometry's or ``meta["center_of_mass"]``. Otherwise static: concave triangle-mesh collision (``collision``) or
        visual only. Textured when the asset has a texture.
        """
        c = self.client
        pos, quat = matrix_to_pose(T_world_from_object)
        if asset.kind == "rack":
            return self.add_rack(rack_params(asset), T_world_from_object)
        if asset.is_urdf:
            body = c.loadURDF(str(asset.mesh_path), pos, quat, useFixedBase=not dynamic)
            self._com[body] = self._read_com(body)
            return body
        vis = c.createVisualShape(p.GEOM_MESH, fileName=str(asset.mesh_path), rgbaColor=rgba)
        com = np.zeros(3)
        if dynamic:
            if asset.parts_path is None:
                raise ValueError(f"asset {asset.name!r} has no convex parts; generate it with decompose=True "
                                 "to use it as a dynamic body")
            col = c.createCollisionShape(p.GEOM_MESH, fileName=str(asset.parts_path))
            if asset.geometry is not None:
                com = np.asarray(asset.geometry.center_of_mass)
                mass = asset.geometry.mass if mass is None else mass
            elif "center_of_mass" in asset.meta:  # a generated object without mug geometry (e.g. a fruit)
                com = np.asarray(asset.meta["center_of_mass"], float)
            mass = 0.3 if mass is None else mass
        elif collision:
            col = c.createCollisionShape(p.GEOM_MESH, fileName=str(asset.mesh_path), flags=p.GEOM_FORCE_CONCAVE_TRIMESH)
            mass = 0.0
        else:
            col, mass = -1, 0.0
        body = c.createMultiBody(mass, col, vis, basePosition=pos, baseOrientation=quat,
                                 baseInertialFramePosition=com.tolist())
        T_obj_from_com = np.eye(4)
        T_obj_from_com[:3, 3] = com
        self._com[body] = T_obj_from_com
        if asset.texture_path is not None:
            c.changeVisualShape(body, -1, textureUniqueId=self._texture(asset.texture_path), rgbaColor=[1, 1, 1, 1])
        c.changeDynamics(body, -1, lateralFriction=0.5, rollingFriction=0.0, spinningFriction=0.0)
        return body

    def add_parts_probe(self, asset: ObjectAsset, T_world_from_object: np.ndarray) -> int:
        """A static, invisible body of the asset's convex parts (a URDF: its own collision shapes), for
        collision queries only."""
        if asset.is_urdf:
            pos, quat = matrix_to_pose(T_world_from_object)
            body = self.client.loadURDF(str(asset.mesh_path), pos, quat, useFixedBase=True)
            self._com[body] = self._read_com(body)
            return body
        if asset.parts_path is None:
            raise ValueError(f"asset {asset.name!r} has no convex parts (generate with decompose=True)")
        pos, quat = matrix_to_pose(T_world_from_object)
        col = self.client.createCollisionShape(p.GEOM_MESH, fileName=str(asset.parts_path))
        body = self.client.createMultiBody(0, col, -1, basePosition=pos, baseOrientation=quat)
        self._com[body] = np.eye(4)
        return body

    def add_rack(self, params: RackParams, T_world_from_rack: np.ndarray, rgba=(0.35, 0.35, 0.4, 1.0)) -> int:
        """Static rack from exact primitives (box base, cylinder post and pegs)."""
        base_half = [params.base_half, params.base_half, params.base_thickness / 2]
        shapes = [dict(shapeType=p.GEOM_BOX, halfExtents=base_half,
                       pos=[0, 0, params.base_thickness / 2], quat=[0, 0, 0, 1]),
                  dict(shapeType=p.GEOM_CYLINDER, radius=params.post_radius, length=params.post_height,
                       pos=[0, 0, params.post_height / 2], quat=[0, 0, 0, 1])]
        for peg in params.pegs:
            start, d = peg.start_and_direction()
            quat = Rotation.from_matrix(rotation_z_to(d)).as_quat().tolist()
            shapes.append(dict(shapeType=p.GEOM_CYLINDER, radius=peg.radius, length=peg.length,
                               pos=(start + d * peg.length / 2).tolist(), quat=quat))
        c = self.client
        kw = dict(shapeTypes=[s["shapeType"] for s in shapes], radii=[s.get("radius", 0) for s in shapes],
                  halfExtents=[s.get("halfExtents", [0, 0, 0]) for s in shapes],
                  lengths=[s.get("length", 0) for s in shapes])
        col = c.createCollisionShapeArray(**kw, collisionFramePositions=[s["pos"] for s in shapes],
                                          collisionFrameOrientations=[s["quat"] for s in shapes])
        vis = c.createVisualShapeArray(**kw, visualFramePositions=[s["pos"] for s in shapes],
                                       visualFrameOrientations=[s["quat"] for s in shapes],
                                       rgbaColors=[list(rgba)] * len(shapes))
        pos, quat = matrix_to_pose(T_world_from_rack)
        body = c.createMultiBody(0, col, vis, basePosition=pos, baseOrientation=quat)
        c.changeDynamics(body, -1, lateralFriction=0.5)
        self._com[body] = np.eye(4)
        return body

    def _read_com(self, body: int) -> np.ndarray:
        info = self.client.getDynamicsInfo(body, -1)
        return pose_to_matrix(info[3], info[4])

    def remove(self, body: int) -> None:
        self.client.removeBody(body)
        self._com.pop(body, None)

    # state
    def pose(self, body: int) -> np.ndarray:
        """(4, 4) T_world_from_object of ``body``."""
        pos, quat = self.client.getBasePositionAndOrientation(body)
        return pose_to_matrix(pos, quat) @ np.linalg.inv(self._com.get(body, np.eye(4)))

    def set_pose(self, body: int, T_world_from_object: np.ndarray) -> None:
        pos, quat = matrix_to_pose(np.asarray(T_world_from_object) @ self._com.get(body, np.eye(4)))
        self.client.resetBasePositionAndOrientation(body, pos, quat)

    def step(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.timestep))):
            self.client.stepSimulation()

    def penetration(self, body_a: int, body_b: int) -> float:
        """Deepest interpenetration between two bodies in metres (0 if they do not overlap)."""
        pts = self.client.getClosestPoints(body_a, body_b, distance=0.0)
        return max([0.0] + [-pt[8] for pt in pts])

    def in_contact(self, body_a: int, body_b: int, tol: float = 1e-3) -> bool:
        return len(self.client.getClosestPoints(body_a, body_b, distance=tol)) > 0

    # rendering
    def render(self, camera: Camera, depth_noise_std: float = 0.0, rng: np.random.Generator | None = None,
               light_direction=(0.4, -0.6, 1.0)) -> RenderResult:
        """ER_TINY_RENDERER RGB + metric depth + segmentation from ``camera``.

        ``depth_noise_std``: std (m) of Gaussian depth noise at 1 m, growing with z² (stereo-like); needs ``rng``.
        """
        _, _, rgba, depth_buf, seg = self.client.getCameraImage(
            camera.width, camera.height, camera.view_matrix(), camera.projection_matrix(),
            renderer=p.ER_TINY_RENDERER, lightDirection=list(light_direction), shadow=0)
        rgba = np.asarray(rgba, np.uint8).reshape(camera.height, camera.width, 4)
        depth = camera.depth_from_buffer(np.asarray(depth_buf).reshape(camera.height, camera.width))
        if depth_noise_std > 0:
            if rng is None:
                raise ValueError("render(depth_noise_std>0) needs an rng for reproducible noise")
            noisy = depth + rng.normal(0, 1, depth.shape).astype(np.float32) * depth_noise_std * depth**2
            depth = np.where(depth > 0, np.maximum(noisy, 1e-4), 0).astype(np.float32)
        seg = np.asarray(seg, np.int64).reshape(camera.height, camera.width)
        seg = np.where(seg >= 0, seg & ((1 << 24) - 1), -1).astype(np.int32)
        return RenderResult(rgba[..., :3].copy(), depth, seg, camera.intrinsics, camera.T_world_from_camera.copy())
