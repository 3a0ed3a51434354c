"""Place-in-bowl as a task plugin: a fruit is set down to rest inside a bowl (the paper's "place fruit in bowl",
here simulated). Its objects are procedural (:mod:`semcorr.sim.bowl`): round fruits and wide, shallow bowls in
the train family; elongated, tapered fruits and narrower, deeper bowls in the test family, with textures of their
own. The success check is physical (PyBullet): released at the predicted pose, the fruit must come to rest
inside the bowl without a collision at the release and without a fall of more than 4 cm."""

from __future__ import annotations

from typing import Any

import numpy as np

from semcorr.contracts.task import Task, TaskResult

FAMILIES = ("train", "test")


def _median(values) -> float | None:
    values = list(values)
    return round(float(np.median(values)), 1) if values else None


class PlaceInBowl(Task):
    """Place-in-bowl: every (fruit, bowl) pair of a family (5 fruits and 5 bowls → 25 pairs); success is the
    fruit at rest inside the bowl (:func:`semcorr.sim.evaluate_place`)."""

    summary = "Place-in-bowl in PyBullet: a fruit is set down to rest inside a bowl; success vs shots"
    success_noun = "fruits placed"
    verb = "is placed in"
    object_noun = "fruits and bowls"

    def config(self) -> dict[str, Any]:
        return {}

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        from semcorr.sim.bowl import generate_bowl, generate_fruit

        if family not in FAMILIES:
            raise ValueError(f"place-in-bowl: objects come from its generated families {FAMILIES}, not from a user "
                             f"objects file ({family})")
        fruits = [generate_fruit(family, i) for i in range(n_objects)]
        bowls = [generate_bowl(family, i) for i in range(n_objects)]
        return [(f, b) for f in fruits for b in bowls]

    def max_pairs(self, n_objects: int) -> int:
        return n_objects ** 2

    def check_test_objects(self, entries: list[dict], test_pairs: list[int]) -> None:
        raise ValueError("place-in-bowl tests its generated fruits and bowls only (their shapes, not mug geometry, "
                         "drive its oracle and check); use --test-objects novel or training")

    def _config(self, setting: str):
        from semcorr.sim import DemoConfig

        return DemoConfig(setting=setting, render_trajectory=False)

    def demonstration(self, a, b, seed: int, setting: str):
        from semcorr.sim import make_bowl_demo

        return make_bowl_demo(a, b, seed=seed, config=self._config(setting))

    def scene(self, a, b, seed: int, setting: str):
        from semcorr.sim import make_bowl_scene

        return make_bowl_scene(a, b, seed=seed, config=self._config(setting))

    def evaluate(self, scene, T_goal_from_observed) -> TaskResult:
        from semcorr.bench.oneshot import scene_goal_world
        from semcorr.sim import asset_from_meta, evaluate_place

        return evaluate_place(asset_from_meta(scene.meta["asset_a"]), asset_from_meta(scene.meta["asset_b"]),
                              scene_goal_world(scene, np.asarray(T_goal_from_observed, float)),
                              np.asarray(scene.meta["T_world_from_b"], float))

    def prediction_details(self, scene, T_goal_from_observed) -> dict[str, Any]:
        """Where the predicted pose puts the fruit against the oracle's, in the bowl's frame: the horizontal
        offset of its origin (its lowest point upright) from the bowl's axis and its height error (mm), and its
        tilt from upright (deg)."""
        from semcorr.bench.oneshot import scene_goal_world

        T_wb = np.asarray(scene.meta["T_world_from_b"], float)
        T_bf = np.linalg.inv(T_wb) @ scene_goal_world(scene, np.asarray(T_goal_from_observed, float))
        T_bo = np.linalg.inv(T_wb) @ np.asarray(scene.meta["T_world_from_a_goal"], float)
        tilt = np.degrees(np.arccos(np.clip(T_bf[2, 2], -1.0, 1.0)))
        return {"offset_mm": round(1000 * float(np.hypot(*T_bf[:2, 3])), 1),
                "height_err_mm": round(1000 * float(T_bf[2, 3] - T_bo[2, 3]), 1), "tilt_deg": round(float(tilt), 1)}

    def diagnostics(self, runs: list[dict[str, Any]], details: list[dict[str, Any]]) -> dict[str, Any]:
        """Medians of the horizontal offset from the bowl's axis, of the absolute height error and of the tilt;
        how many fruits ended inside the bowl and on the table."""
        return {"median_offset_mm": _median(d["offset_mm"] for d in details if "offset_mm" in d),
                "median_abs_height_err_mm": _median(abs(d["height_err_mm"]) for d in details if "height_err_mm" in d),
                "median_tilt_deg": _median(d["tilt_deg"] for d in details if "tilt_deg" in d),
                "inside": sum(bool(d.get("inside")) for d in details),
                "touches_table": sum(bool(d.get("touches_table")) for d in details)}

    def diagnostics_table(self, rows) -> list[str]:
        from semcorr.bench.report import FIT_NOTE, fit_text

        lines = ["Where the fruits go (all seeds; medians of the predicted pose's horizontal offset from the bowl's "
                 "axis, of its height error against the oracle pose and of its tilt from upright). " + FIT_NOTE, "",
                 "| method | shots | offset | height error | tilt | inside | touches table | collisions | "
                 "fit on training pairs |",
                 "|---|---|---|---|---|---|---|---|---|"]
        for m, k, d in rows:
            n = d["predictions"]
            lines.append(f"| `{m}` | {k} | {d.get('median_offset_mm')} mm | {d.get('median_abs_height_err_mm')} mm | "
                         f"{d.get('median_tilt_deg')}° | {d.get('inside')}/{n} | {d.get('touches_table')}/{n} | "
                         f"{d['collisions']}/{n} | {fit_text(d)} |")
        return lines
