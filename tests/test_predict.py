"""`semcorr predict` end to end on a simulated demonstration and a novel scene (in-process)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from semcorr.cli import main


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import lightning as L

    from semcorr.model.demo_data import pair_from_roi
    from semcorr.model.data import CrossPoseDataModule
    from semcorr.model.module import CrossPoseModule
    from semcorr.perception.io import save_demonstration, save_scene
    from semcorr.perception.pipeline import process_demonstration
    from semcorr.registry import create_backbone, create_roi_estimator, create_tracker
    from semcorr.sim import DemoConfig, generate_mugs, make_pour_demo, make_pour_scene

    root = tmp_path_factory.mktemp("predict")
    cfg = DemoConfig(render_trajectory=False)
    train, test = generate_mugs("train", 2, cache_dir=root / "assets"), generate_mugs("test", 2, cache_dir=root / "assets")
    demo = make_pour_demo(train[0], train[1], seed=0, config=cfg)
    scene = make_pour_scene(test[0], test[1], seed=5, config=cfg)
    save_demonstration(demo, root / "demo")
    save_scene(scene, root / "scene")
    save_scene(type(scene)(scene.frame, scene.intrinsics, None, None, "unmasked", scene.meta), root / "unmasked")
    roi = process_demonstration(demo, create_backbone("tiny_test"), create_roi_estimator("closest_contact"),
                                create_tracker("ground_truth"), feature_cache_dir=root / "features")
    data = CrossPoseDataModule(num_points=64, batch_size=2, steps=2, val_transforms=1)
    data.add_pairs([pair_from_roi(roi, {"source": "test"})])
    module = CrossPoseModule(model_kwargs={"emb_dim": 32, "ff_dim": 32}, feature_dim=data.feature_dim,
                             backbone="tiny_test")
    trainer = L.Trainer(max_steps=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        default_root_dir=root, enable_model_summary=False)
    trainer.fit(module, datamodule=data)
    trainer.save_checkpoint(root / "model.ckpt")
    return root


@pytest.mark.slow
def test_predict_writes_json_png_and_ply(trained, capsys):
    out = trained / "out"
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"),
               "--scene", str(trained / "scene"), "--out", str(out), "--part-matcher", "nearest_neighbor", "--ply"])
    assert rc == 0
    record = json.loads((out / "scene" / "prediction.json").read_text())
    T = np.asarray(record["T_goal_from_observed"])
    assert T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5)
    assert np.linalg.det(T[:3, :3]) > 0.99 and np.allclose(T[3], [0, 0, 0, 1])
    assert record["backbone"] == "tiny_test" and record["regions"]["source"] == "nearest_neighbor"
    assert record["roi_points"]["manipulator"] > 0 and record["refinement"] is not None
    import cv2

    picture = cv2.imread(str(out / "scene" / "prediction.png"))
    assert picture is not None and picture.shape == (480, 640, 3)
    assert (out / "scene" / "manipulator_predicted.ply").read_text().startswith("ply\n")
    assert record["object_masks"] == "given"


@pytest.mark.slow
def test_predict_with_the_3d_registration_matcher(trained):
    """A needs_depth matcher gets the demo's and the scene's depth: its regions lie on the objects, and the
    manipulator's is a part of it, not the whole mug."""
    from semcorr.perception.io import load_scene

    out = trained / "out_registration"
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"),
               "--scene", str(trained / "scene"), "--out", str(out), "--part-matcher", "registration",
               "--reestimate", "0", "--yaws", "2"])
    assert rc == 0
    record = json.loads((out / "scene" / "prediction.json").read_text())
    assert record["test_yaws"] == 2
    assert record["regions"]["source"] == "registration" and 0.0 < record["regions"]["score_manipulator"] <= 1.0
    scene = load_scene(trained / "scene")
    assert 0 < record["roi_points"]["manipulator"] < 0.6 * int(scene.mask_a.sum())


