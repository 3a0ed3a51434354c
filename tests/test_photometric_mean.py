"""The ``photometric_mean`` backbone wrapper: descriptors averaged over the crop and its photometric copies, and
the bench's ``--feature-image rgb-mean``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from semcorr.perception.features import extract_features
from semcorr.perception.photometric import photometric_copy
from semcorr.perception.shading import shaded_depth
from semcorr.registry import create_backbone
from semcorr.types import Intrinsics

H, W = 48, 64
INTR = Intrinsics(60.0, 60.0, W / 2, H / 2, W, H)

#: copies that keep nothing of the colour image: the whole crop retextured, no jitter, no cut-outs
PAINT_FREE = {"retexture": 1.0, "cutouts": 0, "hue": False, "saturation": (1.0, 1.0), "brightness": (1.0, 1.0),
              "contrast": (1.0, 1.0), "grayscale": 0.0, "blur": 0.0}


def frame():
    color = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    v, u = np.mgrid[0:H, 0:W]
    depth = (0.8 + 0.002 * u + 0.001 * v).astype(np.float32)
    depth[20:30, 20:40] -= 0.05  # a box in front of the slanted plane
    mask = np.zeros((H, W), bool)
    mask[14:36, 14:46] = True
    return color, depth, mask


def test_the_descriptor_is_the_mean_over_the_crop_and_its_copies():
    color, depth, _ = frame()
    wrapped = create_backbone("photometric_mean", backbone="tiny_test", copies=3, seed=5)
    tiny = create_backbone("tiny_test")
    assert wrapped.needs_depth and wrapped.in_channels == 6 and wrapped.feature_dim == tiny.feature_dim
    shading = shaded_depth(depth, INTR)
    stacked = wrapped.input_image(color, depth, INTR)
    assert stacked.shape == (H, W, 6) and np.array_equal(stacked[..., :3], color)
    assert np.array_equal(stacked[..., 3:], shading)
    images = torch.from_numpy(stacked).permute(2, 0, 1)[None].float() / 255.0
    whole = np.ones((H, W), bool)
    versions = [color] + [photometric_copy(color, [5, k], [whole], shading, wrapped.photometric) for k in range(3)]
    expected = torch.stack([tiny(torch.from_numpy(v).permute(2, 0, 1)[None].float() / 255.0)[0] for v in versions])
    assert torch.allclose(wrapped(images)[0], expected.mean(0), atol=1e-5)
    assert torch.equal(wrapped(images), wrapped(images))  # the copies come from the seed alone
    other = create_backbone("photometric_mean", backbone="tiny_test", copies=3, seed=6)
    assert not torch.allclose(other(images), wrapped(images))
    assert not torch.allclose(wrapped(images), tiny(images[:, :3]))


def test_paint_free_copies_shrink_a_repaint_by_the_number_of_versions():
    """With copies that keep nothing of the paint, repainting the image changes the mean descriptor by exactly
    the plain backbone's change over copies + 1, through the whole feature pipeline (crop, resize)."""
    color, depth, mask = frame()
    repainted = 255 - color
    tiny = create_backbone("tiny_test")
    wrapped = create_backbone("photometric_mean", backbone="tiny_test", copies=4, photometric=PAINT_FREE)
    plain = [extract_features(c, tiny, [mask]).features for c in (color, repainted)]
    mean = [extract_features(c, wrapped, [mask], depth=depth, intrinsics=INTR).features for c in (color, repainted)]
    assert (plain[0] - plain[1]).abs().max() > 0.05
    assert torch.allclose(mean[0] - mean[1], (plain[0] - plain[1]) / 5, atol=1e-5)


def test_the_wrapper_needs_depth_and_refuses_bad_settings():
    color, depth, mask = frame()
    wrapped = create_backbone("photometric_mean", backbone="tiny_test", copies=2)
    with pytest.raises(ValueError, match="pass the frame's depth and intrinsics"):
        extract_features(color, wrapped, [mask])
    with pytest.raises(ValueError, match=r"\(B, 6, H, W\)"):
        wrapped(torch.rand(1, 3, 32, 32))
    with pytest.raises(ValueError, match="copies must be an integer >= 1"):
        create_backbone("photometric_mean", backbone="tiny_test", copies=0)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        create_backbone("photometric_mean", backbone="tiny_test", seed=-1)
    with pytest.raises(ValueError, match="photometric takes the fields"):
        create_backbone("photometric_mean", backbone="tiny_test", photometric={"jitter": 1})
    with pytest.raises(ValueError, match="retexture is a probability"):
        create_backbone("photometric_mean", backbone="tiny_test", photometric={"retexture": 2.0})
    with pytest.raises(ValueError, match="must take an RGB image"):
        create_backbone("photometric_mean", backbone="shaded_depth", backbone_kwargs={"backbone": "tiny_test"})
    keys = {repr(create_backbone("photometric_mean", backbone="tiny_test", **kw).config())
            for kw in ({}, {"copies": 2}, {"seed": 1}, {"photometric": {"blur": 0.0}})}
    assert len(keys) == 4  # every setting keys the feature cache


def test_the_bench_option_is_a_training_setting_of_the_feature_methods_only(tmp_path):
    from semcorr.bench.command import parse
    from semcorr.bench.report import _feature_image_text

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    mean, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--feature-image", "rgb-mean"])
    for method in ("semcorr-nosem", "taxpose", "semcorr-whole"):
        assert mean.run_key(method) == plain.run_key(method)
    for method in ("semcorr", "semcorr-whole-sem"):
        key = mean.train_key(method)
        assert key["backbone"] == "photometric_mean"
        assert key["backbone_kwargs"] == {"backbone": plain.profile.backbone}
        assert {**key, "backbone": "x", "backbone_kwargs": "x"} == {**plain.train_key(method), "backbone": "x",
                                                                    "backbone_kwargs": "x"}
    assert "8 photometric copies" in _feature_image_text(mean)
