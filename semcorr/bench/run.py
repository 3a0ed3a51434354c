"""One (method, shots, seed) of ``semcorr bench TASK``: train (or reuse the checkpoint), predict every test pair
as ``semcorr predict`` does, let the task's simulator judge each prediction; and the oracle pose's success."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.config import train_indices
from semcorr.bench.methods import METHODS
from semcorr.bench.oneshot import OneShotConfig, fit_pairs, model_prediction_defaults, observed_to_oracle_goal
from semcorr.bench.workspace import Workspace
from semcorr.paths import atomic_write_bytes, atomic_write_text


def progress_display():
    """The bench's live progress bars (rich, on stderr)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=Console(stderr=True), transient=False)


def fit_config(ws: Workspace, method: str, seed: int, model_kwargs: dict[str, Any]) -> OneShotConfig:
    """How the run's ``method`` model of seed ``seed`` is trained (``model_kwargs``: its model's arguments): the
    run's shared training settings, and the feature settings only where the method has features."""
    cfg, p, m = ws.cfg, ws.cfg.profile, METHODS[method]
    return OneShotConfig(backbone=p.model_backbone()[0] if m.features else None,
                         backbone_kwargs=p.model_backbone()[1] if m.features else {},
                         model_features=m.features, model=m.model,
                         steps=p.steps, batch_size=p.batch_size, num_points=p.num_points, lr=p.lr,
                         model_kwargs=model_kwargs, seed=seed, setting=cfg.setting,
                         view_augment=p.view_augment, scale_augment=p.scale_augment, objects=m.objects,
                         yaw_frame=p.yaw_frame, loss_weights=dict(p.loss_weights),
                         feature_pca=p.feature_pca if m.features else 0,
                         feature_noise=p.feature_noise if m.features else 0.0,
                         feature_dropout=p.feature_dropout if m.features else 0.0,
                         wandb_command=f"bench {cfg.task}", wandb_group=f"bench-{ws.out.resolve().name}")


def run_one(ws: Workspace, method: str, shots: int, seed: int, progress, run_dir: Path,
            trained: dict[str, Any] | None = None, module=None, logger=None) -> dict[str, Any]:
    """Train ``method`` on ``shots`` pairs of seed ``seed`` and evaluate it on the test pairs. ``trained``: the
    record of an earlier run of the same model (same :meth:`BenchConfig.train_key`) whose checkpoint
    ``run_dir/model.ckpt`` is used instead of training again: ``module``, that checkpoint loaded (loaded here
    when None; :class:`CheckpointError` when it cannot be). ``logger``: the fit's Lightning logger (default: a W&B
    offline run of its own in ``run_dir``, finished after the fit)."""
    import cv2

    from semcorr.inference import draw_prediction, refine_prediction

    cfg, m = ws.cfg, METHODS[method]
    t0 = time.perf_counter()
    chosen = train_indices(len(ws.train_pool), shots, seed)

    def own_pairs():  # the training pairs (memoised by the Workspace; built only when needed)
        return [ws.pair(i, m.features, m.objects) for i in chosen]

    train_kwargs, run_prediction_kwargs = cfg.model_kwargs(method)
    if trained is not None:  # the training pairs are not built again: only their names are recorded
        module = module if module is not None else load_checkpoint(run_dir / "model.ckpt")
        t_train, pair_names = float(trained["train_seconds"]), trained["train_pair_names"]
        # a record's fit holds only where the checkpoint predicts as it did then
        train_fit = None if set_for_prediction(ws, method, module, own_pairs) else trained.get("train_fit")
    else:
        pairs = own_pairs()
        pair_names = [pair.meta["source"] for pair in pairs]
        one = fit_config(ws, method, seed, {**train_kwargs, **run_prediction_kwargs})
        t_train = time.perf_counter()
        module, _ = fit_pairs(pairs, one, run_dir, logger=logger)
        t_train = time.perf_counter() - t_train
        if logger is None:
            import wandb

            wandb.finish()  # the next fit gets its own offline run in its own folder
        train_fit = None
    if train_fit is None:  # a fresh fit, or a record written before the fit was measured
        train_fit = training_fit(module, own_pairs())
    yaws = cfg.yaws_for(method)
    task_fields = ws.task.training_details(module, own_pairs, lambda: [ws.demo(i) for i in chosen], yaws, trained)
    backbone = ws.backbone() if m.features else None
    per_pair, errors, details = [], {}, []
    test = cfg.test_indices()
    refine_settings = cfg.refine_settings() if cfg.refine else None
    bar = progress.add_task(f"  {method} {shots}-shot seed {seed}: test pairs", total=len(test))
    for n, j in enumerate(test):
        scene = ws.scene(j)
        try:
            pred, rounds, (full_a, full_b) = predict_scene(ws, method, module, chosen[0], j, backbone)
        except ValueError as exc:  # e.g. the matcher found no region: counts as a failure
            per_pair.append(0.0)
            errors[scene.name] = str(exc)
            progress.advance(bar)
            continue
        detail = {"scene": scene.name, "reestimation": rounds,
                  **pose_error(pred.T_goal_from_observed, observed_to_oracle_goal(scene), full_a.points)}
        if cfg.refine:
            ref = refine_prediction(pred, full_a.points, full_b.points, settings=refine_settings)
            detail["refine_mm"] = round(1000 * ref.distance, 1)
            detail["refine_resolved"] = bool(ref.resolved)
        result = ws.evaluate(j, pred.T_goal_from_observed)
        success = float(result.success)
        per_pair.append(success)
        details.append({**detail, **ws.task.prediction_details(scene, pred.T_goal_from_observed),
                        **result.outcome(), "success": success})
        if seed == 0 and n < cfg.n_pictures:
            picture = draw_prediction(scene, pred, full_a.points, text=f"{method} {shots}-shot: {100 * success:.0f}%")
            _, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
            atomic_write_bytes(ws.out / "pictures" / method / f"shots{shots}_{scene.name}.png", png.tobytes())
        progress.advance(bar)
    progress.remove_task(bar)
    return {
        "method": method, "shots": shots, "seed": seed, "train_pairs": chosen,
        "train_pair_names": pair_names,
        "test_pairs": test, "per_pair": per_pair, "success": float(np.mean(per_pair)), "errors": errors,
        "details": details, "train_fit": train_fit, **task_fields,
        "train_seconds": round(t_train, 2), "seconds": round(time.perf_counter() - t0, 2),
    }


