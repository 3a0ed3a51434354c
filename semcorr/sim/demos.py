"""Simulated demonstrations and novel scenes for Mug-Pour and Mug-Rack (and the other tasks: bottle-pour,
place-in-bowl, stack, organiser).

A scene places the manipulator A and the manipulandum B at random table positions (B upright, random yaw;
A per ``setting``: ``"upright"`` = upright with random yaw, ``"arbitrary"`` = uniformly random rotation,
lifted to just above the table) and renders one RGB-D view from a random realistic camera (0.8–1.0 m,
looking down 38–55°) with masks and intrinsics. A demonstration adds the trajectory of A from its initial
pose to the oracle's interaction pose (:mod:`semcorr.sim.oracle`): a lifted arc in position and a slerp in
rotation over ``n_frames`` frames, the last one at the interaction pose. ``poses_a`` / ``poses_b`` are
``T_camera_from_A`` / ``T_camera_from_B`` per frame.

``meta`` keeps what an evaluator needs: ``task``, ``setting``, ``seed``, the assets (``asset_a``/``asset_b``,
:meth:`ObjectAsset.to_json`), ``T_world_from_camera``, ``T_world_from_a`` (initial), ``T_world_from_b``,
``T_world_from_a_goal`` (oracle interaction pose) and, for racks, ``peg``. Write them with
``semcorr.perception.io.save_demonstration`` / ``save_scene``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from semcorr.sim import DEFAULT_POUR_APPROACH, POUR_APPROACHES, RACK_PLACEMENTS
from semcorr.sim.assets import ObjectAsset, generate_mug, generate_rack, rack_params
from semcorr.sim.oracle import hang_pose, pour_pose
from semcorr.sim.world import Camera, RenderResult, SimWorld
from semcorr.types import Demonstration, RGBDFrame, Scene

Setting = Literal["upright", "arbitrary"]
SETTINGS = ("upright", "arbitrary")


@dataclass(frozen=True)
class DemoConfig:
    """Scene sampling and recording settings (metres, degrees)."""

    setting: Setting = "upright"
    n_frames: int = 15
    render_trajectory: bool = True  # False: render only the first and the last frame
    workspace_half: float = 0.2  # objects are placed in [-w, w]^2 on the table
    min_separation: float = 0.17  # between object origins (m)
    lift: float = 0.12  # height of the trajectory arc above the straight line (m)
    depth_noise_std: float = 0.0  # at 1 m, see SimWorld.render
    min_mask_pixels: int = 150
    max_tries: int = 20
    #: where A pours over B's rim: ``"away_from_handle"`` (the side of B opposite its handle, so the
    #: demonstrated region is a semantic part that a one-shot part matcher can find on a novel mug; targets
    #: without handle geometry fall back to the next) or ``"toward_manipulator"`` (the side facing A's
    #: initial position, which depends on the layout only)
    pour_approach: str = DEFAULT_POUR_APPROACH
    #: where a rack stands: ``"random"`` (random table position and yaw, like a mug) or ``"fixed"``
    #: (the Mug-Rack setting of TAX-Pose / NDF: the rack always stands at ``rack_xy`` with its first peg
    #: pointing along ``rack_peg_azimuth_deg``, about +z from +x; only the mug's pose varies)
    rack_placement: str = "random"
    rack_xy: tuple[float, float] = (0.0, 0.12)
    rack_peg_azimuth_deg: float = -30.0


@lru_cache(maxsize=64)
def _mesh_vertices(path: str) -> np.ndarray:
    import trimesh

    return np.asarray(trimesh.load(path, force="mesh", process=False).vertices)


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _place(asset: ObjectAsset, xy, R: np.ndarray, clearance: float = 0.002) -> np.ndarray:
    """T_world_from_object with rotation R, at table position xy, lowest vertex ``clearance`` above z = 0."""
    low = (_mesh_vertices(str(asset.mesh_path)) @ R.T)[:, 2].min()
    return _pose(R, [xy[0], xy[1], clearance - low])


def _initial_rotation(rng: np.random.Generator, setting: str) -> np.ndarray:
    if setting not in SETTINGS:
        raise ValueError(f"DemoConfig.setting must be one of {SETTINGS}, got {setting!r}")
    if setting == "upright":
        return Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
    return Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()


def trajectory(T_start: np.ndarray, T_goal: np.ndarray, n_frames: int, lift: float) -> np.ndarray:
    """(n_frames, 4, 4) world poses from ``T_start`` to ``T_goal``: position along a straight line raised by
    ``lift * sin(pi s)`` in z, rotation slerped; the first/last frames are exactly the endpoints."""
    if n_frames < 2:
        raise ValueError(f"a trajectory needs n_frames >= 2, got {n_frames}")
    s = np.linspace(0.0, 1.0, n_frames)
    rots = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T_start[:3, :3], T_goal[:3, :3]])))(s).as_matrix()
    pos = (1 - s)[:, None] * T_start[:3, 3] + s[:, None] * T_goal[:3, 3]
    pos[:, 2] += lift * np.sin(np.pi * s)
    out = np.tile(np.eye(4), (n_frames, 1, 1))
    out[:, :3, :3], out[:, :3, 3] = rots, pos
    out[0], out[-1] = T_start, T_goal
    return out


@dataclass
class _Layout:
    T_a: np.ndarray
    T_b: np.ndarray
    T_goal: np.ndarray
    camera: Camera
    extra: dict


def _approach_yaw(b: ObjectAsset, T_b: np.ndarray, xy_a, approach: str) -> float:
    """Yaw (rad, about B's z, in B's frame, as :func:`pour_pose` takes it) of the direction from B's axis
    towards A's body at the pouring pose."""
    if approach not in POUR_APPROACHES:
        raise ValueError(f"DemoConfig.pour_approach must be one of {POUR_APPROACHES}, got {approach!r}")
    g = b.geometry
    if approach == "away_from_handle" and g is not None and g.handle_center is not None:
        return float(np.arctan2(-g.handle_center[1], -g.handle_center[0]))
    a_in_b = T_b[:3, :3].T @ np.array([xy_a[0] - T_b[0, 3], xy_a[1] - T_b[1, 3], 0.0])
    return float(np.arctan2(a_in_b[1], a_in_b[0]))


