"""The one-shot Mug-Pour demo (``semcorr demo``): the whole method on generated objects.

1. generate a training mug pair and record one pouring demonstration (PyBullet, 640×480 RGB-D);
2. find its regions of interaction (``closest_contact``, eq 1–3, poses from the ``ground_truth`` tracker)
   and the table normal (world up); lift the backbone's features onto the points (``--no-model-features``:
   geometry only);
3. fit the cross-pose model on that single pair (every step: A turned and the whole scene yawed about the
   up direction, random shifts);
4. on a novel pair of *test-family* mugs, transfer the regions (part matcher on the backbone's features, or
   the oracle's regions with ``--novel-roi oracle``), predict the pouring pose (optionally re-estimating the
   regions at the predicted pose and predicting again, ``--reestimate N``), remove interpenetration
   (refinement), and run the pouring simulation;
5. write ``prediction.png`` / ``prediction.json`` / ``result.json`` in the run folder, print one line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.defaults import (DEFAULT_BACKBONE, DEFAULT_D_THRES, DEFAULT_MODEL, DEFAULT_ROI_ESTIMATOR, DEFAULT_TEST_YAWS,
                              DEFAULT_TRACKER, DEFAULT_VIEW_AUGMENT, DEFAULT_YAW_FRAME, OBJECTS, YAWS_HELP,
                              check_objects, check_yaw_frame, check_yaws, first_regions, reestimate_rounds)
from semcorr.paths import atomic_write_bytes, atomic_write_text


@dataclass
class OneShotConfig:
    """Settings of the one-shot demo. Lengths in metres."""

    backbone: str = DEFAULT_BACKBONE
    #: the backbone's keyword arguments (recorded in the model's hparams with its name)
    backbone_kwargs: dict = field(default_factory=dict)
    model: str = DEFAULT_MODEL
    roi_estimator: str = DEFAULT_ROI_ESTIMATOR
    d_thres: float = DEFAULT_D_THRES
    tracker: str = DEFAULT_TRACKER
    part_matcher: str = "affcorrs"
    #: feed the backbone's features to the cross-pose model (the paper's semantic input); False (default) = the
    #: model sees geometry only and the backbone serves the part matcher: measured far better on novel mugs
    #: (docs/demo.md)
    model_features: bool = False
    #: the W&B run of the fit: the command it is named after, and its group (None: the run folder's name)
    wandb_command: str = "demo"
    wandb_group: str | None = None
    #: which clouds the model is trained and run on: "region" (the regions of interaction, the paper's method)
    #: "whole" (the whole objects, as TAX-Pose does: no part matcher, no re-estimation) or "cue" (the whole
    #: objects with the regions as a per-point cue channel)
    objects: str = "region"
    #: first regions on the novel pair: "matcher", "oracle" or "whole" (the whole objects, narrowed by
    #: reestimate); None = "whole" for objects="whole", else "matcher"
    novel_roi: str | None = None
    steps: int = 1000
    batch_size: int = 8
    #: the CPU profile: a 128-wide model on 256 points per object trains 1000 steps in ~4 min on 2 cores;
    #: ``--paper-size`` (512 wide, 512 points, ~6.4 s/step on that CPU) is for GPUs
    num_points: int = 256
    model_kwargs: dict = field(default_factory=lambda: {"emb_dim": 128, "ff_dim": 256})
    lr: float = 1e-4
    #: training-time feature corruption (see CrossPoseDataset)
    feature_dropout: float = 0.0
    feature_noise: float = 0.0
    #: probability of the training-time view (back-face) augmentation per object (see CrossPoseDataset)
    view_augment: float = DEFAULT_VIEW_AUGMENT
    #: largest relative change of the whole scene's size in training (CrossPoseDataset.scale_augment; 0 = off)
    scale_augment: float = 0.0
    #: how the model's normalised frame is yawed (CrossPoseModule.yaw_frame): "none" or "layout"
    yaw_frame: str = DEFAULT_YAW_FRAME
    #: weights of the losses (CrossPoseModule lambda_disp / lambda_corr / lambda_cons, eq 12) that differ from
    #: the module's defaults; empty = the defaults
    loss_weights: dict = field(default_factory=dict)
    #: the model sees each object's descriptors projected onto their k principal directions on the training
    #: pairs (CrossPoseModule feature_pca; 0 = all of them)
    feature_pca: int = 0
    seed: int = 0
    setting: str = "upright"
    refine: bool = True
    #: rounds of re-estimating the novel regions at the predicted pose (semcorr.inference.reestimate_regions)
    #: None = the default for the model's input (semcorr.defaults.reestimate_rounds)
    reestimate: int | None = None
    #: test-time yaw augmentation of the prediction (CrossPoseModule.predict_transform; 1 = off)
    yaws: int = DEFAULT_TEST_YAWS

    def __post_init__(self) -> None:
        check_objects(self.objects, "OneShotConfig")
        check_yaws(self.yaws, "OneShotConfig.yaws")
        if self.novel_roi not in (None, "matcher", "oracle", "whole"):
            raise ValueError(f"novel_roi must be 'matcher', 'oracle' or 'whole', got {self.novel_roi!r}")
        first_regions(self.objects, self.novel_roi)  # a whole-object model with a region source: ValueError
        check_yaw_frame(self.yaw_frame, "OneShotConfig")

    @property
    def first_regions(self) -> str:
        """The resolved ``novel_roi`` (:func:`semcorr.defaults.first_regions`)."""
        return first_regions(self.objects, self.novel_roi)


def _log(message: str) -> None:
    print(f"[semcorr demo] {message}", file=sys.stderr, flush=True)


def oracle_regions(scene, roi_estimator) -> Any:
    """The true RoI masks of a simulated novel scene: ``roi_estimator`` applied to the motion from the
    observed pose to the oracle's interaction pose (``scene.meta``)."""
    from semcorr.inference import NovelRegions
    from semcorr.perception.pipeline import cloud_from_scene

    T_goal = observed_to_oracle_goal(scene)
    cloud_a = cloud_from_scene(scene, scene.mask_a, None)
    cloud_b = cloud_from_scene(scene, scene.mask_b, None)
    roi = roi_estimator.estimate(cloud_a, cloud_b, np.stack([np.eye(4), T_goal]), scene.frame.depth.shape)
    return NovelRegions(roi.mask_a & scene.mask_a, roi.mask_b & scene.mask_b, source="oracle")


