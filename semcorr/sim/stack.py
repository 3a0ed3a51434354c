"""Stack: a cup (a small bowl) nested into a bowl; its cups, the oracle nesting pose, and the physical check.

The bowls are the place-in-bowl task's (:mod:`semcorr.sim.bowl`); a *cup* is a smaller shell of the same kind
(:class:`~semcorr.sim.bowl.BowlParams`), with convex parts of its own (wall sectors and the floor disc) so it
can move. The ``"train"`` cups are wide and shallow like their bowls, the ``"test"`` cups narrower, deeper and
steeper; textures from a stream of their own.

The oracle (:func:`stack_pose`) sets the cup upright and coaxial in the bowl, as low as it goes: its outer
surface ``clearance`` clear of the bowl's inner surface and floor. The check (:func:`evaluate_stack`, one fresh
DIRECT client per call): the bowl static (its concave mesh), the cup a dynamic body of its convex parts placed at
the evaluated pose with zero velocity; a collision at the release (deeper than ``penetration_tol``) scores 0.
After ``sim_s`` seconds, success (1/0): the cup at rest, nested (its axis within ``max_tilt_deg`` of the bowl's,
its bottom centre within ``max_offset`` of the bowl's axis and below the bowl's rim), touching the bowl and not
the table, after a fall of at most ``max_drop``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semcorr.sim.assets import ObjectAsset
from semcorr.sim.bowl import (FAMILY_ID, BowlParams, ReleaseConfig, Verdict, check_family, draw_uniform, bowl_params,
                              generate_asset, judge, make_bowl_mesh, release_beside)

#: (low, high) per family of each cup parameter (metres): a little smaller than the bowls of the family, so that
#: a cup rests on a bowl's wall, off its floor (3.8–22 mm above it over the 25 train pairs, 4.8–34 mm over the test
#: pairs), and an off-centre release slides back to the axis or stays tilted
CUP_RANGES = {
    "train": {"rim_radius": (0.074, 0.082), "base_radius": (0.062, 0.068), "height": (0.03, 0.038),
              "curve": (0.45, 0.6), "wall": (0.003, 0.004), "floor": (0.004, 0.006)},
    "test": {"rim_radius": (0.058, 0.066), "base_radius": (0.048, 0.054), "height": (0.045, 0.055),
             "curve": (0.75, 0.95), "wall": (0.003, 0.004), "floor": (0.004, 0.006)},
}


def sample_cup_params(family: str, index: int, seed: int = 0) -> BowlParams:
    """Cup ``index`` of ``family`` for ``seed``: uniform in :data:`CUP_RANGES`, independent per index."""
    check_family(family)
    return BowlParams(family, **draw_uniform(CUP_RANGES[family], np.random.default_rng([seed, FAMILY_ID[family], index, 3])))


def shell_convex_parts(p: BowlParams, sections: int = 16, levels: int = 6) -> list[np.ndarray]:
    """Convex decomposition of a shell of revolution: ``sections`` × ``levels`` wall sectors (outer to inner
    surface between two heights and two angles) and the floor disc; the cavity stays free."""
    ang = np.linspace(0.0, 2.0 * np.pi, sections + 1)
    zs = np.linspace(0.0, p.height, levels + 1)
    parts = []
    for a0, a1 in zip(ang[:-1], ang[1:]):
        for z0, z1 in zip(zs[:-1], zs[1:]):
            rz = [(float(p.outer_radius(z)) - dr, z) for z in (z0, z1) for dr in (0.0, p.wall)]
            parts.append(np.array([[r * np.cos(a), r * np.sin(a), z] for a in (a0, a1) for r, z in rz]))
    disc = [(p.base_radius, 0.0), (float(p.outer_radius(p.floor)) - p.wall, p.floor)]
    parts.append(np.array([[r * np.cos(a), r * np.sin(a), z] for a in ang[:-1] for r, z in disc]))
    return parts


def generate_cup(family: str, index: int, seed: int = 0, cache_dir: str | Path | None = None) -> ObjectAsset:
    """Cup ``index`` of ``family`` for ``seed`` (mesh, convex parts, texture), generated once and cached."""
    p = sample_cup_params(family, index, seed)
    return generate_asset("cup", p, lambda: make_bowl_mesh(p), lambda: shell_convex_parts(p), family, index, seed,
                          cache_dir, p.height)


def nest_height(cup: BowlParams, bowl: BowlParams, clearance: float = 0.002, step: float = 2e-4) -> float:
    """The lowest height (m) of the cup's bottom in the bowl's frame at which the upright, coaxial cup clears the
    bowl's inner surface and floor by ``clearance``. ValueError when it would stand above the bowl's rim."""
    z = np.linspace(0.0, cup.height, 64)
    r_cup = cup.outer_radius(z) + clearance
    h = bowl.floor + clearance
    while h < bowl.height:
        zb = h + z
        below_rim = zb <= bowl.height
        if np.all(r_cup[below_rim] <= bowl.inner_radius(zb[below_rim])):
            return float(h)
        h += step
    raise ValueError(f"a cup of rim radius {cup.rim_radius:.3f} m does not nest in a bowl of rim radius "
                     f"{bowl.rim_radius:.3f} m")


def stack_pose(cup: ObjectAsset, bowl: ObjectAsset, T_world_from_bowl: np.ndarray,
               clearance: float = 0.002) -> np.ndarray:
    """(4, 4) T_world_from_cup of the oracle: upright and coaxial in the bowl, at :func:`nest_height`."""
    T = np.eye(4)
    T[2, 3] = nest_height(bowl_params(cup), bowl_params(bowl), clearance)
    return np.asarray(T_world_from_bowl, float) @ T


@dataclass(frozen=True)
class StackConfig(ReleaseConfig):
    max_tilt_deg: float = 15.0
    max_offset: float = 0.015  # m, the cup's bottom centre from the bowl's axis


def evaluate_stack(cup: ObjectAsset, bowl: ObjectAsset, T_world_from_cup: np.ndarray,
                   T_world_from_bowl: np.ndarray, config: StackConfig = StackConfig()) -> Verdict:
    """Release ``cup`` at ``T_world_from_cup`` beside ``bowl`` at ``T_world_from_bowl`` (4, 4 each) and judge
    whether it comes to rest nested in the bowl (see the module docstring); findings: ``nested`` (upright within
    ``max_tilt_deg``, its bottom centre near the bowl's axis and below its rim)."""
    t0 = time.perf_counter()
    b = bowl_params(bowl)

    def placed(T, c):
        if T is None:
            return {"nested": False}
        tilt = float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))
        return {"nested": bool(tilt <= config.max_tilt_deg and np.hypot(*T[:2, 3]) <= config.max_offset
                               and T[2, 3] < b.height)}

    return judge(release_beside(cup, bowl, T_world_from_cup, T_world_from_bowl, config), T_world_from_bowl, config,
                 t0, placed)