@pytest.mark.slow
def test_predict_from_the_whole_objects_narrows_them_by_reestimation(trained):
    """--novel-roi whole needs no part matcher: the first regions are the object masks, and each
    re-estimation round replaces them by the predicted contact regions (smaller, inside the objects)."""
    from semcorr.inference import whole_object_regions
    from semcorr.perception.io import load_scene

    out = trained / "out_whole"
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"),
               "--scene", str(trained / "scene"), "--out", str(out), "--novel-roi", "whole", "--reestimate", "1",
               "--part-matcher", "no_such_matcher"])  # never created when the regions are the whole objects
    assert rc == 0
    record = json.loads((out / "scene" / "prediction.json").read_text())
    scene = load_scene(trained / "scene")
    whole = whole_object_regions(scene)
    assert whole.source == "whole" and (whole.mask_a == scene.mask_a).all()
    rounds = record["reestimation"]
    assert len(rounds) == 1 and 0.0 <= rounds[0]["iou_a"] <= 1.0
    if rounds[0]["points_a"] >= 32 <= rounds[0]["points_b"]:
        assert record["regions"]["source"] == "whole+reestimated"
        assert record["roi_points"]["manipulator"] < int(scene.mask_a.sum())
    with pytest.raises(ValueError, match="object masks are needed"):
        whole_object_regions(replace(scene, mask_a=None))


@pytest.mark.slow
def test_predict_segments_a_scene_without_masks(trained):
    out = trained / "out_unmasked"
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"),
               "--scene", str(trained / "unmasked"), "--out", str(out), "--part-matcher", "affcorrs"])
    assert rc == 0
    record = json.loads((out / "unmasked" / "prediction.json").read_text())
    assert record["object_masks"] == "plane_cluster"
    assert record["roi_points"]["manipulator"] > 0 and record["roi_points"]["manipulandum"] > 0


def test_predict_missing_checkpoint_is_a_clear_error(tmp_path, capsys):
    rc = main(["predict", "--ckpt", str(tmp_path / "nope.ckpt"), "--demo", "d", "--scene", "s"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "nope.ckpt: no such file" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_predict_bad_yaws_is_a_clear_error(trained, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"),
               "--scene", str(trained / "scene"), "--out", str(out), "--yaws", "0"])
    assert rc != 0
    assert "--yaws must be an integer >= 1" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_predict_bad_scene_writes_nothing(trained, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"),
               "--scene", str(trained / "scene"), str(tmp_path / "missing_scene"), "--out", str(out)])
    assert rc == 2
    assert "missing_scene" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_fit_on_a_demonstration_directory_with_the_plugin_shorthand(trained, tmp_path):
    from semcorr.model.module import CrossPoseModule

    run = tmp_path / "run"
    rc = main(["fit", "--config", str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs" / "fit.yaml"),
               "--plugin", "tiny_test", "--data.demos", f"[{trained / 'demo'}]", "--data.steps", "2",
               "--data.num_points", "32", "--data.batch_size", "2", "--data.val_transforms", "1",
               "--data.feature_cache_dir", str(tmp_path / "features"),
               "--model.model_kwargs", "{emb_dim: 16, ff_dim: 16}", "--trainer.logger", "false",
               "--trainer.enable_progress_bar", "false", "--run_dir", str(run)])
    assert rc == 0
    module = CrossPoseModule.load_from_checkpoint(next(run.rglob("*.ckpt")), map_location="cpu")
    assert module.hparams.backbone == "tiny_test" and module.feature_dim == 16
    assert list((tmp_path / "features").rglob("*")), "features were not cached"