def observed_to_oracle_goal(scene) -> np.ndarray:
    """(4, 4) camera-frame motion from the manipulator's observed pose to the oracle interaction pose."""
    T_wc = np.asarray(scene.meta["T_world_from_camera"], float)
    T_w_obs = np.asarray(scene.meta["T_world_from_a"], float)
    T_w_goal = np.asarray(scene.meta["T_world_from_a_goal"], float)
    return np.linalg.inv(T_wc) @ T_w_goal @ np.linalg.inv(T_w_obs) @ T_wc


def scene_goal_world(scene, T_goal_from_observed: np.ndarray) -> np.ndarray:
    """(4, 4) T_world_from_a at the goal: the manipulator's observed pose moved by the camera-frame motion."""
    T_wc = np.asarray(scene.meta["T_world_from_camera"], float)
    T_w_obs = np.asarray(scene.meta["T_world_from_a"], float)
    return T_wc @ T_goal_from_observed @ np.linalg.inv(T_wc) @ T_w_obs


def pose_diagnostics(scene_or_demo, T_goal_from_observed: np.ndarray | None = None, asset_cache=None) -> dict:
    """Task geometry of a simulated scene's prediction, for failure analysis: Mug-Pour, where the moved
    manipulator's mouth and tilt end up against the oracle's (:func:`semcorr.sim.oracle.pour_pose_error`);
    Mug-Rack, how the camera sees the mug's handle (:func:`semcorr.sim.oracle.handle_view_deg`, which needs
    no prediction: pass None) and, with a prediction, about which of the mug's axes it is turned from the
    oracle's pose (:func:`semcorr.sim.oracle.rack_pose_error_axes`)."""
    from semcorr.sim import asset_from_meta
    from semcorr.sim.oracle import handle_view_deg, pour_pose_error, rack_pose_error_axes

    meta = scene_or_demo.meta
    mug = asset_from_meta(meta["asset_a"], asset_cache)
    if mug.geometry is None or (meta["task"] == "rack" and mug.geometry.handle_center is None):
        return {}  # a user object without mug geometry: nothing to measure
    if meta["task"] == "rack":
        out = {"handle_view_deg": handle_view_deg(mug, np.asarray(meta["T_world_from_a"], float),
                                                  np.asarray(meta["T_world_from_camera"], float))}
        if T_goal_from_observed is not None:
            out.update(rack_pose_error_axes(mug, scene_goal_world(scene_or_demo, T_goal_from_observed),
                                            np.asarray(meta["T_world_from_a_goal"], float)))
        return out
    if T_goal_from_observed is None:
        raise ValueError("pose_diagnostics: a Mug-Pour scene needs the predicted T_goal_from_observed")
    return pour_pose_error(mug, scene_goal_world(scene_or_demo, T_goal_from_observed),
                           np.asarray(meta["T_world_from_a_goal"], float))


