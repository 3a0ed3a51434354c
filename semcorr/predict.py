"""``semcorr predict``: a trained checkpoint + its demonstration + novel scenes → predicted poses.

For every scene it writes, into ``--out/<scene name>/``:

* ``prediction.json`` — ``T_goal_from_observed`` (4×4, camera frame, metres: moves the manipulator from
  where it is seen to the predicted interaction pose), the RoI sizes, the matcher's scores and the
  refinement applied;
* ``prediction.png`` — the novel image with the manipulator drawn at the predicted pose and the regions of
  interaction outlined, in colours no scene object has, with a legend naming each drawing
  (:func:`semcorr.inference.draw_prediction`);
* with ``--ply``, ``manipulator_predicted.ply`` and ``manipulandum.ply``.

``prediction.json`` also holds ``timings_s``, where the seconds went (:mod:`semcorr.timing`): start-up (the
process's life before this command's code ran: interpreter and imports, when run from the command line),
imports, checks, model load, backbone load, demo processing, segmentation, part matching, features, model
passes (each one also in ``model_passes_s``), re-estimation, refinement, picture, writing; then "prediction
stage" (part matching through refinement: what a robot waits for once everything is loaded) and "total"
(process start, or the command's start in-process, until the scene's files are written). The stages
before the first scene are paid once per command and repeated in every scene's record. The model runs
on the CPU with ``--threads`` threads (default: the cores this process may use); the command never needs
Lightning, the simulator or W&B, so it starts in a few seconds.

A scene without object masks is segmented unsupervised (table-plane removal + clustering, roles decided
by feature similarity to the demonstration's objects; :mod:`semcorr.perception.segment`).

Everything given is checked before the model and the backbone are loaded: the output folder, every scene
and the demonstration (``docs/data-format.md``), then the checkpoint; a problem is one line naming the
file or flag and the fix (``semcorr.errors``; ``--debug`` shows the traceback), exit status 2. Files are
written to temporary names and renamed, so a failed scene leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from semcorr.defaults import (DEFAULT_BACKBONE, DEFAULT_D_THRES, DEFAULT_REESTIMATE_CUE, DEFAULT_REESTIMATE_FEATURES,
                              DEFAULT_REESTIMATE_GEOMETRY,
                              DEFAULT_REFINE_CONTACT_RADIUS, DEFAULT_ROI_ESTIMATOR, DEFAULT_TEST_YAWS, DEFAULT_TRACKER,
                              MAX_REFINE_CONTACT_RADIUS, YAWS_HELP, check_prediction_flags, first_regions,
                              reestimate_rounds, refine_contact_radius_ok)
from semcorr.errors import CheckpointError, InputError, SemcorrError
from semcorr.paths import atomic_write_bytes, atomic_write_text, check_output_dir

#: how the output-folder errors name the folder wanted
PREDICTIONS_DIR = "a folder for the predictions"

if TYPE_CHECKING:
    from semcorr.types import Scene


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
    parser.add_argument("--refine-contact-radius", type=float, default=None, metavar="M",
                        help="the refinement's contact radius in metres: the deepest a manipulator point may lie behind "
                             "the manipulandum's observed surface to count as penetrating it (default "
                             f"{DEFAULT_REFINE_CONTACT_RADIUS}; a single view makes a thin wall look solid to that "
                             "depth: docs/stack.md)")
    parser.add_argument("--reestimate", type=int, default=None, metavar="N",
                        help="rounds of re-estimating the regions at the predicted pose and predicting again "
                             f"(0 = the first regions only; default {DEFAULT_REESTIMATE_GEOMETRY} for a geometry-only "
                             f"model, {DEFAULT_REESTIMATE_FEATURES} for a model with feature input, none for one "
                             f"trained on the whole objects, {DEFAULT_REESTIMATE_CUE} for one with the region cue)")
    parser.add_argument("--yaws", type=int, default=DEFAULT_TEST_YAWS, metavar="K", help=YAWS_HELP)
    parser.add_argument("--max-points", type=int, default=None, metavar="N",
                        help="the model sees at most N points per region (evenly spaced; e.g. the training's "
                             "num_points, 256 for configs/fit-cpu.yaml): faster model passes; default all points")
    parser.add_argument("--ply", action="store_true", help="also write PLY point clouds")
    parser.add_argument("--device", default=None, metavar="DEV",
                        help="where the model and the feature backbone run, e.g. cpu, cuda, cuda:1 (default: cuda when "
                             "a GPU is visible, else cpu)")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="CPU threads of the model and backbone (default: the cores this process may use)")
    return parser


#: the stages that make up the "prediction stage" (after everything is loaded and the demo processed)
PREDICTION_STAGES = ("part matching", "features", "model passes", "re-estimation", "refinement")


def main(argv: list[str] | None = None) -> int:
    """``semcorr predict``; raises :class:`~semcorr.errors.SemcorrError` for bad input (``semcorr.cli.main``
    prints it as one line)."""
    import time

    from semcorr.timing import StageTimes, command_line_uptime, recording

    started = time.perf_counter()
    startup = command_line_uptime()
    times = StageTimes()
    if startup is not None:
        times.add("start-up", startup)
    ns = _parser().parse_args(argv)
    if ns.threads is not None and ns.threads < 1:
        raise InputError(f"--threads {ns.threads}: must be >= 1")
    if ns.max_points is not None and ns.max_points < 1:
        raise InputError(f"--max-points {ns.max_points}: must be >= 1 (or leave it out for all points)")
    if ns.refine_contact_radius is not None and not refine_contact_radius_ok(ns.refine_contact_radius):
        raise InputError(f"--refine-contact-radius {ns.refine_contact_radius}: must be in (0, "
                         f"{MAX_REFINE_CONTACT_RADIUS}] metres (or leave it out for the default, "
                         f"{DEFAULT_REFINE_CONTACT_RADIUS})")
    with recording(times):
        return _run(ns, times, started - (startup or 0.0))


# ------------------------------------------------------------------------------ checks before any work
def _output_dirs(ns: argparse.Namespace) -> list[Path]:
    """The output folder of each scene, checked: ``--out/<scene name>`` (names must differ) or
    ``<scene>/predictions``."""
    names = [Path(p).resolve().name or str(p) for p in ns.scene]
    seen: dict[str, str] = {}
    for path, name in zip(ns.scene, names):
        if name in seen:
            same = Path(seen[name]).resolve() == Path(path).resolve()
            raise InputError(f"--scene {path}: " + ("given twice" if same else
                             f"has the same folder name {name!r} as --scene {seen[name]}, so their predictions "
                             "would land in the same folder of --out") + "; give each scene once, with distinct names")
        seen[name] = path
    if ns.out:
        out = Path(ns.out)
        check_output_dir(out, "--out", PREDICTIONS_DIR)
        dirs = [out / name for name in names]
    else:
        dirs = [Path(p) / "predictions" for p in ns.scene]
    for d in dirs:
        check_output_dir(d, "--out" if ns.out else "output folder", PREDICTIONS_DIR)
    return dirs


def _load_scenes(ns: argparse.Namespace) -> list[Scene]:
    """Every scene, read and validated; the errors of all bad scenes in one line."""
    from semcorr.perception.io import DataFormatError, load_scene

    scenes, bad = [], []
    for path in ns.scene:
        try:
            scenes.append(load_scene(path))
        except DataFormatError as exc:
            bad.append((path, exc))
    if bad:
        (path, exc), rest = bad[0], [str(p) for p, _ in bad[1:]]
        more = f" (and {len(rest)} more bad scene{'s' if len(rest) > 1 else ''}: {'; '.join(rest)})" if rest else ""
        raise InputError(f"--scene {path}: {exc}{more}")
    return scenes


def _load_demo(ns: argparse.Namespace) -> Any:
    from semcorr.perception.io import DataFormatError, load_demonstration

    try:
        return load_demonstration(ns.demo)
    except DataFormatError as exc:
        raise InputError(f"--demo {ns.demo}: {exc}") from exc


def _check_plugin(kind: str, name: str, flag: str) -> None:
    from semcorr.registry import get_kind

    try:
        get_kind(kind).canonical(name)
    except SemcorrError as exc:
        raise InputError(f"{flag} {name}: {exc}") from exc


def _scene_geometry(path: str, scene: Scene) -> tuple[Any, Any, np.ndarray] | None:
    """The whole observed clouds and the up direction of a scene with both masks (None without): computed
    before the model is loaded, so a scene whose masks hold too few valid points or that has no table
    is refused at once."""
    from semcorr.inference import scene_up
    from semcorr.perception.pipeline import cloud_from_scene

    if scene.mask_a is None or scene.mask_b is None:
        return None
    try:
        full_a = cloud_from_scene(scene, scene.mask_a, None)
        full_b = cloud_from_scene(scene, scene.mask_b, None)
        return full_a, full_b, scene_up(scene)
    except (SemcorrError, ValueError) as exc:  # the scene's data cannot be used (too few points, no table)
        raise InputError(f"--scene {path}: {exc}") from exc


def _run(ns: argparse.Namespace, times: Any, t0: float) -> int:
    from semcorr.timing import stage

    with stage("imports"):  # what every prediction needs; the rest is imported where it is used
        import cv2  # noqa: F401
        import torch

        from semcorr.model.checkpoint import check_file
        from semcorr.model.predictor import CrossPosePredictor  # noqa: F401
        from semcorr.timing import available_cores
    threads = ns.threads or available_cores()
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with stage("checks"):
            ckpt = check_file(ns.ckpt)
            check_prediction_flags(ns.reestimate, ns.yaws, ns.d_thres)
            out_dirs = _output_dirs(ns)
            scenes = _load_scenes(ns)  # the cheap checks first: a mistyped path fails in a moment
            _check_plugin("roi_estimators", ns.roi_estimator, "--roi-estimator")
            _check_plugin("trackers", ns.tracker, "--tracker")
            demo = _load_demo(ns)
            geometry = [_scene_geometry(path, scene) for path, scene in zip(ns.scene, scenes)]
        return _predict(ns, ckpt, scenes, demo, geometry, out_dirs, times, t0, threads)
    finally:
        torch.set_num_threads(previous)


def _timings(times: Any, t0: float) -> dict[str, float]:
    """The record's ``timings_s``: every stage so far, the prediction stage's sum and the total."""
    import time

    out = times.rounded()
    out["prediction stage"] = round(times.total(PREDICTION_STAGES), 4)
    out["total"] = round(time.perf_counter() - t0, 4)
    return out


def _predict(ns: argparse.Namespace, ckpt: Path, scenes: list[Scene], demo: Any, geometry: list,
             out_dirs: list[Path], times: Any, t0: float, threads: int) -> int:
    from semcorr.model.checkpoint import load_predictor
    from semcorr.perception.cue import backbone_channels
    from semcorr.perception.pipeline import process_demonstration
    from semcorr.registry import create_backbone, create_part_matcher, create_roi_estimator, create_tracker
    from semcorr.timing import StageTimes, recording, stage

    import torch

    try:
        device = torch.device(ns.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    except RuntimeError as exc:
        raise InputError(f"--device {ns.device}: {exc}; give e.g. cpu or cuda") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device {ns.device}: no CUDA GPU is visible here; leave --device out or give cpu")
    with stage("model load"):
        module = load_predictor(ckpt, map_location=device)
    hp = module.hparams
    objects = hp.get("objects", "region")
    try:
        novel_roi = first_regions(objects, ns.novel_roi)
    except ValueError as exc:
        raise InputError(f"{ckpt}: {exc}") from None
    backbone_dim = backbone_channels(module.feature_dim, objects)  # a region cue's own channel is not a backbone's
    rounds = reestimate_rounds(backbone_dim > 0, ns.reestimate, objects)
    if backbone_dim and not hp.get("backbone"):
        raise CheckpointError(f"checkpoint {ckpt}: the model takes {backbone_dim}-dimensional features but the "
                              "checkpoint does not say which backbone made them (hparams.backbone); retrain with a "
                              "current semcorr")
    if backbone_dim:
        _check_plugin("backbones", hp["backbone"], f"checkpoint {ckpt}: its backbone")
    if novel_roi == "matcher":
        _check_plugin("part_matchers", ns.part_matcher, "--part-matcher")

    with stage("backbone load"):
        backbone = create_backbone(hp["backbone"], **(hp.get("backbone_kwargs") or {})) if backbone_dim else None
        if backbone is not None:
            backbone.to(device)
        matcher = create_part_matcher(ns.part_matcher) if novel_roi == "matcher" else None
        if matcher is not None:  # the demonstration's descriptors from the last process
            from semcorr.perception.features import FeatureCache

            matcher.use_descriptor_cache(FeatureCache())
    with stage("demo processing"):
        roi_estimator = create_roi_estimator(ns.roi_estimator, d_thres=ns.d_thres)
        try:
            roi = process_demonstration(demo, backbone, roi_estimator, create_tracker(ns.tracker))
        except SemcorrError:
            raise
        except ValueError as exc:  # the demonstration's data cannot be used (no table, objects never meet, …)
            raise InputError(f"--demo {ns.demo}: {exc}") from exc
    shared = times.stages.copy()  # paid once per command: repeated in every scene's record
    demo_features: tuple[np.ndarray, np.ndarray] | None = None
    for path, scene, geo, out in zip(ns.scene, scenes, geometry, out_dirs):
        scene_times = StageTimes()
        scene_times.stages.update(shared)
        with recording(scene_times):
            try:
                record, files, demo_features = _predict_one(ns, ckpt, module, objects, novel_roi, rounds, demo, roi,
                                                            backbone, roi_estimator, matcher, scene, geo, path,
                                                            demo_features)
            except (SemcorrError, ValueError) as exc:  # the scene cannot be used (segmentation, regions off the objects)
                raise InputError(f"--scene {path}: {exc}") from exc
            try:
                with stage("writing"):
                    for name, data in files.items():
                        atomic_write_bytes(out / name, data)
                record["timings_s"] = _timings(scene_times, t0)
                record["model_passes_s"] = [round(x, 4) for x in scene_times.each.get("model passes", [])]
                record["threads"], record["device"] = threads, str(module.device)
                atomic_write_text(out / "prediction.json", json.dumps(record, indent=2))  # last: its presence = complete
            except OSError as exc:  # a full disk, a folder made read-only meanwhile
                raise InputError(f"cannot write the predictions of --scene {path} into {out}: "
                                 f"{exc.strerror or exc}") from exc
        t = record["timings_s"]
        print(f"{scene.name}: {out / 'prediction.json'} (prediction {t['prediction stage']:.2f} s, "
              f"total {t['total']:.2f} s, {threads} thread{'s' if threads > 1 else ''})")
    return 0


def _predict_one(ns, ckpt, module, objects, novel_roi, rounds, demo, roi, backbone, roi_estimator, matcher,
                 scene, geo, path, demo_features) -> tuple[dict[str, Any], dict[str, bytes], Any]:
    """(prediction.json record, {file name: bytes}, the demo's object features for segmentation, computed
    on the first scene that needs them) of one scene; nothing is written here."""
    import cv2

    from semcorr.geometry import transform_points
    from semcorr.inference import (draw_prediction, prediction_record, reestimate_regions, refine_prediction, scene_up,
                                   transfer_regions, whole_object_regions)
    from semcorr.perception.pipeline import cloud_from_scene
    from semcorr.refine import RefineSettings
    from semcorr.registry import create_backbone
    from semcorr.timing import stage

    hp = module.hparams
    masks_from = "given"
    if geo is None:
        from semcorr.perception.pipeline import demo_clouds
        from semcorr.perception.segment import segment_scene

        with stage("segmentation"):
            seg_backbone = backbone if backbone is not None else create_backbone(DEFAULT_BACKBONE)
            if demo_features is None:
                whole_a, whole_b = demo_clouds(demo, seg_backbone)
                demo_features = (whole_a.features, whole_b.features)
            scene = segment_scene(scene, seg_backbone, *demo_features)
            masks_from = "plane_cluster"
            full_a = cloud_from_scene(scene, scene.mask_a, None)
            full_b = cloud_from_scene(scene, scene.mask_b, None)
            up = scene_up(scene)
    else:
        full_a, full_b, up = geo
    with stage("part matching"):
        if novel_roi == "whole":
            regions = whole_object_regions(scene)
        else:
            regions = transfer_regions(matcher, demo, roi, scene, up=up)
    prediction, _ = reestimate_regions(module, scene, regions, roi_estimator, backbone, rounds,
                                       clouds=(full_a, full_b), up=up, yaws=ns.yaws, max_points=ns.max_points)
    refinement: dict[str, Any] | None = None
    if ns.refine:
        with stage("refinement"):
            settings = RefineSettings() if ns.refine_contact_radius is None else \
                RefineSettings(contact_radius=ns.refine_contact_radius)
            refinement = {**refine_prediction(prediction, full_a.points, full_b.points, settings=settings).to_json(),
                          "contact_radius_m": settings.contact_radius}
    T = prediction.T_goal_from_observed
    with stage("picture"):
        picture = draw_prediction(scene, prediction, full_a.points, text=scene.name)
        ok, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 RGB image
        raise RuntimeError("cv2 failed to encode prediction.png")
    record = {
        "scene": str(path), "checkpoint": str(ckpt), "model": hp.get("model", "semcorr"),
        "backbone": hp.get("backbone"), "objects": objects, "object_masks": masks_from,
        **prediction_record(prediction, regions, refinement),
    }
    files = {"prediction.png": png.tobytes()}
    if ns.ply:
        moved = transform_points(T, full_a.points)
        files["manipulator_predicted.ply"] = _ply_bytes(moved, (255, 150, 0))
        files["manipulandum.ply"] = _ply_bytes(full_b.points, (0, 220, 255))
    return record, files, demo_features
