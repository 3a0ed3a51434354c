"""Place-in-bowl: procedural fruits and bowls, the oracle placing pose, and the physical check.

A *fruit* is a solid of revolution about its z axis (origin at its lowest point, z up): radius
``r(t) = radius · sin(π t)^0.5 · (1 − taper · t)`` at height ``t · height``, with a short stem on top. The
``"train"`` family is round (apples: height / diameter 0.85–1.05, little taper); the ``"test"`` family is
elongated and tapered (pears and lemons: 1.2–1.5, taper 0.25–0.45). A *bowl* is a shell of revolution
(origin at the bottom centre, z up): outer radius from ``base_radius`` at z = 0 to ``rim_radius`` at
``height`` along ``t^curve``, walls ``wall`` thick, floor ``floor`` thick. The ``"train"`` bowls are wide and
shallow, the ``"test"`` bowls narrower, deeper and steeper. Families draw their textures from different seed
streams, as the mugs do.

The oracle (:func:`place_pose`) sets the fruit upright on the bowl's axis, its lowest point ``clearance``
above the bowl's inner floor. The check (:func:`evaluate_place`, one fresh DIRECT client per call): the bowl
is static (its concave mesh), the fruit a dynamic body of its convex parts placed at the evaluated pose with
zero velocity; if it then interpenetrates the bowl or the table by more than ``penetration_tol``, the score
is 0. Otherwise it is released and simulated for ``sim_s`` seconds. Success (1/0): at the end it is at rest,
inside the bowl (its centre of mass within the bowl's inner radius at that height and below the rim), touching
the bowl and not the table, and it fell no more than ``max_drop`` on the way (placed, not thrown in from
above).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semcorr.paths import atomic_write_text
from semcorr.sim.assets import ObjectAsset, cylindrical_uv, default_asset_dir, obj_text, parts_obj_text
from semcorr.sim.textures import random_texture, save_texture

#: bumped when the generated fruits or bowls change (their cache folders are keyed by it)
BOWL_GENERATOR_VERSION = 1
FAMILIES = ("train", "test")
#: seed stream of each family of the bowl tasks' objects (distinct from the mugs')
FAMILY_ID = {"train": 11, "test": 12}

#: (low, high) per family of each fruit parameter (metres; ``elongation`` = height / (2 · radius))
FRUIT_RANGES = {
    "train": {"radius": (0.026, 0.034), "elongation": (0.85, 1.05), "taper": (0.0, 0.12)},
    "test": {"radius": (0.022, 0.030), "elongation": (1.2, 1.5), "taper": (0.25, 0.45)},
}
#: (low, high) per family of each bowl parameter (metres)
BOWL_RANGES = {
    "train": {"rim_radius": (0.085, 0.10), "base_radius": (0.04, 0.055), "height": (0.045, 0.06),
              "curve": (0.45, 0.6), "wall": (0.004, 0.006), "floor": (0.006, 0.008)},
    "test": {"rim_radius": (0.07, 0.082), "base_radius": (0.045, 0.055), "height": (0.06, 0.075),
             "curve": (0.75, 0.95), "wall": (0.005, 0.007), "floor": (0.007, 0.01)},
}


@dataclass(frozen=True)
class FruitParams:
    family: str
    radius: float
    elongation: float
    taper: float
    stem_radius: float = 0.003
    stem_height: float = 0.012

    @property
    def height(self) -> float:
        return 2.0 * self.radius * self.elongation


@dataclass(frozen=True)
class BowlParams:
    family: str
    rim_radius: float
    base_radius: float
    height: float
    curve: float
    wall: float
    floor: float

    def outer_radius(self, z):
        """Outer radius (m) at height ``z`` (m), 0 ≤ z ≤ height."""
        t = np.clip(np.asarray(z, float) / self.height, 0.0, 1.0)
        return self.base_radius + (self.rim_radius - self.base_radius) * t ** self.curve

    def inner_radius(self, z):
        """Radius of the cavity (m) at height ``z`` (m): the outer radius less the wall; 0 below the floor."""
        z = np.asarray(z, float)
        return np.where(z < self.floor, 0.0, self.outer_radius(z) - self.wall)


def draw_uniform(ranges: dict, rng: np.random.Generator) -> dict:
    """Each parameter of ``ranges`` ({name: (low, high)}) drawn uniformly from ``rng``."""
    return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()}


def sample_fruit_params(family: str, index: int, seed: int = 0) -> FruitParams:
    """Fruit ``index`` of ``family`` for ``seed``: uniform in :data:`FRUIT_RANGES`, independent per index."""
    check_family(family)
    return FruitParams(family, **draw_uniform(FRUIT_RANGES[family], np.random.default_rng([seed, FAMILY_ID[family], index, 1])))


def sample_bowl_params(family: str, index: int, seed: int = 0) -> BowlParams:
    """Bowl ``index`` of ``family`` for ``seed``: uniform in :data:`BOWL_RANGES`, independent per index."""
    check_family(family)
    return BowlParams(family, **draw_uniform(BOWL_RANGES[family], np.random.default_rng([seed, FAMILY_ID[family], index, 2])))


def check_family(family: str) -> None:
    """ValueError unless ``family`` is one of :data:`FAMILIES`."""
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")


def fruit_profile(p: FruitParams, n: int = 24) -> np.ndarray:
    """(n + 1, 2) (r, z) of the fruit's body from its lowest point (r = 0, z = 0) to its top (r = 0)."""
    t = np.linspace(0.0, 1.0, n + 1)
    r = p.radius * np.sin(np.pi * t) ** 0.5 * (1.0 - p.taper * t)
    r[0] = r[-1] = 0.0
    return np.stack([r, t * p.height], axis=1)