def model_prediction_kwargs(model: str) -> tuple[str, ...]:
    """The keyword arguments of the registered cross-pose model ``model`` that do not change its training
    (``CrossPoseModel.prediction_kwargs``; loads its class only)."""
    return tuple(model_prediction_defaults(model))


def model_prediction_defaults(model: str) -> dict[str, Any]:
    """The defaults (its ``__init__``'s) of every prediction-only keyword argument of the registered cross-pose model
    ``model`` (:func:`model_prediction_kwargs`): what a reused checkpoint is set to for those a run does not name,
    whatever it was trained with."""
    import inspect

    from semcorr.registry import MODELS

    cls = MODELS.load(model)
    params = inspect.signature(cls.__init__).parameters
    return {k: params[k].default for k in getattr(cls, "prediction_kwargs", ())}


def model_is_se3_equivariant(model: str) -> bool:
    """Whether the registered cross-pose model ``model`` declares ``se3_equivariant`` (loads its class only)."""
    from semcorr.registry import MODELS

    return bool(getattr(MODELS.load(model), "se3_equivariant", False))


def training_rotations(model: str, setting: str) -> tuple[str, str]:
    """(``rotation``, ``scene_rotation``) of :class:`~semcorr.model.data.CrossPoseDataModule` for ``model`` in
    ``setting``: A turned as the setting's objects are and the scene yawed, or ``("none", "none")`` for a model
    that is ``se3_equivariant`` (every turned copy of a sample gives it the same loss)."""
    return ("none", "none") if model_is_se3_equivariant(model) else (setting, "upright")


