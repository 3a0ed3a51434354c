"""Where should a template's frame come from? ``semcorr_rev`` with ``a_input="template"`` carries the
demonstration's mug over to a new one by their frames; when the demonstration's first frame hides the handle,
the template's frame guesses its direction and every prediction inherits the guess. ``template_frame="views"``
takes the template's frame from that view and the demonstration's interaction frame together
(``TrainingPair.later_a``). Training does not depend on it (only the templates kept for prediction do), so the
checkpoints of a bench run whose records used the view's frame are evaluated again here with their templates'
frames from the views, on the same test pairs, beside the run's own records of every method; and each template's
frame, from the view and from the views, is measured against the simulator's (its handle direction about the
mug's axis). Prints a table and writes JSON to --out. (``semcorr bench`` itself re-evaluates such checkpoints
when only ``template_frame`` changed; this script adds the frames' errors and keeps the run's records as they
are.)

    python benchmarks/template_frame.py --run runs/rack-rev7 --out FILE.json -- mug-rack --setting arbitrary \\
        --max-points 256

Everything after ``--`` is the task and the flags of ``semcorr bench TASK`` that made ``--run`` (``--out`` and
``--methods`` are not needed). ``--method`` (default ``semcorr-rev-whole``) is the method whose checkpoints are
evaluated again; every record of ``--run`` with a checkpoint is used. The per-template rows say how far the
frame from the views turns the template's (its correction's angle) and how far each frame's handle direction
lies from the simulator's (the mug's +x about its axis).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.script_args import parse_script_args
from semcorr.paths import atomic_write_text


def _handle_error_deg(G_rows: np.ndarray, T_camera_from_mug: np.ndarray, R_norm: np.ndarray) -> float:
    """Angle (deg) about the mug's axis between a frame's x (rows of ``G_rows``, in the normalised frame whose
    rotation from the camera is ``R_norm``) and the mug's true handle direction."""
    x = R_norm.T @ G_rows[0, :3]
    z = T_camera_from_mug[:3, :3] @ np.array([0.0, 0.0, 1.0])
    h = T_camera_from_mug[:3, :3] @ np.array([1.0, 0.0, 0.0])
    x, h = x - (x @ z) * z, h - (h @ z) * z
    return float(np.degrees(np.arccos(np.clip(x @ h / max(np.linalg.norm(x) * np.linalg.norm(h), 1e-12), -1, 1))))


