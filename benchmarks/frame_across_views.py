"""Does an equivariant model's per-object frame stay on the object when the view changes? For a trained
``semcorr_vn`` checkpoint (one invariant frame per object) and a bench run's test scenes, the frame of the
manipulator A in every scene, read in A's own body frame (the simulator knows A's pose), compared across the
scenes of the same object and across new draws of one view's points, beside frames from the points alone
(their PCA frame; the frame of :func:`semcorr.perception.revolution.revolution_frame`: a mug's axis of
revolution, its sign and its handle), each view's errors of the latter against the mug's true axes, and
whether the view's normals alone find the axis, and how far the revolution frame's origin and the centroid of
the points in view move on the object from view to view (and how far the training's fast frame search lands
from the exact one): prints a table and writes JSON to --out.

    python benchmarks/frame_across_views.py --out FILE.json -- mug-rack --setting arbitrary --max-points 256

    python benchmarks/frame_across_views.py --ckpt RUN/runs/semcorr-vn-whole/shots1/seed0/model.ckpt \\
        --out FILE.json -- mug-rack --setting arbitrary --test-objects training --max-points 256

Everything after ``--`` is the task and the flags of ``semcorr bench TASK`` that made the run (its test pairs,
objects and views; ``--out`` is not needed). A frame that ignored the view would read the same in the body
frame in every scene of one object (0°); the redraw rows say how much of the spread a new draw of the same
view's points gives alone. The model sees what the bench's prediction gives it: A's and B's whole observed
clouds, at most ``--max-points`` evenly spaced points each (the bench's flag), or ``--draws`` random subsets
of that many for the redraw rows. Without ``--ckpt`` only the frames from the points are measured.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.script_args import parse_script_args
from semcorr.paths import atomic_write_text


#: the median angle between two independent uniformly random rotations (the angle's distribution function
#: (θ - sin θ)/π reaches 1/2 there): what frames that ignore the object would give
RANDOM_MEDIAN_DEG = 132.35


def _angles_deg(z1: np.ndarray, z2: np.ndarray) -> np.ndarray:
    """Rotation angles (deg) between frames (…, 3, 3), rows the axes (:func:`semcorr.geometry.rotation_error_deg`)."""
    import torch

    from semcorr.geometry import rotation_error_deg

    return rotation_error_deg(torch.as_tensor(np.asarray(z1, np.float64)), torch.as_tensor(np.asarray(z2, np.float64))).numpy()


def angle_deg(z1: np.ndarray, z2: np.ndarray) -> float:
    """Rotation angle (deg) between two frames (3, 3), rows the axes."""
    return float(_angles_deg(z1, z2))


def median_pairwise_deg(frames: list[np.ndarray]) -> float | None:
    """Median angle between every two of ``frames`` (None for fewer than 2)."""
    pairs = list(combinations(range(len(frames)), 2))
    if not pairs:
        return None
    z = np.stack(frames)
    i, j = (np.array(k) for k in zip(*pairs))
    return float(np.median(_angles_deg(z[i], z[j])))


def body_frame(module, points_a: np.ndarray, points_b: np.ndarray, up: np.ndarray,
               R_camera_from_body: np.ndarray) -> np.ndarray:
    """A's frame (3, 3), rows the axes, in A's body frame: the model's invariant frame of A (in its normalised
    input frame, as prediction computes it) turned back to the camera frame and then into the body's."""
    import torch

    pa = torch.as_tensor(points_a, dtype=torch.float32)[None]
    pb = torch.as_tensor(points_b, dtype=torch.float32)[None]
    with torch.no_grad():
        pa_n, _, (_, R_up) = module._normalise(pa, pb, module._up(up, 1))
        embedding, _ = module.model.embed(pa_n, torch.zeros(1, pa.shape[1], 0), "a")
        z_n = module.model.embed_a.invariant.frame(embedding.vectors)[0, 0].double()  # rows: axes, normalised frame
    z_camera = z_n.numpy() @ R_up[0].double().numpy()  # v_n = R_up v_camera
    return z_camera @ R_camera_from_body