def test_reestimate_regions_rounds_and_bad_input(tmp_path):
    """Re-estimation runs the requested rounds (fewer only when the prediction leaves the objects apart),
    each re-estimated region lies inside its object, the overlaps are IoUs, and the last prediction is
    made from the re-estimated regions."""
    from semcorr.bench.oneshot import oracle_regions
    from semcorr.inference import reestimate_regions
    from semcorr.model.module import CrossPoseModule
    from semcorr.registry import create_roi_estimator
    from semcorr.sim import generate_mugs, make_pour_scene
    from semcorr.sim.demos import DemoConfig

    mugs = generate_mugs("test", 2, 0, tmp_path / "assets", decompose=False)
    scene = make_pour_scene(mugs[0], mugs[1], seed=3, config=DemoConfig(render_trajectory=False))
    estimator = create_roi_estimator("closest_contact", d_thres=0.03)
    regions = oracle_regions(scene, estimator)
    torch.manual_seed(0)
    module = CrossPoseModule(model_kwargs={"emb_dim": 32, "ff_dim": 64}, feature_dim=0)
    pred0, rounds0 = reestimate_regions(module, scene, regions, estimator, None, iterations=0)
    assert rounds0 == [] and pred0.regions is regions
    from semcorr.defaults import DEFAULT_TEST_YAWS

    assert pred0.info["yaws"] == DEFAULT_TEST_YAWS  # the project's test-time augmentation unless told
    plain, _ = reestimate_regions(module, scene, regions, estimator, None, iterations=0, yaws=1)
    assert plain.info["yaws"] == 1
    if DEFAULT_TEST_YAWS > 1:
        assert np.abs(plain.T_goal_from_observed - pred0.T_goal_from_observed).max() > 1e-6
    pred, rounds = reestimate_regions(module, scene, regions, estimator, None, iterations=2)
    assert 1 <= len(rounds) <= 2 and pred.info["reestimation"] == rounds
    for r in rounds:
        assert 0.0 <= r["iou_a"] <= 1.0 and 0.0 <= r["iou_b"] <= 1.0
    if len(rounds) == 2 or rounds[-1]["points_a"] >= 32 <= rounds[-1]["points_b"]:
        assert pred.regions.source.endswith("+reestimated")
        assert not (pred.regions.mask_a & ~scene.mask_a).any() and not (pred.regions.mask_b & ~scene.mask_b).any()
    with pytest.raises(ValueError, match="iterations must be >= 0"):
        reestimate_regions(module, scene, regions, estimator, None, iterations=-1)


def test_scene_up_is_the_table_normal_and_names_a_scene_without_a_table(tmp_path):
    """The up direction fitted once per novel scene is the world's +z seen from the camera (within 1°); a
    scene whose dominant plane is not below its objects is a clear error naming the scene."""
    from semcorr.inference import predict_scene, scene_up, whole_object_regions
    from semcorr.model.module import CrossPoseModule
    from semcorr.sim import generate_mugs, make_pour_scene
    from semcorr.sim.demos import DemoConfig
    from semcorr.types import RGBDFrame

    mugs = generate_mugs("test", 2, 0, tmp_path / "assets", decompose=False)
    scene = make_pour_scene(mugs[0], mugs[1], seed=4, config=DemoConfig(render_trajectory=False))
    up = scene_up(scene)
    true_up = np.asarray(scene.meta["T_world_from_camera"])[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(up @ true_up, -1.0, 1.0))) < 1.0
    # the same scene with the depth mirrored about its mean: the table now lies in front of the objects
    depth = scene.frame.depth
    valid = depth > 0
    flipped = np.where(valid, 2.0 * depth[valid].mean() - depth, 0.0).astype(np.float32)
    bad = replace(scene, frame=RGBDFrame(scene.frame.color, flipped), name="no_table_below")
    with pytest.raises(ValueError, match=r"scene 'no_table_below': cannot find the table plane"):
        scene_up(bad)
    module = CrossPoseModule(model_kwargs={"emb_dim": 32, "ff_dim": 64}, feature_dim=0)
    with pytest.raises(ValueError, match=r"scene 'no_table_below': cannot find the table plane"):
        predict_scene(module, bad, whole_object_regions(bad), None, yaws=1)


