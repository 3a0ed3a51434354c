"""Procedural simulation assets: mugs (two distinct families), racks, and user-supplied meshes.

Mug frame (every mug, generated or user-supplied): origin at the centre of the bottom, z up, handle
along +x, metres. Generated mugs are a revolved body (outer solid minus cavity) united with a handle
tube swept along a path in the xz-plane (manifold3d booleans, watertight). Two families:

* ``"train"``: wider, shorter bodies, slight outward taper, round (torus) handle.
* ``"test"``: narrower, taller bodies, straight or inward taper, a thicker rim and a D-shaped handle
  (straight top/bottom bars, an arched outer side).

Everything is seeded per ``(seed, family, index)`` (asking for more mugs keeps the first ones) and cached
in an explicit folder (default ``cache_root()/"assets"``): ``mesh.obj`` (UV-mapped, visual + static concave
collision), ``parts.obj`` (convex decomposition: one ``o`` block per convex part, loaded by pybullet as a
compound for dynamic bodies), ``texture.png`` and ``asset.json`` (params + key geometry for the oracle).

Generated mugs get an *exact procedural* convex decomposition (wall sectors, rim, floor, handle capsules)
that keeps the handle hole open; user meshes are decomposed with ``p.vhacd`` (cached next to the input's
hash in the cache dir).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh

from semcorr.errors import InputError
from semcorr.paths import atomic_write_text, cache_root
from semcorr.sim.textures import random_texture, save_texture

GENERATOR_VERSION = 3
FAMILIES = ("train", "test")
_FAMILY_ID = {"train": 1, "test": 2}


def default_asset_dir() -> Path:
    """Default asset cache: ``semcorr.paths.cache_root()/"assets"``."""
    return cache_root() / "assets"


# --------------------------------------------------------------------------------------------- mugs
@dataclass(frozen=True)
class MugParams:
    """Shape of one procedural mug (metres). Ranges per family are in :data:`MUG_RANGES`.

    ``body_radius``: outer radius at the bottom. ``height``: bottom to rim top. ``taper``: outer radius at
    the rim / at the bottom. ``wall`` / ``floor``: wall and floor thickness. ``rim_width`` / ``rim_height``:
    outward lip at the top. ``handle_style``: ``"round"`` (torus arc) or ``"d"`` (D-shaped).
    ``handle_reach``: how far the handle's inner opening extends out of the wall. ``handle_span``: vertical
    extent of the handle's attachment as a fraction of ``height``. ``handle_tube``: tube radius.
    ``handle_z``: handle centre height as a fraction of ``height``.
    """

    body_radius: float
    height: float
    taper: float
    wall: float
    floor: float
    rim_width: float
    rim_height: float
    handle_style: Literal["round", "d"]
    handle_reach: float
    handle_span: float
    handle_tube: float
    handle_z: float


#: Per family: field -> (low, high) uniform range; ``handle_style`` is fixed per family.
MUG_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "train": {
        "body_radius": (0.038, 0.046),
        "height": (0.075, 0.092),
        "taper": (1.0, 1.12),
        "wall": (0.003, 0.005),
        "floor": (0.005, 0.008),
        "rim_width": (0.0, 0.0015),
        "rim_height": (0.004, 0.006),
        "handle_reach": (0.018, 0.026),
        "handle_span": (0.45, 0.6),
        "handle_tube": (0.005, 0.0065),
        "handle_z": (0.5, 0.58),
    },
    "test": {
        "body_radius": (0.034, 0.039),
        "height": (0.10, 0.12),
        "taper": (0.92, 1.0),
        "wall": (0.0025, 0.004),
        "floor": (0.006, 0.01),
        "rim_width": (0.0015, 0.003),
        "rim_height": (0.005, 0.008),
        "handle_reach": (0.022, 0.03),
        "handle_span": (0.4, 0.55),
        "handle_tube": (0.004, 0.0055),
        "handle_z": (0.45, 0.58),
    },
}
HANDLE_STYLE = {"train": "round", "test": "d"}


@dataclass(frozen=True)
class MugGeometry:
    """Key geometry of a mug in its own frame (metres), used by the oracle and the evaluators.

    ``rim_height``: z of the rim top. ``floor_height``: z of the inside bottom. ``inner_radius_bottom`` /
    ``inner_radius_top``: cavity radius at the floor / at the rim (linear in between).
    ``outer_radius_top``: largest radius at the rim (lip included). ``handle_center``: (3,) centre of the
    handle opening; ``handle_axis``: (3,) unit axis through the opening; ``handle_opening``: (width along
    x, height along z) of the opening. ``center_of_mass``: (3,). ``mass``: kg. ``cavity_profile``: for a vessel
    whose cavity is not a straight cone (a bottle's body, shoulder and neck), its radius as ((z, r), ...) knots
    from the floor to the rim, increasing in z, interpolated linearly (None: linear from
    ``inner_radius_bottom`` to ``inner_radius_top``).
    """

    rim_height: float
    floor_height: float
    inner_radius_bottom: float
    inner_radius_top: float
    outer_radius_top: float
    handle_center: tuple[float, float, float] | None
    handle_axis: tuple[float, float, float] | None
    handle_opening: tuple[float, float] | None
    center_of_mass: tuple[float, float, float]
    mass: float
    cavity_profile: tuple[tuple[float, float], ...] | None = None

    def inner_radius(self, z: np.ndarray) -> np.ndarray:
        """Cavity radius at heights ``z`` (mug frame): along ``cavity_profile`` when given, else linear between
        floor and rim (constant beyond them)."""
        if self.cavity_profile is not None:
            zs, rs = np.asarray(self.cavity_profile, float).T
            return np.interp(np.asarray(z, float), zs, rs)
        t = (np.asarray(z) - self.floor_height) / max(self.rim_height - self.floor_height, 1e-9)
        return self.inner_radius_bottom + (self.inner_radius_top - self.inner_radius_bottom) * np.clip(t, 0, 1)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        if d["cavity_profile"] is None:  # the mugs' records stay as they were
            del d["cavity_profile"]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "MugGeometry":
        d = dict(d)
        for k in ("handle_center", "handle_axis", "handle_opening"):
            if d.get(k) is not None:
                d[k] = tuple(float(x) for x in d[k])
        d["center_of_mass"] = tuple(float(x) for x in d["center_of_mass"])
        if d.get("cavity_profile") is not None:
            d["cavity_profile"] = tuple((float(z), float(r)) for z, r in d["cavity_profile"])
        return cls(**d)


@dataclass
class ObjectAsset:
    """A simulation object on disk.

    ``mesh_path``: visual mesh (OBJ with UVs, or URDF) in the object frame, metres, z up.
    ``parts_path``: convex parts OBJ for dynamic simulation and collision queries (None = not decomposed).
    ``geometry``: mug geometry for oracle/evaluators (None = unknown: the oracle and evaluators that need it
    raise). ``kind``: ``"mug"``, ``"rack"`` or ``"user"``.
    """

    name: str
    kind: str
    mesh_path: Path
    parts_path: Path | None = None
    texture_path: Path | None = None
    geometry: MugGeometry | None = None
    params: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def is_urdf(self) -> bool:
        return self.mesh_path.suffix.lower() == ".urdf"

    def require_geometry(self, what: str) -> MugGeometry:
        if self.geometry is None:
            raise ValueError(
                f"{what} needs the mug geometry of asset {self.name!r} ({self.mesh_path}); pass "
                "geometry=MugGeometry(rim_height=..., inner_radius_top=..., ...) to user_object()"
            )
        return self.geometry

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "kind": self.kind,
            "mesh_path": str(self.mesh_path),
            "parts_path": None if self.parts_path is None else str(self.parts_path),
            "texture_path": None if self.texture_path is None else str(self.texture_path),
            "geometry": None if self.geometry is None else self.geometry.to_json(),
            "params": self.params,
            "meta": self.meta,
        }

    @classmethod
    def from_json(cls, d: dict) -> "ObjectAsset":
        opt = lambda k: None if d.get(k) is None else Path(d[k])  # noqa: E731
        geom = None if d.get("geometry") is None else MugGeometry.from_json(d["geometry"])
        return cls(d["name"], d["kind"], Path(d["mesh_path"]), opt("parts_path"), opt("texture_path"), geom,
                   d.get("params", {}), d.get("meta", {}))


def sample_mug_params(family: str, index: int, seed: int = 0) -> MugParams:
    """Mug ``index`` of ``family`` for ``seed``: uniform in :data:`MUG_RANGES`, independent per index."""
    if family not in MUG_RANGES:
        raise ValueError(f"unknown mug family {family!r}; choose one of {FAMILIES}")
    rng = np.random.default_rng([seed, _FAMILY_ID[family], index])
    values = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in MUG_RANGES[family].items()}
    return MugParams(handle_style=HANDLE_STYLE[family], **values)


def _outer_radius(p: MugParams, z):
    return p.body_radius * (1 + (p.taper - 1) * np.asarray(z) / p.height)


def _round_handle(p: MugParams, zc: float, half: float) -> tuple[np.ndarray, float]:
    """Circular-arc centre-line through the two attachment points, bulging out by reach + tube."""
    t = p.handle_tube
    x_w = float(_outer_radius(p, zc))
    depth = p.handle_reach + t  # centre-line distance beyond the wall at mid height
    # circle centre (xc, zc), radius R: xc + R = x_w + depth and (x_w - xc)^2 + half^2 = R^2
    R = (half**2 + depth**2) / (2 * depth)
    xc = x_w + depth - R
    a0 = np.arctan2(half, x_w - p.wall * 0.5 - xc)
    ang = np.linspace(a0, -a0, 25)
    path = np.stack([xc + R * np.cos(ang), zc + R * np.sin(ang)], axis=1)
    path[0, 0] = min(path[0, 0], float(_outer_radius(p, zc + half)) - p.wall * 0.5)  # ends into the wall
    path[-1, 0] = min(path[-1, 0], float(_outer_radius(p, zc - half)) - p.wall * 0.5)
    opening_h = 2 * np.sqrt(max((R - t) ** 2 - (x_w + 0.5 * p.handle_reach - xc) ** 2, 0.0))
    return path, float(opening_h)


def _d_handle(p: MugParams, zc: float, half: float) -> tuple[np.ndarray, float]:
    """D-shaped centre-line: straight top and bottom bars, a half-ellipse outer side."""
    z_top, z_bot = zc + half, zc - half
    x_top, x_bot = float(_outer_radius(p, z_top)), float(_outer_radius(p, z_bot))
    x_out = max(x_top, x_bot) + p.handle_reach + p.handle_tube
    x_arc = max(x_top, x_bot) + 0.55 * (x_out - max(x_top, x_bot))  # where the straight bars end
    ang = np.linspace(np.pi / 2, -np.pi / 2, 17)
    arc = np.stack([x_arc + (x_out - x_arc) * np.cos(ang), zc + half * np.sin(ang)], axis=1)
    path = np.concatenate([[[x_top - p.wall * 0.5, z_top]], arc, [[x_bot - p.wall * 0.5, z_bot]]])
    return path, 2 * (half - p.handle_tube)


#: handle_style -> centre-line builder (p, centre height, half span) -> ((K, 2) x-z path, opening height)
HANDLE_BUILDERS = {"round": _round_handle, "d": _d_handle}


def _handle_path(p: MugParams) -> tuple[np.ndarray, tuple[float, float], tuple[float, float]]:
    """Handle centre-line in the xz-plane ((K, 2) x, z), opening centre (x, z), opening (width, height)."""
    if p.handle_style not in HANDLE_BUILDERS:
        raise ValueError(f"MugParams.handle_style must be one of {sorted(HANDLE_BUILDERS)}, got {p.handle_style!r}")
    zc, half = p.handle_z * p.height, 0.5 * p.handle_span * p.height
    path, opening_h = HANDLE_BUILDERS[p.handle_style](p, zc, half)
    x_w = float(_outer_radius(p, zc))
    return path, (x_w + 0.5 * p.handle_reach, zc), (p.handle_reach, float(opening_h))


def _to_manifold(mesh: trimesh.Trimesh):
    import manifold3d

    return manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(mesh.vertices, np.float32),
                                               tri_verts=np.asarray(mesh.faces, np.uint32)))


def _from_manifold(m) -> trimesh.Trimesh:
    out = m.to_mesh()
    return trimesh.Trimesh(vertices=np.asarray(out.vert_properties)[:, :3], faces=np.asarray(out.tri_verts))


def _profiles(p: MugParams, sections: int):
    h, r0 = p.height, p.body_radius
    z_lip = h - p.rim_height
    r_top = float(_outer_radius(p, h))
    outer = np.array([[0, 0], [r0, 0], [float(_outer_radius(p, z_lip)), z_lip],
                      [r_top + p.rim_width, h - 0.6 * p.rim_height], [r_top + p.rim_width, h], [0, h]])
    r_in_bot, r_in_top = r0 * (1 + (p.taper - 1) * p.floor / h) - p.wall, r_top - p.wall
    cavity = np.array([[0, p.floor], [r_in_bot, p.floor], [r_in_top, h], [r_in_top + p.wall * 0.01, h + 0.02],
                       [0, h + 0.02]])
    return outer, cavity, r_in_bot, r_in_top


def _validate_params(p: MugParams) -> None:
    checks = {
        "body_radius": 0.01 < p.body_radius < 0.2, "height": 0.02 < p.height < 0.4, "taper": 0.5 < p.taper < 2,
        "wall": 0.001 <= p.wall < 0.3 * p.body_radius, "floor": 0.001 <= p.floor < 0.5 * p.height,
        "rim_height": 0 < p.rim_height < 0.3 * p.height, "handle_tube": 0.001 < p.handle_tube,
        "handle_span": 2.5 * p.handle_tube < p.handle_span * p.height < p.height - p.rim_height,
        "handle_reach": p.handle_reach > 0.005,
    }
    bad = [k for k, ok in checks.items() if not ok]
    if bad:
        raise ValueError(f"MugParams out of physical range in field(s) {bad}: {p}")


def make_mug_mesh(p: MugParams, sections: int = 48) -> trimesh.Trimesh:
    """Watertight mug mesh for ``p`` in the mug frame (origin bottom centre, z up, handle +x), metres."""
    import manifold3d

    _validate_params(p)
    outer, cavity, _, _ = _profiles(p, sections)
    body = _to_manifold(trimesh.creation.revolve(outer, sections=sections))
    hole = _to_manifold(trimesh.creation.revolve(cavity, sections=sections))
    path, _, _ = _handle_path(p)
    ball = manifold3d.Manifold.sphere(p.handle_tube, 16)
    pts3 = [np.array([x, 0.0, z]) for x, z in path]
    capsules = [manifold3d.Manifold.batch_hull([ball.translate(a), ball.translate(b)]) for a, b in zip(pts3, pts3[1:])]
    handle = manifold3d.Manifold.batch_boolean(capsules, manifold3d.OpType.Add)
    mug = (body + handle) - hole
    mesh = _from_manifold(mug)
    mesh.merge_vertices()
    if not mesh.is_watertight:
        raise RuntimeError(f"mug mesh for {p} is not watertight (manifold union failed)")
    return mesh


def mug_geometry(p: MugParams, mesh: trimesh.Trimesh, density: float = 2000.0) -> MugGeometry:
    """Key geometry of a generated mug (see :class:`MugGeometry`); ``density`` in kg/m^3 (ceramic ≈ 2000)."""
    _, _, r_in_bot, r_in_top = _profiles(p, 8)
    _, (hx, hz), (ow, oh) = _handle_path(p)
    return MugGeometry(
        rim_height=p.height, floor_height=p.floor, inner_radius_bottom=float(r_in_bot),
        inner_radius_top=float(r_in_top), outer_radius_top=float(_outer_radius(p, p.height) + p.rim_width),
        handle_center=(float(hx), 0.0, float(hz)), handle_axis=(0.0, 1.0, 0.0), handle_opening=(ow, oh),
        center_of_mass=tuple(float(c) for c in mesh.center_mass), mass=float(mesh.volume * density),
    )


def mug_convex_parts(p: MugParams, sections: int = 24) -> list[np.ndarray]:
    """Exact procedural convex decomposition of the mug: list of (M, 3) point sets whose hulls are the parts.

    Wall sectors (floor → lip), rim-lip sectors, the floor disc and one capsule hull per handle segment.
    The hulls cover the mesh up to chord error (< 0.3 mm) and leave the cavity and handle opening free.
    """
    _validate_params(p)
    h, z_lip = p.height, p.height - p.rim_height
    r_top = float(_outer_radius(p, h))
    r_in = lambda z: float(_outer_radius(p, z)) - p.wall  # noqa: E731
    ang = np.linspace(0, 2 * np.pi, sections + 1)
    wall_rz = [(r_in(p.floor), p.floor), (float(_outer_radius(p, p.floor)), p.floor),
               (float(_outer_radius(p, z_lip)), z_lip), (r_in(z_lip), z_lip)]
    lip_rz = [(r_in(z_lip), z_lip), (float(_outer_radius(p, z_lip)), z_lip),
              (r_top + p.rim_width, h - 0.6 * p.rim_height), (r_top + p.rim_width, h), (r_in(h), h)]
    parts = []
    for a0, a1 in zip(ang[:-1], ang[1:]):
        for rz in (wall_rz, lip_rz):
            parts.append(np.array([[r * np.cos(a), r * np.sin(a), z] for a in (a0, a1) for r, z in rz]))
    floor_pts = [[r * np.cos(a), r * np.sin(a), z] for a in ang[:-1]
                 for r, z in ((p.body_radius, 0.0), (float(_outer_radius(p, p.floor)), p.floor))]
    parts.append(np.array(floor_pts))
    path, _, _ = _handle_path(p)
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=p.handle_tube).vertices
    for (xa, za), (xb, zb) in zip(path, path[1:]):
        if max(xa, xb) < r_in(max(za, zb)) + 1e-4:
            continue
        parts.append(np.concatenate([sphere + [xa, 0, za], sphere + [xb, 0, zb]]))
    return parts


def cylindrical_uv(vertices: np.ndarray, height: float) -> np.ndarray:
    """(N, 2) UVs: u = angle about z (seam at +x, behind the handle), v = z / height."""
    u = (np.arctan2(vertices[:, 1], vertices[:, 0]) % (2 * np.pi)) / (2 * np.pi)
    v = np.clip(vertices[:, 2] / max(height, 1e-9), 0, 1)
    return np.stack([u, v], axis=1)


def obj_text(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None) -> str:
    """Wavefront OBJ text of one mesh (with per-vertex UVs when given)."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    if uv is not None:
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in faces + 1]
    return "\n".join(lines) + "\n"