def _sample_layout(task: str, a: ObjectAsset, b: ObjectAsset, rng: np.random.Generator, cfg: DemoConfig) -> _Layout:
    w = cfg.workspace_half
    if cfg.rack_placement not in RACK_PLACEMENTS:
        raise ValueError(f"DemoConfig.rack_placement must be one of {RACK_PLACEMENTS}, got {cfg.rack_placement!r}")
    rack = rack_params(b) if task == "rack" else None
    sep = cfg.min_separation if rack is None else max(cfg.min_separation, rack.base_half + 0.15)
    if task == "organiser":  # clear of the tray's corners
        from semcorr.sim.organiser import tray_radius

        sep = max(sep, tray_radius(b) + 0.06)
    xy_b = rng.uniform(-w, w, 2)
    fixed = rack is not None and cfg.rack_placement == "fixed"
    if fixed:
        xy_b = np.asarray(cfg.rack_xy, float)
    for _ in range(200):
        xy_a = rng.uniform(-w, w, 2)
        if np.linalg.norm(xy_a - xy_b) >= sep:
            break
    else:
        raise ValueError(f"cannot place objects {sep:.2f} m apart in a {2 * w} m workspace; raise "
                         "DemoConfig.workspace_half or lower min_separation")
    yaw_b = rng.uniform(-np.pi, np.pi)  # drawn in either case, so the other draws do not shift
    if fixed:
        yaw_b = np.deg2rad(cfg.rack_peg_azimuth_deg) - rack.pegs[0].yaw
    R_b = Rotation.from_euler("z", yaw_b).as_matrix()
    T_b = _pose(R_b, [xy_b[0], xy_b[1], 0.0])
    T_a = _place(a, xy_a, _initial_rotation(rng, cfg.setting))
    extra = {}
    if task in ("pour", "bottle"):
        from semcorr.sim.bottle import bottle_pour_pose

        T_b = _place(b, xy_b, R_b, clearance=0.0)
        T_goal = (pour_pose if task == "pour" else bottle_pour_pose)(
            a, b, T_b, approach_yaw=_approach_yaw(b, T_b, xy_a, cfg.pour_approach))
    elif task == "organiser":
        from semcorr.sim.organiser import insert_pose

        T_b = _place(b, xy_b, R_b, clearance=0.0)
        T_goal = insert_pose(a, b, T_b)
    elif task in ("bowl", "stack"):
        from semcorr.sim.bowl import place_pose
        from semcorr.sim.stack import stack_pose

        T_b = _place(b, xy_b, R_b, clearance=0.0)
        T_goal = (place_pose if task == "bowl" else stack_pose)(a, b, T_b)
    else:
        peg = int(rng.integers(len(rack.pegs)))
        T_goal = hang_pose(a, rack, T_b, peg=peg)
        extra["peg"] = peg
    target = 0.5 * (T_a[:3, 3] + T_b[:3, 3])
    target[2] = {"pour": 0.08, "bottle": 0.09, "bowl": 0.05, "stack": 0.05, "organiser": 0.04}.get(task, 0.12)
    camera = Camera.table_view(distance=rng.uniform(0.95, 1.1) if task == "rack" else rng.uniform(0.8, 1.0),
                               elevation_deg=rng.uniform(38, 55), azimuth_deg=-90 + rng.uniform(-30, 30),
                               target=tuple(target))
    return _Layout(T_a, T_b, T_goal, camera, extra)


