"""PyBullet simulation for the benchmark tasks (Mug-Pour and Mug-Rack, paper section V-A; bottle-pour,
place-in-bowl, stack, organiser), on generated assets.

* :mod:`~semcorr.sim.assets` — procedural mugs (``"train"`` / ``"test"`` families), racks, user meshes; cached.
* :mod:`~semcorr.sim.textures` — random image textures.
* :mod:`~semcorr.sim.world` — one DIRECT pybullet client per evaluation, camera, RGB-D + mask rendering.
* :mod:`~semcorr.sim.oracle` — scripted interaction poses (pour, hang).
* :mod:`~semcorr.sim.pour`, :mod:`~semcorr.sim.rack` — evaluators.
* :mod:`~semcorr.sim.bottle` — bottle-pour: procedural bottles pouring into the mugs, its oracle and check.
* :mod:`~semcorr.sim.bowl` — place-in-bowl: procedural fruits and bowls, its oracle and its evaluator.
* :mod:`~semcorr.sim.stack` — stack: procedural cups nested into those bowls, its oracle and its evaluator.
* :mod:`~semcorr.sim.organiser` — organiser: a box into the one compartment of a tray that fits it.
* :mod:`~semcorr.sim.demos` — demonstrations and novel scenes as :class:`semcorr.types.Demonstration` / ``Scene``.

The main functions are re-exported here and imported on first use.
"""

from __future__ import annotations

import importlib

#: ``DemoConfig.pour_approach``: the side of the target a pouring pose pours over (see :mod:`~semcorr.sim.demos`);
#: here, not in ``demos``, so a command can offer the choices without importing the simulator
POUR_APPROACHES = ("away_from_handle", "toward_manipulator")
DEFAULT_POUR_APPROACH = POUR_APPROACHES[0]
#: ``DemoConfig.rack_placement``: where a rack stands in a scene
RACK_PLACEMENTS = ("random", "fixed")

_EXPORTS = {
    "generate_mug": "assets", "generate_mugs": "assets", "generate_rack": "assets", "user_object": "assets",
    "user_objects_from_file": "assets", "read_user_objects": "assets",
    "MugParams": "assets", "MugGeometry": "assets", "ObjectAsset": "assets", "RackParams": "assets",
    "SimWorld": "world", "Camera": "world",
    "pour_pose": "oracle", "hang_pose": "oracle",
    "evaluate_pour": "pour", "PourConfig": "pour", "evaluate_rack": "rack", "RackConfig": "rack",
    "make_pour_demo": "demos", "make_rack_demo": "demos", "make_pour_scene": "demos", "make_rack_scene": "demos",
    "DemoConfig": "demos", "asset_from_meta": "demos",
    "make_bottle_demo": "demos", "make_bottle_scene": "demos", "generate_bottle": "bottle",
    "bottle_pour_pose": "bottle", "evaluate_bottle_pour": "bottle",
    "make_bowl_demo": "demos", "make_bowl_scene": "demos", "generate_fruit": "bowl", "generate_bowl": "bowl",
    "place_pose": "bowl", "evaluate_place": "bowl", "PlaceConfig": "bowl",
    "make_stack_demo": "demos", "make_stack_scene": "demos", "generate_cup": "stack", "stack_pose": "stack",
    "evaluate_stack": "stack", "StackConfig": "stack",
    "make_organiser_demo": "demos", "make_organiser_scene": "demos", "generate_organiser": "organiser",
    "insert_pose": "organiser", "evaluate_insert": "organiser", "InsertConfig": "organiser",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"semcorr.sim.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'semcorr.sim' has no attribute {name!r}")


__all__ = sorted([*_EXPORTS, "POUR_APPROACHES", "DEFAULT_POUR_APPROACH", "RACK_PLACEMENTS"])