def pca_frame(points: np.ndarray) -> np.ndarray:
    """A frame of the points alone (3, 3), rows the axes: their principal axes by decreasing variance, each of
    the first two signed so the points' third moment along it is positive, the third their cross product.
    A reference: what a frame from one view's shape, with no learning, gives across views."""
    x = points - points.mean(axis=0)
    V = np.linalg.eigh(np.cov(x.T))[1][:, ::-1].T.copy()
    for i in range(2):
        V[i] *= 1.0 if np.sum((x @ V[i]) ** 3) >= 0 else -1.0
    return np.stack([V[0], V[1], np.cross(V[0], V[1])])


def view_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """(N, 3) surface normals of one view's points (N, 3) (:func:`semcorr.geometry.local_normals`, k neighbours)."""
    import torch

    from semcorr.geometry import local_normals

    return local_normals(torch.as_tensor(points, dtype=torch.float64)[None], k, len(points))[0].numpy()


def _from_body_z_deg(direction_body: np.ndarray) -> float:
    """Angle (deg, 0–90) between the line along a unit ``direction_body`` (3,) and the body's +z axis."""
    return float(np.degrees(np.arccos(min(1.0, abs(float(direction_body[2]))))))


def normals_axis_error_deg(points: np.ndarray, R_camera_from_body: np.ndarray, k: int = 16,
                           normals: np.ndarray | None = None) -> float:
    """Angle (deg, 0–90) between a mug's axis of revolution (body +z) and the direction its surface normals
    are most nearly perpendicular to (the least eigenvector of their second moment; a cylinder's wall normals
    are all perpendicular to its axis): whether a view's normals find the axis. ``points`` (N, 3), camera frame;
    ``normals``: theirs, if already computed (else :func:`view_normals`)."""
    n = view_normals(points, k) if normals is None else normals
    return _from_body_z_deg(R_camera_from_body.T @ np.linalg.eigh(n.T @ n)[1][:, 0])


def revolution_errors(points: np.ndarray, R_camera_from_body: np.ndarray, k: int = 16,
                      normals: np.ndarray | None = None, t_camera_from_body: np.ndarray | None = None
                      ) -> dict[str, Any]:
    """The revolution frame of a mug's view ``points`` (N, 3, camera frame) in the mug's body frame (rows the
    axes), and its errors against the body's axes: the axis's line (deg, 0–90), whether its sign is right
    (body +z, bottom to rim), the handle's direction about the axis (deg, signed, from body +x), and the cues
    the view gave (handle in view, sign from the far wall or the bottom). ``normals``: as for
    :func:`normals_axis_error_deg`. With ``t_camera_from_body`` also the frame's origin and the centroid of the
    points, in the body frame (mm)."""
    import torch

    from semcorr.perception.revolution import revolution_frame
    from semcorr_plugins.models.revolution import FAST_SEARCH

    n = view_normals(points, k) if normals is None else normals
    p, nt = torch.as_tensor(points, dtype=torch.float64)[None], torch.as_tensor(n, dtype=torch.float64)[None]
    frame, origin, info = revolution_frame(p, nt)
    fast_frame, fast_origin, _ = revolution_frame(p, nt, **FAST_SEARCH)
    z = frame[0].numpy() @ R_camera_from_body
    where = {}
    if t_camera_from_body is not None:
        def body_mm(x: np.ndarray) -> np.ndarray:
            return 1000.0 * R_camera_from_body.T @ (x - t_camera_from_body)

        where = {"origin_in_body_mm": body_mm(origin[0].numpy()), "centroid_in_body_mm": body_mm(points.mean(0))}
    return {**where, "frame_in_body": z, "fast_search_deg": angle_deg(fast_frame[0].numpy(), frame[0].numpy()),
            "fast_search_mm": 1000.0 * float(np.linalg.norm(fast_origin[0].numpy() - origin[0].numpy())),
            "axis_error_deg": _from_body_z_deg(z[2]),
            "sign_right": bool(z[2, 2] > 0),
            "handle_error_deg": float(np.degrees(np.arctan2(z[0, 1], z[0, 0]))),
            "handle_in_view": bool(info["handle"][0]), "far_side": bool(info["far_side"][0]),
            "bottom": bool(info["bottom"][0])}


def median_pairwise_mm(positions: list[np.ndarray]) -> float | None:
    """Median distance between every two of ``positions`` (3,) (None for fewer than 2)."""
    pairs = list(combinations(range(len(positions)), 2))
    if not pairs:
        return None
    return float(np.median([np.linalg.norm(positions[i] - positions[j]) for i, j in pairs]))