def _render_poses(a: ObjectAsset, b: ObjectAsset, T_b: np.ndarray, poses_a: np.ndarray, camera: Camera,
                  cfg: DemoConfig, rng: np.random.Generator) -> tuple[list[RenderResult], int, int]:
    with SimWorld() as world:
        uid_a = world.add_object(a, poses_a[0], collision=False)
        uid_b = world.add_object(b, T_b, collision=False)
        out = []
        for T in poses_a:
            world.set_pose(uid_a, T)
            out.append(world.render(camera, cfg.depth_noise_std, rng if cfg.depth_noise_std > 0 else None))
    return out, uid_a, uid_b


def _meta(task, a, b, seed, cfg, layout: _Layout) -> dict:
    return {
        "task": task, "setting": cfg.setting, "seed": int(seed), "simulator": "pybullet",
        "asset_a": a.to_json(), "asset_b": b.to_json(),
        "T_world_from_camera": layout.camera.T_world_from_camera.tolist(),
        "camera": {"fov_y_deg": layout.camera.fov_y_deg, "near": layout.camera.near, "far": layout.camera.far},
        "T_world_from_a": layout.T_a.tolist(), "T_world_from_b": layout.T_b.tolist(),
        "T_world_from_a_goal": layout.T_goal.tolist(), **layout.extra,
    }


def _record(task: str, a: ObjectAsset, b: ObjectAsset, seed: int, cfg: DemoConfig, with_trajectory: bool):
    rng = np.random.default_rng(seed)
    for _ in range(cfg.max_tries):
        layout = _sample_layout(task, a, b, rng, cfg)
        traj = trajectory(layout.T_a, layout.T_goal, cfg.n_frames, cfg.lift) if with_trajectory else layout.T_a[None]
        chosen = traj if (cfg.render_trajectory or not with_trajectory) else traj[[0, -1]]
        renders, uid_a, uid_b = _render_poses(a, b, layout.T_b, chosen, layout.camera, cfg, rng)
        m_a, m_b = renders[0].mask(uid_a), renders[0].mask(uid_b)
        if m_a.sum() >= cfg.min_mask_pixels and m_b.sum() >= cfg.min_mask_pixels:
            return layout, traj, chosen, renders, m_a, m_b
    raise RuntimeError(f"no layout with both objects visible after {cfg.max_tries} tries (seed {seed})")


