"""Does the collision-free refinement recover oracle pouring poses pushed into the target mug?

    OMP_NUM_THREADS=1 python benchmarks/refine_recovery.py --out /tmp/refine_recovery.json

Cases (seeded): Mug-Pour scenes of test-family mugs (``semcorr.sim.make_pour_scene``, A ≠ B), single-view
clouds of A and B from the render (``cloud_from_scene``, as ``semcorr predict`` / ``bench`` use them). A's
observed cloud is moved to the oracle pouring pose and then displaced by ``offset`` metres along a random
direction that points into B (positive component along A-centroid → B-centre, world frame), resampled (up to
``--tries`` times) until A's convex parts then penetrate B's by more than the evaluator's 3 mm. Each variant
refines the displaced pose (``none``: no refinement; ``capC``: :func:`semcorr.refine.refine_pose` with
``max_correction = C`` m and B's up direction; suffix ``-noup``: without the up direction; ``-original``:
keep the original pose when unresolved). The real evaluator (``semcorr.sim.evaluate_pour``: true meshes,
collision > 3 mm scores 0) scores the result. Per offset and variant: fraction resolved, mean |correction|,
mean distance of the refined pose's translation from the oracle's, fraction collision-free by the evaluator
and mean pouring success. Prints a table and writes every case as JSON to ``--out`` (atomic).
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from semcorr.paths import atomic_write_text

_VARIANT = re.compile(r"^cap(?P<cap>\d+(\.\d+)?)(?P<flags>(-noup|-original)*)$")


def parse_variant(name: str) -> dict | None:
    """``"none"`` → None; ``"cap0.04[-noup][-original]"`` → refine settings; anything else: ValueError."""
    if name == "none":
        return None
    m = _VARIANT.match(name)
    if m is None:
        raise ValueError(f"--variants: unknown variant {name!r}; use 'none' or 'cap<metres>[-noup][-original]', "
                         "e.g. cap0.04 or cap0.04-noup")
    return {"max_correction": float(m["cap"]), "up": "-noup" not in m["flags"],
            "keep_partial": "-original" not in m["flags"]}


def into_b_direction(rng: np.random.Generator, toward_b_world: np.ndarray) -> np.ndarray:
    """(3,) unit world direction, uniform on the half sphere around ``toward_b_world`` (3,)."""
    w = toward_b_world / max(np.linalg.norm(toward_b_world), 1e-12)
    v = rng.normal(size=3)
    v /= max(np.linalg.norm(v), 1e-12)
    return v if v @ w >= 0 else -v


class CollisionProbe:
    """B (static mesh) and A's convex parts in one pybullet world: ``depth(T_world_from_a)`` is A's deepest
    interpenetration with B (metres), as :func:`semcorr.sim.evaluate_pour` measures it."""

    def __init__(self, mug_a, mug_b, T_world_from_b: np.ndarray):
        from semcorr.sim import SimWorld

        self.world = SimWorld(table=False)
        self.body_b = self.world.add_object(mug_b, T_world_from_b)
        self.probe = self.world.add_parts_probe(mug_a, np.eye(4))

    def depth(self, T_world_from_a: np.ndarray) -> float:
        self.world.set_pose(self.probe, T_world_from_a)
        return self.world.penetration(self.probe, self.body_b)

    def close(self) -> None:
        self.world.close()


def run(n_scenes: int, offsets: list[float], dirs: int, variants: list[str], seed: int, n_mugs: int,
        asset_dir: Path, tries: int = 50, log=print) -> tuple[list[dict], dict[float, int]]:
    """Rows (one per case and variant) and, per offset, the cases skipped (no direction into B found)."""
    from semcorr.bench.oneshot import observed_to_oracle_goal, scene_goal_world
    from semcorr.perception.pipeline import cloud_from_scene
    from semcorr.refine import RefineSettings, refine_pose
    from semcorr.sim import PourConfig, evaluate_pour, generate_mugs, make_pour_scene

    tol = PourConfig().penetration_tol

    specs = {v: parse_variant(v) for v in variants}
    mugs = generate_mugs("test", n_mugs, seed, asset_dir, texture=False, decompose=True)
    pairs = [(a, b) for a in mugs for b in mugs if a is not b]
    rows, skipped = [], {float(o): 0 for o in offsets}
    for i in range(n_scenes):
        mug_a, mug_b = pairs[i % len(pairs)]
        scene = make_pour_scene(mug_a, mug_b, seed=seed + i)
        T_world_from_camera = np.asarray(scene.meta["T_world_from_camera"], float)
        R_camera_from_world = T_world_from_camera[:3, :3].T
        T_world_from_b = np.asarray(scene.meta["T_world_from_b"], float)
        pts_a = cloud_from_scene(scene, scene.mask_a, None).points
        pts_b = cloud_from_scene(scene, scene.mask_b, None).points
        T_goal = observed_to_oracle_goal(scene)  # camera frame, observed A → oracle pouring pose
        up_camera = R_camera_from_world @ [0.0, 0.0, 1.0]
        T_world_from_a_goal = T_world_from_camera @ T_goal
        a_goal_world = pts_a @ T_world_from_a_goal[:3, :3].T + T_world_from_a_goal[:3, 3]
        b_centre_world = T_world_from_b[:3, :3] @ [0, 0, 0.5 * mug_b.geometry.rim_height] + T_world_from_b[:3, 3]
        toward_b = b_centre_world - a_goal_world.mean(axis=0)
        scores: dict[bytes, object] = {}

        def score(T: np.ndarray):
            key = np.round(T, 9).tobytes()
            if key not in scores:
                scores[key] = evaluate_pour(mug_a, mug_b, scene_goal_world(scene, T), T_world_from_b)
            return scores[key]

        rng = np.random.default_rng([seed, i])
        probe = CollisionProbe(mug_a, mug_b, T_world_from_b)
        cases = []
        for offset in offsets:
            for k in range(dirs if offset > 0 else 1):
                for attempt in range(tries if offset > 0 else 1):
                    v_world = into_b_direction(rng, toward_b) if offset > 0 else np.zeros(3)
                    T_disp = T_goal.copy()
                    T_disp[:3, 3] += offset * (R_camera_from_world @ v_world)
                    if offset == 0 or probe.depth(scene_goal_world(scene, T_disp)) > tol:
                        cases.append((offset, k, attempt + 1, v_world, T_disp))
                        break
                else:
                    skipped[float(offset)] += 1
        probe.close()
        for offset, k, attempts, v_world, T_disp in cases:
            for variant, spec in specs.items():
                t0 = time.perf_counter()
                if spec is None:
                    T_out, info = T_disp, {"resolved": None, "correction_distance_m": 0.0}
                else:
                    settings = RefineSettings(max_correction=spec["max_correction"],
                                              keep_partial=spec["keep_partial"])
                    res = refine_pose(T_disp, pts_a, pts_b, settings=settings,
                                      up=up_camera if spec["up"] else None)
                    T_out, info = res.T_refined, res.to_json()
                refine_s = time.perf_counter() - t0
                r = score(T_out)
                rows.append({
                    "scene": scene.name, "scene_index": i, "offset_m": offset, "direction": k,
                    "displacement_world": (offset * v_world).tolist(), "attempts": attempts, "variant": variant,
                    "refine": info, "refine_s": round(refine_s, 4),
                    "from_oracle_m": float(np.linalg.norm(T_out[:3, 3] - T_goal[:3, 3])),
                    "collision": bool(r.collision), "eval_penetration_m": float(r.penetration),
                    "success": float(r.success),
                })
        log(f"scene {i + 1}/{n_scenes} {scene.name}: {len(cases)} cases, {len(scores)} evaluations")
    return rows, skipped


def summarise(rows: list[dict]) -> list[dict]:
    out = []
    keys = sorted({(r["offset_m"], r["variant"]) for r in rows}, key=lambda k: (k[0], k[1] != "none", k[1]))
    for offset, variant in keys:
        sel = [r for r in rows if r["offset_m"] == offset and r["variant"] == variant]
        resolved = [r["refine"]["resolved"] for r in sel if r["refine"]["resolved"] is not None]
        out.append({
            "offset_m": offset, "variant": variant, "n": len(sel),
            "resolved": float(np.mean(resolved)) if resolved else None,
            "mean_correction_m": float(np.mean([r["refine"]["correction_distance_m"] for r in sel])),
            "mean_from_oracle_m": float(np.mean([r["from_oracle_m"] for r in sel])),
            "collision_free": float(np.mean([not r["collision"] for r in sel])),
            "success": float(np.mean([r["success"] for r in sel])),
            "mean_refine_s": float(np.mean([r["refine_s"] for r in sel])),
        })
    return out


def print_table(summary: list[dict]) -> None:
    print(f"{'offset cm':>9s} {'variant':>20s} {'n':>3s} {'resolved':>8s} {'|corr| cm':>9s} {'to oracle cm':>12s} "
          f"{'coll-free':>9s} {'success':>7s} {'refine ms':>9s}")
    for s in summary:
        res = "-" if s["resolved"] is None else f"{s['resolved']:.2f}"
        print(f"{100 * s['offset_m']:9.1f} {s['variant']:>20s} {s['n']:3d} {res:>8s} "
              f"{100 * s['mean_correction_m']:9.2f} {100 * s['mean_from_oracle_m']:12.2f} {s['collision_free']:9.2f} {s['success']:7.2f} "
              f"{1000 * s['mean_refine_s']:9.0f}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="JSON file to write (atomic)")
    ap.add_argument("--scenes", type=int, default=12, help="number of scenes (A ≠ B test-family pairs)")
    ap.add_argument("--offsets", type=float, nargs="+", default=[0.0, 0.01, 0.02, 0.03, 0.04, 0.06],
                    help="displacement sizes (metres) into B; 0 = the oracle pose itself")
    ap.add_argument("--dirs", type=int, default=2, help="random directions per scene and offset")
    ap.add_argument("--variants", nargs="+", default=["none", "cap0.05"],
                    help="'none' and/or 'cap<metres>[-noup][-original]'")
    ap.add_argument("--tries", type=int, default=50, help="random directions tried per case to find one into B")
    ap.add_argument("--n-mugs", type=int, default=3, help="test-family mugs to pair")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--asset-dir", type=Path, default=None, help="mug asset cache (default: a temporary folder)")
    args = ap.parse_args(argv)
    for v in args.variants:
        parse_variant(v)
    if args.scenes < 1 or args.dirs < 1 or args.tries < 1 or args.n_mugs < 2:
        ap.error("--scenes, --dirs and --tries must be >= 1 and --n-mugs >= 2")
    if any(o < 0 for o in args.offsets):
        ap.error("--offsets must be >= 0 metres")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        rows, skipped = run(args.scenes, args.offsets, args.dirs, args.variants, args.seed, args.n_mugs,
                            args.asset_dir or Path(tmp), args.tries)
    summary = summarise(rows)
    print_table(summary)
    seconds = time.perf_counter() - t0
    print(f"{len(rows)} rows in {seconds:.0f} s; cases skipped (no direction into B by > 3 mm in {args.tries} tries) "
          f"per offset: " + ", ".join(f"{100 * o:g} cm: {n}" for o, n in skipped.items()))
    if args.out is not None:
        meta = {"skipped_cases": {str(o): n for o, n in skipped.items()}, "seconds": round(seconds, 1),
                "machine": f"{platform.machine()} {platform.processor()}".strip(),
                **{k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "out"}}
        atomic_write_text(args.out, json.dumps({"meta": meta, "summary": summary, "rows": rows}, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