def fit_pairs(pairs, cfg: OneShotConfig, run_dir: Path, logger=None, progress_lines: bool = False):
    """Train a ``CrossPoseModule`` on ``pairs`` for ``cfg.steps`` steps; returns (module, checkpoint path).
    ``logger``: the Lightning logger of the fit (default: a W&B offline run of its own in ``run_dir``).
    ``progress_lines``: when stdout is not a terminal (a log file, CI), a line every 5 % of the steps instead of
    the progress bar (:class:`semcorr.model.callbacks.ProgressLines`)."""
    import lightning as L
    from lightning.pytorch.loggers import WandbLogger

    from semcorr.model.data import CrossPoseDataModule
    from semcorr.model.module import CrossPoseModule

    # augmentation: A turned like the setting's objects (upright: yaw only), the scene yawed about the table
    # normal, so one demonstration covers every yaw of the pair and of the camera; a model that follows
    # rotations by construction needs neither
    rotation, scene_rotation = training_rotations(cfg.model, cfg.setting)
    data = CrossPoseDataModule(num_points=cfg.num_points, batch_size=cfg.batch_size, steps=cfg.steps, seed=cfg.seed,
                               rotation=rotation, scene_rotation=scene_rotation,
                               feature_dropout=cfg.feature_dropout, feature_noise=cfg.feature_noise,
                               view_augment=cfg.view_augment, scale_augment=cfg.scale_augment)
    data.add_pairs(pairs)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = CrossPoseModule(model=cfg.model, model_kwargs=cfg.model_kwargs, feature_dim=data.feature_dim, lr=cfg.lr,
                             backbone=cfg.backbone if cfg.model_features else None,
                             backbone_kwargs=dict(cfg.backbone_kwargs) if cfg.model_features and cfg.backbone_kwargs
                             else None, objects=cfg.objects,
                             yaw_frame=cfg.yaw_frame, feature_pca=cfg.feature_pca if cfg.model_features else 0,
                             **cfg.loss_weights)
    from semcorr.wandb_run import PROJECT, wandb_dirs, wandb_logger_kwargs

    run_dir.mkdir(parents=True, exist_ok=True)  # before W&B starts: it looks for the code's git commit from there
    with wandb_dirs(run_dir):  # W&B keeps every file of its own run folder's run in it
        if logger is None:
            backbone = cfg.backbone if cfg.model_features else None
            logger = WandbLogger(offline=True, save_dir=str(run_dir), project=PROJECT,
                                 **wandb_logger_kwargs(cfg.wandb_command, cfg.model, backbone, cfg.objects, run_dir,
                                                       group=cfg.wandb_group))
        lines = progress_lines and not sys.stdout.isatty()
        if lines:
            from semcorr.model.callbacks import ProgressLines
        trainer = L.Trainer(
            max_steps=cfg.steps, max_epochs=1, default_root_dir=str(run_dir), logger=logger,
            enable_checkpointing=False, log_every_n_steps=10, accelerator="auto", devices=1,
            **({"enable_progress_bar": False, "callbacks": [ProgressLines()]} if lines else {}),
        )
        trainer.fit(module, datamodule=data)
    ckpt = run_dir / "model.ckpt"
    partial = run_dir / ".model.ckpt.partial"  # renamed into place whole: a reader never sees half a checkpoint
    trainer.save_checkpoint(partial, weights_only=False)  # the full checkpoint, as Lightning writes by default
    os.replace(partial, ckpt)
    return module, ckpt