def _stderr(v: list[float]) -> float:
    return float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="the `semcorr bench TASK --out` folder to evaluate again")
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ap.add_argument("--method", default="semcorr-rev-whole")
    ns, bench = parse_script_args(ap, argv)

    import torch

    from semcorr.bench.command import parse
    from semcorr.bench.config import train_indices
    from semcorr.bench.methods import METHODS
    from semcorr.bench.run import load_checkpoint, progress_display, run_one
    from semcorr.bench.workspace import Workspace
    from semcorr.geometry import rotation_error_deg

    cfg, _ = parse(bench[0], bench[1:] + ["--out", str(ns.run), "--methods", ns.method])
    cfg.n_pictures = 0  # the run's pictures stay as they are
    ws = Workspace(cfg, ns.run)
    m = METHODS[ns.method]
    rows: list[dict[str, Any]] = []
    with progress_display() as progress:
        for shots in cfg.shots:
            for seed in range(cfg.seeds):
                run_dir = ns.run / "runs" / ns.method / f"shots{shots}" / f"seed{seed}"
                record_path = run_dir.with_suffix(".json")
                if not record_path.is_file() or not (run_dir / "model.ckpt").is_file():
                    continue
                record = json.loads(record_path.read_text())
                record_frame = (record.get("config") or {}).get("prediction_kwargs", {}).get("template_frame", "view")
                if record_frame != "view":
                    print(f"{record_path}: its record was made with template_frame={record_frame!r}, not the view's "
                          "frame; give a run whose records used the view's", file=sys.stderr)
                    return 2
                module = load_checkpoint(run_dir / "model.ckpt")
                model = module.model
                if getattr(model, "a_input", None) != "template":
                    print(f"{run_dir}: not a template model (a_input={getattr(model, 'a_input', None)!r})",
                          file=sys.stderr)
                    return 2
                chosen = train_indices(len(ws.train_pool), shots, seed)
                pairs = [ws.pair(i, m.features, m.objects) for i in chosen]
                model.set_prediction_kwargs(template_frame="views")
                module.observe_pairs(pairs)
                templates = []
                for k, (i, pair) in enumerate(zip(chosen, pairs)):
                    C = model.template_correction[k].double()
                    pa = torch.as_tensor(pair.points_a, dtype=torch.float32)[None]
                    pb = torch.as_tensor(pair.points_b, dtype=torch.float32)[None]
                    pa_n, _, (_, R_up) = module._normalise(pa, pb, module._up(pair.up, 1))  # as observe_pairs
                    n = model.template_points_a.shape[1]
                    rows_k = torch.linspace(0, len(pair.points_a) - 1, n).round().long()  # as the template's rows
                    with torch.no_grad():
                        G, _ = model.eval()._frame_turn(pa_n[:, rows_k].to(model.template_points_a.dtype),
                                                        fast=False)
                        G_view = G[0].double()
                    G_views = torch.linalg.inv(C) @ G_view
                    T_cam = ws.demo(i).poses_a[0]
                    R_n = R_up[0].double().numpy()
                    angle = float(rotation_error_deg(C[None], torch.eye(4, dtype=C.dtype)[None])[0])
                    templates.append({"demo": i, "later_points": 0 if pair.later_a is None else len(pair.later_a),
                                      "correction_deg": round(angle, 1),
                                      "handle_error_view_deg": round(_handle_error_deg(G_view.numpy(), T_cam, R_n), 1),
                                      "handle_error_views_deg": round(_handle_error_deg(G_views.numpy(), T_cam, R_n), 1)})
                again = run_one(ws, ns.method, shots, seed, progress, run_dir, trained=record, module=module)
                others = {}
                for other in (x for x in METHODS if x != ns.method):
                    path = ns.run / "runs" / other / f"shots{shots}" / f"seed{seed}.json"
                    if path.is_file():
                        others[other] = json.loads(path.read_text())["success"]
                rows.append({"shots": shots, "seed": seed, "view": record["success"], "views": again["success"],
                             "per_pair_view": record["per_pair"], "per_pair_views": again["per_pair"],
                             "templates": templates, "others": others})
                print(f"shots {shots} seed {seed}: view {100 * record['success']:.0f} %, views "
                      f"{100 * again['success']:.0f} %; templates {templates}", flush=True)
    if not rows:
        print(f"{ns.run}: no {ns.method} record with a checkpoint", file=sys.stderr)
        return 2
    lines = [f"{ns.method} on {ns.run} ({' '.join(bench)}): the same checkpoints, templates' frames from the view "
             "(the run's records) or from the views", "",
             "| shots | seed | " + " | ".join(sorted({o for r in rows for o in r["others"]})) +
             " | template frame: view | views | correction (deg) | handle error view / views (deg) |",
             "|---" * (6 + len({o for r in rows for o in r["others"]})) + "|"]
    names = sorted({o for r in rows for o in r["others"]})
    for r in rows:
        t = r["templates"]
        lines.append(f"| {r['shots']} | {r['seed']} | " + " | ".join(
            f"{100 * r['others'][o]:.0f} %" if o in r["others"] else "–" for o in names) +
            f" | {100 * r['view']:.0f} % | {100 * r['views']:.0f} % | "
            f"{', '.join(str(x['correction_deg']) for x in t)} | "
            f"{', '.join(str(x['handle_error_view_deg']) + ' / ' + str(x['handle_error_views_deg']) for x in t)} |")
    summary = {}
    for shots in sorted({r["shots"] for r in rows}):
        sel = [r for r in rows if r["shots"] == shots]
        summary[str(shots)] = {k: {"mean": float(np.mean([r[k] for r in sel])), "stderr": _stderr([r[k] for r in sel]),
                                   "n": len(sel)} for k in ("view", "views")}
        lines.append("")
        lines.append(f"{shots} shot(s), {len(sel)} seeds: view {100 * summary[str(shots)]['view']['mean']:.1f} ± "
                     f"{100 * summary[str(shots)]['view']['stderr']:.1f} %, views "
                     f"{100 * summary[str(shots)]['views']['mean']:.1f} ± {100 * summary[str(shots)]['views']['stderr']:.1f} %")
    print("\n".join(lines))
    atomic_write_text(ns.out, json.dumps({"command": "python benchmarks/template_frame.py " + " ".join(argv),
                                          "machine": platform.machine(), "rows": rows, "summary": summary,
                                          "table": lines}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
