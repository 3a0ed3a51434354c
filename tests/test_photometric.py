"""Photometric copies of a demonstration's image and the descriptors they give (``semcorr bench --feature-copies
K``, ``DemoDataModule(feature_copies=K)``): the copies, the pairs that hold them, the samples that draw them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from semcorr.errors import InputError
from semcorr.model.data import CrossPoseDataset, TrainingPair, load_pair, save_pair, validate_pair
from semcorr.model.synthetic import make_synthetic_pair
from semcorr.perception.photometric import PhotometricSettings, photometric_copy

OFF = dict(retexture=0.0, cutouts=0, hue=False, saturation=(1.0, 1.0), brightness=(1.0, 1.0), contrast=(1.0, 1.0),
           grayscale=0.0, blur=0.0)


def _image_and_masks(h: int = 48, w: int = 64):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    a = np.zeros((h, w), bool)
    a[10:30, 8:24] = True
    b = np.zeros((h, w), bool)
    b[12:40, 36:56] = True
    shading = np.full((h, w, 3), 180, np.uint8)
    return image, (a, b), shading


def test_a_copy_is_drawn_from_its_seed_alone():
    image, masks, shading = _image_and_masks()
    first = photometric_copy(image, [3, 0], masks, shading)
    assert first.shape == image.shape and first.dtype == np.uint8
    np.testing.assert_array_equal(photometric_copy(image, [3, 0], masks, shading), first)
    assert np.abs(photometric_copy(image, [3, 1], masks, shading).astype(int) - first).mean() > 5
    assert np.abs(first.astype(int) - image).mean() > 5  # a copy is not the image


def test_every_step_off_gives_the_image_back():
    image, masks, shading = _image_and_masks()
    np.testing.assert_array_equal(photometric_copy(image, 0, masks, shading, PhotometricSettings(**OFF)), image)


def test_retexture_repaints_the_objects_only_lit_by_the_shading():
    image, masks, shading = _image_and_masks()
    out = photometric_copy(image, 1, masks, shading, PhotometricSettings(**{**OFF, "retexture": 1.0}))
    inside = masks[0] | masks[1]
    np.testing.assert_array_equal(out[~inside], image[~inside])  # the background as it was
    assert (out[inside] != image[inside]).any(axis=1).mean() > 0.9  # the objects' paint is new
    assert out[inside].max() <= round(180 / 255 * 255) + 1  # no brighter than the light allows
    # without the view's shading there is nothing to light a new texture with: the objects stay
    np.testing.assert_array_equal(
        photometric_copy(image, 1, masks, None, PhotometricSettings(**{**OFF, "retexture": 1.0})), image)


def test_cutouts_stay_inside_the_masks():
    image, masks, shading = _image_and_masks()
    out = photometric_copy(image, 2, masks, shading, PhotometricSettings(**{**OFF, "cutouts": 5}))
    inside = masks[0] | masks[1]
    np.testing.assert_array_equal(out[~inside], image[~inside])
    assert (out[inside] != image[inside]).any()


@pytest.mark.parametrize("kwargs, match", [({"retexture": 1.5}, "probability"), ({"cutouts": -1}, ">= 0"),
                                           ({"brightness": (1.2, 0.8)}, "low <= high")])
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PhotometricSettings(**kwargs)


def test_bad_images_and_masks_are_named():
    image, masks, shading = _image_and_masks()
    with pytest.raises(ValueError, match="uint8 RGB"):
        photometric_copy(image.astype(np.float32), 0, masks, shading)
    with pytest.raises(ValueError, match="mask 1"):
        photometric_copy(image, 0, [masks[0], masks[1][:10]], shading)


# ---------------------------------------------------------------------------- pairs with copies
def _pair_with_copies(k: int = 3, C: int = 4) -> TrainingPair:
    pair = make_synthetic_pair(seed=1, feature_dim=C, n_points=40)
    fa = np.stack([np.full_like(pair.feats_a, i + 1) for i in range(k)])  # copy i: all i + 1
    fb = np.stack([np.full_like(pair.feats_b, -(i + 1)) for i in range(k)])
    return replace(pair, feats_a=np.zeros_like(pair.feats_a), feats_b=np.zeros_like(pair.feats_b),
                   feats_a_copies=fa, feats_b_copies=fb)


def test_copies_survive_the_file_and_are_checked(tmp_path):
    pair = _pair_with_copies()
    loaded = load_pair(save_pair(tmp_path / "p.npz", pair))
    assert loaded.feature_copies == 3
    np.testing.assert_array_equal(loaded.feats_a_copies, pair.feats_a_copies)
    np.testing.assert_array_equal(loaded.feats_b_copies, pair.feats_b_copies)
    assert load_pair(save_pair(tmp_path / "q.npz", make_synthetic_pair(seed=1, feature_dim=4, n_points=40))
                     ).feature_copies == 0
    with pytest.raises(InputError, match="give both or neither"):
        validate_pair(replace(pair, feats_b_copies=None))
    with pytest.raises(InputError, match="feats_a_copies' must be"):
        validate_pair(replace(pair, feats_a_copies=pair.feats_a_copies[:, :5]))
    with pytest.raises(InputError, match="the same number"):
        validate_pair(replace(pair, feats_b_copies=pair.feats_b_copies[:2]))


def test_each_sample_draws_one_version_for_both_objects():
    pair = _pair_with_copies()
    kw = dict(length=200, num_points=16, rotation="upright", seed=0, up_axis=np.array([0.0, 0.0, 1.0]))
    with_copies = CrossPoseDataset([pair], **kw)
    without = CrossPoseDataset([replace(pair, feats_a_copies=None, feats_b_copies=None)], **kw)
    seen = []
    for i in range(len(with_copies)):
        item, plain = with_copies[i], without[i]
        version = float(item["feats_a"][0, 0])
        assert torch.all(item["feats_a"] == version) and torch.all(item["feats_b"] == -version)  # the same copy
        seen.append(version)
        # the copy is drawn after everything else: the same points and poses as without copies
        torch.testing.assert_close(item["points_a"], plain["points_a"])
        torch.testing.assert_close(item["T_goal_from_start"], plain["T_goal_from_start"])
        assert torch.all(plain["feats_a"] == 0)
    counts = np.bincount(np.asarray(seen, int), minlength=4)
    assert (counts > 30).all()  # the image itself (0) and each of the 3 copies, about a quarter each


def test_the_benchs_feature_pairs_hold_copies_at_their_points_pixels(tmp_path):
    """`--feature-copies 2`: the feature methods' pairs (regions, whole objects, the cue's) hold two copies of
    their descriptors, other than the recorded image's, computed once and then read from the cache; the
    geometry-only pairs hold none, and the key says so."""
    from semcorr.bench.command import parse
    from semcorr.bench.workspace import Workspace

    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--feature-copies", "2",
                                "--methods", "semcorr,semcorr-nosem"])
    assert cfg.train_key("semcorr")["feature_copies"] == 2 and "feature_copies" not in cfg.train_key("semcorr-nosem")
    ws = Workspace(cfg, tmp_path / "ws")
    for objects in ("region", "whole", "cue"):
        pair = ws.pair(0, True, objects)
        assert pair.feature_copies == 2 and pair.meta["feature_copies"] == 2
        assert pair.feats_a_copies.shape == (2, *pair.feats_a.shape)
        assert pair.feats_b_copies.shape == (2, *pair.feats_b.shape)
        for copies, feats in ((pair.feats_a_copies, pair.feats_a), (pair.feats_b_copies, pair.feats_b)):
            assert not np.allclose(copies[0], feats) and not np.allclose(copies[0], copies[1])
            if objects == "cue":  # the region cue is the same in every copy
                np.testing.assert_array_equal(copies[:, :, -1], np.broadcast_to(feats[:, -1], copies.shape[:2]))
    assert ws.pair(0, False, "region").feature_copies == 0
    # a second workspace reads the copies' descriptors from the cache: the same numbers, no backbone pass
    again = Workspace(cfg, tmp_path / "ws")
    calls = []
    backbone = again.backbone()
    original = backbone.forward
    backbone.forward = lambda x: calls.append(1) or original(x)
    np.testing.assert_array_equal(again.pair(0, True, "region").feats_a_copies, ws.pair(0, True, "region").feats_a_copies)
    assert not calls
    with pytest.raises(InputError, match="--feature-copies"):
        parse("mug-pour", ["--out", str(tmp_path), "--feature-copies", "-1"])


def test_demo_data_module_refuses_negative_copies():
    from semcorr.model.demo_data import DemoDataModule

    with pytest.raises(InputError, match="data.feature_copies"):
        DemoDataModule(demos=[], feature_copies=-1)
    assert DemoDataModule(demos=[], feature_copies=3).feature_copies == 3