def parts_obj_text(parts: list[np.ndarray]) -> str:
    """OBJ text with one ``o`` block per convex hull of ``parts`` (pybullet loads it as a compound)."""
    from scipy.spatial import ConvexHull

    out, offset = [], 0
    for i, pts in enumerate(parts):
        hull = ConvexHull(pts)
        keep = hull.vertices
        remap = np.full(len(pts), -1)
        remap[keep] = np.arange(len(keep))
        out.append(f"o part_{i}")
        out += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in pts[keep]]
        out += [f"f {a} {b} {c}" for a, b, c in remap[hull.simplices] + 1 + offset]  # winding: pybullet re-hulls
        offset += len(keep)
    return "\n".join(out) + "\n"


def _params_key(obj) -> str:
    payload = json.dumps({"v": GENERATOR_VERSION, "p": dataclasses.asdict(obj)}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:10]


def generate_mug(family: str, index: int, seed: int = 0, cache_dir: str | Path | None = None,
                 texture: bool = True, decompose: bool = True) -> ObjectAsset:
    """Mug ``index`` of ``family`` (``"train"``/``"test"``) for ``seed``, generated once and cached.

    ``decompose``: also write the convex parts (needed when the mug is a dynamic body or collision-checked).
    """
    params = sample_mug_params(family, index, seed)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_asset_dir()
    name = f"mug_{family}_s{seed}_{index:02d}"
    folder = cache_dir / "mugs" / f"{name}_{_params_key(params)}"
    info_path = folder / "asset.json"
    if info_path.exists():
        asset = ObjectAsset.from_json(json.loads(info_path.read_text()))
        # paths relative to where the cache is now (it may have been moved)
        asset.mesh_path = folder / "mesh.obj"
        asset.parts_path = folder / "parts.obj" if (folder / "parts.obj").exists() else None
        asset.texture_path = folder / "texture.png" if (folder / "texture.png").exists() else None
        if (not texture or asset.texture_path is not None) and (not decompose or asset.parts_path is not None):
            return asset
    timings = {}
    t0 = time.perf_counter()
    mesh = make_mug_mesh(params)
    geom = mug_geometry(params, mesh)
    uv = cylindrical_uv(mesh.vertices, params.height)
    atomic_write_text(folder / "mesh.obj", obj_text(mesh.vertices, mesh.faces, uv))
    timings["mesh_s"] = time.perf_counter() - t0
    parts_path = tex_path = None
    if decompose:
        t0 = time.perf_counter()
        parts_path = atomic_write_text(folder / "parts.obj", parts_obj_text(mug_convex_parts(params)))
        timings["parts_s"] = time.perf_counter() - t0
    if texture:
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, _FAMILY_ID[family], index, 7])
        tex_path = save_texture(random_texture(rng), folder / "texture.png")
        timings["texture_s"] = time.perf_counter() - t0
    asset = ObjectAsset(name, "mug", folder / "mesh.obj", parts_path, tex_path, geom, dataclasses.asdict(params),
                        {"family": family, "index": index, "seed": seed, "timings": timings,
                         "generator_version": GENERATOR_VERSION})
    atomic_write_text(info_path, json.dumps(asset.to_json(), indent=1))
    return asset


