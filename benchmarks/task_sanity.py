"""Sanity figures of a benchmark task (any ``semcorr.tasks`` plugin): its oracle pose's success and that of random
poses near the manipulandum, on the first test pairs of each family; prints a table and writes JSON to --out.

    python benchmarks/task_sanity.py --task place-in-bowl --out /tmp/task_sanity.json [--pairs 25] [--random 4] \
        [--pictures DIR]

The oracle should succeed (≥ 95 % on the test family) and random poses should not (≈ 0 %): a random pose puts the
manipulator at a uniformly random rotation, its origin uniform in a box 0.3 m × 0.3 m around the manipulandum's
origin and 0–0.2 m above the table. Each scene is the bench's test scene of its pair (seed 1000 + j).
``--pictures DIR``: per family, the first pair's demonstration (its first and last frame side by side:
``DIR/TASK_FAMILY_demonstration.png``) and the first test scene with its oracle pose drawn
(``DIR/TASK_FAMILY_oracle.png``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from semcorr.bench.oneshot import observed_to_oracle_goal
from semcorr.paths import atomic_write_text
from semcorr.registry import create_task


def random_goal(scene, rng: np.random.Generator) -> np.ndarray:
    """(4, 4) camera-frame motion taking the scene's manipulator to a random pose near its manipulandum."""
    T_wc = np.asarray(scene.meta["T_world_from_camera"], float)
    T_w_obs = np.asarray(scene.meta["T_world_from_a"], float)
    T_w_b = np.asarray(scene.meta["T_world_from_b"], float)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    T[:2, 3] = T_w_b[:2, 3] + rng.uniform(-0.15, 0.15, 2)
    T[2, 3] = rng.uniform(0.0, 0.2)
    return np.linalg.inv(T_wc) @ T @ np.linalg.inv(T_w_obs) @ T_wc


def _png(path: Path, rgb: np.ndarray) -> Path:
    import cv2

    from semcorr.paths import atomic_write_bytes

    ok, png = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    assert ok, path
    atomic_write_bytes(path, png.tobytes())
    return path


def pictures(task, name: str, family: str, pair, setting: str, out: Path) -> list[Path]:
    """The demonstration of ``pair`` (its first and last frame side by side) and its first test scene with the
    oracle pose drawn, as PNG files under ``out``."""
    from semcorr.inference import Prediction, draw_prediction, whole_object_regions
    from semcorr.perception.pipeline import cloud_from_scene

    demo = task.demonstration(*pair, seed=0, setting=setting)
    shown = _png(out / f"{name}_{family}_demonstration.png",
                 np.concatenate([demo.frames[0].color, demo.frames[-1].color], axis=1))
    scene = task.scene(*pair, seed=1000, setting=setting)
    cloud_a, cloud_b = cloud_from_scene(scene, scene.mask_a, None), cloud_from_scene(scene, scene.mask_b, None)
    pred = Prediction(observed_to_oracle_goal(scene), cloud_a, cloud_b, whole_object_regions(scene))
    oracle = _png(out / f"{name}_{family}_oracle.png",
                  draw_prediction(scene, pred, cloud_a.points, text=f"{name} ({family}): oracle pose"))
    return [shown, oracle]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True, help="a registered task (`semcorr plugins list --kind tasks`)")
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--pairs", type=int, default=25, help="test pairs per family (the pool's first N)")
    ap.add_argument("--objects", type=int, default=5, help="objects per family (the bench's 5)")
    ap.add_argument("--random", type=int, default=4, help="random poses per pair")
    ap.add_argument("--setting", choices=("upright", "arbitrary"), default="upright")
    ap.add_argument("--pictures", default=None, metavar="DIR", help="also write a demonstration and an oracle "
                                                                    "picture per family here")
    args = ap.parse_args(argv)
    task = create_task(args.task)
    rng = np.random.default_rng(0)
    res: dict = {"task": args.task, "setting": args.setting, "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
                 "families": {}}
    t0 = time.perf_counter()
    for family in ("train", "test"):
        pool = task.pairs(family, args.objects, args.pairs)[: args.pairs]
        oracle, random = [], []
        for j, (a, b) in enumerate(pool):
            scene = task.scene(a, b, seed=1000 + j, setting=args.setting)
            oracle.append(float(task.evaluate(scene, observed_to_oracle_goal(scene)).success))
            random += [float(task.evaluate(scene, random_goal(scene, rng)).success) for _ in range(args.random)]
        if args.pictures:
            res.setdefault("pictures", []).extend(
                str(p) for p in pictures(task, args.task, family, pool[0], args.setting, Path(args.pictures)))
        res["families"][family] = {"pairs": len(pool), "oracle": float(np.mean(oracle)),
                                   "oracle_per_pair": oracle, "random_poses": len(random),
                                   "random": float(np.mean(random))}
    res["seconds"] = round(time.perf_counter() - t0, 1)
    print(f"{args.task} ({args.setting}): oracle and random poses near the manipulandum")
    print("| family | pairs | oracle | random poses | random |")
    print("|---|---|---|---|---|")
    for family, f in res["families"].items():
        print(f"| {family} | {f['pairs']} | {100 * f['oracle']:.0f} % | {f['random_poses']} | {100 * f['random']:.0f} % |")
    print(f"{res['seconds']} s")
    atomic_write_text(Path(args.out), json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
