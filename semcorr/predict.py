"""``semcorr predict``: a trained checkpoint + its demonstration + novel scenes → predicted poses.

For every scene it writes, into ``--out/<scene name>/``:

* ``prediction.json`` — ``T_goal_from_observed`` (4×4, camera frame, metres: moves the manipulator from
  where it is seen to the predicted interaction pose), the RoI sizes, the matcher's scores and the
  refinement applied;
* ``prediction.png`` — the novel image with the transferred RoIs outlined and the manipulator's points
  drawn at the predicted pose;
* with ``--ply``, ``manipulator_predicted.ply`` and ``manipulandum.ply``.

A scene without object masks is segmented unsupervised (table-plane removal + clustering, roles decided
by feature similarity to the demonstration's objects; :mod:`semcorr.perception.segment`).

Files are written to temporary names and renamed, so a failed scene leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.defaults import (DEFAULT_BACKBONE, DEFAULT_D_THRES, DEFAULT_REESTIMATE_FEATURES, DEFAULT_REESTIMATE_GEOMETRY,
                              DEFAULT_ROI_ESTIMATOR, DEFAULT_TEST_YAWS, DEFAULT_TRACKER, YAWS_HELP, check_yaws,
                              first_regions, reestimate_rounds)
from semcorr.paths import atomic_write_bytes, atomic_write_text


def _ply_bytes(points: np.ndarray, colour: tuple[int, int, int]) -> bytes:
    header = (
        "ply\nformat ascii 1.0\n"
        f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    rows = "".join(f"{x:.6f} {y:.6f} {z:.6f} {colour[0]} {colour[1]} {colour[2]}\n" for x, y, z in points)
    return (header + rows).encode()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="semcorr predict", description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt", required=True, help="checkpoint written by `semcorr fit` or `semcorr demo`")
    parser.add_argument("--demo", required=True, help="the demonstration directory the model was trained on")
    parser.add_argument("--scene", required=True, nargs="+", help="novel scene directories (docs/data-format.md)")
    parser.add_argument("--out", default=None, help="output folder (default: next to each scene, predictions/)")
    parser.add_argument("--part-matcher", default="affcorrs", help="part matcher plugin")
    parser.add_argument("--novel-roi", choices=("matcher", "whole"), default=None,
                        help="first regions on each scene: transferred by the part matcher, or the whole objects "
                             "(then use --reestimate N to narrow them to the regions of interaction); default: "
                             "the whole objects for a model trained on them (objects: whole), else the matcher")
    parser.add_argument("--roi-estimator", default=DEFAULT_ROI_ESTIMATOR)
    parser.add_argument("--d-thres", type=float, default=DEFAULT_D_THRES,
                        help="contact threshold of the demo RoI, metres")
    parser.add_argument("--tracker", default=DEFAULT_TRACKER, help="tracker for the demonstration")
    parser.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                        help="collision-free refinement (default on)")
    parser.add_argument("--reestimate", type=int, default=None, metavar="N",
                        help="rounds of re-estimating the regions at the predicted pose and predicting again "
                             f"(0 = the first regions only; default {DEFAULT_REESTIMATE_GEOMETRY} for a geometry-only "
                             f"model, {DEFAULT_REESTIMATE_FEATURES} for a model with feature input or one trained on "
                             "the whole objects)")
    parser.add_argument("--yaws", type=int, default=DEFAULT_TEST_YAWS, metavar="K", help=YAWS_HELP)
    parser.add_argument("--ply", action="store_true", help="also write PLY point clouds")
    return parser


def main(argv: list[str] | None = None) -> int:
    ns = _parser().parse_args(argv)
    ckpt = Path(ns.ckpt)
    if not ckpt.is_file():
        print(f"semcorr predict: --ckpt {ckpt}: no such file", file=sys.stderr)
        return 2
    try:
        return _run(ns, ckpt)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"semcorr predict: {exc}", file=sys.stderr)
        return 1


def _run(ns: argparse.Namespace, ckpt: Path) -> int:
    import cv2
    from rich.progress import track

    from semcorr.geometry import transform_points
    from semcorr.inference import (draw_prediction, reestimate_regions, refine_prediction, scene_up,
                                   transfer_regions, whole_object_regions)
    from semcorr.model.module import CrossPoseModule
    from semcorr.perception.io import load_demonstration, load_scene
    from semcorr.perception.pipeline import cloud_from_scene, process_demonstration
    from semcorr.registry import create_backbone, create_part_matcher, create_roi_estimator, create_tracker

    if ns.reestimate is not None and ns.reestimate < 0:
        raise ValueError(f"--reestimate must be >= 0, got {ns.reestimate}")
    check_yaws(ns.yaws, "--yaws")
    module = CrossPoseModule.load_from_checkpoint(ckpt, map_location="cpu")
    hp = module.hparams
    objects = hp.get("objects", "region")
    try:
        novel_roi = first_regions(objects, ns.novel_roi)
    except ValueError as exc:
        raise ValueError(f"{ckpt}: {exc}") from None
    rounds = reestimate_rounds(module.feature_dim > 0, ns.reestimate, objects)
    if module.feature_dim and not hp.get("backbone"):
        raise ValueError(f"{ckpt}: the checkpoint has {module.feature_dim}-dimensional features but does not say "
                         "which backbone made them (hparams.backbone); retrain with a current semcorr")
    backbone = create_backbone(hp["backbone"], **(hp.get("backbone_kwargs") or {})) if module.feature_dim else None
    demo = load_demonstration(ns.demo)
    roi_estimator = create_roi_estimator(ns.roi_estimator, d_thres=ns.d_thres)
    roi = process_demonstration(demo, backbone, roi_estimator, create_tracker(ns.tracker))
    matcher = create_part_matcher(ns.part_matcher) if novel_roi == "matcher" else None
    scenes = [load_scene(path) for path in ns.scene]  # validate every scene before writing anything
    demo_features: tuple[np.ndarray, np.ndarray] | None = None
    written = []
    for path, scene in track(list(zip(ns.scene, scenes)), description="predicting", transient=True):
        out = Path(ns.out) / Path(path).name if ns.out else Path(path) / "predictions"
        masks_from = "given"
        if scene.mask_a is None or scene.mask_b is None:
            from semcorr.perception.pipeline import demo_clouds
            from semcorr.perception.segment import segment_scene

            seg_backbone = backbone if backbone is not None else create_backbone(DEFAULT_BACKBONE)
            if demo_features is None:
                whole_a, whole_b = demo_clouds(demo, seg_backbone)
                demo_features = (whole_a.features, whole_b.features)
            scene = segment_scene(scene, seg_backbone, *demo_features)
            masks_from = "plane_cluster"
        up = scene_up(scene)
        if novel_roi == "whole":
            regions = whole_object_regions(scene)
        else:
            regions = transfer_regions(matcher, demo, roi, scene, up=up)
        full_a = cloud_from_scene(scene, scene.mask_a, None)
        full_b = cloud_from_scene(scene, scene.mask_b, None)
        prediction, _ = reestimate_regions(module, scene, regions, roi_estimator, backbone, rounds,
                                           clouds=(full_a, full_b), up=up, yaws=ns.yaws)
        refinement: dict[str, Any] | None = None
        if ns.refine:
            refinement = refine_prediction(prediction, full_a.points, full_b.points).to_json()
        T = prediction.T_goal_from_observed
        picture = draw_prediction(scene, prediction, full_a.points, text=scene.name)
        ok, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
        record = {
            "scene": str(path), "checkpoint": str(ckpt), "model": hp["model"], "backbone": hp.get("backbone"),
            "objects": objects,
            "T_goal_from_observed": T.tolist(),
            "frame": "camera (OpenCV: x right, y down, z forward), metres",
            "object_masks": masks_from,
            "roi_points": {"manipulator": len(prediction.roi_a), "manipulandum": len(prediction.roi_b)},
            "regions": {"source": prediction.regions.source, "score_manipulator": regions.score_a,
                        "score_manipulandum": regions.score_b},
            "reestimation": prediction.info.get("reestimation", []),
            "test_yaws": prediction.info["yaws"],
            "refinement": refinement,
        }
        if ns.ply:
            moved = transform_points(T, full_a.points)
            atomic_write_bytes(out / "manipulator_predicted.ply", _ply_bytes(moved, (255, 150, 0)))
            atomic_write_bytes(out / "manipulandum.ply", _ply_bytes(full_b.points, (0, 220, 255)))
        atomic_write_bytes(out / "prediction.png", png.tobytes())
        atomic_write_text(out / "prediction.json", json.dumps(record, indent=2))
        written.append(out)
        print(f"{scene.name}: {out / 'prediction.json'}")
    return 0