def _fit_tiny(trained, tmp_path, *flags: str):
    """`semcorr fit` of a tiny model for 2 steps on the fixture's demonstration with ``flags``; its checkpoint."""
    run = tmp_path / "run"
    rc = main(["fit", "--config", str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs" / "fit.yaml"),
               "--data.demos", f"[{trained / 'demo'}]", *flags,
               "--data.steps", "2", "--data.num_points", "32", "--data.batch_size", "2", "--data.val_transforms", "1",
               "--data.feature_cache_dir", str(tmp_path / "features"),
               "--model.model_kwargs", "{emb_dim: 16, ff_dim: 16}", "--trainer.logger", "false",
               "--trainer.enable_progress_bar", "false", "--run_dir", str(run)])
    assert rc == 0
    return next(run.rglob("*.ckpt"))


@pytest.mark.slow
def test_fit_and_predict_on_the_whole_objects(trained, tmp_path, capsys):
    """`--data.objects whole` trains on the demo's whole first-frame clouds (same motion, more points than the
    regions), records it in the checkpoint, and `semcorr predict` then feeds the model the whole objects
    (no part matcher, no re-estimation) unless told otherwise; a matcher's regions are refused."""
    from semcorr.model.demo_data import DemoDataModule
    from semcorr.model.module import CrossPoseModule
    from semcorr.perception.io import load_scene

    common = dict(demos=[str(trained / "demo")], backbone="tiny_test", feature_cache_dir=str(tmp_path / "features"))
    (region,) = DemoDataModule(**common).demo_pairs()
    (whole,) = DemoDataModule(**common, objects="whole").demo_pairs()
    assert len(whole.points_a) > 2 * len(region.points_a) and len(whole.points_b) > 2 * len(region.points_b)
    np.testing.assert_allclose(whole.T_goal_from_start, region.T_goal_from_start)
    assert whole.meta["objects"] == "whole" and whole.feature_dim == region.feature_dim
    with pytest.raises(ValueError, match="objects must be one of"):
        DemoDataModule(**common, objects="parts")

    ckpt = _fit_tiny(trained, tmp_path, "--plugin", "tiny_test", "--data.objects", "whole")
    assert CrossPoseModule.load_from_checkpoint(ckpt, map_location="cpu").hparams.objects == "whole"

    out = tmp_path / "out"
    rc = main(["predict", "--ckpt", str(ckpt), "--demo", str(trained / "demo"), "--scene", str(trained / "scene"),
               "--out", str(out), "--part-matcher", "no_such_matcher"])  # never created for a whole-object model
    assert rc == 0
    record = json.loads((out / "scene" / "prediction.json").read_text())
    scene = load_scene(trained / "scene")
    assert record["objects"] == "whole" and record["regions"]["source"] == "whole" and record["reestimation"] == []
    assert record["roi_points"]["manipulator"] > 0.9 * scene.mask_a.sum()
    refused = tmp_path / "refused"
    rc = main(["predict", "--ckpt", str(ckpt), "--demo", str(trained / "demo"), "--scene", str(trained / "scene"),
               "--out", str(refused), "--novel-roi", "matcher"])
    assert rc == 2 and "trained on the whole objects" in capsys.readouterr().err
    assert not refused.exists()


@pytest.mark.slow
def test_fit_and_predict_with_the_region_cue(trained, tmp_path):
    """`--data.objects cue` trains on the whole objects with the region as one more channel (geometry only: that
    channel alone); `semcorr predict` then transfers the regions with the matcher and feeds the model the whole
    objects with them as the cue."""
    from semcorr.model.module import CrossPoseModule
    from semcorr.perception.io import load_scene

    ckpt = _fit_tiny(trained, tmp_path, "--data.objects", "cue", "--data.geometry_only", "true")
    hp = CrossPoseModule.load_from_checkpoint(ckpt, map_location="cpu").hparams
    assert hp.objects == "cue" and hp.feature_dim == 1 and hp.backbone is None

    out = tmp_path / "out"
    rc = main(["predict", "--ckpt", str(ckpt), "--demo", str(trained / "demo"), "--scene", str(trained / "scene"),
               "--out", str(out), "--part-matcher", "nearest_neighbor", "--no-refine", "--yaws", "1"])
    assert rc == 0
    record = json.loads((out / "scene" / "prediction.json").read_text())
    scene = load_scene(trained / "scene")
    assert record["objects"] == "cue" and record["regions"]["source"] == "nearest_neighbor"
    assert record["reestimation"] == []  # none by default for a cue model
    # the model saw the whole objects; the regions are a part of them
    assert record["model_points"]["manipulator"] > 0.9 * scene.mask_a.sum()
    assert 0 < record["roi_points"]["manipulator"] < record["model_points"]["manipulator"]


