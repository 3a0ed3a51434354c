"""The two mug tasks of the paper's simulated evaluation (section V-A) as task plugins: Mug-Pour (a mug pours
balls into another) and Mug-Rack (a mug hangs on a rack's peg). Their objects are procedural mugs (train and
test families differ in shape and texture, :func:`semcorr.sim.generate_mugs`) or the user's
(:func:`semcorr.sim.user_objects_from_file`); the success checks are physical (PyBullet)."""

from __future__ import annotations

from typing import Any

import numpy as np

from semcorr.contracts.task import Task, TaskResult
from semcorr.sim import DEFAULT_POUR_APPROACH, POUR_APPROACHES, RACK_PLACEMENTS

#: a family name the bench passes for its generated objects; anything else is a user objects file
FAMILIES = ("train", "test")


def _mugs(family: str, n: int) -> list[Any]:
    from semcorr.sim import generate_mugs, user_objects_from_file

    return generate_mugs(family, n, seed=0) if family in FAMILIES else user_objects_from_file(family)


class _SimTask(Task):
    """What both mug tasks share: the :mod:`semcorr.sim` functions named by ``_sim_names`` (demonstration,
    scene, evaluator), called with the task's :class:`semcorr.sim.DemoConfig` (``_sim``)."""

    #: names in :mod:`semcorr.sim`: (demonstration, test scene, evaluator)
    _sim_names: tuple[str, str, str]

    def _sim(self, setting: str):
        raise NotImplementedError

    def _fn(self, i: int):
        import semcorr.sim

        return getattr(semcorr.sim, self._sim_names[i])

    def demonstration(self, a, b, seed: int, setting: str):
        return self._fn(0)(a, b, seed=seed, config=self._sim(setting))

    def scene(self, a, b, seed: int, setting: str):
        return self._fn(1)(a, b, seed=seed, config=self._sim(setting))

    def evaluate(self, scene, T_goal_from_observed) -> TaskResult:
        from semcorr.bench.oneshot import scene_goal_world
        from semcorr.sim import asset_from_meta

        return self._fn(2)(asset_from_meta(scene.meta["asset_a"]), asset_from_meta(scene.meta["asset_b"]),
                           scene_goal_world(scene, np.asarray(T_goal_from_observed, float)),
                           np.asarray(scene.meta["T_world_from_b"], float))


class MugPour(_SimTask):
    """Mug-Pour: every ordered pair of a family's mugs (A pours into B, A ≠ B or not: 5 mugs → 25 pairs);
    success is the fraction of A's balls that land in B, 0 on a collision (:func:`semcorr.sim.evaluate_pour`).

    ``pour_approach``: the side of B's rim the demonstrations and the oracle pour over
    (``semcorr.sim.DemoConfig.pour_approach``)."""

    summary = "Mug-Pour in PyBullet (paper Fig. 5): a mug pours balls into another; success vs shots"
    success_noun = "balls poured"
    verb = "pours into"
    _sim_names = ("make_pour_demo", "make_pour_scene", "evaluate_pour")
    paper = {"upright": {"semcorr": {"1": 0.66, "2": 0.68, "5": 0.78}, "taxpose": {"1": 0.53, "2": 0.55, "5": 0.56}}}

    def __init__(self, pour_approach: str = DEFAULT_POUR_APPROACH) -> None:
        if pour_approach not in POUR_APPROACHES:
            raise ValueError(f"MugPour: pour_approach must be one of {POUR_APPROACHES}, got {pour_approach!r}")
        self.pour_approach = pour_approach

    def config(self) -> dict[str, Any]:
        # the default is left out: the records of runs made before the setting existed stay valid
        return {} if self.pour_approach == DEFAULT_POUR_APPROACH else {"pour_approach": self.pour_approach}

    def _sim(self, setting: str):
        from semcorr.sim import DemoConfig

        return DemoConfig(setting=setting, render_trajectory=False, rack_placement="fixed",
                          pour_approach=self.pour_approach)

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        mugs = _mugs(family, n_objects)
        return [(a, b) for a in mugs for b in mugs]


class MugRack(_SimTask):
    """Mug-Rack: each mug of a family with each of ``n_racks`` racks (``rack_pegs`` pegs each; None = 1–3,
    drawn per rack), repeated until the pool holds the pairs asked for (each copy gets its own scene seed from
    the bench); success is the mug hanging at rest on the rack, off the table (:func:`semcorr.sim.evaluate_rack`).
    As in TAX-Pose / NDF by default: one rack with one peg standing at a fixed place (``rack_placement``
    ``"fixed"``; ``"random"`` moves it like a mug)."""

    summary = "Mug-Rack in PyBullet (paper section V-A): a mug hangs on a rack's peg; success vs shots"
    success_noun = "mugs hung"
    verb = "hangs on"
    _sim_names = ("make_rack_demo", "make_rack_scene", "evaluate_rack")
    paper = {"arbitrary": {"semcorr": {"": 0.78}, "taxpose": {"": 0.41}},
             "upright": {"semcorr": {"": 1.0}, "taxpose": {"": 1.0}}}

    def __init__(self, n_racks: int = 1, rack_pegs: int | None = 1, rack_placement: str = "fixed") -> None:
        if isinstance(n_racks, bool) or int(n_racks) != n_racks or n_racks < 1:
            raise ValueError(f"MugRack: n_racks must be a positive int, got {n_racks!r}")
        if rack_pegs is not None and (isinstance(rack_pegs, bool) or int(rack_pegs) != rack_pegs or rack_pegs < 1):
            raise ValueError(f"MugRack: rack_pegs must be a positive int or None (1–3 per rack), got {rack_pegs!r}")
        if rack_placement not in RACK_PLACEMENTS:
            raise ValueError(f"MugRack: rack_placement must be one of {RACK_PLACEMENTS}, got {rack_placement!r}")
        self.n_racks, self.rack_pegs, self.rack_placement = int(n_racks), rack_pegs, rack_placement

    def config(self) -> dict[str, Any]:
        return {"n_racks": self.n_racks, "rack_pegs": self.rack_pegs, "rack_placement": self.rack_placement}

    def _sim(self, setting: str):
        from semcorr.sim import DemoConfig

        return DemoConfig(setting=setting, render_trajectory=False, rack_placement=self.rack_placement,
                          pour_approach=DEFAULT_POUR_APPROACH)

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        from semcorr.sim import generate_rack

        mugs = _mugs(family, n_objects)
        racks = [generate_rack(i, seed=0, n_pegs=self.rack_pegs) for i in range(self.n_racks)]
        base = [(m, r) for m in mugs for r in racks]
        copies = -(-max(n_pairs, 1) // len(base))
        return [pair for _ in range(copies) for pair in base]
