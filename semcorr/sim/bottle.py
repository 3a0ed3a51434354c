"""Bottle-pour: procedural bottles that pour balls into the benchmark's mugs; the oracle pouring pose and the
physical check.

A *bottle* is a shell of revolution about its z axis (origin at the bottom centre, z up): a body of outer radius
``body_radius`` (narrowing by ``taper`` towards its top) up to ``body_height``, a shoulder whose radius falls from
the body's to ``neck_radius`` as ``1 - t^shoulder_round`` (2 is a dome, 1 a straight cone), steepest at the neck,
where it narrows ``shoulder_slope`` metres per metre of height (< 1, so that the oracle's tilt empties it: a
steeper shoulder holds balls in the corner it makes with the wall), a neck up to ``height`` and a lip ``lip`` wide
over the top 4 mm; walls ``wall`` thick, the floor ``floor`` thick. Its mouth (the neck's bore, 2.5–3.2 cm across)
is a few 1 cm balls wide: a bottle must be tilted further and held longer than a mug to empty. The ``"train"``
bottles are squat and wide, with domed shoulders and short necks; the ``"test"`` bottles slimmer and taller,
tapered, with conical shoulders and long necks; textures of their own stream. The targets are the benchmark's mugs
of the same family (:func:`semcorr.sim.generate_mugs`), so a train bottle pours into train mugs and a test bottle
into the novel test mugs.

Its :class:`~semcorr.sim.assets.MugGeometry` (rim = the mouth, ``cavity_profile`` the bore along z) is what the
pour evaluator reads; the oracle (:func:`bottle_pour_pose`) is :func:`semcorr.sim.oracle.pour_pose` with a
steeper tilt (:data:`BOTTLE_TILT_DEG`) and the bottle's own outline for its lowest point; the check
(:func:`evaluate_bottle_pour`) is :func:`semcorr.sim.pour.evaluate_pour` with :data:`BOTTLE_POUR` (the same
100 balls, more time for them to run out of the neck).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semcorr.sim.assets import MugGeometry, ObjectAsset
from semcorr.sim.bowl import FAMILY_ID, check_family, draw_uniform, generate_asset
from semcorr.sim.pour import PourConfig, PourResult, evaluate_pour

#: (low, high) per family of each bottle parameter (metres; ``taper``, ``shoulder_round`` unitless)
BOTTLE_RANGES = {
    "train": {"body_radius": (0.036, 0.041), "body_height": (0.060, 0.070), "taper": (0.0, 0.03),
              "shoulder_slope": (0.70, 0.85), "shoulder_round": (1.8, 2.2), "neck_radius": (0.0165, 0.0185),
              "neck_height": (0.014, 0.020), "wall": (0.0025, 0.0032), "floor": (0.005, 0.007),
              "lip": (0.0015, 0.0025)},
    "test": {"body_radius": (0.034, 0.037), "body_height": (0.088, 0.100), "taper": (0.06, 0.10),
             "shoulder_slope": (0.45, 0.60), "shoulder_round": (1.0, 1.2), "neck_radius": (0.0155, 0.0175),
             "neck_height": (0.032, 0.045), "wall": (0.0022, 0.0030), "floor": (0.006, 0.009),
             "lip": (0.0008, 0.0015)},
}
#: the oracle's tilt of a bottle's axis from upright (deg): steeper than a mug's 115°, so the body empties
#: through the neck
BOTTLE_TILT_DEG = 135.0
#: the pour evaluator's settings for a bottle: the mug's, with more time for the balls to leave the neck
BOTTLE_POUR = PourConfig(pour_s=3.0)
#: height of the lip at the mouth (m)
LIP_HEIGHT = 0.004
#: glass (kg/m³)
DENSITY = 2500.0


@dataclass(frozen=True)
class BottleParams:
    family: str
    body_radius: float
    body_height: float
    taper: float
    shoulder_slope: float
    shoulder_round: float
    neck_radius: float
    neck_height: float
    wall: float
    floor: float
    lip: float

    @property
    def shoulder_height(self) -> float:
        """Height (m) of the shoulder: what narrowing the body's top to the neck at ``shoulder_slope`` takes."""
        top = self.body_radius * (1.0 - self.taper)
        return self.shoulder_round * (top - self.neck_radius) / self.shoulder_slope

    @property
    def height(self) -> float:
        return self.body_height + self.shoulder_height + self.neck_height

    def knots(self, n_shoulder: int = 8) -> np.ndarray:
        """(K,) heights (m) where the outline bends: the bottom, the floor, the body's top, the shoulder's
        steps, the lip's start and the top."""
        zs = self.body_height + self.shoulder_height * np.linspace(0.0, 1.0, n_shoulder + 1)
        return np.unique(np.concatenate([[0.0, self.floor], np.linspace(self.floor, self.body_height, 4), zs,
                                         [self.height - LIP_HEIGHT, self.height]]))

    def wall_radius(self, z):
        """Outer radius (m) of the wall at height ``z`` (m), without the lip."""
        z = np.asarray(z, float)
        top = self.body_radius * (1.0 - self.taper)
        body = self.body_radius - (self.body_radius - top) * np.clip(z / self.body_height, 0.0, 1.0)
        t = np.clip((z - self.body_height) / self.shoulder_height, 0.0, 1.0)
        shoulder = self.neck_radius + (top - self.neck_radius) * (1.0 - t ** self.shoulder_round)
        return np.where(z <= self.body_height, body, shoulder)

    def outer_radius(self, z):
        """Outer radius (m) at height ``z`` (m), the lip included."""
        z = np.asarray(z, float)
        return np.where(z >= self.height - LIP_HEIGHT - 1e-9, self.neck_radius + self.lip, self.wall_radius(z))

    def inner_radius(self, z):
        """Radius of the bore (m) at height ``z`` (m): the wall's outer radius less its thickness."""
        return self.wall_radius(z) - self.wall