def test_picture_colours_avoid_the_scene_and_each_other():
    from semcorr.inference import MIN_DRAWING_CONTRAST, _lab, picture_colours

    image = np.zeros((60, 80, 3), np.uint8)
    image[:, :40] = (255, 255, 0)  # a yellow and a magenta scene
    image[:, 40:] = (255, 0, 255)
    mask = np.zeros((60, 80), bool)
    mask[10:20, 50:60] = True
    colours = picture_colours(image, [mask], 3)
    assert (255, 255, 0) not in colours and (255, 0, 255) not in colours and len(set(colours)) == 3
    lab = _lab(np.asarray(colours))
    assert min(np.linalg.norm(lab[i] - lab[j]) for i in range(3) for j in range(i)) >= MIN_DRAWING_CONTRAST
    image[mask] = colours[0]  # a small object in the first choice's colour pushes the choice away
    assert picture_colours(image, [mask], 1)[0] != colours[0]


def _boxes_scene():
    """A 320x240 table with a magenta box (manipulator) and a green one, seen from above at 1 m."""
    from semcorr.types import Intrinsics, RGBDFrame, Scene

    h, w = 240, 320
    depth = np.full((h, w), 1.0, np.float32)
    color = np.zeros((h, w, 3), np.uint8)
    color[:] = (90, 60, 30)  # brown table
    a, b = np.zeros((h, w), bool), np.zeros((h, w), bool)
    a[90:150, 60:120], b[90:150, 200:260] = True, True
    depth[a], depth[b] = 0.9, 0.92
    color[a], color[b] = (230, 0, 230), (0, 170, 60)
    return Scene(RGBDFrame(color, depth), Intrinsics(300.0, 300.0, 159.5, 119.5, w, h), a, b, "boxes")


def test_prediction_picture_has_a_legend_and_colours_no_object_has():
    """The picture draws the predicted manipulator in a colour far from both objects' (here one is
    magenta, the usual overlay colour), outlines the regions, and carries a legend: white text on a dark
    panel in an image corner (the dimmed scene itself has no pixel brighter than 141)."""
    from semcorr.inference import NovelRegions, Prediction, _lab, draw_prediction, picture_colours
    from semcorr.perception.pipeline import cloud_from_scene

    scene = _boxes_scene()
    full_a = cloud_from_scene(scene, scene.mask_a, None)
    roi = scene.mask_a.copy()
    roi[:, 100:] = False
    T = np.eye(4)
    T[0, 3] = 0.42  # 42 cm to the right (140 px at 0.9 m): onto the green box
    prediction = Prediction(T, cloud_from_scene(scene, roi, None), full_a, NovelRegions(roi, scene.mask_b.copy()))
    picture = draw_prediction(scene, prediction, full_a.points, text="boxes")
    assert picture.shape == (240, 320, 3) and picture.dtype == np.uint8

    c_pred = picture_colours(scene.frame.color, [scene.mask_a, scene.mask_b, roi, scene.mask_b])[0]
    for obj in (scene.mask_a, scene.mask_b):
        assert np.linalg.norm(_lab(np.asarray(c_pred)) - _lab(scene.frame.color[obj][:1])) > 60
    # the moved manipulator is drawn in that colour (shaded by depth: a multiple of it)
    moved = np.zeros((240, 320), bool)
    moved[100:140, 206:234] = True  # inside where the box lands, clear of the region outlines
    px = picture[moved].astype(float)
    scale = px @ np.asarray(c_pred, float) / float(np.dot(c_pred, c_pred))
    assert np.abs(px - scale[:, None] * np.asarray(c_pred, float)).max() < 3 and scale.min() > 0.6

    bright = (picture >= 230).all(axis=2)
    assert bright.sum() > 100, "no legend text"
    rows, cols = np.nonzero(bright)
    assert rows.max() - rows.min() < 120  # one panel, in a corner
    assert (rows.min() < 10 or rows.max() > 230) and (cols.min() < 10 or cols.max() > 310)
    assert not bright[scene.mask_a | scene.mask_b].any()  # the panel leaves the objects visible