def set_for_prediction(ws: Workspace, method: str, module, pairs) -> dict[str, Any]:
    """A reused checkpoint's ``module`` set to predict as this run's arguments say (its model's prediction-only
    arguments, those the run does not name at the model's defaults, whatever the checkpoint was trained with), its
    training pairs observed again (``pairs()``: built only when there are any); returns those arguments."""
    kwargs = {**model_prediction_defaults(METHODS[method].model), **ws.cfg.model_kwargs(method)[1]}
    if kwargs:
        module.model.set_prediction_kwargs(**kwargs)
        module.observe_pairs(pairs())
    return kwargs


def predict_scene(ws: Workspace, method: str, module, demo_index: int, j: int, backbone=None):
    """``method``'s prediction of test scene ``j`` as the bench makes it, before refinement: its regions (from
    demonstration ``demo_index`` where they are transferred), the run's test-time yaws, re-estimation rounds and
    ``--max-points``; returns (the ``Prediction``, the re-estimation rounds, the scene's full clouds (A, B)).
    ``backbone``: the feature backbone of a method that uses features."""
    from semcorr.inference import reestimate_regions

    cfg = ws.cfg
    full_a, full_b = ws.full_clouds(j)
    pred, rounds = reestimate_regions(module, ws.scene(j), ws.regions(demo_index, j, cfg.region_source(method)),
                                      ws.roi_estimator, backbone, cfg.rounds(method),
                                      feature_cache_dir=ws.feature_cache, clouds=(full_a, full_b), up=ws.up(j),
                                      yaws=cfg.yaws_for(method), max_points=cfg.max_points)
    return pred, rounds, (full_a, full_b)


def training_fit(module, pairs) -> list[dict[str, float]]:
    """How well a trained ``CrossPoseModule`` fits its own training pairs as given (no augmentation, no
    test-time yaws): :func:`pose_error` of its prediction on each pair against the demonstrated motion.
    Errors near the test errors mean the model under-fits (too few steps for the pairs or for the
    augmentation), not that it fails to transfer."""
    fit = []
    for pair in pairs:
        T = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b, up=pair.up, yaws=1)
        fit.append(pose_error(T, pair.T_goal_from_start, pair.points_a))
    return fit


def pose_error(T_pred: np.ndarray, T_oracle: np.ndarray, points_a: np.ndarray) -> dict[str, float]:
    """Distance of a predicted goal motion from the oracle's (both (4, 4), camera frame) before any
    refinement, as ``CrossPoseModule.pose_errors`` measures it: rotation angle (deg) and distance (mm)
    between A's observed centroid ((N, 3) metres) moved by each."""
    import torch

    from semcorr.model.module import CrossPoseModule

    rot, trans = CrossPoseModule.pose_errors(*(torch.as_tensor(np.asarray(x, np.float64))[None]
                                              for x in (T_pred, T_oracle, points_a)))
    return {"rot_err_deg": round(float(rot[0]), 2), "trans_err_mm": round(float(trans[0]), 1)}


def oracle_success(ws: Workspace) -> dict[str, Any]:
    """Mean success of the oracle interaction pose on the test pairs (cached under OUT/cache)."""
    key = {"task": ws.cfg.task, "setting": ws.cfg.setting, "test_pairs": ws.cfg.test_indices(),
           "n_mugs": ws.cfg.profile.n_objects, **ws.cfg.task_key()}
    path = ws.out / "cache" / "oracle.json"
    with contextlib.suppress(OSError, UnicodeDecodeError, ValueError, TypeError, KeyError):  # no usable cache
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            return cached["result"]
    per_pair = [ws.score(j, observed_to_oracle_goal(ws.scene(j))) for j in ws.cfg.test_indices()]
    result = {"mean": float(np.mean(per_pair)), "per_pair": per_pair}
    atomic_write_text(path, json.dumps({"key": key, "result": result}, indent=1))
    return result


def load_checkpoint(path: Path):
    """The ``CrossPoseModule`` saved at ``path``; :class:`~semcorr.errors.CheckpointError` naming the file when it
    cannot be used (missing, truncated, not a checkpoint of this model: :func:`semcorr.model.checkpoint.load_module`)."""
    from semcorr.model.checkpoint import load_module

    return load_module(path, map_location="cpu")
