"""Insert into organiser as a task plugin: a box goes into the one compartment of a tray that fits it snugly, as the
demonstration shows (:mod:`semcorr.sim.organiser`). A task where the region of interaction matters: every tray has
a compartment too narrow for its box and one wider than the target, where the box would fit but not belong. The
train family has three compartments in a row and flat boxes, the test family a 2 × 2 grid and taller boxes. The
success check is physical (PyBullet): released at the predicted pose, the box must come to rest in the target
compartment, upright, without a collision at the release and without a fall of more than 4 cm."""

from __future__ import annotations

from typing import Any

import numpy as np

from semcorr.contracts.task import Task, TaskResult

FAMILIES = ("train", "test")


class Organiser(Task):
    """Insert into organiser: one (box, tray) pair per organiser of a family (generated together, the tray
    sized for its box; 25 per family); success is the box at rest in the tray's target compartment
    (:func:`semcorr.sim.evaluate_insert`)."""

    summary = "Insert into organiser in PyBullet: a box into the compartment that fits it; success vs shots"
    success_noun = "boxes inserted"
    verb = "is inserted into"
    object_noun = "boxes and trays"

    def config(self) -> dict[str, Any]:
        return {}

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        """The first ``n_pairs`` organisers of ``family`` (each box with its own tray; ``n_objects`` plays no
        part: every pair has objects of its own)."""
        from semcorr.sim.organiser import generate_organiser

        if family not in FAMILIES:
            raise ValueError(f"organiser: objects come from its generated families {FAMILIES}, not from a user "
                             f"objects file ({family})")
        return [generate_organiser(family, i) for i in range(max(n_pairs, 1))]

    def check_test_objects(self, entries: list[dict], test_pairs: list[int]) -> None:
        raise ValueError("organiser tests its generated boxes and trays only (each tray is made for its box); use "
                         "--test-objects novel or training")

    def _config(self, setting: str, render_trajectory: bool = False):
        from semcorr.sim import DemoConfig

        return DemoConfig(setting=setting, render_trajectory=render_trajectory)

    def _demo(self, a, b, seed: int, setting: str, render_trajectory: bool):
        from semcorr.sim import make_organiser_demo

        return make_organiser_demo(a, b, seed=seed, config=self._config(setting, render_trajectory))

    def demonstration(self, a, b, seed: int, setting: str):
        return self._demo(a, b, seed, setting, render_trajectory=False)

    def scene(self, a, b, seed: int, setting: str):
        from semcorr.sim import make_organiser_scene

        return make_organiser_scene(a, b, seed=seed, config=self._config(setting))

    def recording(self, a, b, seed: int, setting: str):
        return self._demo(a, b, seed, setting, render_trajectory=True)

    def evaluate(self, scene, T_goal_from_observed) -> TaskResult:
        from semcorr.bench.oneshot import scene_goal_world
        from semcorr.sim import asset_from_meta, evaluate_insert

        return evaluate_insert(asset_from_meta(scene.meta["asset_a"]), asset_from_meta(scene.meta["asset_b"]),
                               scene_goal_world(scene, np.asarray(T_goal_from_observed, float)),
                               np.asarray(scene.meta["T_world_from_b"], float))

    def prediction_details(self, scene, T_goal_from_observed) -> dict[str, Any]:
        """Where the predicted pose puts the box, in the tray's frame: the compartment under its origin (its
        index, -1 for none) and whether it is the target, its horizontal offset from the target's centre and its
        height error against the oracle pose (mm), its yaw error modulo a half turn and its tilt (deg)."""
        from semcorr.bench.oneshot import scene_goal_world
        from semcorr.sim import asset_from_meta
        from semcorr.sim.organiser import organiser_params

        q = organiser_params(asset_from_meta(scene.meta["asset_b"]))
        T_wt = np.asarray(scene.meta["T_world_from_b"], float)
        T = np.linalg.inv(T_wt) @ scene_goal_world(scene, np.asarray(T_goal_from_observed, float))
        T_o = np.linalg.inv(T_wt) @ np.asarray(scene.meta["T_world_from_a_goal"], float)
        under = [k for k, c in enumerate(q.compartments) if c.contains(T[0, 3], T[1, 3])]
        target = q.compartments[q.target]
        yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]) - np.arctan2(T_o[1, 0], T_o[0, 0]))
        return {"compartment": under[0] if under else -1, "chose_target": bool(under == [q.target]),
                "offset_mm": round(1000 * float(np.hypot(T[0, 3] - target.x, T[1, 3] - target.y)), 1),
                "height_err_mm": round(1000 * float(T[2, 3] - T_o[2, 3]), 1),
                "yaw_err_deg": round(float(abs((yaw + 90.0) % 180.0 - 90.0)), 1),
                "tilt_deg": round(float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))), 1)}

    def diagnostics(self, runs: list[dict[str, Any]], details: list[dict[str, Any]]) -> dict[str, Any]:
        """How often the prediction's origin lies over the target compartment; medians of the offset from its
        centre, of the absolute height error and of the yaw error; how many boxes ended in the target, in another
        compartment, on the table."""
        from semcorr.bench.report import median_or_none

        return {"chose_target": sum(bool(d.get("chose_target")) for d in details),
                "median_offset_mm": median_or_none(d["offset_mm"] for d in details if "offset_mm" in d),
                "median_abs_height_err_mm": median_or_none(abs(d["height_err_mm"]) for d in details if "height_err_mm" in d),
                "median_yaw_err_deg": median_or_none(d["yaw_err_deg"] for d in details if "yaw_err_deg" in d),
                "in_target": sum(bool(d.get("in_target")) for d in details),
                "in_other": sum(bool(d.get("in_other")) for d in details),
                "touches_table": sum(bool(d.get("touches_table")) for d in details)}

    def diagnostics_table(self, rows) -> list[str]:
        from semcorr.bench.report import FIT_NOTE, fit_text

        lines = ["Where the boxes go (all seeds): how often the predicted pose is over the target compartment, the "
                 "medians of its offset from the target's centre, of its height error against the oracle pose and "
                 "of its yaw error (modulo a half turn), and where the boxes ended. " + FIT_NOTE, "",
                 "| method | shots | over the target | offset | height error | yaw error | in target | in another | "
                 "touches table | collisions | fit on training pairs |",
                 "|---|---|---|---|---|---|---|---|---|---|---|"]
        for m, k, d in rows:
            n = d["predictions"]
            lines.append(f"| `{m}` | {k} | {d.get('chose_target')}/{n} | {d.get('median_offset_mm')} mm | "
                         f"{d.get('median_abs_height_err_mm')} mm | {d.get('median_yaw_err_deg')}° | "
                         f"{d.get('in_target')}/{n} | {d.get('in_other')}/{n} | {d.get('touches_table')}/{n} | "
                         f"{d['collisions']}/{n} | {fit_text(d)} |")
        return lines
