"""The region of interaction as a per-point cue (``objects="cue"``): the whole objects with one more feature
channel, in training pairs, in prediction and in the bench's methods."""

from __future__ import annotations

import numpy as np
import pytest

from semcorr.perception.cue import CUE_CHANNELS, backbone_channels, region_cue, with_region_cue
from semcorr.types import ObjectCloud


def _cloud(pixels, channels: int = 2) -> ObjectCloud:
    pixels = np.asarray(pixels, np.int32)
    n = len(pixels)
    return ObjectCloud(np.arange(3 * n, dtype=np.float32).reshape(n, 3), pixels,
                       np.full((n, channels), 0.5, np.float32))


def test_region_cue_marks_the_points_whose_pixel_is_in_the_mask():
    mask = np.zeros((4, 5), bool)
    mask[1, 2] = mask[3, 4] = True
    cloud = _cloud([[1, 2], [0, 0], [3, 4], [1, 3]])
    np.testing.assert_array_equal(region_cue(cloud, mask), [1.0, 0.0, 1.0, 0.0])
    cued = with_region_cue(cloud, mask)
    assert cued.features.shape == (4, 2 + CUE_CHANNELS) and cued.features.dtype == np.float32
    np.testing.assert_array_equal(cued.features[:, :2], cloud.features)  # the backbone's channels untouched
    np.testing.assert_array_equal(cued.features[:, -1], [1.0, 0.0, 1.0, 0.0])
    np.testing.assert_array_equal(cued.points, cloud.points)
    np.testing.assert_array_equal(cued.pixels, cloud.pixels)
    # geometry only: the cue is the only channel
    assert with_region_cue(_cloud([[1, 2]], channels=0), mask).features.tolist() == [[1.0]]
    # an empty cloud stays empty, with the cue's column
    assert with_region_cue(_cloud(np.zeros((0, 2))), mask).features.shape == (0, 3)


def test_region_cue_refuses_a_mask_of_another_image():
    cloud = _cloud([[1, 2], [7, 0]])
    with pytest.raises(ValueError, match=r"outside the \(4, 5\) mask"):
        region_cue(cloud, np.ones((4, 5), bool))
    with pytest.raises(ValueError, match="must be \\(H, W\\)"):
        region_cue(cloud, np.ones((4, 5, 1), bool))


def test_backbone_channels_leave_out_the_cue_only_for_a_cue_model():
    assert backbone_channels(17, "cue") == 16 and backbone_channels(1, "cue") == 0
    assert backbone_channels(16, "region") == 16 and backbone_channels(0, "whole") == 0


def test_the_cue_methods_see_the_whole_objects_with_the_matchers_regions(tmp_path):
    from semcorr.bench.command import parse
    from semcorr.bench.methods import METHODS
    from semcorr.defaults import DEFAULT_REESTIMATE_CUE, first_regions, reestimate_rounds

    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    for name in ("semcorr-cue", "semcorr-cue-nosem"):
        m = METHODS[name]
        assert m.objects == "cue" and not m.whole_objects
        assert cfg.region_source(name) == "matcher" and cfg.rounds(name) == DEFAULT_REESTIMATE_CUE
        assert cfg.train_key(name)["method"] == name  # its own checkpoints, never a region model's
    assert METHODS["semcorr-cue"].features and not METHODS["semcorr-cue-nosem"].features
    assert first_regions("cue") == "matcher" and first_regions("cue", "whole") == "whole"
    assert reestimate_rounds(True, None, "cue") == DEFAULT_REESTIMATE_CUE
    assert reestimate_rounds(True, 2, "cue") == 2


@pytest.fixture(scope="module")
def pour(tmp_path_factory):
    """A Mug-Pour demonstration (its region of interaction, geometry only) and a novel scene."""
    from semcorr.perception.pipeline import process_demonstration
    from semcorr.registry import create_roi_estimator, create_tracker
    from semcorr.sim import DemoConfig, generate_mugs, make_pour_demo, make_pour_scene

    root = tmp_path_factory.mktemp("cue")
    cfg = DemoConfig(render_trajectory=False)
    train = generate_mugs("train", 2, 0, root / "assets", decompose=False)
    test = generate_mugs("test", 2, 0, root / "assets", decompose=False)
    demo = make_pour_demo(train[0], train[1], seed=0, config=cfg)
    roi = process_demonstration(demo, None, create_roi_estimator("closest_contact"), create_tracker("ground_truth"),
                                feature_cache_dir=False)
    return demo, roi, make_pour_scene(test[0], test[1], seed=5, config=cfg)