def generate_mugs(family: str, n: int = 5, seed: int = 0, cache_dir: str | Path | None = None,
                  texture: bool = True, decompose: bool = True) -> list[ObjectAsset]:
    """The first ``n`` mugs of ``family`` for ``seed`` (see :func:`generate_mug`)."""
    return [generate_mug(family, i, seed, cache_dir, texture, decompose) for i in range(n)]


# --------------------------------------------------------------------------------------------- racks
@dataclass(frozen=True)
class PegParams:
    """One peg: leaves the post axis at ``height`` (m) in direction ``yaw`` (rad, about z from +x),
    raised by ``elevation`` (rad) above horizontal; ``length`` from the post axis and ``radius`` (m)."""

    height: float
    yaw: float
    elevation: float
    length: float
    radius: float

    def start_and_direction(self) -> tuple[np.ndarray, np.ndarray]:
        """Peg start point (on the post axis) and unit direction in the rack frame."""
        d = np.array([np.cos(self.elevation) * np.cos(self.yaw), np.cos(self.elevation) * np.sin(self.yaw),
                      np.sin(self.elevation)])
        return np.array([0.0, 0.0, self.height]), d


@dataclass(frozen=True)
class RackParams:
    """A static rack (metres): square base plate (``base_half``, ``base_thickness``), vertical post
    (``post_radius``, ``post_height``) at the origin, and ``pegs``. Rack frame: origin at the centre of the
    base bottom, z up."""

    base_half: float
    base_thickness: float
    post_radius: float
    post_height: float
    pegs: tuple[PegParams, ...]