def sample_bottle_params(family: str, index: int, seed: int = 0) -> BottleParams:
    """Bottle ``index`` of ``family`` for ``seed``: uniform in :data:`BOTTLE_RANGES`, independent per index."""
    check_family(family)
    return BottleParams(family, **draw_uniform(BOTTLE_RANGES[family],
                                               np.random.default_rng([seed, FAMILY_ID[family], index, 4])))


def bottle_profile(p: BottleParams) -> np.ndarray:
    """(M, 2) closed (r, z) outline of the bottle's wall and floor, from the bottom centre up the outside, over
    the lip and down the bore to the floor's centre (both ends on the axis)."""
    z = p.knots()
    outer = np.stack([p.outer_radius(z), z], axis=1)
    # the lip's outer step: vertical at its start
    lip_z = p.height - LIP_HEIGHT
    i = int(np.searchsorted(z, lip_z - 1e-9))
    outer = np.insert(outer, i, [float(p.wall_radius(lip_z)), lip_z], axis=0)
    zi = z[z >= p.floor][::-1]
    inner = np.stack([p.inner_radius(zi), zi], axis=1)
    return np.concatenate([[[0.0, 0.0]], outer, inner, [[0.0, p.floor]]])


def make_bottle_mesh(p: BottleParams, sections: int = 48):
    """The bottle's watertight shell, in its frame, metres."""
    from semcorr.sim.bowl import _revolve

    return _revolve(bottle_profile(p), sections)


def bottle_convex_parts(p: BottleParams, sections: int = 20) -> list[np.ndarray]:
    """Convex decomposition of the shell: a wall sector (outer to inner surface) between every two heights of
    the outline and every two of ``sections`` angles, and the floor disc; the bore stays free."""
    ang = np.linspace(0.0, 2.0 * np.pi, sections + 1)
    z = p.knots()
    z = z[z >= p.floor]
    lip_z = p.height - LIP_HEIGHT
    parts = []
    for z0, z1 in zip(z[:-1], z[1:]):
        # the lip's radius above its start only: the segment below it ends at the wall's radius
        r1 = float(p.outer_radius(z1) if z0 >= lip_z - 1e-9 else p.wall_radius(z1))
        rz = [(float(p.outer_radius(z0)), z0), (r1, z1), (float(p.inner_radius(z0)), z0),
              (float(p.inner_radius(z1)), z1)]
        for a0, a1 in zip(ang[:-1], ang[1:]):
            parts.append(np.array([[r * np.cos(a), r * np.sin(a), zz] for a in (a0, a1) for r, zz in rz]))
    disc = [(p.body_radius, 0.0), (float(p.wall_radius(p.floor)), p.floor)]
    parts.append(np.array([[r * np.cos(a), r * np.sin(a), zz] for a in ang[:-1] for r, zz in disc]))
    return parts


