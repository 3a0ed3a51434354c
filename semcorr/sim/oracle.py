"""Scripted oracle: interaction poses computed from known geometry (world frame, metres).

* Pouring (:func:`pour_pose`): the manipulator mug A is tilted by ``tilt_deg`` about its own y axis so its
  mouth faces away from the handle (−x side goes down); it is yawed so the pour direction points along
  ``approach_yaw`` in the target's frame, and translated so its mouth's centre lies ``mouth_offset`` m
  before the target's axis (towards A) at ``clearance`` m above the target's rim (A's lowest point).
* Hanging (:func:`hang_pose`): A's handle opening axis (+y) is aligned with a peg, the opening threaded onto
  the peg ``post_clearance`` m beyond A's body radius from the post, rotated about the peg so A's centre of
  mass hangs below the opening, and the opening's far edge rests ``gap`` m above the peg.

For failure analysis: :func:`pour_pose_error` (where a pouring pose puts A's mouth and how far it tilts,
against the oracle's) and :func:`handle_view_deg` (how a camera sees a mug's handle).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from semcorr.sim.assets import MugGeometry, ObjectAsset, RackParams, rack_params


def _rot(axis: str, angle: float) -> np.ndarray:
    return Rotation.from_euler(axis, angle).as_matrix()


def _T(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def rim_points(geom: MugGeometry, n: int = 64) -> np.ndarray:
    """(n, 3) points on the outer rim circle in the mug frame."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = geom.outer_radius_top
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(n, geom.rim_height)], axis=1)