RACK_RANGES = {"base_half": (0.07, 0.09), "base_thickness": (0.01, 0.015), "post_radius": (0.008, 0.012),
               "post_height": (0.28, 0.34), "peg_elevation_deg": (12.0, 30.0), "peg_length": (0.09, 0.12),
               "peg_radius": (0.005, 0.0065)}


def sample_rack_params(index: int = 0, seed: int = 0, n_pegs: int | None = None) -> RackParams:
    """Random rack in :data:`RACK_RANGES` with 1–3 pegs (yaw ≥ 100° apart, heights 0.17 m .. top - 0.03 m)."""
    rng = np.random.default_rng([seed, 3, index])
    u = lambda k: float(rng.uniform(*RACK_RANGES[k]))  # noqa: E731
    post_h = u("post_height")
    n = int(rng.integers(1, 4))  # always drawn, so n_pegs does not shift the other draws
    n = n if n_pegs is None else int(n_pegs)
    if n < 1:
        raise ValueError(f"a rack needs n_pegs >= 1, got {n_pegs}")
    yaw0 = rng.uniform(-np.pi, np.pi)
    pegs = tuple(PegParams(height=float(rng.uniform(0.17, post_h - 0.03)), yaw=float(yaw0 + i * 2 * np.pi / max(n, 1)),
                           elevation=float(np.deg2rad(u("peg_elevation_deg"))), length=u("peg_length"),
                           radius=u("peg_radius")) for i in range(n))
    return RackParams(u("base_half"), u("base_thickness"), u("post_radius"), post_h, pegs)