# ---------------------------------------------------------------------------- speed: breakdown and imports
STAGES = ("imports", "checks", "model load", "backbone load", "demo processing", "part matching", "features",
          "model passes", "re-estimation", "refinement", "picture", "writing")


@pytest.mark.slow
def test_prediction_json_breaks_the_time_down_by_stage(trained, capsys):
    """Every stage is timed; the prediction stage is the sum of its parts, the total covers them all, each
    model pass is listed, and --threads is used for the prediction and undone afterwards."""
    out = trained / "timed"
    before = torch.get_num_threads()
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"), "--scene",
               str(trained / "scene"), "--out", str(out), "--part-matcher", "nearest_neighbor", "--threads", "1",
               "--reestimate", "2"])
    assert rc == 0 and torch.get_num_threads() == before
    record = json.loads((out / "scene" / "prediction.json").read_text())
    t = record["timings_s"]
    assert list(t)[: len(STAGES)] == list(STAGES) and list(t)[-2:] == ["prediction stage", "total"]
    assert "start-up" not in t  # in-process: no start-up of its own
    assert all(v >= 0 for v in t.values()) and t["model passes"] > 0 and t["imports"] >= 0
    parts = ("part matching", "features", "model passes", "re-estimation", "refinement")
    assert t["prediction stage"] == pytest.approx(sum(t[k] for k in parts), abs=1e-3)
    assert t["total"] >= sum(t[k] for k in STAGES) - 1e-3
    kept = [r for r in record["reestimation"] if r["points_a"] >= 32 and r["points_b"] >= 32]
    assert len(record["model_passes_s"]) == 1 + len(kept) and len(record["reestimation"]) <= 2
    assert sum(record["model_passes_s"]) == pytest.approx(t["model passes"], abs=1e-3)
    assert record["threads"] == 1 and record["device"] == "cpu"
    assert f"total {t['total']:.2f} s, 1 thread)" in capsys.readouterr().out
    with pytest.raises(Exception, match="--threads 0: must be >= 1"):
        from semcorr.predict import main as predict_main

        predict_main(["--ckpt", "x", "--demo", "y", "--scene", "z", "--threads", "0"])


@pytest.mark.slow
def test_predict_from_the_command_line_needs_no_trainer_simulator_timm_or_open3d(trained, tmp_path):
    """`semcorr predict` with the default part matcher (DINOv2 features) in a fresh process: it imports
    none of Lightning, W&B, PyBullet, timm, open3d, roma or torch._dynamo (seconds of start-up each), and
    reports its start-up."""
    import subprocess
    import sys

    heavy = {"lightning", "pytorch_lightning", "wandb", "pybullet", "timm", "open3d", "roma", "torch._dynamo",
             "torchvision", "optuna"}
    cmd = [sys.executable, "-X", "importtime", "-m", "semcorr.cli", "predict", "--ckpt", str(trained / "model.ckpt"),
           "--demo", str(trained / "demo"), "--scene", str(trained / "scene"), "--out", str(tmp_path)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in run.stderr.splitlines() if line.startswith("import time:")}
    assert "torch" in imported and "semcorr.predict" in imported  # the listing is complete
    assert sorted(imported & heavy) == []
    assert "1 thread" in run.stdout or "threads)" in run.stdout  # the one line per scene, flushed before the exit
    record = json.loads((tmp_path / "scene" / "prediction.json").read_text())
    assert record["regions"]["source"].startswith("affcorrs") and record["timings_s"]["start-up"] > 0
    assert list(record["timings_s"])[0] == "start-up"


