"""Mug-Rack evaluator: is a mug released at a given pose left hanging on the rack?

Procedure (one fresh DIRECT client per call): the rack (static, exact primitives) stands on the table
(top at z = 0, the only support besides the rack: "table" and "floor" are the same body here). The mug is a
dynamic body made of its convex parts, placed at the evaluated pose with zero velocity. If it then
interpenetrates the rack or the table by more than ``penetration_tol``, the score is 0. Otherwise it is
released and simulated for ``sim_s`` seconds. Success (1/0) = at the end it touches the rack's post or pegs,
touches neither the rack's base plate nor the table, and is at rest (speed < ``rest_speed``).

The "upright" / "arbitrary" settings concern the mug's *initial* pose in the scene (see
:mod:`semcorr.sim.demos`); the hanging evaluation is the same for both.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from semcorr.sim.assets import ObjectAsset, rack_params
from semcorr.geometry import transform_points
from semcorr.sim.world import SimWorld


@dataclass(frozen=True)
class RackConfig:
    sim_s: float = 1.5
    timestep: float = 1.0 / 240.0
    penetration_tol: float = 0.003
    rest_speed: float = 0.05  # m/s
    contact_tol: float = 0.002  # m, distance that counts as touching


@dataclass
class RackResult:
    success: float  # 1.0 or 0.0
    on_rack: bool  # touches the post or a peg
    touches_table: bool  # touches the table or the rack's base plate
    at_rest: bool
    collision: bool
    penetration: float
    T_world_from_mug_final: np.ndarray
    wall_s: float
    cpu_s: float  # process CPU time (meaningful on a shared machine)

    def outcome(self) -> dict:
        """Where the mug ended."""
        return {"collision": bool(self.collision), "on_rack": bool(self.on_rack),
                "touches_table": bool(self.touches_table), "at_rest": bool(self.at_rest)}


def evaluate_rack(mug: ObjectAsset, rack: ObjectAsset, T_world_from_mug: np.ndarray, T_world_from_rack: np.ndarray,
                  config: RackConfig = RackConfig(), T_world_from_camera: np.ndarray | None = None) -> RackResult:
    """Score hanging ``mug`` released at ``T_world_from_mug`` on ``rack`` at ``T_world_from_rack`` (4, 4 each).

    With ``T_world_from_camera`` the two poses are read as camera-frame poses (T_camera_from_mug/rack).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    T_m, T_r = np.asarray(T_world_from_mug, float), np.asarray(T_world_from_rack, float)
    if T_world_from_camera is not None:
        T_m, T_r = T_world_from_camera @ T_m, T_world_from_camera @ T_r
    with SimWorld(timestep=config.timestep) as world:
        body_r = world.add_object(rack, T_r)
        body_m = world.add_object(mug, T_m, dynamic=True)
        depth = max(world.penetration(body_m, body_r), world.penetration(body_m, world.table))
        if depth > config.penetration_tol:
            return RackResult(0.0, False, False, False, True, depth, T_m, time.perf_counter() - t0,
                              time.process_time() - c0)
        world.step(config.sim_s)
        c = world.client
        speed = float(np.linalg.norm(c.getBaseVelocity(body_m)[0]))
        # contacts with the rack, split into the base plate (lying on it is not hanging) and post/pegs
        pts = c.getClosestPoints(body_m, body_r, distance=config.contact_tol)
        z_rack = transform_points(np.linalg.inv(T_r), np.array([pt[6] for pt in pts]).reshape(-1, 3))[:, 2]
        base_top = rack_params(rack).base_thickness
        on_rack = bool((z_rack > base_top + config.contact_tol).any())
        on_base = bool((z_rack <= base_top + config.contact_tol).any())
        on_table = world.in_contact(body_m, world.table, config.contact_tol)
        final = world.pose(body_m)
    at_rest = speed < config.rest_speed
    ok = on_rack and not on_base and not on_table and at_rest
    return RackResult(float(ok), on_rack, on_table or on_base, at_rest, False, depth, final,
                      time.perf_counter() - t0, time.process_time() - c0)
