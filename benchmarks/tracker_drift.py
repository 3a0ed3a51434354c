"""Drift of the ICP tracker on synthetic pouring sequences with known poses.

    OMP_NUM_THREADS=1 python benchmarks/tracker_drift.py --out /tmp/tracker_drift.json

Each sequence is ``semcorr.testing.trackers.synthetic_demo`` (ray-cast mug pouring into a static mug on a
table; depth noise σ = 1 mm then millimetre quantisation); ``--sim N`` adds N pybullet Mug-Pour and Mug-Rack
demos per task from ``semcorr.sim`` (640×480, textured generated mugs). The tracker never sees the poses.
Errors: translation at the manipulator's first-frame centroid, rotation angle, and ADD (mean displacement of
the manipulator's first-frame points), at the final frame (the interaction frame of these sequences) and the
worst frame. Prints a table and writes the rows as JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from semcorr.paths import atomic_write_text
from semcorr.perception.backproject import backproject
from semcorr.registry import create_tracker
from semcorr.testing.trackers import mean_point_error, pose_errors, synthetic_demo

SCENARIOS = {
    # name: synthetic_demo keyword arguments
    "pour90_spin50": dict(n_frames=40, width=320, height=240, pour_deg=90, spin_deg=50, noise_std=0.001),
    "pour90_spin50_fast": dict(n_frames=16, width=320, height=240, pour_deg=90, spin_deg=50, noise_std=0.001),
    "pour120_spin90": dict(n_frames=40, width=320, height=240, pour_deg=120, spin_deg=90, noise_std=0.001),
    "pour90_spin150_handle_hidden": dict(n_frames=40, width=320, height=240, pour_deg=90, spin_deg=150,
                                         noise_std=0.001),
    "pour90_spin50_lowres": dict(n_frames=30, width=160, height=120, pour_deg=90, spin_deg=50, noise_std=0.001),
    "pour90_spin210_fast": dict(n_frames=24, width=320, height=240, pour_deg=90, spin_deg=210, noise_std=0.001),
}


def _measure(name: str, seed: int, demo, settings: dict, tracker_name: str, tracker_kwargs: dict) -> dict:
    truth = demo.poses_a @ np.linalg.inv(demo.poses_a[0])
    points, _ = backproject(demo.frames[0].depth, demo.intrinsics, demo.mask_a)
    demo.poses_a = demo.poses_b = None
    tracker = create_tracker(tracker_name, **tracker_kwargs)
    t0 = time.perf_counter()
    try:
        traj, error = tracker.track(demo), None
    except ValueError as exc:
        traj, error = None, str(exc)
    seconds = time.perf_counter() - t0
    row = {"scenario": name, "seed": seed, **settings, "n_frames": len(demo.frames),
           "resolution": f"{demo.intrinsics.width}x{demo.intrinsics.height}", "seconds": round(seconds, 3),
           "ms_per_frame": round(1000 * seconds / len(demo.frames), 1), "lost": error}
    if traj is not None:
        et, er = pose_errors(traj, truth, points)
        add = mean_point_error(traj, truth, points)
        row.update(final_mm=round(1000 * et[-1], 2), final_deg=round(float(er[-1]), 2),
                   final_add_mm=round(1000 * add[-1], 2), max_mm=round(1000 * et.max(), 2),
                   max_deg=round(float(er.max()), 2), max_add_mm=round(1000 * add.max(), 2))
    return row


def run(tracker_name: str, scenarios: list[str], seeds: list[int], **tracker_kwargs) -> list[dict]:
    rows = []
    for name in scenarios:
        for seed in seeds:
            demo = synthetic_demo(seed=seed, **SCENARIOS[name])
            rows.append(_measure(name, seed, demo, SCENARIOS[name], tracker_name, tracker_kwargs))
    return rows


def run_sim(tracker_name: str, n: int, n_frames: int = 30, **tracker_kwargs) -> list[dict]:
    """pybullet demos from semcorr.sim (train mug 0 → test mug 0 / rack 0), seeds 0..n-1."""
    import tempfile

    from semcorr.sim.assets import generate_mug, generate_rack
    from semcorr.sim.demos import DemoConfig, make_pour_demo, make_rack_demo

    rows = []
    with tempfile.TemporaryDirectory() as cache:
        mug_a, mug_b, rack = generate_mug("train", 0, 0, cache), generate_mug("test", 0, 0, cache), generate_rack(0, 0, cache)
        for task, make, other in (("sim_pour", make_pour_demo, mug_b), ("sim_rack", make_rack_demo, rack)):
            for seed in range(n):
                demo = make(mug_a, other, seed=seed, config=DemoConfig(n_frames=n_frames))
                rows.append(_measure(task, seed, demo, {}, tracker_name, tracker_kwargs))
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ap.add_argument("--tracker", default="icp")
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS), choices=list(SCENARIOS))
    ap.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    ap.add_argument("--sim", type=int, default=0, help="also N pybullet demos per task (slow: ~20 s each)")
    ap.add_argument("--colored", action="store_true", help="ICP tracker with coloured ICP")
    args = ap.parse_args(argv)
    kwargs = {"colored": True} if args.colored else {}
    rows = run(args.tracker, args.scenarios, args.seeds, **kwargs)
    if args.sim:
        rows += run_sim(args.tracker, args.sim, **kwargs)
    print(f"{'scenario':30s} {'seed':>4s} {'frames':>6s} {'final mm':>9s} {'final °':>8s} {'ADD mm':>7s} "
          f"{'max mm':>7s} {'max °':>6s} {'ms/frame':>8s}")
    for r in rows:
        if r["lost"]:
            print(f"{r['scenario']:30s} {r['seed']:4d} {r['n_frames']:6d}  LOST: {r['lost']}")
        else:
            print(f"{r['scenario']:30s} {r['seed']:4d} {r['n_frames']:6d} {r['final_mm']:9.2f} {r['final_deg']:8.2f} "
                  f"{r['final_add_mm']:7.2f} {r['max_mm']:7.2f} {r['max_deg']:6.2f} {r['ms_per_frame']:8.1f}")
    meta = {"tracker": args.tracker, "tracker_kwargs": kwargs, "machine": f"{platform.machine()} {platform.processor()}".strip(),
            "target": "final-frame drift < 5 mm and < 3 deg"}
    atomic_write_text(args.out, json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