def bowl_profile(p: BowlParams, n: int = 16) -> np.ndarray:
    """(M, 2) closed (r, z) outline of the bowl's wall and floor, from the bottom centre round to the inner
    floor's centre (both on the axis)."""
    z_out = np.linspace(0.0, p.height, n + 1)
    z_in = np.linspace(p.height, p.floor, n + 1)
    outer = np.stack([p.outer_radius(z_out), z_out], axis=1)
    inner = np.stack([p.outer_radius(z_in) - p.wall, z_in], axis=1)
    return np.concatenate([[[0.0, 0.0]], outer, inner, [[0.0, p.floor]]])


def _revolve(profile: np.ndarray, sections: int):
    import trimesh

    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    mesh.fix_normals()
    return mesh


def make_fruit_mesh(p: FruitParams, sections: int = 32):
    """The fruit's watertight body with its stem (a short cylinder on top), in its frame, metres."""
    import trimesh

    body = _revolve(fruit_profile(p), sections)
    stem = trimesh.creation.cylinder(radius=p.stem_radius, height=p.stem_height, sections=12)
    stem.apply_translation([0.0, 0.0, p.height + 0.5 * p.stem_height - 0.004])
    return trimesh.util.concatenate([body, stem])


def fruit_convex_parts(p: FruitParams) -> list[np.ndarray]:
    """The fruit's convex parts: its body's hull and its stem's."""
    prof = fruit_profile(p, 24)
    ang = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
    body = np.array([[r * np.cos(a), r * np.sin(a), z] for r, z in prof for a in ang])
    ring = np.array([[p.stem_radius * np.cos(a), p.stem_radius * np.sin(a)] for a in ang[::2]])
    z0, z1 = p.height - 0.004, p.height - 0.004 + p.stem_height
    stem = np.concatenate([np.c_[ring, np.full(len(ring), z0)], np.c_[ring, np.full(len(ring), z1)]])
    return [body, stem]


def make_bowl_mesh(p: BowlParams, sections: int = 48):
    """The bowl's watertight shell, in its frame, metres."""
    return _revolve(bowl_profile(p), sections)


def _key(params) -> str:
    payload = json.dumps({"v": BOWL_GENERATOR_VERSION, "p": dataclasses.asdict(params)}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:10]


#: the texture stream of each kind of generated object (so a fruit and a bowl of one index differ)
TEXTURE_STREAM = {"fruit": 7, "bowl": 8, "cup": 9, "box": 10, "tray": 11, "bottle": 12}


def generate_asset(kind: str, params, mesh, parts, family: str, index: int, seed: int, cache_dir,
                   height: float, geometry=None) -> ObjectAsset:
    """Object ``index`` of ``family`` for ``seed``, written once under ``cache_dir/<kind>s/`` (keyed by its
    ``params``): ``mesh()`` (a trimesh) with cylindrical UVs over ``height``, ``parts()`` (convex point sets; None:
    a static object, not decomposed), a random texture of the kind's stream (:data:`TEXTURE_STREAM`) and, with
    ``geometry(mesh)``, its :class:`~semcorr.sim.assets.MugGeometry`."""
    cache_dir = Path(cache_dir) if cache_dir is not None else default_asset_dir()
    name = f"{kind}_{family}_s{seed}_{index:02d}"
    folder = cache_dir / f"{kind}s" / f"{name}_{_key(params)}"
    info = folder / "asset.json"
    if info.exists():
        asset = ObjectAsset.from_json(json.loads(info.read_text()))
        asset.mesh_path, asset.texture_path = folder / "mesh.obj", folder / "texture.png"
        asset.parts_path = folder / "parts.obj" if parts is not None else None
        if all(p is None or p.exists() for p in (asset.mesh_path, asset.texture_path, asset.parts_path)):
            return asset
    m = mesh()
    atomic_write_text(folder / "mesh.obj", obj_text(m.vertices, m.faces, cylindrical_uv(m.vertices, height)))
    parts_path = atomic_write_text(folder / "parts.obj", parts_obj_text(parts())) if parts is not None else None
    rng = np.random.default_rng([seed, FAMILY_ID[family], index, TEXTURE_STREAM[kind]])
    tex = save_texture(random_texture(rng), folder / "texture.png")
    asset = ObjectAsset(name, kind, folder / "mesh.obj", parts_path, tex, None if geometry is None else geometry(m),
                        dataclasses.asdict(params),
                        {"family": family, "index": index, "seed": seed, "generator_version": BOWL_GENERATOR_VERSION,
                         "volume": float(m.volume), "center_of_mass": [float(c) for c in m.center_mass]})
    atomic_write_text(info, json.dumps(asset.to_json(), indent=1))
    return asset


