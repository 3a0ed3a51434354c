"""Where does a frame model fail, scene by scene? For a bench run of a model that turns A into its revolution
frame (``semcorr_rev``), the frame that model finds for A in every test scene (its checkpoint's own frame
search, on what the bench's prediction gives it: A's observed cloud, at most ``--max-points`` evenly spaced
points), read in the mug's body frame (the simulator knows its pose) and checked against the mug's own axes:
the axis's line, its sign (bottom to rim), the handle's direction about it, and which cues the view gave (the
handle in view; a sign from the far wall or the bottom). Each scene's outcome in every seed of the run sits
beside it, and the scenes are grouped by what the view showed, so a failure reads as the frame's or the rest's:
prints a table and writes JSON to --out.

    python benchmarks/failures_by_view.py --run RUN --out FILE.json -- mug-rack --setting arbitrary \\
        --max-points 256

Everything after ``--`` is the task and the flags of ``semcorr bench TASK`` that made ``--run`` (``--out`` and
``--methods`` are not needed). ``--method`` (default ``semcorr-rev-whole``) is the method whose records and
checkpoints are read; ``--shots`` picks one shot count of the run (default: every one with records). The frame
depends on the view alone, not on the training, so the first checkpoint found gives it for every seed.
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

#: a frame's handle direction further than this from the mug's (deg, about its axis) counts as off
HANDLE_OFF_DEG = 30.0

#: the groups of scenes, in the order they are printed: what the view gave the frame, and whether it was right
GROUPS = ("handle in view, frame right", "handle in view, handle off", "handle in view, sign wrong",
          "handle hidden")


def frame_errors(F_rows_camera: np.ndarray, R_camera_from_body: np.ndarray) -> dict[str, Any]:
    """A frame (rows ``x`` towards the handle, ``y``, ``z`` the axis; (3, 3), camera frame) against the mug's
    body axes (``R_camera_from_body`` (3, 3); body ``+z`` bottom to rim, ``+x`` towards the handle): the axis's
    line (deg, 0–90), whether ``z`` points to the rim, and the handle's direction about the body's axis (deg,
    signed, from body ``+x``)."""
    rows = np.asarray(F_rows_camera, float) @ np.asarray(R_camera_from_body, float)  # rows in the body frame
    z = rows[2] / max(np.linalg.norm(rows[2]), 1e-12)
    return {"axis_error_deg": float(np.degrees(np.arccos(min(1.0, abs(z[2]))))),
            "sign_right": bool(z[2] > 0),
            "handle_error_deg": float(np.degrees(np.arctan2(rows[0, 1], rows[0, 0])))}


def group_of(view: dict[str, Any], handle_off_deg: float = HANDLE_OFF_DEG) -> str:
    """The :data:`GROUPS` entry of a scene's frame (:func:`frame_errors` and ``handle_in_view``)."""
    if not view["handle_in_view"]:
        return GROUPS[3]
    if not view["sign_right"]:
        return GROUPS[2]
    return GROUPS[1] if abs(view["handle_error_deg"]) > handle_off_deg else GROUPS[0]


def read_records(run: Path, method: str, shots: int | None) -> dict[int, dict[int, dict[str, Any]]]:
    """``{shots: {seed: record}}`` of ``method`` in the bench folder ``run`` (``shots`` None: every shot count)."""
    out: dict[int, dict[int, dict[str, Any]]] = {}
    base = run / "runs" / method
    for path in sorted(base.glob("shots*/seed*.json")):
        try:
            s, seed = int(path.parent.name[5:]), int(path.stem[4:])
        except ValueError:
            continue
        if shots is None or s == shots:
            out.setdefault(s, {})[seed] = json.loads(path.read_text())
    return out


