"""Mug-Pour evaluator: how many balls poured from mug A at a given pose end up inside mug B.

Procedure (one fresh DIRECT client per call):

1. A (static concave mesh, held by the "robot") is placed at the evaluated pose; B (static concave mesh) at
   its pose on the table. If A's convex parts interpenetrate B or the table by more than
   ``penetration_tol`` (``p.getClosestPoints`` distance < −3 mm by default), the score is 0.
2. **Filling a tilted mug — lid method**: a static lid (a disc slightly wider than A's rim) closes A's mouth
   at the evaluated pose; ``n_balls`` balls are spawned on a grid inside A's cavity (computed from A's
   geometry, in A's frame, ≥ 1 mm from walls and lid) and settle for ``settle_s`` simulated seconds against
   the walls / lid under gravity.
3. The lid is removed and the simulation runs up to ``pour_s`` more seconds (it stops early, checked every
   ``check_every_s``, once every ball is at rest, has fallen below B's rim outside B, or lies inside B at
   least 3 radii below its rim). Success = fraction of balls whose centre is then inside B's cavity (radius
   below B's inner radius at that height, between B's floor and rim). An upright A keeps its balls
   (score 0); a pose that pours beside B scores 0.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pybullet as p

from semcorr.sim.assets import MugGeometry, ObjectAsset
from semcorr.geometry import transform_points
from semcorr.sim.world import SimWorld, matrix_to_pose


@dataclass(frozen=True)
class PourConfig:
    """Evaluation settings (metres, kilograms, seconds)."""

    n_balls: int = 100
    ball_radius: float = 0.005
    ball_mass: float = 0.002
    ball_friction: float = 0.2
    settle_s: float = 0.25
    pour_s: float = 1.25
    timestep: float = 1.0 / 240.0
    penetration_tol: float = 0.003
    lid_thickness: float = 0.004
    solver_iterations: int = 10
    check_every_s: float = 0.125  # stop early once every ball is at rest or has fallen beside B


@dataclass
class PourResult:
    success: float  # fraction of balls inside B, 0 on collision
    n_inside: int
    n_balls: int
    collision: bool
    penetration: float  # deepest interpenetration of A with B or the table (m)
    wall_s: float
    cpu_s: float  # process CPU time (meaningful on a shared machine)
    #: balls still inside A's cavity at the end (A not tilted enough); the rest, n_balls - n_inside -
    #: n_left_in_a, were spilled beside B
    n_left_in_a: int = 0

    @property
    def n_spilled(self) -> int:
        """Balls that left A but did not end inside B (0 on collision: nothing was poured)."""
        return 0 if self.collision else self.n_balls - self.n_inside - self.n_left_in_a

    def outcome(self) -> dict:
        """Where the balls went, as fractions: left in A (not tilted enough) and spilled beside B."""
        return {"collision": bool(self.collision), "left_in_a": round(self.n_left_in_a / self.n_balls, 3),
                "spilled": round(self.n_spilled / self.n_balls, 3)}


def ball_grid(geom: MugGeometry, n: int | None, radius: float, margin: float = 0.001) -> np.ndarray:
    """(n, 3) ball centres inside a mug's cavity (mug frame, metres), lowest layers first (all if n is None).

    Raises ValueError when the cavity holds fewer than ``n`` balls on the grid.
    """
    s = 2 * radius + margin
    z0, z1 = geom.floor_height + radius + margin, geom.rim_height - radius - margin
    pts = []
    for k, z in enumerate(np.arange(z0, z1, s)):
        if geom.cavity_profile is None:
            r = float(geom.inner_radius(z)) - radius - margin
        else:  # a bore that narrows (a bottle's shoulder): the ball clears the wall over its whole height
            r = float(np.min(geom.inner_radius(np.linspace(z - radius, z + radius, 5)))) - radius - margin
        off = 0.5 * s * (k % 2)
        g = np.arange(-r - s, r + s, s) + off
        xx, yy = np.meshgrid(g, g)
        keep = xx**2 + yy**2 <= r * r
        pts.append(np.stack([xx[keep], yy[keep], np.full(keep.sum(), z)], axis=1))
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    if n is None:
        return pts
    if len(pts) < n:
        raise ValueError(f"mug cavity (rim {geom.rim_height:.3f} m, radius {geom.inner_radius_top:.3f} m) holds only "
                         f"{len(pts)} balls of radius {radius} m; lower PourConfig.n_balls or ball_radius")
    return pts[:n]


def inside_mug(geom: MugGeometry, points_mug: np.ndarray, tol: float = 0.001) -> np.ndarray:
    """(N,) bool: points (mug frame) inside the cavity (between floor and rim, within the inner radius)."""
    z = points_mug[:, 2]
    r = np.linalg.norm(points_mug[:, :2], axis=1)
    return (z > geom.floor_height - tol) & (z < geom.rim_height + tol) & (r < geom.inner_radius(z) + tol)


def evaluate_pour(mug_a: ObjectAsset, mug_b: ObjectAsset, T_world_from_a: np.ndarray, T_world_from_b: np.ndarray,
                  config: PourConfig = PourConfig(), T_world_from_camera: np.ndarray | None = None) -> PourResult:
    """Score pouring from ``mug_a`` at ``T_world_from_a`` into ``mug_b`` at ``T_world_from_b`` (4, 4 each).

    With ``T_world_from_camera`` the two poses are read as camera-frame poses (T_camera_from_a/b).
    """
    t_start, c_start = time.perf_counter(), time.process_time()
    ga, gb = mug_a.require_geometry("evaluate_pour"), mug_b.require_geometry("evaluate_pour")
    T_a, T_b = np.asarray(T_world_from_a, float), np.asarray(T_world_from_b, float)
    if T_world_from_camera is not None:
        T_a, T_b = T_world_from_camera @ T_a, T_world_from_camera @ T_b
    local = ball_grid(ga, config.n_balls, config.ball_radius)
    with SimWorld(timestep=config.timestep) as world:
        c = world.client
        c.setPhysicsEngineParameter(numSolverIterations=config.solver_iterations)
        body_b = world.add_object(mug_b, T_b)
        probe = world.add_parts_probe(mug_a, T_a)
        depth = max(world.penetration(probe, body_b), world.penetration(probe, world.table))
        if depth > config.penetration_tol:
            return PourResult(0.0, 0, config.n_balls, True, depth, time.perf_counter() - t_start,
                              time.process_time() - c_start)
        world.remove(probe)
        body_a = world.add_object(mug_a, T_a)
        lid_col = c.createCollisionShape(p.GEOM_CYLINDER, radius=ga.outer_radius_top + 0.01,
                                         height=config.lid_thickness)
        T_lid = T_a.copy()
        T_lid[:3, 3] = T_a[:3, :3] @ [0, 0, ga.rim_height + config.lid_thickness / 2 + 0.0005] + T_a[:3, 3]
        lid = c.createMultiBody(0, lid_col, -1, *matrix_to_pose(T_lid))
        ball_col = c.createCollisionShape(p.GEOM_SPHERE, radius=config.ball_radius)
        world_pts = transform_points(T_a, local)
        balls = c.createMultiBody(config.ball_mass, ball_col, -1, batchPositions=world_pts.tolist())
        balls = list(balls) if isinstance(balls, (list, tuple)) else [balls]
        for b in balls:
            c.changeDynamics(b, -1, lateralFriction=config.ball_friction, rollingFriction=0.0, restitution=0.1)
        for body in (body_a, body_b):
            c.changeDynamics(body, -1, lateralFriction=config.ball_friction, restitution=0.1)
        world.step(config.settle_s)
        c.removeBody(lid)
        T_b_from_world = np.linalg.inv(T_b)
        elapsed = 0.0
        while elapsed < config.pour_s - 1e-9:
            chunk = min(config.check_every_s, config.pour_s - elapsed)
            world.step(chunk)
            elapsed += chunk
            pos = np.array([c.getBasePositionAndOrientation(b)[0] for b in balls])
            speed = np.array([np.linalg.norm(c.getBaseVelocity(b)[0]) for b in balls])
            in_b = transform_points(T_b_from_world, pos)
            # a ball is decided when at rest, below B's rim outside B (it can no longer get in), or deep
            # inside B (below the rim by 3 radii: it can no longer get out)
            missed = (in_b[:, 2] < gb.rim_height) & (np.linalg.norm(in_b[:, :2], axis=1) > gb.outer_radius_top)
            caught = inside_mug(gb, in_b) & (in_b[:, 2] < gb.rim_height - 3 * config.ball_radius)
            if np.all((speed < 0.02) | missed | caught):
                break
        pos = np.array([c.getBasePositionAndOrientation(b)[0] for b in balls])
    in_b = inside_mug(gb, transform_points(T_b_from_world, pos))
    left = inside_mug(ga, transform_points(np.linalg.inv(T_a), pos)) & ~in_b
    n_in = int(in_b.sum())
    return PourResult(n_in / config.n_balls, n_in, config.n_balls, False, depth, time.perf_counter() - t_start,
                      time.process_time() - c_start, n_left_in_a=int(left.sum()))