def bottle_geometry(p: BottleParams, mesh) -> MugGeometry:
    """What the pour evaluator and the oracle read: the mouth as the rim, the bore as ``cavity_profile``."""
    z = p.knots()
    z = z[z >= p.floor]
    return MugGeometry(
        rim_height=p.height, floor_height=p.floor, inner_radius_bottom=float(p.inner_radius(p.floor)),
        inner_radius_top=float(p.inner_radius(p.height)), outer_radius_top=float(p.neck_radius + p.lip),
        handle_center=None, handle_axis=None, handle_opening=None,
        center_of_mass=tuple(float(c) for c in mesh.center_mass), mass=float(mesh.volume * DENSITY),
        cavity_profile=tuple((float(zz), float(p.inner_radius(zz))) for zz in z))


def generate_bottle(family: str, index: int, seed: int = 0, cache_dir: str | Path | None = None) -> ObjectAsset:
    """Bottle ``index`` of ``family`` for ``seed`` (mesh, convex parts, texture, geometry), generated once and
    cached."""
    p = sample_bottle_params(family, index, seed)
    return generate_asset("bottle", p, lambda: make_bottle_mesh(p), lambda: bottle_convex_parts(p), family, index,
                          seed, cache_dir, p.height, geometry=lambda m: bottle_geometry(p, m))


def bottle_params(asset: ObjectAsset) -> BottleParams:
    if asset.kind != "bottle":
        raise ValueError(f"asset {asset.name!r} is a {asset.kind}, not a bottle of the bottle-pour task")
    return BottleParams(**asset.params)


def outline_points(p: BottleParams, n: int = 32) -> np.ndarray:
    """(K·n, 3) points on the bottle's outer surface at its outline's heights, in its frame: what can touch
    first when it is tilted."""
    z = p.knots()
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    r = p.outer_radius(z)
    return np.concatenate([np.stack([rr * np.cos(a), rr * np.sin(a), np.full(n, zz)], axis=1)
                           for rr, zz in zip(r, z)])


def bottle_pour_pose(bottle: ObjectAsset, mug: ObjectAsset, T_world_from_mug: np.ndarray, *,
                     approach_yaw: float = 0.0, tilt_deg: float = BOTTLE_TILT_DEG) -> np.ndarray:
    """(4, 4) T_world_from_bottle of the oracle: :func:`semcorr.sim.oracle.pour_pose` tilted ``tilt_deg``, the
    mouth over the mug's axis, the bottle's lowest point (of its outline) just above the mug's rim."""
    from semcorr.sim.oracle import pour_pose

    return pour_pose(bottle, mug, T_world_from_mug, tilt_deg=tilt_deg, approach_yaw=approach_yaw,
                     lowest_points=outline_points(bottle_params(bottle)))


def evaluate_bottle_pour(bottle: ObjectAsset, mug: ObjectAsset, T_world_from_bottle: np.ndarray,
                         T_world_from_mug: np.ndarray, config: PourConfig = BOTTLE_POUR) -> PourResult:
    """The share of the bottle's balls that land in the mug (:func:`semcorr.sim.pour.evaluate_pour` with
    ``config``), 0 on a collision at the pose."""
    return evaluate_pour(bottle, mug, T_world_from_bottle, T_world_from_mug, config)


__all__ = ["BottleParams", "BOTTLE_RANGES", "BOTTLE_POUR", "BOTTLE_TILT_DEG", "sample_bottle_params",
           "bottle_profile", "make_bottle_mesh", "bottle_convex_parts", "bottle_geometry", "generate_bottle",
           "bottle_params", "outline_points", "bottle_pour_pose", "evaluate_bottle_pour"]