def test_spread_subset_is_even_deterministic_and_bounded():
    from semcorr.errors import InputError
    from semcorr.inference import spread_subset
    from semcorr.types import ObjectCloud

    n = 1000
    cloud = ObjectCloud(np.arange(n * 3, dtype=np.float32).reshape(n, 3), np.stack([np.arange(n)] * 2, 1),
                        np.arange(n, dtype=np.float32)[:, None])
    sub = spread_subset(cloud, 256)
    assert len(sub) == 256 and sub.pixels[0, 0] == 0 and sub.pixels[-1, 0] == n - 1
    assert np.ptp(np.diff(sub.pixels[:, 0])) <= 1  # evenly spaced
    np.testing.assert_array_equal(sub.features[:, 0], sub.pixels[:, 0])  # arrays stay aligned
    np.testing.assert_array_equal(spread_subset(cloud, 256).points, sub.points)
    assert spread_subset(cloud, 5000) is cloud
    with pytest.raises(InputError, match="max_points must be >= 1"):
        spread_subset(cloud, 0)


@pytest.mark.slow
def test_predict_max_points_bounds_what_the_model_sees(trained):
    out = trained / "few"
    rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"), "--scene",
               str(trained / "scene"), "--out", str(out), "--part-matcher", "nearest_neighbor", "--max-points", "40",
               "--reestimate", "0"])
    assert rc == 0
    record = json.loads((out / "scene" / "prediction.json").read_text())
    assert record["model_points"] == {"manipulator": 40, "manipulandum": 40}
    assert record["roi_points"]["manipulator"] > 40  # the regions themselves are whole
    assert main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"), "--scene",
                 str(trained / "scene"), "--out", str(out), "--max-points", "0"]) == 2


@pytest.mark.slow
def test_predict_refine_contact_radius_reaches_the_refinement(trained, capsys, monkeypatch):
    import semcorr.inference

    seen, refine = [], semcorr.inference.refine_prediction

    def spy(prediction, points_a, points_b, up=None, settings=None):
        seen.append(settings)
        return refine(prediction, points_a, points_b, up=up, settings=settings)

    monkeypatch.setattr(semcorr.inference, "refine_prediction", spy)
    args = ["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"), "--scene",
            str(trained / "scene"), "--part-matcher", "nearest_neighbor", "--reestimate", "0"]
    assert main([*args, "--out", str(trained / "r6"), "--refine-contact-radius", "0.006"]) == 0
    assert [s.contact_radius for s in seen] == [0.006]
    record = json.loads((trained / "r6" / "scene" / "prediction.json").read_text())
    assert record["refinement"]["contact_radius_m"] == 0.006
    assert main([*args, "--out", str(trained / "rbad"), "--refine-contact-radius", "0"]) == 2
    assert "--refine-contact-radius 0.0: must be in (0, 0.1] metres" in capsys.readouterr().err
    assert not (trained / "rbad").exists()


@pytest.mark.slow
def test_predict_device_flag_is_checked_before_the_model_loads(trained, capsys):
    args = ["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"), "--scene",
            str(trained / "scene"), "--out", str(trained / "dev"), "--part-matcher", "nearest_neighbor"]
    assert main([*args, "--device", "bogus"]) == 2
    assert "--device bogus" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main([*args, "--device", "cuda"]) == 2
        assert "no CUDA GPU is visible" in capsys.readouterr().err
    assert not (trained / "dev").exists()
    assert main([*args, "--device", "cpu", "--reestimate", "0"]) == 0
    assert json.loads((trained / "dev" / "scene" / "prediction.json").read_text())["device"] == "cpu"


