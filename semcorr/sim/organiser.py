"""Insert into organiser: a box goes into the one compartment of a tray that fits it snugly.

An *organiser* is a tray (base plate, outer walls, dividers; origin at its bottom centre, z up) whose
compartments have different sizes, generated together with its *box* (a cuboid, origin at its bottom centre):
one compartment, the *target*, fits the box with a small gap; at least one is too narrow to take it, and one is
wider than the target, so the box would fit there too, in the wrong place. Which compartment is the target is
what the demonstration shows: the task needs the region of interaction, not just "somewhere in the tray". The
``"train"`` family has three compartments in a row and flat boxes; the ``"test"`` family a 2 × 2 grid and
taller, squarer boxes; the target's place in the tray is drawn per organiser. Textures from streams of their
own.

The oracle (:func:`insert_pose`) sets the box upright in the target, centred, aligned with the tray, 3 mm above
its floor. The check (:func:`evaluate_insert`): the tray static (its concave mesh), the box a dynamic body
released at the evaluated pose at rest (:func:`semcorr.sim.bowl.release_beside`); a collision at the release
scores 0; after 2 s, success (1/0): at rest, its centre inside the target compartment, tilted at most 20°,
touching the tray and not the table, after a fall of at most 4 cm.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semcorr.sim.assets import ObjectAsset
from semcorr.sim.bowl import (FAMILY_ID, ReleaseConfig, Verdict, check_family, generate_asset, judge,
                              release_beside)

#: (low, high) per family of the box's footprint and height and of the compartments' gaps (metres)
ORGANISER_RANGES = {
    "train": {"box_x": (0.05, 0.07), "box_y": (0.032, 0.045), "box_z": (0.035, 0.05), "gap": (0.02, 0.03),
              "narrow": (0.015, 0.025), "wide": (0.05, 0.07), "wall_height": (0.03, 0.04)},
    "test": {"box_x": (0.045, 0.058), "box_y": (0.038, 0.05), "box_z": (0.055, 0.07), "gap": (0.02, 0.03),
             "narrow": (0.015, 0.025), "wide": (0.045, 0.06), "wall_height": (0.035, 0.045)},
}
WALL = 0.006  # wall and divider thickness (m)
BASE = 0.006  # base plate thickness (m)


@dataclass(frozen=True)
class Compartment:
    """An open box of the tray: centre (x, y) in the tray's frame and inner size (along x, along y), metres."""

    x: float
    y: float
    size_x: float
    size_y: float

    def contains(self, x: float, y: float) -> bool:
        return abs(x - self.x) < 0.5 * self.size_x and abs(y - self.y) < 0.5 * self.size_y


@dataclass(frozen=True)
class OrganiserParams:
    family: str
    box: tuple[float, float, float]
    wall_height: float
    compartments: tuple[Compartment, ...] = field(default_factory=tuple)
    target: int = 0

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "OrganiserParams":
        return cls(d["family"], tuple(d["box"]), d["wall_height"], tuple(Compartment(**c) for c in d["compartments"]),
                   d["target"])


def _grid(widths: list[float], depths: list[float]) -> tuple[Compartment, ...]:
    """Compartments of a grid with the given inner widths (columns, along x) and depths (rows, along y),
    divided by walls of :data:`WALL`, centred on the tray's origin; row-major."""
    def centres(sizes):
        total = sum(sizes) + WALL * (len(sizes) - 1)
        edges = np.cumsum([0.0] + [s + WALL for s in sizes]) - 0.5 * total
        return [float(e + 0.5 * s) for e, s in zip(edges, sizes)]

    return tuple(Compartment(x, y, w, d) for y, d in zip(centres(depths), depths) for x, w in zip(centres(widths), widths))


def sample_organiser_params(family: str, index: int, seed: int = 0) -> OrganiserParams:
    """Organiser ``index`` of ``family`` for ``seed``, with its box: train, three compartments in a row (the
    target, one too narrow, one too wide, in a random order); test, a 2 × 2 grid whose one snug cell is the
    target (a snug column and a narrow one, a snug row and a deep one, in random orders)."""
    check_family(family)
    r = ORGANISER_RANGES[family]
    rng = np.random.default_rng([seed, FAMILY_ID[family], index, 4])
    u = {k: float(rng.uniform(*v)) for k, v in r.items()}
    bx, by, bz = u["box_x"], u["box_y"], u["box_z"]
    snug_x, snug_y = bx + u["gap"], by + u["gap"]
    if family == "train":
        order = rng.permutation(3)
        widths = [[snug_x, bx - u["narrow"], bx + u["wide"]][k] for k in order]
        compartments, target = _grid(widths, [snug_y]), int(np.flatnonzero(order == 0)[0])
    else:
        cols, rows = rng.permutation(2), rng.permutation(2)
        widths = [[snug_x, bx - u["narrow"]][k] for k in cols]
        depths = [[snug_y, by + u["wide"]][k] for k in rows]
        compartments = _grid(widths, depths)
        target = int(np.flatnonzero(rows == 0)[0] * 2 + np.flatnonzero(cols == 0)[0])
    return OrganiserParams(family, (bx, by, bz), u["wall_height"], compartments, target)


