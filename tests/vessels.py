"""A synthetic vessel with a handle, seen from one side: the views of the revolution-frame tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

R_OUT, WALL, HEIGHT, FLOOR = 0.04, 0.004, 0.09, 0.006
HANDLE_C, HANDLE_R, TUBE = np.array([R_OUT + 0.006, 0.0, 0.045]), 0.022, 0.006


def vessel_view(view: np.ndarray, n: int = 6000, handle: bool = True, seed: int = 0) -> np.ndarray:
    """Points (M, 3) in the vessel's body frame (axis +z from the bottom, handle towards +x) seen from the
    unit direction ``view`` (body frame, from the vessel towards a far camera): the outer wall, the bottom,
    the inside (wall and floor) through the opening, the handle (a half torus), each kept where it faces the
    camera and, inside, where the line of sight leaves through the opening; each sampled in proportion to its
    area."""
    g = np.random.default_rng(seed)
    view = view / np.linalg.norm(view)
    parts = []
    t, z = g.uniform(0, 2 * np.pi, n), g.uniform(0, HEIGHT, n)  # outer wall
    p, nrm = np.stack([R_OUT * np.cos(t), R_OUT * np.sin(t), z], -1), np.stack([np.cos(t), np.sin(t), 0 * t], -1)
    parts.append(p[nrm @ view > 0])
    def count(area: float) -> int:
        return int(n * area / (2 * np.pi * R_OUT * HEIGHT))

    k = count(np.pi * R_OUT**2)
    r, t = R_OUT * np.sqrt(g.uniform(0, 1, k)), g.uniform(0, 2 * np.pi, k)  # bottom, facing -z
    if view[2] < 0:
        parts.append(np.stack([r * np.cos(t), r * np.sin(t), 0 * r], -1))
    r_in = R_OUT - WALL
    k = count(2 * np.pi * r_in * (HEIGHT - FLOOR))
    t, z = g.uniform(0, 2 * np.pi, k), g.uniform(FLOOR, HEIGHT, k)  # inside wall, facing the axis
    inner = np.stack([r_in * np.cos(t), r_in * np.sin(t), z], -1)
    inner_n = -np.stack([np.cos(t), np.sin(t), 0 * t], -1)
    k = count(np.pi * r_in**2)
    r, t = r_in * np.sqrt(g.uniform(0, 1, k)), g.uniform(0, 2 * np.pi, k)  # floor inside, facing +z
    floor = np.stack([r * np.cos(t), r * np.sin(t), FLOOR + 0 * r], -1)
    if view[2] > 1e-3:
        for q, qn in ((inner, inner_n), (floor, np.tile([0.0, 0.0, 1.0], (len(floor), 1)))):
            top = q + ((HEIGHT - q[:, 2]) / view[2])[:, None] * view  # where the line of sight meets the rim
            parts.append(q[(qn @ view > 0) & (np.linalg.norm(top[:, :2], axis=1) < r_in)])
    if handle:
        k = count(2 * np.pi**2 * HANDLE_R * TUBE)
        u, v = g.uniform(-np.pi / 2, np.pi / 2, k), g.uniform(0, 2 * np.pi, k)
        ring = np.stack([np.cos(u), 0 * u, np.sin(u)], -1)  # the tube's centre line about HANDLE_C, in xz
        tube_n = np.cos(v)[:, None] * ring + np.sin(v)[:, None] * np.array([0.0, 1.0, 0.0])
        q = HANDLE_C + HANDLE_R * ring + TUBE * tube_n
        parts.append(q[(tube_n @ view > 0) & (q[:, 0] > R_OUT)])
    pts = np.concatenate(parts)
    return pts[g.choice(len(pts), size=min(400, len(pts)), replace=False)]


def in_camera(points_body: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The body points turned and moved into a camera's frame: (points, R_camera_from_body, t)."""
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.1, -0.05, 0.6])
    return points_body @ R.T + t, R, t


def peeking_handle_view() -> tuple[np.ndarray, np.ndarray]:
    """A view (in the camera, and its rotation R from the body) whose handle only peeks out beside the body: five
    of its points, between one and two percent of the view."""
    pts, R, _ = in_camera(vessel_view(np.array([0.3, 0.9, 0.3])), 4)
    body = (pts - np.array([0.1, -0.05, 0.6])) @ R
    on_handle = body[:, 0] > R_OUT + 0.012
    keep, few = np.flatnonzero(~on_handle), np.flatnonzero(on_handle)[:5]
    n = len(keep) + 5
    assert len(few) == 5 and int(0.01 * n) <= 5 < int(0.02 * n)
    return pts[np.concatenate([keep, few])], R


def hidden_handle_view_with_part_of_the_inside_lost() -> tuple[np.ndarray, np.ndarray]:
    """Seen from above with the handle behind the body: the inside shows through the opening, one side of it
    lost (in the camera, and R from the body)."""
    body = vessel_view(np.array([-0.8, 0.0, 0.6]), handle=False, seed=5)
    inside = (np.linalg.norm(body[:, :2], axis=1) < R_OUT - 0.5 * WALL) & (body[:, 2] > FLOOR + 0.002)
    pts, R, _ = in_camera(body[~(inside & (body[:, 1] > 0.0))], 6)
    return pts, R