def summarise(views: list[dict[str, Any]], outcomes: dict[str, list[float]]) -> list[dict[str, Any]]:
    """Per :data:`GROUPS` entry: its scenes, their outcomes over every seed (``outcomes``: scene name → one
    success per seed) and the success rate over them."""
    rows = []
    for group in GROUPS:
        scenes = [v["scene"] for v in views if v["group"] == group]
        done = [x for s in scenes for x in outcomes.get(s, [])]
        rows.append({"group": group, "scenes": len(scenes), "outcomes": len(done),
                     "success": float(np.mean(done)) if done else None})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="the `semcorr bench TASK --out` folder to read")
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ap.add_argument("--method", default="semcorr-rev-whole")
    ap.add_argument("--shots", type=int, default=None, help="one shot count of the run (default: every one)")
    ns, bench = parse_script_args(ap, argv)
    records = read_records(ns.run, ns.method, ns.shots)
    if not records:
        print(f"failures_by_view.py: no records of {ns.method} in {ns.run / 'runs' / ns.method}", file=sys.stderr)
        return 2
    ckpts = sorted((ns.run / "runs" / ns.method).glob("shots*/seed*/model.ckpt"))
    if not ckpts:
        print(f"failures_by_view.py: no checkpoint of {ns.method} under {ns.run / 'runs' / ns.method}",
              file=sys.stderr)
        return 2

    import torch

    from semcorr.bench.command import parse
    from semcorr.bench.run import load_checkpoint
    from semcorr.bench.workspace import Workspace
    from semcorr.inference import spread_subset

    module = load_checkpoint(ckpts[0]).eval()
    if not hasattr(module.model, "_frame_turn"):
        print(f"{ckpts[0]}: not a model that turns A into its revolution frame", file=sys.stderr)
        return 2
    cfg, _ = parse(bench[0], [*bench[1:], "--out", os.devnull])
    ws = Workspace(cfg, Path(os.devnull))
    n = cfg.max_points or cfg.profile.num_points
    views: list[dict[str, Any]] = []
    for j in cfg.test_indices():
        scene = ws.scene(j)
        full_a, full_b = ws.full_clouds(j)
        T_wc = np.asarray(scene.meta["T_world_from_camera"], float)
        T_cb = np.linalg.inv(T_wc) @ np.asarray(scene.meta["T_world_from_a"], float)
        a, b = spread_subset(full_a, n).points, spread_subset(full_b, n).points
        pa = torch.as_tensor(a, dtype=torch.float32)[None]
        pb = torch.as_tensor(b, dtype=torch.float32)[None]
        pa_n, _, (_, R_up) = module._normalise(pa, pb, module._up(ws.up(j), 1))
        with torch.no_grad():
            G, info = module.model._frame_turn(pa_n, fast=False)
        F_camera = G[0, :3, :3].double().numpy() @ R_up[0].double().numpy()  # rows in the camera frame
        view = {"scene": scene.name, "object": ws.test_pool[j][0].name,
                **frame_errors(F_camera, T_cb[:3, :3]),
                "handle_in_view": bool(info["handle"][0]), "sign_cue": bool(info["signed"][0])}
        view["group"] = group_of(view)
        views.append(view)

    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 150))
    result: dict[str, Any] = {"run": str(ns.run), "method": ns.method, "bench_args": bench,
                              "checkpoint_for_frames": str(ckpts[0]), "handle_off_deg": HANDLE_OFF_DEG,
                              "platform": platform.platform(), "views": views, "by_shots": {}}
    for shots, seeds in sorted(records.items()):
        outcomes: dict[str, list[float]] = {}
        for seed in sorted(seeds):
            for d in seeds[seed].get("details", []):
                outcomes.setdefault(d["scene"], []).append(float(d["success"]))
        table = Table(title=f"{ns.method}, {shots} shot(s), seeds {sorted(seeds)}: A's frame per test scene")
        for col in ("scene", "group", "axis (°)", "sign", "handle (°)", "sign cue", "success per seed"):
            table.add_column(col, justify="right")
        for v in sorted(views, key=lambda v: (GROUPS.index(v["group"]), v["scene"])):
            table.add_row(v["scene"], v["group"], f"{v['axis_error_deg']:.1f}", "right" if v["sign_right"] else
                          "wrong", f"{v['handle_error_deg']:+.1f}", "yes" if v["sign_cue"] else "no",
                          "".join("1" if x >= 1.0 else "0" for x in outcomes.get(v["scene"], [])))
        console.print(table)
        groups = summarise(views, outcomes)
        summary = Table(title=f"{shots} shot(s): success by what the view gave the frame")
        for col in ("group", "scenes", "outcomes", "success"):
            summary.add_column(col, justify="right")
        for g in groups:
            summary.add_row(g["group"], str(g["scenes"]), str(g["outcomes"]),
                            "–" if g["success"] is None else f"{100 * g['success']:.0f} %")
        console.print(summary)
        result["by_shots"][str(shots)] = {"seeds": sorted(seeds), "outcomes": outcomes, "groups": groups}
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(ns.out, json.dumps(result, indent=1))
    console.print(f"wrote {ns.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