def revolution_summary(errors: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts over views of :func:`revolution_errors`: axis within 10°, sign right, with a sign cue, handle in
    view and within 15°, the whole frame within 15° of the body's axes."""
    axis = np.array([e["axis_error_deg"] for e in errors])
    frame = [angle_deg(e["frame_in_body"], np.eye(3)) for e in errors]
    return {"views": len(errors), "axis_within_10": int((axis <= 10).sum()),
            "axis_median_deg": float(np.median(axis)) if len(axis) else float("nan"),
            "sign_right": sum(e["sign_right"] for e in errors),
            "signed": sum(e["far_side"] or e["bottom"] for e in errors),
            "handle_in_view": sum(e["handle_in_view"] for e in errors),
            "handle_within_15": sum(abs(e["handle_error_deg"]) <= 15 for e in errors),
            "frame_within_15": sum(f <= 15 for f in frame), "frame_error_deg": [round(f, 1) for f in frame],
            "fast_search_max_deg": max((e["fast_search_deg"] for e in errors), default=float("nan")),
            "fast_search_max_mm": max((e["fast_search_mm"] for e in errors), default=float("nan"))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt", default=None,
                        help="a semcorr_vn checkpoint with invariant_frame object (without: the point frames only)")
    parser.add_argument("--draws", type=int, default=8, help="random subsets per view for the redraw rows")
    parser.add_argument("--redraw-views", type=int, default=5, help="views (the first test pairs) with redraw rows")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args, bench_argv = parse_script_args(parser, argv)
    if args.draws < 2 or args.redraw_views < 0:
        parser.error("--draws must be >= 2 and --redraw-views >= 0")

    import torch

    from semcorr.bench.command import parse
    from semcorr.bench.run import load_checkpoint
    from semcorr.bench.workspace import Workspace
    from semcorr.inference import spread_subset
    from semcorr_plugins.models.vn_layers import VNObjectFrameInvariant

    torch.manual_seed(args.seed)
    module = None
    if args.ckpt is not None:
        module = load_checkpoint(Path(args.ckpt)).eval()
        invariant = getattr(getattr(module.model, "embed_a", None), "invariant", None)
        if not isinstance(invariant, VNObjectFrameInvariant):
            parser.error(f"{args.ckpt}: not a semcorr_vn model with one invariant frame per object")
    task, flags = bench_argv[0], bench_argv[1:]
    cfg, _ = parse(task, [*flags, "--out", os.devnull] if "--out" not in flags else flags)
    ws = Workspace(cfg, Path(os.devnull))
    n = cfg.max_points or cfg.profile.num_points
    rng = np.random.default_rng(args.seed)

    per_object: dict[str, list[np.ndarray]] = {}
    per_object_pca: dict[str, list[np.ndarray]] = {}
    per_object_rev: dict[str, list[np.ndarray]] = {}
    views, redraw, axis_errors, rev = [], [], [], []
    for k, j in enumerate(cfg.test_indices()):
        scene = ws.scene(j)
        full_a, full_b = ws.full_clouds(j)
        T_wc = np.asarray(scene.meta["T_world_from_camera"], float)
        T_cb = np.linalg.inv(T_wc) @ np.asarray(scene.meta["T_world_from_a"], float)
        R_cb, t_cb = T_cb[:3, :3], T_cb[:3, 3]
        a, b = spread_subset(full_a, n).points, spread_subset(full_b, n).points
        name = ws.test_pool[j][0].name
        view: dict[str, Any] = {"scene": scene.name, "object": name}
        if module is not None:
            z = body_frame(module, a, b, ws.up(j), R_cb)
            per_object.setdefault(name, []).append(z)
            view["frame_in_body"] = z.round(4).tolist()
        per_object_pca.setdefault(name, []).append(pca_frame(a) @ R_cb)
        normals_a = view_normals(a)  # one computation for both point-only measures
        rev.append(revolution_errors(a, R_cb, normals=normals_a, t_camera_from_body=t_cb))
        per_object_rev.setdefault(name, []).append(rev[-1]["frame_in_body"])
        axis_errors.append(normals_axis_error_deg(a, R_cb, normals=normals_a))
        views.append({**view, "normals_axis_error_deg": round(axis_errors[-1], 1),
                      "revolution": {key: (np.round(v, 4).tolist() if isinstance(v, np.ndarray) else
                                           round(v, 1) if isinstance(v, float) else v)
                                     for key, v in rev[-1].items()}})
        if module is not None and k < args.redraw_views:
            frames = []
            for _ in range(args.draws):
                ia = rng.choice(len(full_a), size=min(n, len(full_a)), replace=False)
                ib = rng.choice(len(full_b), size=min(n, len(full_b)), replace=False)
                frames.append(body_frame(module, full_a.points[ia], full_b.points[ib], ws.up(j), R_cb))
            redraw.append({"scene": scene.name, "object": name, "spread_deg": median_pairwise_deg(frames)})

    rows = [{"object": name, "views": len(frames),
             "spread_deg": median_pairwise_deg(per_object[name]) if name in per_object else None,
             "pca_spread_deg": median_pairwise_deg(frames),
             "revolution_spread_deg": median_pairwise_deg(per_object_rev[name]),
             **{f"{what}_spread_mm": median_pairwise_mm([e[f"{what}_in_body_mm"] for e, v in zip(rev, views)
                                                         if v["object"] == name]) for what in ("origin", "centroid")}}
            for name, frames in per_object_pca.items()]
    all_frames = [z for frames in per_object.values() for z in frames]
    pca_overall = median_pairwise_deg([z for frames in per_object_pca.values() for z in frames])
    rev_overall = median_pairwise_deg([z for frames in per_object_rev.values() for z in frames])

    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"A's frame in its body frame across views ({args.ckpt or 'no model'})")
    for col in ("object", "views", "the model's frame: median angle between views (°)", "the points' PCA frame (°)",
                "the revolution frame (°)", "its origin (mm)", "the points' centroid (mm)"):
        table.add_column(col, justify="right")

    def cell(v: float | None) -> str:
        return "–" if v is None else f"{v:.1f}"

    for r in rows:
        table.add_row(r["object"], str(r["views"]), cell(r["spread_deg"]), cell(r["pca_spread_deg"]),
                      cell(r["revolution_spread_deg"]), cell(r["origin_spread_mm"]), cell(r["centroid_spread_mm"]))
    overall = median_pairwise_deg(all_frames)
    table.add_row("all objects", str(len(views)), cell(overall), cell(pca_overall), cell(rev_overall), "", "")
    table.add_row("(random frames)", "", *[f"{RANDOM_MEDIAN_DEG:.1f}"] * 3, "", "")
    console = Console(width=max(100, Console().width))
    console.print(table)
    if redraw:
        spreads = [r["spread_deg"] for r in redraw]
        console.print(f"one view, {args.draws} random draws of {n} points: median angle between draws "
                      f"{np.median(spreads):.1f}° (per view: {', '.join(f'{s:.1f}' for s in spreads)})")
    near = sum(e <= 10.0 for e in axis_errors)
    console.print(f"the mug's axis from the view's normals: within 10° in {near} of {len(axis_errors)} views "
                  f"(errors {', '.join(f'{e:.0f}' for e in sorted(axis_errors))}°)")
    summary = revolution_summary(rev)
    console.print(f"the revolution frame: axis within 10° in {summary['axis_within_10']} of {len(rev)} views "
                  f"(median {summary['axis_median_deg']:.1f}°); sign right in {summary['sign_right']} "
                  f"({summary['signed']} with a cue in view); handle in view in {summary['handle_in_view']}, "
                  f"its direction within 15° in {summary['handle_within_15']}; the whole frame within 15° of "
                  f"the body's in {summary['frame_within_15']}; the fast search of training (semcorr_rev "
                  f"train_search='fast') at most {summary['fast_search_max_deg']:.2f}° and "
                  f"{summary['fast_search_max_mm']:.2f} mm from it")
    machine = {"cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine(),
               "torch": torch.__version__}
    if args.out:
        result: dict[str, Any] = {"settings": {**vars(args), "bench": bench_argv}, "machine": machine,
                                  "per_object": rows, "all_objects_deg": overall, "pca_all_objects_deg": pca_overall,
                                  "revolution_all_objects_deg": rev_overall, "revolution": summary,
                                  "random_frames_median_deg": RANDOM_MEDIAN_DEG,
                                  "redraw": redraw, "views": views}
        atomic_write_text(args.out, json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
