"""Behavioural contract checks for ``semcorr.tasks`` plugins (any :class:`~semcorr.contracts.task.Task`)."""

from __future__ import annotations

import argparse
import inspect
import json

import numpy as np

from semcorr.contracts.task import Task
from semcorr.types import Demonstration, Scene

#: the scene meta every task's scenes carry (what the bench's oracle and pose diagnostics read)
SCENE_META = ("T_world_from_camera", "T_world_from_a", "T_world_from_b", "T_world_from_a_goal")


def _assert(cond: bool, msg: str) -> None:
    if not cond:
        raise AssertionError(msg)


def _names(pairs) -> list[tuple[str, str]]:
    return [(getattr(a, "name", repr(a)), getattr(b, "name", repr(b))) for a, b in pairs]


def _far(scene: Scene) -> np.ndarray:
    """A camera-frame motion that lifts the manipulator 0.4 m above where it stands and turns it upside down
    (a half turn about the world x axis)."""
    T_wc = np.asarray(scene.meta["T_world_from_camera"], float)
    T_w_obs = np.asarray(scene.meta["T_world_from_a"], float)
    T_w_goal = T_w_obs.copy()
    T_w_goal[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ T_w_obs[:3, :3]
    T_w_goal[2, 3] += 0.4
    return np.linalg.inv(T_wc) @ T_w_goal @ np.linalg.inv(T_w_obs) @ T_wc


def check_task(task: Task, n_objects: int = 2, setting: str = "upright") -> None:
    """Check a task on a small pool: ``config()`` is JSON-serialisable; ``pairs`` gives a non-empty, repeatable
    pool per family, and the train and test families differ; a demonstration and a test scene of the first pairs
    are a :class:`~semcorr.types.Demonstration` (≥ 2 frames, both masks non-empty) and a
    :class:`~semcorr.types.Scene` with the poses the bench reads (:data:`SCENE_META`); the scene is
    repeatable from its seed; the physical check passes the oracle pose (success ≥ 0.9) and fails a pose 0.4 m up
    in the air, upside down (success ≤ 0.1); ``outcome()`` is JSON-serialisable. Raises ``AssertionError``
    describing the first broken rule. Runs the simulator: a few seconds."""
    name = type(task).__qualname__
    try:
        json.dumps(task.config())
    except TypeError as exc:
        raise AssertionError(f"{name}.config() is not JSON-serialisable: {exc}") from exc
    check_task_flags(type(task))
    _assert(isinstance(task.describe(), str), f"{name}.describe() must return a str")
    pools = {}
    for family in ("train", "test"):
        pool = task.pairs(family, n_objects, n_objects)
        _assert(isinstance(pool, list) and len(pool) >= 1, f"{name}.pairs({family!r}) gave no pairs")
        _assert(all(isinstance(p, tuple) and len(p) == 2 for p in pool),
                f"{name}.pairs({family!r}) must list (manipulator, manipulandum) tuples")
        _assert(_names(task.pairs(family, n_objects, n_objects)) == _names(pool),
                f"{name}.pairs({family!r}) is not repeatable (the order is part of the benchmark)")
        pools[family] = pool
    _assert(_names(pools["train"]) != _names(pools["test"]), f"{name}: the train and test families are the same")

    demo = task.demonstration(*pools["train"][0], seed=0, setting=setting)
    _assert(isinstance(demo, Demonstration), f"{name}.demonstration must return a Demonstration, got "
                                             f"{type(demo).__name__}")
    _assert(len(demo.frames) >= 2, f"{name}.demonstration has {len(demo.frames)} frames; it needs the first and last")
    _assert(bool(demo.mask_a.any() and demo.mask_b.any()), f"{name}.demonstration: an object mask is empty")

    scene = task.scene(*pools["test"][0], seed=1000, setting=setting)
    _assert(isinstance(scene, Scene), f"{name}.scene must return a Scene, got {type(scene).__name__}")
    missing = [k for k in SCENE_META if k not in scene.meta]
    _assert(not missing, f"{name}.scene: meta lacks {missing}")
    again = task.scene(*pools["test"][0], seed=1000, setting=setting)
    _assert(np.array_equal(scene.frame.depth, again.frame.depth), f"{name}.scene is not repeatable from its seed")

    from semcorr.bench.oneshot import observed_to_oracle_goal

    oracle = task.evaluate(scene, observed_to_oracle_goal(scene))
    _assert(0.0 <= float(oracle.success) <= 1.0, f"{name}.evaluate: success {oracle.success} is not in [0, 1]")
    json.dumps(oracle.outcome())
    _assert(float(oracle.success) >= 0.9, f"{name}.evaluate: the oracle pose scores {oracle.success} (< 0.9)")
    details = task.prediction_details(scene, observed_to_oracle_goal(scene))
    _assert(isinstance(details, dict), f"{name}.prediction_details must return a dict")
    json.dumps(details)
    _assert(isinstance(task.diagnostics([], []), dict) and isinstance(task.diagnostics_table([]), list),
            f"{name}.diagnostics must return a dict and diagnostics_table a list of lines")
    far = task.evaluate(scene, _far(scene))
    _assert(float(far.success) <= 0.1, f"{name}.evaluate: a pose 0.4 m up, upside down, scores {far.success} (> 0.1)")


def check_task_flags(cls: type[Task]) -> None:
    """The task's own ``semcorr bench`` flags (``add_arguments``) are not the bench's, each defaults to None,
    its ``dest`` is an init argument of the task, and with no flag given ``options_from_arguments`` asks for no
    option (the task's defaults)."""
    from semcorr.bench.command import bench_parser

    name = cls.__qualname__
    bench = bench_parser("the-task")
    own = argparse.ArgumentParser(add_help=False)
    cls.add_arguments(own)
    params = inspect.signature(cls).parameters
    taken = {flag for action in bench._actions for flag in action.option_strings}
    for action in own._actions:
        clash = sorted(set(action.option_strings) & taken)
        _assert(not clash, f"{name}.add_arguments: {', '.join(clash)} is a flag of the bench itself")
        _assert(action.default is None, f"{name}.add_arguments: {'/'.join(action.option_strings)} must default to "
                                        f"None (the task's own default), not {action.default!r}")
        _assert(action.dest in params, f"{name}.add_arguments: {'/'.join(action.option_strings)} sets "
                                       f"{action.dest!r}, which is not an init argument of the task "
                                       f"({', '.join(params) or 'none'})")
    options = cls.options_from_arguments(own.parse_args([]))
    _assert(options == {}, f"{name}.options_from_arguments gives {options} with no flag given (expected {{}})")