def generate_fruit(family: str, index: int, seed: int = 0, cache_dir: str | Path | None = None) -> ObjectAsset:
    """Fruit ``index`` of ``family`` for ``seed`` (mesh, convex parts, texture), generated once and cached."""
    p = sample_fruit_params(family, index, seed)
    return generate_asset("fruit", p, lambda: make_fruit_mesh(p), lambda: fruit_convex_parts(p), family, index, seed,
                     cache_dir, p.height + p.stem_height)


def generate_bowl(family: str, index: int, seed: int = 0, cache_dir: str | Path | None = None) -> ObjectAsset:
    """Bowl ``index`` of ``family`` for ``seed`` (mesh, texture; static, so no convex parts), generated once
    and cached."""
    p = sample_bowl_params(family, index, seed)
    return generate_asset("bowl", p, lambda: make_bowl_mesh(p), None, family, index, seed, cache_dir, p.height)


def fruit_params(asset: ObjectAsset) -> FruitParams:
    if asset.kind != "fruit":
        raise ValueError(f"asset {asset.name!r} is a {asset.kind}, not a fruit of the place-in-bowl task")
    return FruitParams(**asset.params)


def bowl_params(asset: ObjectAsset) -> BowlParams:
    """The shape of a generated bowl (or of a cup of the stack task, a small bowl)."""
    if asset.kind not in ("bowl", "cup"):
        raise ValueError(f"asset {asset.name!r} is a {asset.kind}, not a generated bowl or cup")
    return BowlParams(**asset.params)


def place_pose(fruit: ObjectAsset, bowl: ObjectAsset, T_world_from_bowl: np.ndarray,
               clearance: float = 0.004) -> np.ndarray:
    """(4, 4) T_world_from_fruit of the oracle: upright in the bowl's frame, on its axis, the fruit's lowest
    point ``clearance`` above the inner floor. ValueError when the fruit is wider than the bowl's cavity."""
    f, b = fruit_params(fruit), bowl_params(bowl)
    if f.radius >= float(b.inner_radius(b.floor + f.radius)):
        raise ValueError(f"fruit {fruit.name!r} (radius {f.radius:.3f} m) does not fit in bowl {bowl.name!r}")
    T = np.eye(4)
    T[2, 3] = b.floor + clearance
    return np.asarray(T_world_from_bowl, float) @ T


@dataclass(frozen=True)
class ReleaseConfig:
    """How an object is released beside a static bowl and judged (the bowl tasks' shared settings)."""

    sim_s: float = 2.0
    timestep: float = 1.0 / 240.0
    penetration_tol: float = 0.003
    rest_speed: float = 0.05  # m/s
    contact_tol: float = 0.002
    #: the most the object may fall between its release and its rest (m): placed, not thrown in
    max_drop: float = 0.04
    mass: float = 0.15  # kg
    rolling_friction: float = 0.0


@dataclass
class Release:
    """What happened to an object released beside a support (:func:`release_beside`): the release's collision
    (its depth, m), and after the simulation its pose, speed, contacts and fall (its centre of mass, m)."""

    collision: bool
    penetration: float
    T_world_from_object_final: np.ndarray
    com_final: np.ndarray
    speed: float = 0.0
    on_table: bool = False
    on_support: bool = False
    drop: float = 0.0