def generate_rack(index: int = 0, seed: int = 0, cache_dir: str | Path | None = None,
                  n_pegs: int | None = None) -> ObjectAsset:
    """A rack asset: its mesh (visual) is written to the cache; simulation uses exact primitives."""
    import manifold3d

    params = sample_rack_params(index, seed, n_pegs)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_asset_dir()
    name = f"rack_s{seed}_{index:02d}"
    folder = cache_dir / "racks" / f"{name}_{_params_key(params)}"
    if (folder / "asset.json").exists():
        asset = ObjectAsset.from_json(json.loads((folder / "asset.json").read_text()))
        asset.mesh_path = folder / "mesh.obj"
        return asset
    M = manifold3d.Manifold
    parts = [M.cube([2 * params.base_half, 2 * params.base_half, params.base_thickness], True)
             .translate([0, 0, params.base_thickness / 2]),
             M.cylinder(params.post_height, params.post_radius, params.post_radius, 24)]
    for peg in params.pegs:
        start, d = peg.start_and_direction()
        R = rotation_z_to(d)
        cyl = M.cylinder(peg.length, peg.radius, peg.radius, 16)
        T = np.eye(4)[:3]
        T[:, :3], T[:, 3] = R, start
        parts.append(cyl.transform(T))
    mesh = _from_manifold(M.batch_boolean(parts, manifold3d.OpType.Add))
    atomic_write_text(folder / "mesh.obj", obj_text(mesh.vertices, mesh.faces))
    asset = ObjectAsset(name, "rack", folder / "mesh.obj", None, None, None,
                        {**dataclasses.asdict(params), "pegs": [dataclasses.asdict(pg) for pg in params.pegs]},
                        {"index": index, "seed": seed})
    atomic_write_text(folder / "asset.json", json.dumps(asset.to_json(), indent=1))
    return asset


