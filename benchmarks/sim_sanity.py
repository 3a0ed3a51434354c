"""Sanity figures and timings of the simulator (semcorr.sim): prints a table and writes JSON to --out.

    OMP_NUM_THREADS=1 python benchmarks/sim_sanity.py --out /tmp/sim_sanity.json [--pairs 6] [--vhacd]

Figures: oracle pour / hang success over train-train, test-test and mixed pairs; an upright untilted mug
above the target and random poses (should score ≈ 0). Timings: asset generation (mesh, procedural convex
parts, texture; optionally p.vhacd), one render, one demonstration, one pour and one rack evaluation.
Assets are generated into --cache-dir (default: a fresh temporary folder, so generation is timed cold).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from semcorr.paths import atomic_write_text
from semcorr.sim.assets import generate_mug, generate_rack, rack_params, vhacd_parts
from semcorr.sim.demos import DemoConfig, make_pour_demo, make_rack_demo
from semcorr.sim.oracle import hang_pose, pour_pose
from semcorr.sim.pour import evaluate_pour
from semcorr.sim.rack import evaluate_rack
from semcorr.sim.world import Camera, SimWorld


def _T(t, R=None):
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--cache-dir", default=None, help="asset cache (default: a new temporary folder)")
    ap.add_argument("--n-mugs", type=int, default=5, help="mugs per family")
    ap.add_argument("--pairs", type=int, default=6, help="mug pairs for the pour figures")
    ap.add_argument("--random-poses", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vhacd", action="store_true", help="also time p.vhacd on one mug (slow: seconds)")
    args = ap.parse_args(argv)
    tmp = None
    if args.cache_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="semcorr_sim_")
        cache = Path(tmp.name)
    else:
        cache = Path(args.cache_dir)
    rng = np.random.default_rng(args.seed)
    res: dict = {"machine": f"{platform.machine()}, {os.cpu_count()} CPUs", "seed": args.seed,
                 "threads": os.environ.get("OMP_NUM_THREADS", "unset")}

    # assets
    t0 = time.perf_counter()
    mugs = {f: [generate_mug(f, i, args.seed, cache) for i in range(args.n_mugs)] for f in ("train", "test")}
    all_mugs = mugs["train"] + mugs["test"]
    res["asset_total_s"] = time.perf_counter() - t0  # 10 mugs, cold cache
    for k in ("mesh_s", "parts_s", "texture_s"):
        vals = [m.meta.get("timings", {}).get(k) for m in all_mugs]
        vals = [v for v in vals if v is not None]
        res[f"asset_{k}"] = float(np.mean(vals)) if vals else None
    racks = [generate_rack(i, args.seed, cache) for i in range(3)]
    if args.vhacd:
        t0, c0 = time.perf_counter(), time.process_time()
        vhacd_parts(mugs["train"][0].mesh_path, cache)
        res["asset_vhacd_wall_s"], res["asset_vhacd_cpu_s"] = time.perf_counter() - t0, time.process_time() - c0

    # render
    cam = Camera.table_view()
    with SimWorld() as world:
        world.add_object(mugs["train"][0], _T([-0.08, 0, 0]))
        world.add_object(mugs["test"][0], _T([0.08, 0, 0]))
        world.render(cam)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(5):
            world.render(cam)
        res["render_wall_s"] = (time.perf_counter() - t0) / 5
        res["render_cpu_s"] = (time.process_time() - c0) / 5
    t0 = time.perf_counter()
    make_pour_demo(mugs["train"][0], mugs["train"][1], seed=1, config=DemoConfig(n_frames=15))
    res["demo_15_frames_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    make_rack_demo(mugs["train"][0], racks[0], seed=1, config=DemoConfig(setting="arbitrary", n_frames=15))
    res["rack_demo_15_frames_s"] = time.perf_counter() - t0

    # pour figures
    pairs = []
    for k in range(args.pairs):
        fam = ("train", "test", "mixed")[k % 3]
        if fam == "mixed":
            a, b = mugs["train"][k % args.n_mugs], mugs["test"][(k + 1) % args.n_mugs]
        else:
            i, j = rng.choice(args.n_mugs, 2, replace=False)
            a, b = mugs[fam][i], mugs[fam][j]
        pairs.append((a, b))
    T_b = _T([0.03, 0.01, 0.0], Rotation.from_euler("z", 0.3).as_matrix())
    oracle, t_pour = [], []
    for k, (a, b) in enumerate(pairs):
        r = evaluate_pour(a, b, pour_pose(a, b, T_b, approach_yaw=float(rng.uniform(-np.pi, np.pi))), T_b)
        oracle.append(r.success)
        t_pour.append((r.wall_s, r.cpu_s))
    res["pour_oracle_success"] = float(np.mean(oracle))
    res["pour_oracle_per_pair"] = [{"a": a.name, "b": b.name, "success": s} for (a, b), s in zip(pairs, oracle)]
    upright = [evaluate_pour(a, b, _T(T_b[:3, 3] + [0, 0, b.geometry.rim_height + 0.01]), T_b).success
               for a, b in pairs[:3]]
    res["pour_upright_above_success"] = float(np.mean(upright))
    rand = []
    for k in range(args.random_poses):
        a, b = pairs[k % len(pairs)]
        R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        T = _T(T_b[:3, 3] + [*rng.uniform(-0.25, 0.25, 2), rng.uniform(0.12, 0.3)], R)
        r = evaluate_pour(a, b, T, T_b)
        rand.append(r.success)
        t_pour.append((r.wall_s, r.cpu_s))
    res["pour_random_success"] = float(np.mean(rand))
    t_pour = np.array(t_pour)
    res["pour_eval_wall_s_mean"], res["pour_eval_wall_s_max"] = float(t_pour[:, 0].mean()), float(t_pour[:, 0].max())
    res["pour_eval_cpu_s_mean"], res["pour_eval_cpu_s_max"] = float(t_pour[:, 1].mean()), float(t_pour[:, 1].max())

    # rack figures
    hang, t_rack = [], []
    T_r = _T([0.0, 0.05, 0.0], Rotation.from_euler("z", -0.4).as_matrix())
    for i, mug in enumerate(all_mugs):
        rack = racks[i % len(racks)]
        for peg in range(len(rack_params(rack).pegs)):
            r = evaluate_rack(mug, rack, hang_pose(mug, rack, T_r, peg=peg), T_r)
            hang.append(r.success)
            t_rack.append((r.wall_s, r.cpu_s))
    res["rack_oracle_success"] = float(np.mean(hang))
    res["rack_oracle_n"] = len(hang)
    rand = []
    for k in range(args.random_poses):
        R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        T = _T(T_r[:3, 3] + [*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.1, 0.35)], R)
        r = evaluate_rack(all_mugs[k % len(all_mugs)], racks[0], T, T_r)
        rand.append(r.success)
        t_rack.append((r.wall_s, r.cpu_s))
    res["rack_random_success"] = float(np.mean(rand))
    t_rack = np.array(t_rack)
    res["rack_eval_wall_s_mean"], res["rack_eval_wall_s_max"] = float(t_rack[:, 0].mean()), float(t_rack[:, 0].max())
    res["rack_eval_cpu_s_mean"] = float(t_rack[:, 1].mean())

    atomic_write_text(args.out, json.dumps(res, indent=1))
    _print(res)
    if tmp is not None:
        tmp.cleanup()
    return res


def _print(res: dict) -> None:
    rows = [(k, v) for k, v in res.items() if not isinstance(v, (list, dict))]
    try:
        from rich.console import Console
        from rich.table import Table

        table = Table(title="semcorr.sim sanity")
        table.add_column("figure")
        table.add_column("value", justify="right")
        for k, v in rows:
            table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
        Console().print(table)
    except ImportError:  # pragma: no cover
        for k, v in rows:
            print(f"{k:32s} {v}")


if __name__ == "__main__":
    main()
