"""The bowl tasks as task plugins, both on the procedural bowls of :mod:`semcorr.sim.bowl` (wide and shallow in
the train family, narrower, deeper and steeper in the test family, textures of their own):

- ``place-in-bowl``: a fruit is set down to rest inside a bowl (the paper's "place fruit in bowl", here
  simulated): round fruits to train on, elongated, tapered ones to test on;
- ``stack``: a cup (a smaller bowl, :mod:`semcorr.sim.stack`) is nested into a bowl, upright and coaxial.

The success checks are physical (PyBullet): released at the predicted pose, the manipulator must come to rest
in the bowl without a collision at the release and without a fall of more than 4 cm."""

from __future__ import annotations

from typing import Any

import numpy as np

from semcorr.contracts.task import Task, TaskResult

FAMILIES = ("train", "test")


class _BowlTask(Task):
    """What the bowl tasks share: every (manipulator, bowl) pair of a family's generated objects, the scenes of
    :mod:`semcorr.sim.demos` for ``_sim_task``, the evaluator named ``_evaluator`` in :mod:`semcorr.sim`, and the
    prediction's geometry against the oracle in the bowl's frame."""

    #: the :mod:`semcorr.sim.demos` task name (``make_<name>_demo`` / ``make_<name>_scene``) and evaluator name
    _sim_task: str
    _evaluator: str
    #: the task's name in messages
    _label: str

    def _manipulator(self, family: str, index: int):
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        return {}

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        from semcorr.sim.bowl import generate_bowl

        if family not in FAMILIES:
            raise ValueError(f"{self._label}: objects come from its generated families {FAMILIES}, not from a user "
                             f"objects file ({family})")
        manipulators = [self._manipulator(family, i) for i in range(n_objects)]
        bowls = [generate_bowl(family, i) for i in range(n_objects)]
        return [(a, b) for a in manipulators for b in bowls]

    def max_pairs(self, n_objects: int) -> int:
        return n_objects ** 2

    def check_test_objects(self, entries: list[dict], test_pairs: list[int]) -> None:
        raise ValueError(f"{self._label} tests its generated {self.object_noun} only (their shapes, not mug "
                         "geometry, drive its oracle and check); use --test-objects novel or training")

    def _config(self, setting: str, render_trajectory: bool = False):
        from semcorr.sim import DemoConfig

        return DemoConfig(setting=setting, render_trajectory=render_trajectory)

    def _demo(self, a, b, seed: int, setting: str, render_trajectory: bool):
        import semcorr.sim

        return getattr(semcorr.sim, f"make_{self._sim_task}_demo")(
            a, b, seed=seed, config=self._config(setting, render_trajectory))

    def demonstration(self, a, b, seed: int, setting: str):
        return self._demo(a, b, seed, setting, render_trajectory=False)

    def recording(self, a, b, seed: int, setting: str):
        return self._demo(a, b, seed, setting, render_trajectory=True)

    def scene(self, a, b, seed: int, setting: str):
        import semcorr.sim

        return getattr(semcorr.sim, f"make_{self._sim_task}_scene")(a, b, seed=seed, config=self._config(setting))

    def evaluate(self, scene, T_goal_from_observed) -> TaskResult:
        import semcorr.sim
        from semcorr.bench.oneshot import scene_goal_world
        from semcorr.sim import asset_from_meta

        return getattr(semcorr.sim, self._evaluator)(
            asset_from_meta(scene.meta["asset_a"]), asset_from_meta(scene.meta["asset_b"]),
            scene_goal_world(scene, np.asarray(T_goal_from_observed, float)),
            np.asarray(scene.meta["T_world_from_b"], float))

    def prediction_details(self, scene, T_goal_from_observed) -> dict[str, Any]:
        """Where the predicted pose puts the manipulator against the oracle's, in the bowl's frame: the horizontal
        offset of its origin (its lowest point upright, on its axis) from the bowl's axis and its height error
        (mm), and its tilt from upright (deg)."""
        from semcorr.bench.oneshot import scene_goal_world

        T_wb = np.asarray(scene.meta["T_world_from_b"], float)
        T_bf = np.linalg.inv(T_wb) @ scene_goal_world(scene, np.asarray(T_goal_from_observed, float))
        T_bo = np.linalg.inv(T_wb) @ np.asarray(scene.meta["T_world_from_a_goal"], float)
        tilt = np.degrees(np.arccos(np.clip(T_bf[2, 2], -1.0, 1.0)))
        return {"offset_mm": round(1000 * float(np.hypot(*T_bf[:2, 3])), 1),
                "height_err_mm": round(1000 * float(T_bf[2, 3] - T_bo[2, 3]), 1), "tilt_deg": round(float(tilt), 1)}

    #: the outcome that counts the manipulators which ended in the bowl ("inside", "nested")
    _in_bowl = "inside"

    def diagnostics(self, runs: list[dict[str, Any]], details: list[dict[str, Any]]) -> dict[str, Any]:
        """Medians of the horizontal offset from the bowl's axis, of the absolute height error and of the tilt;
        how many manipulators ended in the bowl and on the table."""
        from semcorr.bench.report import median_or_none

        return {"median_offset_mm": median_or_none(d["offset_mm"] for d in details if "offset_mm" in d),
                "median_abs_height_err_mm": median_or_none(abs(d["height_err_mm"]) for d in details if "height_err_mm" in d),
                "median_tilt_deg": median_or_none(d["tilt_deg"] for d in details if "tilt_deg" in d),
                self._in_bowl: sum(bool(d.get(self._in_bowl)) for d in details),
                "touches_table": sum(bool(d.get("touches_table")) for d in details)}

    def diagnostics_table(self, rows) -> list[str]:
        from semcorr.bench.report import FIT_NOTE, fit_text

        lines = [f"Where the {self._what} go (all seeds; medians of the predicted pose's horizontal offset from the "
                 "bowl's axis, of its height error against the oracle pose and of its tilt from upright). " + FIT_NOTE,
                 "", f"| method | shots | offset | height error | tilt | {self._in_bowl} | touches table | collisions | "
                 "fit on training pairs |",
                 "|---|---|---|---|---|---|---|---|---|"]
        for m, k, d in rows:
            n = d["predictions"]
            lines.append(f"| `{m}` | {k} | {d.get('median_offset_mm')} mm | {d.get('median_abs_height_err_mm')} mm | "
                         f"{d.get('median_tilt_deg')}° | {d.get(self._in_bowl)}/{n} | {d.get('touches_table')}/{n} | "
                         f"{d['collisions']}/{n} | {fit_text(d)} |")
        return lines