def pour_pose(mug_a: ObjectAsset, mug_b: ObjectAsset, T_world_from_b: np.ndarray, *, tilt_deg: float = 115.0,
              approach_yaw: float = 0.0, clearance: float = 0.008, mouth_offset: float = 0.005,
              lowest_points: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) T_world_from_a at which A pours into B (see the module docstring).

    ``approach_yaw`` (rad, about B's z): direction from B's axis towards A's body. ``lowest_points``: (N, 3)
    points of A (mug frame) used to find its lowest point after tilting (default: its rim and body corners).
    """
    ga, gb = mug_a.require_geometry("pour_pose"), mug_b.require_geometry("pour_pose")
    # tilt about y: A's mouth turns to face world −x (its −x lip lowest) and its body lies on the +x side
    # of the mouth; the yaw then turns the body towards ``approach_yaw``
    R = _rot("z", approach_yaw) @ _rot("y", -np.deg2rad(tilt_deg))
    if lowest_points is None:
        r0 = ga.inner_radius_bottom + (ga.outer_radius_top - ga.inner_radius_top)
        a = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        base = np.stack([r0 * np.cos(a), r0 * np.sin(a), np.zeros_like(a)], axis=1)
        lowest_points = np.concatenate([rim_points(ga), base])
    mouth = R @ np.array([0.0, 0.0, ga.rim_height])
    low = (lowest_points @ R.T)[:, 2].min()
    toward_a = np.array([np.cos(approach_yaw), np.sin(approach_yaw), 0.0])
    goal_mouth_xy = toward_a * mouth_offset
    t = np.array([goal_mouth_xy[0] - mouth[0], goal_mouth_xy[1] - mouth[1], gb.rim_height + clearance - low])
    return np.asarray(T_world_from_b) @ _T(R, t)


def hang_pose(mug: ObjectAsset, rack: ObjectAsset | RackParams, T_world_from_rack: np.ndarray, *, peg: int = 0,
              post_clearance: float = 0.012, gap: float = 0.002, flip: bool = False) -> np.ndarray:
    """(4, 4) T_world_from_mug hanging ``mug`` by its handle on peg ``peg`` of ``rack``."""
    g = mug.require_geometry("hang_pose")
    if g.handle_center is None or g.handle_opening is None:
        raise ValueError(f"hang_pose needs handle_center/handle_opening in the geometry of {mug.name!r}")
    params = rack if isinstance(rack, RackParams) else rack_params(rack)
    if not 0 <= peg < len(params.pegs):
        raise ValueError(f"peg index {peg} out of range: rack has {len(params.pegs)} pegs")
    pg = params.pegs[peg]
    start, d = pg.start_and_direction()
    body_r = max(g.outer_radius_top, g.inner_radius_bottom + (g.outer_radius_top - g.inner_radius_top))
    along = params.post_radius + body_r + post_clearance
    if along > pg.length - 0.01:
        raise ValueError(f"peg {peg} ({pg.length:.3f} m) too short for mug {mug.name!r} (needs {along + 0.01:.3f} m)")
    hc, com = np.asarray(g.handle_center), np.asarray(g.center_of_mass)
    v = com - hc
    v[1] = 0.0
    v /= max(np.linalg.norm(v), 1e-9)
    down = np.array([0.0, 0.0, -1.0])
    t = down - down.dot(d) * d
    t /= max(np.linalg.norm(t), 1e-9)
    y_axis = -d if flip else d
    ey = np.array([0.0, 1.0, 0.0])
    src = np.stack([ey, v, np.cross(ey, v)], axis=1)
    dst = np.stack([y_axis, t, np.cross(y_axis, t)], axis=1)
    R = dst @ src.T
    # the opening's far edge (away from the centre of mass) rests on the peg
    half = 0.5 * g.handle_opening[0]
    contact_local = hc - v * max(half - pg.radius - gap, 0.0)
    peg_point = start + d * along
    T_rack_from_mug = _T(R, peg_point - R @ contact_local)
    return np.asarray(T_world_from_rack) @ T_rack_from_mug


def _tilt_deg(T_world_from_mug: np.ndarray) -> float:
    """Angle (deg) of a mug's axis (+z) from the world's vertical."""
    return float(np.degrees(np.arccos(np.clip(np.asarray(T_world_from_mug, float)[2, 2], -1.0, 1.0))))


def pour_pose_error(mug_a: ObjectAsset, T_world_from_a: np.ndarray, T_world_from_a_oracle: np.ndarray
                    ) -> dict[str, float]:
    """Where a pouring pose of A puts its mouth, against the oracle's pose (all (4, 4) world poses).

    ``mouth_offset_mm``: horizontal distance (mm) between A's mouth centre (rim top, on its axis) at the pose
    and at the oracle pose; ``mouth_height_mm``: the pose's mouth centre minus the oracle's, along world z;
    ``tilt_deg`` / ``tilt_err_deg``: A's axis from the vertical at the pose, and minus the oracle's tilt."""
    mouth = np.array([0.0, 0.0, mug_a.require_geometry("pour_pose_error").rim_height, 1.0])
    d = (np.asarray(T_world_from_a, float) @ mouth - np.asarray(T_world_from_a_oracle, float) @ mouth)[:3]
    tilt = _tilt_deg(T_world_from_a)
    return {"mouth_offset_mm": round(1000 * float(np.linalg.norm(d[:2])), 1),
            "mouth_height_mm": round(1000 * float(d[2]), 1),
            "tilt_deg": round(tilt, 1), "tilt_err_deg": round(tilt - _tilt_deg(T_world_from_a_oracle), 1)}


def _line_angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    """Angle (deg, 0–90) between the lines along 3-vectors ``u`` and ``v`` (90 when either vanishes)."""
    n = float(np.linalg.norm(u) * np.linalg.norm(v))
    if n < 1e-12:
        return 90.0
    return float(np.degrees(np.arccos(np.clip(abs(float(u @ v)) / n, 0.0, 1.0))))


def rack_pose_error_axes(mug: ObjectAsset, T_world_from_mug: np.ndarray, T_world_from_mug_oracle: np.ndarray
                         ) -> dict[str, float]:
    """About which of the mug's own axes a predicted pose is turned from the oracle's (both (4, 4) world
    poses): the error rotation in the mug's frame, ``R_oracleᵀ R``, as an angle and an axis, and the angles
    (deg, 0–90, between lines) of that axis from the mug's axis of revolution (+z) and from its handle's
    direction (the axis to ``handle_center``, horizontal in the mug's frame). A half-turn about the handle's
    direction reads ``rot_err_body_deg`` ≈ 180 and ``err_axis_from_handle_deg`` ≈ 0."""
    g = mug.require_geometry("rack_pose_error_axes")
    R = np.asarray(T_world_from_mug_oracle, float)[:3, :3].T @ np.asarray(T_world_from_mug, float)[:3, :3]
    rotvec = Rotation.from_matrix(R).as_rotvec()
    angle = float(np.degrees(np.linalg.norm(rotvec)))
    out = {"rot_err_body_deg": round(angle, 1),
           "err_axis_from_mug_axis_deg": round(_line_angle_deg(rotvec, np.array([0.0, 0.0, 1.0])), 1)}
    if g.handle_center is not None:
        handle = np.array([g.handle_center[0], g.handle_center[1], 0.0])
        out["err_axis_from_handle_deg"] = round(_line_angle_deg(rotvec, handle), 1)
    return out


def handle_view_deg(mug: ObjectAsset, T_world_from_mug: np.ndarray, T_world_from_camera: np.ndarray) -> float:
    """Angle (deg) between the direction from a mug's axis to its handle and the direction from the mug to
    the camera, both in the horizontal plane (world): 0 = the handle faces the camera, 180 = it is behind the
    body (90 when the handle points straight up or down). Tells how a scene's view of the handle differs
    from a demonstration's."""
    g = mug.require_geometry("handle_view_deg")
    if g.handle_center is None:
        raise ValueError(f"handle_view_deg needs handle_center in the geometry of {mug.name!r}")
    T = np.asarray(T_world_from_mug, float)
    h = T[:3, :3] @ np.array([g.handle_center[0], g.handle_center[1], 0.0])
    c = np.asarray(T_world_from_camera, float)[:3, 3] - T[:3, 3]
    h, c = h[:2], c[:2]
    cos = float(h @ c / max(np.linalg.norm(h) * np.linalg.norm(c), 1e-12))
    return round(float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))), 1)
