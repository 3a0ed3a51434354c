"""Shaded-depth images (:mod:`semcorr.perception.shading`), the ``shaded_depth`` backbone wrapper, and the
depth-taking backbone path of :func:`extract_features`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from semcorr.perception.features import FeatureCache, FeatureSettings, extract_features
from semcorr.perception.shading import AMBIENT, BACKGROUND, shaded_depth, smooth_depth, surface_normals
from semcorr.registry import create_backbone, create_part_matcher
from semcorr.types import Intrinsics

H, W = 48, 64
INTR = Intrinsics(60.0, 60.0, W / 2, H / 2, W, H)


def plane_depth(normal, distance: float = 0.8) -> np.ndarray:
    """(H, W) depth of the plane {p : n · p = n · (0, 0, distance)} seen through INTR."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u + 0.5 - INTR.cx) / INTR.fx, (v + 0.5 - INTR.cy) / INTR.fy, np.ones((H, W))], -1)
    t = (n @ np.array([0.0, 0.0, distance])) / (rays @ n)
    return (t * rays[..., 2]).astype(np.float32)


def expected_grey(normal) -> np.ndarray:
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u + 0.5 - INTR.cx) / INTR.fx, (v + 0.5 - INTR.cy) / INTR.fy, np.ones((H, W))], -1)
    to_camera = -rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    return 255 * (AMBIENT + (1 - AMBIENT) * np.clip(np.abs(to_camera @ n), 0, 1))


@pytest.mark.parametrize("normal", [(0, 0, -1), (0.5, 0, -1), (0, -0.8, -1), (0.3, 0.4, -1)])
@pytest.mark.parametrize("smooth_px", [0.0, 2.0])
def test_a_plane_is_shaded_by_the_cosine_to_the_camera(normal, smooth_px):
    """Every pixel of a plane is the Lambertian head-light value n · l: to one grey level from the raw depth, to
    three once smoothed (the bilateral filter's range weights bend a steep plane a little)."""
    img = shaded_depth(plane_depth(normal), INTR, smooth_px=smooth_px)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 0], img[..., 2])
    inner = (slice(3, -3), slice(3, -3))  # the smoothing window reaches the image border
    assert np.abs(img[..., 0][inner].astype(float) - expected_grey(normal)[inner]).max() <= (1.5 if smooth_px == 0 else 3.0)


def test_the_texture_does_not_reach_the_image_and_the_sign_of_the_normal_does_not_matter():
    """Shading depends on the depth alone; normals face the camera."""
    depth = plane_depth((0.4, 0.2, -1))
    n = surface_normals(depth, INTR, np.ones_like(depth, bool))
    v, u = np.mgrid[0:H, 0:W]
    points = np.stack([(u + 0.5 - INTR.cx) * depth / INTR.fx, (v + 0.5 - INTR.cy) * depth / INTR.fy, depth], -1)
    assert (np.sum(n * points, axis=-1) < 0).all()  # towards the camera
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)