def rack_params(asset: ObjectAsset) -> RackParams:
    """The :class:`RackParams` stored in a rack asset."""
    if asset.kind != "rack":
        raise ValueError(f"asset {asset.name!r} is a {asset.kind}, not a rack")
    d = dict(asset.params)
    return RackParams(**{**d, "pegs": tuple(PegParams(**pg) for pg in d["pegs"])})


def rotation_z_to(d: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking +z to unit vector ``d`` (minimal rotation)."""
    from scipy.spatial.transform import Rotation

    d = np.asarray(d, float) / max(np.linalg.norm(d), 1e-12)
    rot, _ = Rotation.align_vectors(d[None], np.array([[0.0, 0.0, 1.0]]))
    return rot.as_matrix()


# --------------------------------------------------------------------------------------------- user
@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (V-HACD prints its progress there)."""
    import os
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def vhacd_parts(mesh_path: str | Path, cache_dir: str | Path | None = None, resolution: int = 100_000) -> Path:
    """Convex decomposition of an OBJ with ``p.vhacd`` (seconds per mug: 3–20 s on a busy 2-core CPU),
    cached by the file's content hash and ``resolution`` (voxels)."""
    import pybullet as p

    mesh_path = Path(mesh_path)
    digest = hashlib.sha256(mesh_path.read_bytes()).hexdigest()[:12]
    cache_dir = Path(cache_dir) if cache_dir is not None else default_asset_dir()
    out = cache_dir / "vhacd" / f"{mesh_path.stem}_{digest}_{resolution}.obj"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.obj")
    with _quiet_stdout():
        cid = p.connect(p.DIRECT)
        try:
            p.vhacd(str(mesh_path), str(tmp), str(out.with_suffix(".log")), resolution=resolution, physicsClientId=cid)
        finally:
            p.disconnect(cid)
    tmp.replace(out)
    out.with_suffix(".log").unlink(missing_ok=True)
    return out


def user_object(path: str | Path, *, name: str | None = None, geometry: MugGeometry | None = None,
                texture_path: str | Path | None = None, decompose: bool = True,
                cache_dir: str | Path | None = None, parts_path: str | Path | None = None) -> ObjectAsset:
    """Wrap a user OBJ or URDF as a manipulator or manipulandum.

    Requirements: the object frame is z up, units are metres; for mugs the origin should be the bottom
    centre with the handle along +x (as for generated mugs) so :mod:`semcorr.sim.oracle` poses mean the
    same. The oracle and the pour evaluator need ``geometry`` (rim height, cavity radii, floor height; the
    rack oracle also the handle opening): without it they raise ``ValueError``. OBJ meshes are used as
    visual + static concave collision; ``decompose`` runs ``p.vhacd`` for dynamic use (cached) unless
    ``parts_path`` gives a convex decomposition OBJ already. URDFs are loaded as they are (their own collision
    shapes).
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"user object file {path} does not exist")
    if path.suffix.lower() not in (".obj", ".urdf"):
        raise ValueError(f"user object {path} must be an .obj or .urdf file (z up, metres)")
    if parts_path is not None:
        parts = Path(parts_path)
    else:
        parts = vhacd_parts(path, cache_dir) if decompose and path.suffix.lower() == ".obj" else None
    return ObjectAsset(name or path.stem, "user", path, parts, None if texture_path is None else Path(texture_path),
                       geometry, {}, {"source": str(path)})


def convex_parts_volume(parts_path: str | Path) -> float:
    """Sum of the volumes (m³) of the convex hulls of a convex-parts OBJ's ``o`` blocks (each block's vertices
    are those its faces use). Overlapping parts count twice: an exact decomposition sums to a little more than
    its mesh (at most 1.15× for the generated mugs), one that fills the cavity or the handle opening to far more."""
    from scipy.spatial import ConvexHull, QhullError

    vertices, blocks = [], []
    with open(parts_path) as fh:
        for line in fh:
            if line.startswith("o "):
                blocks.append(set())
            elif line.startswith("v "):
                vertices.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                if not blocks:
                    blocks.append(set())
                blocks[-1].update(int(t.split("/")[0]) for t in line.split()[1:])
    points = np.asarray(vertices, float)
    total = 0.0
    for block in blocks:
        idx = [i - 1 if i > 0 else len(points) + i for i in sorted(block)]  # OBJ indices: 1-based or negative
        if len(idx) >= 4:
            with contextlib.suppress(QhullError):  # a flat part has no volume
                total += float(ConvexHull(points[idx]).volume)
    return total


def mesh_volume(mesh_path: str | Path) -> float | None:
    """Volume (m³) of the material of a watertight OBJ mesh; None when it is not watertight (no volume)."""
    mesh = trimesh.load(str(mesh_path), force="mesh", process=True)
    return float(abs(mesh.volume)) if mesh.is_watertight else None


#: keys of one entry of a user objects file (:func:`read_user_objects`)
USER_OBJECT_KEYS = ("path", "name", "texture", "parts", "geometry")
#: shapes of the :class:`MugGeometry` fields that are not single numbers
_GEOMETRY_SHAPES = {"handle_center": (3,), "handle_axis": (3,), "handle_opening": (2,), "center_of_mass": (3,)}


def read_user_objects(spec_path: str | Path) -> list[dict]:
    """Read and check a user objects file without touching the meshes' contents: a JSON object
    ``{"objects": [ENTRY, ...]}`` where each ENTRY has ``"path"`` (an ``.obj`` or ``.urdf`` mug, z up, metres,
    origin at the bottom centre, handle along +x), ``"geometry"`` (every :class:`MugGeometry` field, metres,
    in that frame: the oracle pose and the evaluators are defined by it), and optionally ``"name"`` (default:
    the file's stem), ``"texture"`` (an image UV-mapped onto an OBJ) and ``"parts"`` (a convex decomposition
    OBJ, one ``o`` block per part; default: ``p.vhacd``, cached). Relative paths are relative to the file's
    folder. Returns the entries with absolute paths and the geometry as a :class:`MugGeometry`. Raises
    :class:`semcorr.errors.InputError` (a ``ValueError``) naming the file, the entry and the field."""
    spec_path = Path(spec_path)
    if not spec_path.is_file():
        raise InputError(f"user objects file {spec_path} does not exist; give a JSON file with "
                         '{"objects": [{"path": ..., "geometry": {...}}, ...]}')
    try:
        spec = json.loads(spec_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"user objects file {spec_path}: not valid JSON ({exc})") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("objects"), list) or not spec["objects"]:
        raise InputError(f'user objects file {spec_path}: expected {{"objects": [ENTRY, ...]}} with at least one entry')
    # the required fields (a user's mug has a straight cavity: no cavity_profile)
    geometry_fields = [f.name for f in dataclasses.fields(MugGeometry) if f.default is dataclasses.MISSING]
    entries, names = [], {}
    for i, entry in enumerate(spec["objects"]):
        where = f"user objects file {spec_path}: objects[{i}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: expected an object with {', '.join(map(repr, USER_OBJECT_KEYS))}")
        unknown = sorted(set(entry) - set(USER_OBJECT_KEYS))
        if unknown:
            raise InputError(f"{where}: unknown field(s) {unknown}; the fields are {list(USER_OBJECT_KEYS)}")
        out: dict = {}
        for key in ("path", "texture", "parts"):
            if entry.get(key) is None:
                if key == "path":
                    raise InputError(f"{where}: 'path' is missing (the mesh: an .obj or .urdf file)")
                out[key] = None
                continue
            if not isinstance(entry[key], str):
                raise InputError(f"{where}.{key}: expected a file path, got {entry[key]!r}")
            path = (spec_path.parent / entry[key]).resolve()
            if not path.is_file():
                raise InputError(f"{where}.{key}: {path} does not exist")
            out[key] = path
        if out["path"].suffix.lower() not in (".obj", ".urdf"):
            raise InputError(f"{where}.path: {out['path']} must be an .obj or .urdf file (z up, metres)")
        name = entry.get("name", out["path"].stem)
        if not isinstance(name, str) or not name:
            raise InputError(f"{where}.name: expected a non-empty string, got {name!r}")
        if name in names:
            raise InputError(f"{where}.name: {name!r} is also the name of objects[{names[name]}]; names must differ")
        names[name] = i
        geometry = entry.get("geometry")
        if not isinstance(geometry, dict):
            raise InputError(f"{where}.geometry: missing; the oracle pose and the evaluators need the mug's "
                             f"geometry in its own frame (metres): {geometry_fields}")
        missing = [f for f in geometry_fields if geometry.get(f) is None]
        extra = sorted(set(geometry) - set(geometry_fields))
        if missing or extra:
            raise InputError(f"{where}.geometry: " + "; ".join(
                ([f"missing {missing}"] if missing else []) + ([f"unknown {extra}"] if extra else []))
                + f" (the fields are {geometry_fields})")
        try:
            values = {f: np.asarray(geometry[f], dtype=float) for f in geometry_fields}
        except (TypeError, ValueError):
            values = {}
        if not values or any(v.shape != _GEOMETRY_SHAPES.get(f, ()) or not np.isfinite(v).all()
                             for f, v in values.items()):
            raise InputError(f"{where}.geometry: every field must be a finite number, handle_center, handle_axis "
                             "and center_of_mass 3 numbers, handle_opening 2 (metres)")
        geom = MugGeometry.from_json(geometry)
        if not (0 <= geom.floor_height < geom.rim_height and 0 < geom.inner_radius_bottom
                and 0 < geom.inner_radius_top < geom.outer_radius_top and geom.mass > 0):
            raise InputError(f"{where}.geometry: expected 0 <= floor_height < rim_height, 0 < inner radii, "
                             "inner_radius_top < outer_radius_top and mass > 0 (metres, kg)")
        entries.append({**out, "name": name, "geometry": geom})
    return entries


def user_objects_from_file(spec_path: str | Path, cache_dir: str | Path | None = None) -> list[ObjectAsset]:
    """The mugs of a user objects file (:func:`read_user_objects`) as assets, in the file's order; an OBJ
    without ``"parts"`` is decomposed with ``p.vhacd`` (cached)."""
    return [user_object(e["path"], name=e["name"], geometry=e["geometry"], texture_path=e["texture"],
                        parts_path=e["parts"], cache_dir=cache_dir) for e in read_user_objects(spec_path)]


def user_objects_digest(spec_path: str | Path, entries: list[dict] | None = None) -> str:
    """Hash of a user objects file and of every file it names: a result depends on all of them. ``entries``:
    the file's :func:`read_user_objects`, when the caller has read it already."""
    h = hashlib.sha256(Path(spec_path).read_bytes())
    for e in entries if entries is not None else read_user_objects(spec_path):
        for key in ("path", "texture", "parts"):
            if e[key] is not None:
                h.update(e[key].read_bytes())
    return h.hexdigest()[:16]