def release_beside(obj: ObjectAsset, support: ObjectAsset, T_world_from_obj: np.ndarray,
                   T_world_from_support: np.ndarray, config: ReleaseConfig) -> Release:
    """Release ``obj`` (dynamic, its convex parts, ``config.mass``) at rest at ``T_world_from_obj`` beside the
    static ``support`` (a bowl, a tray: its concave mesh) at ``T_world_from_support`` (4, 4 each; one fresh
    DIRECT client): a collision at the release (deeper than ``penetration_tol`` into the support or the table)
    ends it there; otherwise ``sim_s`` seconds of simulation."""
    from semcorr.sim.world import SimWorld

    T_o, T_b = np.asarray(T_world_from_obj, float), np.asarray(T_world_from_support, float)
    with SimWorld(timestep=config.timestep) as world:
        body_b = world.add_object(support, T_b)
        body = world.add_object(obj, T_o, dynamic=True, mass=config.mass)
        world.client.changeDynamics(body, -1, rollingFriction=config.rolling_friction)
        depth = max(world.penetration(body, body_b), world.penetration(body, world.table))
        com0 = np.asarray(world.client.getBasePositionAndOrientation(body)[0])
        if depth > config.penetration_tol:
            return Release(True, depth, T_o, com0)
        world.step(config.sim_s)
        com1 = np.asarray(world.client.getBasePositionAndOrientation(body)[0])
        return Release(False, depth, world.pose(body), com1,
                       speed=float(np.linalg.norm(world.client.getBaseVelocity(body)[0])),
                       on_table=world.in_contact(body, world.table, config.contact_tol),
                       on_support=world.in_contact(body, body_b, config.contact_tol), drop=float(com0[2] - com1[2]))


@dataclass
class Verdict:
    """A bowl task's judgement of one release: ``success`` (1/0); ``findings``, the task's own yes/no answers
    about where the object ended (e.g. ``inside``, ``nested``, ``in_target``; also readable as attributes); and
    what every such task reports: a collision at the release, contact with the table, at rest, the fall and the
    final tilt from upright (deg)."""

    success: float
    findings: dict
    touches_table: bool
    at_rest: bool
    collision: bool
    drop: float
    tilt_deg: float
    penetration: float
    T_world_from_object_final: np.ndarray
    wall_s: float

    def __getattr__(self, name: str):
        findings = self.__dict__.get("findings", {})
        if name in findings:
            return findings[name]
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    def outcome(self) -> dict:
        """Where the object ended (JSON)."""
        return {"collision": bool(self.collision), **{k: bool(v) for k, v in self.findings.items()},
                "touches_table": bool(self.touches_table), "at_rest": bool(self.at_rest),
                "drop_mm": round(1000 * float(self.drop), 1), "final_tilt_deg": round(float(self.tilt_deg), 1)}


def judge(release: Release, T_world_from_support: np.ndarray, config: ReleaseConfig, t0: float, placed,
          max_tilt_deg: float = 180.0) -> Verdict:
    """The :class:`Verdict` on ``release``: ``placed(T_support_from_object_final, com_in_support)`` gives the
    task's findings (a dict of yes/no, the first of them the one success needs); success also needs the object at
    rest, touching the support and not the table, tilted at most ``max_tilt_deg`` and fallen at most
    ``config.max_drop``. A collision at the release scores 0 with every finding False."""
    from semcorr.geometry import transform_points

    T_sw = np.linalg.inv(np.asarray(T_world_from_support, float))
    if release.collision:
        findings = {k: False for k in placed(None, None)}
        return Verdict(0.0, findings, False, False, True, 0.0, 0.0, release.penetration,
                       release.T_world_from_object_final, time.perf_counter() - t0)
    T = T_sw @ release.T_world_from_object_final
    findings = placed(T, transform_points(T_sw, release.com_final[None])[0])
    tilt = float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))
    at_rest = release.speed < config.rest_speed
    ok = (next(iter(findings.values())) and tilt <= max_tilt_deg and release.on_support and not release.on_table
          and at_rest and release.drop <= config.max_drop)
    return Verdict(float(ok), findings, release.on_table, at_rest, False, release.drop, tilt, release.penetration,
                   release.T_world_from_object_final, time.perf_counter() - t0)


@dataclass(frozen=True)
class PlaceConfig(ReleaseConfig):
    #: a real fruit stops; a frictionless ball rolls on
    rolling_friction: float = 0.002


def evaluate_place(fruit: ObjectAsset, bowl: ObjectAsset, T_world_from_fruit: np.ndarray,
                   T_world_from_bowl: np.ndarray, config: PlaceConfig = PlaceConfig()) -> Verdict:
    """Release ``fruit`` at ``T_world_from_fruit`` beside ``bowl`` at ``T_world_from_bowl`` (4, 4 each) and
    judge where it comes to rest (see the module docstring); findings: ``inside`` (its centre of mass inside the
    cavity, below the rim)."""
    t0 = time.perf_counter()
    b = bowl_params(bowl)

    def placed(T, c):
        if c is None:
            return {"inside": False}
        return {"inside": bool(b.floor < c[2] < b.height and np.hypot(c[0], c[1]) < float(b.inner_radius(c[2])))}

    return judge(release_beside(fruit, bowl, T_world_from_fruit, T_world_from_bowl, config), T_world_from_bowl,
                 config, t0, placed)