def test_invalid_depth_is_background_and_a_depth_step_is_not_smoothed_across():
    depth = plane_depth((0, 0, -1), 0.6)
    depth[:, W // 2:] = 1.2  # a step of 0.6 m: another fronto-parallel plane behind
    depth[:4] = 0.0
    depth[4:8, :5] = np.nan
    img = shaded_depth(depth, INTR, smooth_px=3.0, smooth_m=0.01)[..., 0]
    assert (img[:4] == BACKGROUND).all() and (img[4:8, :5] == BACKGROUND).all()
    smoothed = smooth_depth(depth, np.isfinite(depth) & (depth > 0), 3.0, 0.01)
    assert np.abs(smoothed[10:, : W // 2 - 1] - 0.6).max() < 1e-4  # the far plane is not mixed in
    assert np.abs(smoothed[10:, W // 2 + 1:] - 1.2).max() < 1e-4
    far = expected_grey((0, 0, -1))
    assert np.abs(img[12:-3, 5: W // 2 - 3] - far[12:-3, 5: W // 2 - 3]).max() <= 1.5
    assert (img[12:-3, W // 2 - 1: W // 2 + 1] < 0.5 * far[12:-3, W // 2 - 1: W // 2 + 1]).all()  # the edge is dark


def test_smoothing_takes_the_noise_out_of_the_normals():
    """2 mm depth noise makes a raw-depth plane speckled; the default smoothing brings it back near flat."""
    rng = np.random.default_rng(0)
    depth = plane_depth((0.3, 0, -1)) + rng.normal(0, 0.002, (H, W)).astype(np.float32)
    truth = expected_grey((0.3, 0, -1))[8:-8, 8:-8]
    raw = shaded_depth(depth, INTR, smooth_px=0.0)[8:-8, 8:-8, 0]
    smooth = shaded_depth(depth, INTR, smooth_px=2.0, smooth_m=0.01)[8:-8, 8:-8, 0]
    err_raw, err_smooth = np.abs(raw - truth).mean(), np.abs(smooth - truth).mean()
    assert err_smooth < 0.5 * err_raw, (err_raw, err_smooth)


def test_bad_depth_is_a_clear_error():
    with pytest.raises(ValueError, match=r"must be \(H, W\)"):
        shaded_depth(np.zeros((H, W, 1)), INTR)
    with pytest.raises(ValueError, match="intrinsics are for"):
        shaded_depth(np.zeros((H + 1, W)), INTR)


# ----------------------------------------------------------------------------- the backbone wrapper
def frame():
    color = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = plane_depth((0.3, 0.2, -1))
    depth[20:30, 20:40] -= 0.05  # a box in front of the plane
    mask = np.zeros((H, W), bool)
    mask[14:36, 14:46] = True
    return color, depth, mask


def test_the_wrapper_runs_its_backbone_on_the_shaded_depth_whatever_the_paint():
    color, depth, mask = frame()
    tiny = create_backbone("tiny_test")
    wrapped = create_backbone("shaded_depth", backbone="tiny_test")
    assert wrapped.needs_depth and wrapped.in_channels == 3 and wrapped.feature_dim == tiny.feature_dim
    a = extract_features(color, wrapped, [mask], depth=depth, intrinsics=INTR)
    b = extract_features(255 - color, wrapped, [mask], depth=depth, intrinsics=INTR)  # repainted
    assert torch.equal(a.features, b.features)
    shaded = extract_features(shaded_depth(depth, INTR), tiny, [mask])
    assert torch.allclose(a.features, shaded.features)
    rgb = extract_features(color, tiny, [mask])
    assert not torch.allclose(a.features, rgb.features)


def test_rgb_plus_shaded_puts_both_descriptors_side_by_side():
    color, depth, mask = frame()
    tiny = create_backbone("tiny_test")
    both = create_backbone("shaded_depth", backbone="tiny_test", image="rgb+shaded")
    assert both.in_channels == 6 and both.feature_dim == 2 * tiny.feature_dim
    fmap = extract_features(color, both, [mask], depth=depth, intrinsics=INTR)
    rgb = extract_features(color, tiny, [mask])
    shaded = extract_features(shaded_depth(depth, INTR), tiny, [mask])
    assert torch.allclose(fmap.features, torch.cat([rgb.features, shaded.features]))
    with pytest.raises(ValueError, match=r"\(B, 6, H, W\)"):
        both(torch.rand(1, 3, 32, 32))


def test_a_depth_backbone_without_depth_and_the_cache_key_are_handled():
    color, depth, mask = frame()
    wrapped = create_backbone("shaded_depth", backbone="tiny_test")
    with pytest.raises(ValueError, match="pass the frame's depth and intrinsics"):
        extract_features(color, wrapped, [mask])
    keys = {FeatureCache.key(wrapped.input_image(color, d, INTR), wrapped, FeatureSettings(), (0, 0, H, W), (H, W))
            for d in (depth, depth + 0.01)}
    assert len(keys) == 2  # another depth is another cache entry
    other = create_backbone("shaded_depth", backbone="tiny_test", smooth_px=0.0)
    assert other.config() != wrapped.config()  # the smoothing keys the cache too


def test_the_wrapper_refuses_bad_settings():
    with pytest.raises(ValueError, match="image must be one of"):
        create_backbone("shaded_depth", backbone="tiny_test", image="depth")
    with pytest.raises(ValueError, match="smooth_px must be a non-negative number"):
        create_backbone("shaded_depth", backbone="tiny_test", smooth_px=-1)
    with pytest.raises(ValueError, match="must take an RGB image"):
        create_backbone("shaded_depth", backbone="shaded_depth", backbone_kwargs={"backbone": "tiny_test"})


@pytest.mark.parametrize("name", ["nearest_neighbor", "affcorrs"])
def test_a_matcher_on_the_shaded_depth_takes_the_depth_and_ignores_the_paint(name):
    """A backbone matcher built with shaded_depth needs both images' depth, and repainting either image leaves
    its match as it was. (The contract suite's case is a part told apart by its colour alone, which shading
    cannot see.)"""
    from semcorr.types import DepthView

    kwargs = {"backbone": "shaded_depth", "backbone_kwargs": {"backbone": "tiny_test"}, "input_size": 64}
    matcher = create_part_matcher(name, **kwargs)
    assert matcher.needs_depth and not create_part_matcher(name, backbone="tiny_test").needs_depth
    color, depth, mask = frame()
    part = np.zeros_like(mask)
    part[20:30, 20:40] = True
    view = DepthView(depth, INTR)
    a = matcher.match(color, part, color, mask, mask, demo_depth=view, novel_depth=view)
    b = matcher.match(color, part, 255 - color, mask, mask, demo_depth=view, novel_depth=view)
    assert np.array_equal(a.mask, b.mask) and a.score == pytest.approx(b.score)
    with pytest.raises(ValueError, match="pass novel_depth"):
        matcher.match(color, part, color, mask, mask, demo_depth=view)


@pytest.mark.parametrize("name", ["shaded_depth", "photometric_mean"])
def test_one_view_is_shaded_once_for_both_of_its_objects(monkeypatch, name):
    """Both objects of a view (one crop each) share the view's shading; another depth is shaded anew, and a
    caller changing the returned image in place does not change the next one."""
    import semcorr.perception.shading as shading_module

    calls = []
    real = shading_module.shaded_depth
    monkeypatch.setattr(shading_module, "shaded_depth", lambda *a, **k: calls.append(1) or real(*a, **k))
    color, depth, mask = frame()
    wrapped = create_backbone(name, backbone="tiny_test")
    first = wrapped.input_image(color, depth, INTR)
    first[:] = 0
    again = wrapped.input_image(color, depth.copy(), INTR)
    assert len(calls) == 1 and np.array_equal(again[..., -3:], real(depth, INTR))
    wrapped.input_image(color, depth + 0.01, INTR)
    assert len(calls) == 2