def _demo(task, a, b, seed, cfg) -> Demonstration:
    layout, traj, chosen, renders, m_a, m_b = _record(task, a, b, seed, cfg, with_trajectory=True)
    T_cam_from_world = layout.camera.T_camera_from_world
    meta = _meta(task, a, b, seed, cfg, layout)
    meta["trajectory_T_world_from_a"] = traj.tolist()
    return Demonstration(
        frames=[RGBDFrame(r.color, r.depth) for r in renders], intrinsics=renders[0].intrinsics,
        mask_a=m_a, mask_b=m_b, poses_a=T_cam_from_world @ chosen,
        poses_b=np.repeat((T_cam_from_world @ layout.T_b)[None], len(chosen), axis=0),
        name=f"{task}_{a.name}__{b.name}_{cfg.setting}_s{seed}", meta=meta)


def _scene(task, a, b, seed, cfg) -> Scene:
    layout, _, _, renders, m_a, m_b = _record(task, a, b, seed, cfg, with_trajectory=False)
    meta = _meta(task, a, b, seed, cfg, layout)
    return Scene(RGBDFrame(renders[0].color, renders[0].depth), renders[0].intrinsics, m_a, m_b,
                 name=f"{task}_{a.name}__{b.name}_{cfg.setting}_s{seed}", meta=meta)


def make_pour_demo(mug_a: ObjectAsset, mug_b: ObjectAsset, seed: int = 0,
                   config: DemoConfig = DemoConfig()) -> Demonstration:
    """A Mug-Pour demonstration: A moves from its initial pose to the oracle pouring pose over B."""
    return _demo("pour", mug_a, mug_b, seed, config)


def make_rack_demo(mug: ObjectAsset, rack: ObjectAsset, seed: int = 0,
                   config: DemoConfig = DemoConfig()) -> Demonstration:
    """A Mug-Rack demonstration: the mug moves from its initial pose to hang on a random peg."""
    return _demo("rack", mug, rack, seed, config)


def make_pour_scene(mug_a: ObjectAsset, mug_b: ObjectAsset, seed: int = 0, config: DemoConfig = DemoConfig()) -> Scene:
    """A novel Mug-Pour scene (initial frame only); ``meta["T_world_from_a_goal"]`` is the oracle pose."""
    return _scene("pour", mug_a, mug_b, seed, config)


def make_rack_scene(mug: ObjectAsset, rack: ObjectAsset, seed: int = 0, config: DemoConfig = DemoConfig()) -> Scene:
    """A novel Mug-Rack scene (initial frame only); ``meta["T_world_from_a_goal"]`` is the oracle pose."""
    return _scene("rack", mug, rack, seed, config)


def make_bottle_demo(bottle: ObjectAsset, mug: ObjectAsset, seed: int = 0,
                     config: DemoConfig = DemoConfig()) -> Demonstration:
    """A bottle-pour demonstration: the bottle moves from its initial pose to the oracle's pouring pose over
    the mug (:func:`semcorr.sim.bottle.bottle_pour_pose`)."""
    return _demo("bottle", bottle, mug, seed, config)


def make_bottle_scene(bottle: ObjectAsset, mug: ObjectAsset, seed: int = 0,
                      config: DemoConfig = DemoConfig()) -> Scene:
    """A novel bottle-pour scene (initial frame only); ``meta["T_world_from_a_goal"]`` is the oracle pose."""
    return _scene("bottle", bottle, mug, seed, config)


def make_bowl_demo(fruit: ObjectAsset, bowl: ObjectAsset, seed: int = 0,
                   config: DemoConfig = DemoConfig()) -> Demonstration:
    """A place-in-bowl demonstration: the fruit moves from its initial pose to rest inside the bowl
    (:func:`semcorr.sim.bowl.place_pose`)."""
    return _demo("bowl", fruit, bowl, seed, config)


def make_bowl_scene(fruit: ObjectAsset, bowl: ObjectAsset, seed: int = 0, config: DemoConfig = DemoConfig()) -> Scene:
    """A novel place-in-bowl scene (initial frame only); ``meta["T_world_from_a_goal"]`` is the oracle pose."""
    return _scene("bowl", fruit, bowl, seed, config)