def test_a_cue_training_pair_is_the_whole_objects_marked_on_the_region(pour):
    from semcorr.model.demo_data import training_pair

    demo, roi, _ = pour
    whole = training_pair(demo, roi, "whole", None, {"source": "d"})
    cue = training_pair(demo, roi, "cue", None, {"source": "d"})
    assert cue.meta["objects"] == "cue" and cue.feature_dim == whole.feature_dim + CUE_CHANNELS == 1
    for pts_cue, pts_whole, feats, region in ((cue.points_a, whole.points_a, cue.feats_a, roi.a),
                                              (cue.points_b, whole.points_b, cue.feats_b, roi.b)):
        np.testing.assert_array_equal(pts_cue, pts_whole)  # the whole object's shape, every point
        marked = feats[:, -1] > 0
        assert set(np.unique(feats[:, -1])) <= {0.0, 1.0}
        # the marked points are the region's points: the same pixels, as many
        assert marked.sum() == len(region) and 0 < marked.sum() < len(pts_cue)
        np.testing.assert_allclose(np.sort(pts_cue[marked], axis=0), np.sort(region.points, axis=0))
    np.testing.assert_allclose(cue.T_goal_from_start, whole.T_goal_from_start)


def test_prediction_gives_a_cue_model_the_whole_objects_and_the_regions_as_its_cue(pour, monkeypatch):
    from semcorr.errors import InputError
    from semcorr.inference import NovelRegions, predict_scene
    from semcorr.model.module import CrossPoseModule
    from semcorr.perception.pipeline import cloud_from_scene
    from semcorr.registry import create_backbone

    _, _, scene = pour
    module = CrossPoseModule(model_kwargs={"emb_dim": 16, "ff_dim": 16}, feature_dim=1, objects="cue")
    rows, cols = np.nonzero(scene.mask_a)
    half_a = scene.mask_a & (np.arange(scene.mask_a.shape[0])[:, None] < np.median(rows))  # the upper half of A
    regions = NovelRegions(half_a, scene.mask_b.copy(), source="test")
    seen = {}
    original = module.predict_transform

    def spy(pa, fa, pb, fb, **kw):
        seen.update(pa=pa, fa=fa, pb=pb, fb=fb)
        return original(pa, fa, pb, fb, **kw)

    monkeypatch.setattr(module, "predict_transform", spy)
    pred = predict_scene(module, scene, regions, None, yaws=1)
    whole_a = cloud_from_scene(scene, scene.mask_a, None)
    in_half = half_a[whole_a.pixels[:, 0], whole_a.pixels[:, 1]]  # the whole cloud's points in A's region
    assert 0 < in_half.sum() < len(whole_a)
    assert len(seen["pa"]) == len(whole_a) and pred.info["model_points"][0] == len(whole_a)
    np.testing.assert_array_equal(seen["pa"], whole_a.points)
    assert seen["fa"].shape == (len(whole_a), 1)
    np.testing.assert_array_equal(seen["fa"][:, 0], in_half.astype(np.float32))
    assert (seen["fb"] == 1.0).all()  # B's region is the whole of B here
    assert len(pred.roi_a) == in_half.sum()  # the prediction's regions stay the regions
    # bounded: the whole objects' points are what max_points counts
    pred = predict_scene(module, scene, regions, None, yaws=1, max_points=100)
    assert pred.info["model_points"] == [100, 100] and len(pred.roi_a) == in_half.sum()
    # a backbone's channels on top of the cue's are not what this model was trained with
    with pytest.raises(InputError, match=r"expects 1-dimensional features .*plus the region cue"):
        predict_scene(module, scene, regions, create_backbone("tiny_test"), yaws=1)
    from dataclasses import replace

    with pytest.raises(InputError, match="object masks are needed"):
        predict_scene(module, replace(scene, mask_a=None), regions, None, yaws=1)


def test_the_benchs_geometry_only_cue_pair_keeps_the_cue_and_drops_the_backbone(tmp_path):
    """`semcorr-cue-nosem`'s training pair: the whole objects with the cue as the only channel, where
    `semcorr-cue`'s has the backbone's channels before it (the same cue)."""
    from semcorr.bench.command import parse
    from semcorr.bench.workspace import Workspace

    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    ws = Workspace(cfg, tmp_path / "ws")
    sem, nosem, whole = ws.pair(0, True, "cue"), ws.pair(0, False, "cue"), ws.pair(0, False, "whole")
    assert nosem.feature_dim == 1 and sem.feature_dim == ws.backbone().feature_dim + 1 and whole.feature_dim == 0
    np.testing.assert_array_equal(nosem.points_a, whole.points_a)
    np.testing.assert_array_equal(nosem.feats_a[:, 0], sem.feats_a[:, -1])
    np.testing.assert_array_equal(nosem.feats_b[:, 0], sem.feats_b[:, -1])
    assert 0 < nosem.feats_a[:, 0].sum() < len(nosem.points_a) and nosem.meta["backbone"] is None