@pytest.mark.slow
def test_fit_and_predict_with_the_shaded_depth_backbone(trained, tmp_path):
    """`--plugin shaded_depth` trains on features of the shaded depth; the checkpoint records the wrapper and
    its settings, and `semcorr predict` rebuilds it and shades the novel scene's depth (no colour reaches the
    features: a repainted scene gives the same prediction)."""
    from semcorr.model.module import CrossPoseModule
    from semcorr.perception.io import load_scene, save_scene

    run = tmp_path / "run"
    rc = main(["fit", "--config", str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs" / "fit.yaml"),
               "--plugin", "shaded_depth", "--data.backbone_kwargs", "{backbone: tiny_test}",
               "--data.demos", f"[{trained / 'demo'}]", "--data.steps", "2", "--data.num_points", "32",
               "--data.batch_size", "2", "--data.val_transforms", "1", "--data.feature_cache_dir",
               str(tmp_path / "features"), "--model.model_kwargs", "{emb_dim: 16, ff_dim: 16}",
               "--trainer.logger", "false", "--trainer.enable_progress_bar", "false", "--run_dir", str(run)])
    assert rc == 0
    ckpt = next(run.rglob("*.ckpt"))
    hp = CrossPoseModule.load_from_checkpoint(ckpt, map_location="cpu").hparams
    assert hp.backbone == "shaded_depth" and hp.backbone_kwargs == {"backbone": "tiny_test"}

    scene = load_scene(trained / "scene")
    repainted = tmp_path / "repainted"
    scene.frame.color = 255 - scene.frame.color
    save_scene(scene, repainted)
    poses = []
    for name, folder in (("plain", trained / "scene"), ("repainted", repainted)):
        out = tmp_path / name
        rc = main(["predict", "--ckpt", str(ckpt), "--demo", str(trained / "demo"), "--scene", str(folder),
                   "--out", str(out), "--novel-roi", "whole", "--reestimate", "0", "--no-refine", "--yaws", "1"])
        assert rc == 0
        record = json.loads(next(out.rglob("prediction.json")).read_text())
        assert record["backbone"] == "shaded_depth"
        poses.append(np.array(record["T_goal_from_observed"]))
    np.testing.assert_allclose(poses[0], poses[1], atol=1e-6)


def test_predict_keeps_the_demonstrations_descriptors_for_the_next_process(trained, tmp_path, monkeypatch):
    """The part matcher's descriptors of the demonstration's crops land in the user's feature cache, and the
    next prediction that finds them there gives the same pose."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    features = tmp_path / "cache" / "semcorr" / "features"
    poses = []
    for run in ("first", "second"):
        out = tmp_path / run
        rc = main(["predict", "--ckpt", str(trained / "model.ckpt"), "--demo", str(trained / "demo"), "--scene",
                   str(trained / "scene"), "--out", str(out), "--part-matcher", "nearest_neighbor", "--reestimate", "0"])
        assert rc == 0
        poses.append(json.loads((out / "scene" / "prediction.json").read_text())["T_goal_from_observed"])
        if run == "first":
            kept = {p.name: p.stat().st_mtime_ns for p in features.glob("*.npy")}
            from semcorr.registry import create_part_matcher

            channels = create_part_matcher("nearest_neighbor").backbone.feature_dim  # its own backbone's
            crops = [a.shape for a in map(np.load, features.glob("*.npy")) if a.shape[-1] == channels != a.shape[0]]
            assert len(crops) == 2  # the two objects' demonstration crops, (h, w, C) (feature maps are (C, h, w))
    assert {p.name: p.stat().st_mtime_ns for p in features.glob("*.npy")} == kept  # read, not written again
    np.testing.assert_array_equal(np.asarray(poses[0]), np.asarray(poses[1]))