def make_stack_demo(cup: ObjectAsset, bowl: ObjectAsset, seed: int = 0,
                    config: DemoConfig = DemoConfig()) -> Demonstration:
    """A stack demonstration: the cup moves from its initial pose to nest in the bowl
    (:func:`semcorr.sim.stack.stack_pose`)."""
    return _demo("stack", cup, bowl, seed, config)


def make_stack_scene(cup: ObjectAsset, bowl: ObjectAsset, seed: int = 0, config: DemoConfig = DemoConfig()) -> Scene:
    """A novel stack scene (initial frame only); ``meta["T_world_from_a_goal"]`` is the oracle pose."""
    return _scene("stack", cup, bowl, seed, config)


def make_organiser_demo(box: ObjectAsset, tray: ObjectAsset, seed: int = 0,
                        config: DemoConfig = DemoConfig()) -> Demonstration:
    """An organiser demonstration: the box moves from its initial pose into the tray's target compartment
    (:func:`semcorr.sim.organiser.insert_pose`)."""
    return _demo("organiser", box, tray, seed, config)


def make_organiser_scene(box: ObjectAsset, tray: ObjectAsset, seed: int = 0,
                         config: DemoConfig = DemoConfig()) -> Scene:
    """A novel organiser scene (initial frame only); ``meta["T_world_from_a_goal"]`` is the oracle pose."""
    return _scene("organiser", box, tray, seed, config)


def asset_from_meta(d: dict, cache_dir: str | Path | None = None) -> ObjectAsset:
    """The asset described in ``meta["asset_a"]``/``["asset_b"]``; regenerated (same seed) into ``cache_dir``
    when its files are gone (e.g. a demo copied to another machine)."""
    asset = ObjectAsset.from_json(d)
    if asset.mesh_path.exists() and (asset.parts_path is None or asset.parts_path.exists()):
        return asset
    m = asset.meta
    if asset.kind == "mug" and {"family", "index", "seed"} <= m.keys():
        return generate_mug(m["family"], m["index"], m["seed"], cache_dir)
    if asset.kind == "rack" and {"index", "seed"} <= m.keys():
        return generate_rack(m["index"], m["seed"], cache_dir, n_pegs=len(asset.params["pegs"]))
    if asset.kind in ("box", "tray") and {"family", "index", "seed"} <= m.keys():
        from semcorr.sim.organiser import generate_organiser

        return generate_organiser(m["family"], m["index"], m["seed"], cache_dir)[asset.kind == "tray"]
    if asset.kind in ("fruit", "bowl", "cup", "bottle") and {"family", "index", "seed"} <= m.keys():
        from semcorr.sim import bottle, bowl, stack

        make = {"fruit": bowl.generate_fruit, "bowl": bowl.generate_bowl, "cup": stack.generate_cup,
                "bottle": bottle.generate_bottle}[asset.kind]
        return make(m["family"], m["index"], m["seed"], cache_dir)
    raise ValueError(f"asset {asset.name!r}: {asset.mesh_path} is missing and cannot be regenerated "
                     "(user objects must keep their files)")


def mug_pairs(family: str, n_mugs: int = 5, seed: int = 0, cache_dir: str | Path | None = None
              ) -> list[tuple[ObjectAsset, ObjectAsset]]:
    """All ``n_mugs²`` ordered (manipulator, target) pairs of one family (25 by default, as in the paper)."""
    from semcorr.sim.assets import generate_mugs

    mugs = generate_mugs(family, n_mugs, seed, cache_dir)
    return [(a, b) for a in mugs for b in mugs]


def write_records(records, out_dir: str | Path, overwrite: bool = False) -> list[Path]:
    """Save demonstrations / scenes under ``out_dir/<name>`` with semcorr.perception.io (atomic)."""
    from semcorr.perception.io import save_demonstration, save_scene

    out = []
    for rec in records:
        if isinstance(rec, Demonstration):
            out.append(save_demonstration(rec, Path(out_dir) / rec.name, overwrite=overwrite))
        elif isinstance(rec, Scene):
            out.append(save_scene(rec, Path(out_dir) / rec.name, overwrite=overwrite))
        else:
            raise ValueError(f"write_records: expected Demonstration or Scene, got {type(rec).__name__}")
    return out
