"""Where does a predicted Mug-Rack pose touch the rack? For test scenes of a bench run, each predicted again as
the bench predicts it (the run's checkpoint of ``--method`` and ``--seed``, the bench's prediction arguments, its
test-time yaws, re-estimation and collision-free refinement), the mug is placed at the refined pose in a
PyBullet world with the rack, and every point where the two touch or interpenetrate is read in the mug's own
frame (``+z`` bottom to rim, ``+x`` towards the handle): how deep, how far from the axis, at what angle about it,
how high, and whether it lies on the handle (beyond the body's outer radius) or the body. A collision the
refinement did not mend (it moves A by what its *observed* points penetrate) then reads as the handle's or the
body's: prints a table and writes JSON to --out.

    python benchmarks/rack_contacts.py --run RUN --seed 1 --scenes 12 22 2 7 --out FILE.json -- mug-rack \\
        --setting upright --max-points 256

Everything after ``--`` is the task and the flags of ``semcorr bench TASK`` that made ``--run`` (``--out`` and
``--methods`` are not needed). ``--scenes``: test-scene indices as the bench counts them (default: every scene
that collided in the seed's record). ``--shots`` (default 1) picks the record.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.script_args import parse_script_args
from semcorr.paths import atomic_write_text

#: a contact farther from the mug's axis than its outer radius plus this (m) lies on the handle
HANDLE_MARGIN = 0.002


def contacts_in_mug_frame(points_world: np.ndarray, depths: np.ndarray, T_world_from_mug: np.ndarray,
                          outer_radius: float, margin: float = HANDLE_MARGIN) -> list[dict[str, Any]]:
    """Contact points on the mug ``points_world`` (K, 3) with their interpenetration ``depths`` (K,) (m, positive
    inside) read in the mug's frame (``T_world_from_mug`` (4, 4)): depth, distance from the axis and height (mm),
    angle about the axis from ``+x`` (deg, signed), and ``part``: ``"handle"`` beyond ``outer_radius + margin``
    from the axis, else ``"body"``. Deepest first."""
    p = np.asarray(points_world, float).reshape(-1, 3)
    inv = np.linalg.inv(np.asarray(T_world_from_mug, float))
    local = p @ inv[:3, :3].T + inv[:3, 3]
    r = np.hypot(local[:, 0], local[:, 1])
    rows = [{"depth_mm": round(1000 * float(d), 2), "r_mm": round(1000 * float(ri), 1),
             "angle_deg": round(float(np.degrees(np.arctan2(q[1], q[0]))), 1), "z_mm": round(1000 * float(q[2]), 1),
             "part": "handle" if ri > outer_radius + margin else "body"}
            for q, ri, d in zip(local, r, np.asarray(depths, float).reshape(-1))]
    return sorted(rows, key=lambda c: -c["depth_mm"])


def rack_contacts(mug, rack, T_world_from_mug: np.ndarray, T_world_from_rack: np.ndarray,
                  distance: float = 0.0) -> list[dict[str, Any]]:
    """:func:`contacts_in_mug_frame` of ``mug`` (an ``ObjectAsset`` with its geometry) released at
    ``T_world_from_mug`` against ``rack`` at ``T_world_from_rack`` (PyBullet's closest points within
    ``distance`` m, before any simulation step)."""
    from semcorr.sim.world import SimWorld

    with SimWorld() as world:
        body_r = world.add_object(rack, np.asarray(T_world_from_rack, float))
        body_m = world.add_object(mug, np.asarray(T_world_from_mug, float), dynamic=True)
        pts = world.client.getClosestPoints(body_m, body_r, distance=distance)
    g = mug.require_geometry("rack_contacts")
    return contacts_in_mug_frame(np.array([pt[5] for pt in pts]).reshape(-1, 3),
                                 np.array([-pt[8] for pt in pts]), T_world_from_mug, g.outer_radius_top)


def collided_scenes(record: dict[str, Any], index_of: dict[str, int]) -> list[int]:
    """The test-scene indices (``index_of``: scene name → the bench's index) of the details in ``record`` that
    collided, matched by name (a scene whose prediction failed has no detail, so the details' order is not the
    test scenes')."""
    return [index_of[d["scene"]] for d in record.get("details", []) if d.get("collision") and d["scene"] in index_of]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="the `semcorr bench TASK --out` folder to read")
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ap.add_argument("--method", default="semcorr-rev-whole")
    ap.add_argument("--shots", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", type=int, nargs="*", default=None,
                    help="test-scene indices (default: those that collided in the record)")
    ns, bench = parse_script_args(ap, argv)
    folder = ns.run / "runs" / ns.method / f"shots{ns.shots}"
    record_path, ckpt = folder / f"seed{ns.seed}.json", folder / f"seed{ns.seed}" / "model.ckpt"
    for path, what in ((record_path, "record"), (ckpt, "checkpoint")):
        if not path.is_file():
            print(f"rack_contacts.py: no {what} of {ns.method}, {ns.shots} shot(s), seed {ns.seed}: {path} is "
                  "missing (run the bench first, or pick --method / --shots / --seed of the run)", file=sys.stderr)
            return 2
    record = json.loads(record_path.read_text())

    from semcorr.bench.command import parse
    from semcorr.bench.config import train_indices
    from semcorr.bench.methods import METHODS
    from semcorr.bench.oneshot import scene_goal_world
    from semcorr.bench.run import load_checkpoint, predict_scene, set_for_prediction
    from semcorr.bench.workspace import Workspace
    from semcorr.inference import refine_prediction
    from semcorr.sim import asset_from_meta

    cfg, _ = parse(bench[0], [*bench[1:], "--out", os.devnull])
    ws = Workspace(cfg, ns.run)
    test = cfg.test_indices()
    scenes = ns.scenes if ns.scenes is not None else collided_scenes(record, {ws.scene(j).name: j for j in test})
    bad = [j for j in scenes if j not in test]
    if bad:
        print(f"rack_contacts.py: --scenes {bad} are not test scenes of this bench (its test scenes: "
              f"{test[0]}..{test[-1]})", file=sys.stderr)
        return 2
    m = METHODS[ns.method]
    chosen = train_indices(len(ws.train_pool), ns.shots, ns.seed)
    module = load_checkpoint(ckpt)
    kwargs = set_for_prediction(ws, ns.method, module, lambda: [ws.pair(i, m.features, m.objects) for i in chosen])
    backbone = ws.backbone() if m.features else None
    rows = []
    for j in scenes:
        scene = ws.scene(j)
        pred, _, (full_a, full_b) = predict_scene(ws, ns.method, module, chosen[0], j, backbone)
        refined = refine_prediction(pred, full_a.points, full_b.points, settings=cfg.refine_settings()) \
            if cfg.refine else None
        contacts = rack_contacts(asset_from_meta(scene.meta["asset_a"]), asset_from_meta(scene.meta["asset_b"]),
                                 scene_goal_world(scene, pred.T_goal_from_observed),
                                 np.asarray(scene.meta["T_world_from_b"], float))
        rows.append({"index": j, "scene": scene.name, "refine_mm": None if refined is None else
                     round(1000 * float(refined.distance), 1), "contacts": contacts})

    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 150))
    table = Table(title=f"{ns.method}, {ns.shots} shot(s), seed {ns.seed}: where the mug touches the rack")
    for col in ("scene", "refined (mm)", "contacts", "deepest (mm)", "on the handle", "r (mm)", "angle (°)",
                "z (mm)"):
        table.add_column(col, justify="right")
    for row in rows:
        c = row["contacts"]
        top = c[0] if c else None
        table.add_row(row["scene"], "–" if row["refine_mm"] is None else f"{row['refine_mm']:.1f}", str(len(c)),
                      "–" if top is None else f"{top['depth_mm']:.1f}",
                      f"{sum(x['part'] == 'handle' for x in c)} of {len(c)}",
                      *(("–",) * 3 if top is None else (f"{top['r_mm']:.0f}", f"{top['angle_deg']:+.0f}",
                                                         f"{top['z_mm']:.0f}")))
    console.print(table)
    written = atomic_write_text(ns.out, json.dumps({
        "run": str(ns.run), "method": ns.method, "shots": ns.shots, "seed": ns.seed, "bench_args": bench,
        "prediction_kwargs": kwargs, "handle_margin_m": HANDLE_MARGIN, "platform": platform.platform(),
        "scenes": rows}, indent=1))  # its folder made if need be
    console.print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