class PlaceInBowl(_BowlTask):
    """Place-in-bowl: every (fruit, bowl) pair of a family (5 fruits and 5 bowls → 25 pairs); success is the
    fruit at rest inside the bowl (:func:`semcorr.sim.evaluate_place`)."""

    summary = "Place-in-bowl in PyBullet: a fruit is set down to rest inside a bowl; success vs shots"
    success_noun = "fruits placed"
    verb = "is placed in"
    object_noun = "fruits and bowls"
    _what, _label = "fruits", "place-in-bowl"
    _sim_task, _evaluator = "bowl", "evaluate_place"

    def _manipulator(self, family: str, index: int):
        from semcorr.sim.bowl import generate_fruit

        return generate_fruit(family, index)


class Stack(_BowlTask):
    """Stack: every (cup, bowl) pair of a family (5 cups and 5 bowls → 25 pairs); success is the cup at rest,
    nested upright and coaxial in the bowl (:func:`semcorr.sim.evaluate_stack`)."""

    summary = "Stack in PyBullet: a cup is nested into a bowl, upright and coaxial; success vs shots"
    success_noun = "cups stacked"
    verb = "is nested in"
    object_noun = "cups and bowls"
    _what, _label = "cups", "stack"
    _in_bowl = "nested"
    _sim_task, _evaluator = "stack", "evaluate_stack"

    def _manipulator(self, family: str, index: int):
        from semcorr.sim.stack import generate_cup

        return generate_cup(family, index)