def _box(extents, centre):
    import trimesh

    b = trimesh.creation.box(extents=extents)
    b.apply_translation(centre)
    return b


def make_tray_mesh(p: OrganiserParams):
    """The tray (base plate, outer walls, dividers) as one mesh of boxes, in its frame, metres."""
    import trimesh

    xs = [c.x - 0.5 * c.size_x for c in p.compartments] + [c.x + 0.5 * c.size_x for c in p.compartments]
    ys = [c.y - 0.5 * c.size_y for c in p.compartments] + [c.y + 0.5 * c.size_y for c in p.compartments]
    x0, x1, y0, y1 = min(xs) - WALL, max(xs) + WALL, min(ys) - WALL, max(ys) + WALL
    parts = [_box([x1 - x0, y1 - y0, BASE], [0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * BASE])]
    for c in p.compartments:  # each compartment's four walls (shared walls overlap: a static mesh needs no union)
        for dx, dy, ex, ey in ((-1, 0, WALL, c.size_y + 2 * WALL), (1, 0, WALL, c.size_y + 2 * WALL),
                               (0, -1, c.size_x + 2 * WALL, WALL), (0, 1, c.size_x + 2 * WALL, WALL)):
            centre = [c.x + dx * 0.5 * (c.size_x + WALL), c.y + dy * 0.5 * (c.size_y + WALL), BASE + 0.5 * p.wall_height]
            parts.append(_box([ex, ey, p.wall_height], centre))
    return trimesh.util.concatenate(parts)


def make_box_mesh(p: OrganiserParams):
    bx, by, bz = p.box
    return _box([bx, by, bz], [0.0, 0.0, 0.5 * bz])


def _box_corners(p: OrganiserParams) -> list[np.ndarray]:
    bx, by, bz = p.box
    return [np.array([[sx * bx / 2, sy * by / 2, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, bz)])]


def generate_organiser(family: str, index: int, seed: int = 0, cache_dir: str | Path | None = None
                       ) -> tuple[ObjectAsset, ObjectAsset]:
    """(box, tray) ``index`` of ``family`` for ``seed``, generated together (the tray is sized for the box) once
    and cached; each asset's ``params`` hold the :class:`OrganiserParams`."""
    p = sample_organiser_params(family, index, seed)
    box = generate_asset("box", p, lambda: make_box_mesh(p), lambda: _box_corners(p), family, index, seed, cache_dir,
                         p.box[2])
    tray = generate_asset("tray", p, lambda: make_tray_mesh(p), None, family, index, seed, cache_dir,
                          BASE + p.wall_height)
    return box, tray


def tray_radius(tray: ObjectAsset) -> float:
    """The largest horizontal distance (m) from the tray's origin to a corner of its walls."""
    q = organiser_params(tray)
    return float(max(np.hypot(abs(c.x) + 0.5 * c.size_x + WALL, abs(c.y) + 0.5 * c.size_y + WALL)
                     for c in q.compartments))


def organiser_params(asset: ObjectAsset) -> OrganiserParams:
    if asset.kind not in ("box", "tray"):
        raise ValueError(f"asset {asset.name!r} is a {asset.kind}, not a box or tray of the organiser task")
    return OrganiserParams.from_json(asset.params)


def insert_pose(box: ObjectAsset, tray: ObjectAsset, T_world_from_tray: np.ndarray,
                clearance: float = 0.003) -> np.ndarray:
    """(4, 4) T_world_from_box of the oracle: upright, centred in the target compartment, aligned with the tray,
    ``clearance`` above its floor. ValueError when the box is not the tray's own (it would not fit)."""
    p, q = organiser_params(box), organiser_params(tray)
    if p != q:
        raise ValueError(f"box {box.name!r} is not the box of organiser {tray.name!r}: each tray is made for its box")
    c = q.compartments[q.target]
    T = np.eye(4)
    T[:3, 3] = [c.x, c.y, BASE + clearance]
    return np.asarray(T_world_from_tray, float) @ T


@dataclass(frozen=True)
class InsertConfig(ReleaseConfig):
    max_tilt_deg: float = 20.0


def evaluate_insert(box: ObjectAsset, tray: ObjectAsset, T_world_from_box: np.ndarray,
                    T_world_from_tray: np.ndarray, config: InsertConfig = InsertConfig()) -> Verdict:
    """Release ``box`` at ``T_world_from_box`` beside ``tray`` at ``T_world_from_tray`` (4, 4 each) and judge
    whether it comes to rest in the target compartment (see the module docstring); findings: ``in_target`` (its
    centre inside the target compartment, below the walls' top) and ``in_other`` (inside another one)."""
    t0 = time.perf_counter()
    q = organiser_params(tray)

    def placed(T, c):
        if T is None:
            return {"in_target": False, "in_other": False}
        inside = [T[2, 3] < BASE + q.wall_height and comp.contains(T[0, 3], T[1, 3]) for comp in q.compartments]
        return {"in_target": bool(inside[q.target]), "in_other": bool(any(inside) and not inside[q.target])}

    return judge(release_beside(box, tray, T_world_from_box, T_world_from_tray, config), T_world_from_tray, config,
                 t0, placed, max_tilt_deg=config.max_tilt_deg)