def run(cfg: OneShotConfig, run_dir: Path) -> dict[str, Any]:
    import cv2

    from semcorr.inference import (draw_prediction, prediction_record, reestimate_regions, refine_prediction, scene_up,
                                   transfer_regions, whole_object_regions)
    from semcorr.model.demo_data import training_pair
    from semcorr.perception.io import save_demonstration, save_scene
    from semcorr.perception.pipeline import cloud_from_scene, process_demonstration
    from semcorr.registry import create_backbone, create_part_matcher, create_roi_estimator, create_task, create_tracker
    from semcorr.sim import DemoConfig, generate_mugs, make_pour_demo, make_pour_scene

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    run_dir.mkdir(parents=True, exist_ok=True)

    def lap(name: str, t0: float) -> None:
        timings[name] = round(time.perf_counter() - t0, 2)
        _log(f"{name}: {timings[name]:.1f} s")

    t0 = time.perf_counter()
    train_mugs = generate_mugs("train", 2, seed=cfg.seed)
    test_mugs = generate_mugs("test", 2, seed=cfg.seed)
    sim_cfg = DemoConfig(setting=cfg.setting, render_trajectory=False)
    demo = make_pour_demo(train_mugs[0], train_mugs[1], seed=cfg.seed, config=sim_cfg)
    scene = make_pour_scene(test_mugs[0], test_mugs[1], seed=cfg.seed + 1000, config=sim_cfg)
    save_demonstration(demo, run_dir / "demo")
    save_scene(scene, run_dir / "scene")
    lap("simulate demo + novel scene", t0)

    t0 = time.perf_counter()
    backbone = create_backbone(cfg.backbone, **cfg.backbone_kwargs) if cfg.model_features else None
    roi_estimator = create_roi_estimator(cfg.roi_estimator, d_thres=cfg.d_thres)
    roi = process_demonstration(demo, backbone, roi_estimator, create_tracker(cfg.tracker))
    pair = training_pair(demo, roi, cfg.objects, backbone,
                         {"source": str(run_dir / "demo"), "backbone": cfg.backbone if backbone else None})
    what = {"whole": "whole objects", "cue": "whole objects with the region cue"}.get(cfg.objects,
                                                                                     "region of interaction")
    what += f" + {cfg.backbone} features" if backbone else " (geometry only)"
    lap(f"{what} ({len(pair.points_a)} + {len(pair.points_b)} points)", t0)

    t0 = time.perf_counter()
    module, ckpt = fit_pairs([pair], cfg, run_dir, progress_lines=True)
    lap(f"fit {cfg.model} ({cfg.steps} steps)", t0)

    t0 = time.perf_counter()
    up = scene_up(scene)
    if cfg.first_regions == "oracle":
        regions = oracle_regions(scene, roi_estimator)
    elif cfg.first_regions == "whole":
        regions = whole_object_regions(scene)
    else:
        matcher = create_part_matcher(cfg.part_matcher)
        regions = transfer_regions(matcher, demo, roi, scene, up=up)
    full_a, full_b = cloud_from_scene(scene, scene.mask_a, None), cloud_from_scene(scene, scene.mask_b, None)
    rounds = reestimate_rounds(cfg.model_features, cfg.reestimate, cfg.objects)
    prediction, _ = reestimate_regions(module, scene, regions, roi_estimator, backbone, rounds,
                                       clouds=(full_a, full_b), up=up, yaws=cfg.yaws)
    refinement = None
    if cfg.refine:
        refinement = refine_prediction(prediction, full_a.points, full_b.points).to_json()
    lap(f"regions ({regions.source}) + predict{f' at {cfg.yaws} yaws' if cfg.yaws > 1 else ''}"
        f"{f' + {rounds} re-estimation rounds' if rounds else ''}"
        f"{' + refine' if cfg.refine else ''}", t0)

    t0 = time.perf_counter()
    task = create_task("mug-pour")  # its physical check: the fraction of balls poured
    result = task.evaluate(scene, prediction.T_goal_from_observed)
    oracle = task.evaluate(scene, observed_to_oracle_goal(scene))
    lap("pouring simulation", t0)

    line = (f"one-shot Mug-Pour on novel mugs: {100 * result.success:.0f}% of balls poured "
            f"(oracle pose {100 * oracle.success:.0f}%{', collision' if result.collision else ''})")
    picture = draw_prediction(scene, prediction, full_a.points, text=f"poured {100 * result.success:.0f}%")
    ok, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    atomic_write_bytes(run_dir / "prediction.png", png.tobytes())
    atomic_write_text(run_dir / "prediction.json",
                      json.dumps(prediction_record(prediction, regions, refinement), indent=2))
    summary = {
        "task": "mug-pour", "success": result.success, "collision": bool(result.collision),
        "model_input": f"geometry + {cfg.backbone} features" if cfg.model_features else "geometry",
        "objects": cfg.objects,
        "reestimate_rounds": rounds,
        "oracle_success": oracle.success, "config": asdict(cfg), "checkpoint": str(ckpt),
        "timings_s": timings, "seconds": round(time.perf_counter() - t_start, 1), "result": line,
    }
    atomic_write_text(run_dir / "result.json", json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    defaults = OneShotConfig()
    parser = argparse.ArgumentParser(prog="semcorr demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--run_dir", default=None, help="output folder (default runs/demo-<timestamp>)")
    parser.add_argument("--plugin", "--backbone", dest="backbone", default=defaults.backbone,
                        help=f"feature backbone (default {defaults.backbone})")
    parser.add_argument("--model", default=defaults.model, help="cross-pose model plugin")
    parser.add_argument("--part-matcher", default=defaults.part_matcher, help="part matcher plugin")
    parser.add_argument("--model-features", action=argparse.BooleanOptionalAction,
                        default=defaults.model_features,
                        help="feed the backbone's features to the cross-pose model, as the paper does (default "
                             "off: the model sees geometry only and the backbone drives the part matcher; "
                             "measured better on novel mugs)")
    parser.add_argument("--objects", choices=OBJECTS, default=defaults.objects,
                        help="train and predict on the regions of interaction (default, the paper's method), on "
                             "the whole objects (as TAX-Pose does: no part matcher, no re-estimation), or on the "
                             "whole objects with the regions as a per-point cue (cue)")
    parser.add_argument("--novel-roi", choices=("matcher", "oracle", "whole"), default=defaults.novel_roi,
                        help="regions on the novel pair: transferred by the part matcher (default), the oracle's, "
                             "or the whole objects (narrowed by --reestimate N); not with --objects whole")
    parser.add_argument("--steps", type=int, default=defaults.steps, help="training steps (paper: 1000)")
    parser.add_argument("--d-thres", type=float, default=defaults.d_thres, help="contact threshold, metres")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--paper-size", action="store_true",
                        help="the paper's model size (512 wide) on 512 points: for GPUs (~1.8 h of training on 2 CPU cores)")
    parser.add_argument("--reestimate", type=int, default=None, metavar="N",
                        help="rounds of re-estimating the novel regions at the predicted pose (0 = none; default "
                             "4 for a geometry-only model, 0 with --model-features)")
    parser.add_argument("--view-augment", type=float, default=defaults.view_augment, metavar="P",
                        help="probability of the training-time view augmentation per object (0 = off; "
                             f"default {defaults.view_augment})")
    parser.add_argument("--refine", action=argparse.BooleanOptionalAction, default=defaults.refine,
                        help="collision-free refinement of the predicted pose (default on)")
    parser.add_argument("--yaws", type=int, default=defaults.yaws, metavar="K", help=YAWS_HELP)
    ns = parser.parse_args(argv)
    if ns.steps < 1:
        parser.error(f"--steps must be >= 1, got {ns.steps}")
    if ns.reestimate is not None and ns.reestimate < 0:
        parser.error(f"--reestimate must be >= 0, got {ns.reestimate}")
    if not 0.0 <= ns.view_augment <= 1.0:
        parser.error(f"--view-augment must be a probability in [0, 1], got {ns.view_augment}")
    try:
        check_yaws(ns.yaws, "--yaws")
    except ValueError as exc:
        parser.error(str(exc))
    try:
        cfg = OneShotConfig(backbone=ns.backbone, model=ns.model, part_matcher=ns.part_matcher,
                            novel_roi=ns.novel_roi, objects=ns.objects, steps=ns.steps, d_thres=ns.d_thres,
                            seed=ns.seed, refine=ns.refine, reestimate=ns.reestimate,
                            model_features=ns.model_features, view_augment=ns.view_augment, yaws=ns.yaws)
    except ValueError as exc:  # e.g. --objects whole with --novel-roi oracle
        parser.error(str(exc))
    if ns.paper_size:
        cfg.model_kwargs, cfg.num_points = {}, 512
    run_dir = Path(ns.run_dir or Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}")
    summary = run(cfg, run_dir)
    print(summary["result"])
    print(f"picture: {run_dir / 'prediction.png'}   details: {run_dir / 'result.json'}")
    return 0
