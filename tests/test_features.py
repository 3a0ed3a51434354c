import numpy as np
import pytest
import torch

from semcorr.contracts import Backbone
from semcorr.perception.backproject import object_cloud
from semcorr.perception.features import (
    FeatureCache,
    FeatureSettings,
    attach_features,
    crop_box,
    extract_features,
    input_size,
    sample_feature_map,
)
from semcorr.registry import create_backbone
from semcorr.types import Intrinsics


class PositionBackbone(Backbone):
    """Feature of cell (i, j) = (row centre, col centre, 1000): encodes where each cell looks."""

    feature_dim = 3

    def __init__(self, patch_size: int = 8, stride: int = 4) -> None:
        super().__init__()
        self.patch_size, self.stride = patch_size, stride
        self.calls = 0

    def forward(self, images):
        self.calls += 1
        rows, cols = self.cell_centres(*images.shape[-2:])
        r = rows[:, None].expand(len(rows), len(cols))
        c = cols[None, :].expand(len(rows), len(cols))
        f = torch.stack([r, c, torch.full_like(r, 1000.0)])
        return f[None].expand(images.shape[0], -1, -1, -1).to(images.device)


def test_sample_feature_map_hand_computed():
    fmap = torch.arange(12, dtype=torch.float32).reshape(1, 1, 3, 4)  # f[i, j] = 4 i + j
    rows = torch.tensor([4.0, 12.0, 20.0])  # patch 8, stride 8
    cols = torch.tensor([4.0, 12.0, 20.0, 28.0])
    coords = torch.tensor([[[4.0, 4.0], [12.0, 20.0], [8.0, 16.0], [6.0, 26.0], [0.0, 100.0]]])
    out = sample_feature_map(fmap, coords, rows, cols)[0, :, 0]
    # centre of cell (0,0); centre of (1,2); midway between (0,1),(0,2),(1,1),(1,2); a quarter/three-quarter
    # point; beyond the border -> clamped to cell (0, 3)
    expected = [0.0, 6.0, (1 + 2 + 5 + 6) / 4, 0.75 * (0.25 * 2 + 0.75 * 3) + 0.25 * (0.25 * 6 + 0.75 * 7), 3.0]
    np.testing.assert_allclose(out.numpy(), expected, atol=1e-5)


def test_crop_and_input_size():
    mask = np.zeros((100, 200), bool)
    mask[40:60, 50:90] = True
    settings = FeatureSettings(crop=True, crop_margin=0.25, image_size=64)
    assert crop_box([mask], (100, 200), settings) == (30, 40, 70, 100)
    assert crop_box([mask], (100, 200), FeatureSettings(crop=False)) == (0, 0, 100, 200)
    bb = PositionBackbone(patch_size=14, stride=14)
    h, w = input_size((40, 60), bb, 64)
    assert (h - 14) % 14 == 0 and (w - 14) % 14 == 0 and w == 70 and h == 42
    with pytest.raises(ValueError, match="masks are empty"):
        crop_box([np.zeros((10, 10), bool)], (10, 10), settings)


@pytest.mark.parametrize("settings", [FeatureSettings(crop=False, image_size=None),
                                      FeatureSettings(crop=True, crop_margin=0.2, image_size=96)])
def test_features_stay_aligned_through_filters(settings):
    intr = Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)
    rng = np.random.default_rng(0)
    depth = np.full((120, 160), 1.5, np.float32)
    depth[30:70, 40:100] = 0.8 + rng.normal(0, 1e-3, (40, 60)).astype(np.float32)
    depth[50, 60] = 2.9  # flying pixel, removed by outlier filtering
    depth[40, 45] = 0.0  # invalid
    mask = np.zeros((120, 160), bool)
    mask[30:70, 40:100] = True
    cloud = object_cloud(depth, intr, mask, nb_neighbors=10)
    assert len(cloud) == 40 * 60 - 2
    image = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    fmap = extract_features(image, PositionBackbone(), [mask], settings)
    cloud = attach_features(cloud, fmap)
    np.testing.assert_allclose(np.linalg.norm(cloud.features, axis=1), 1.0, atol=1e-5)
    # decode the continuous input-image position from each feature and map it back to the original pixel
    top, left, bottom, right = fmap.box
    y_in = cloud.features[:, 0] / cloud.features[:, 2] * 1000
    x_in = cloud.features[:, 1] / cloud.features[:, 2] * 1000
    v = y_in * (bottom - top) / fmap.input_hw[0] + top - 0.5
    u = x_in * (right - left) / fmap.input_hw[1] + left - 0.5
    np.testing.assert_allclose(np.stack([v, u], -1), cloud.pixels, atol=0.05)
    # subsets keep rows aligned
    sub = cloud.subset(np.arange(0, len(cloud), 7))
    np.testing.assert_array_equal(sub.features, cloud.features[::7])




def _counting(backbone):
    calls = {"n": 0}
    forward = backbone.forward

    def counted(x):
        calls["n"] += 1
        return forward(x)

    backbone.forward = counted
    return calls


def test_cache_hit_miss(tmp_path):
    backbone = create_backbone("tiny_test")
    calls = _counting(backbone)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (64, 80, 3), dtype=np.uint8)
    mask = np.zeros((64, 80), bool)
    mask[10:40, 20:60] = True
    cache = FeatureCache(tmp_path / "features")
    settings = FeatureSettings(image_size=48)
    f1 = extract_features(image, backbone, [mask], settings, cache)
    assert calls["n"] == 1 and cache.misses == 1 and cache.hits == 0
    assert len(list((tmp_path / "features").glob("*.npy"))) == 1
    f2 = extract_features(image, backbone, [mask], settings, cache)
    assert calls["n"] == 1 and cache.hits == 1
    torch.testing.assert_close(f1.features, f2.features)
    pix = np.array([[20, 30], [35, 55]])
    np.testing.assert_array_equal(f1.sample(pix), f2.sample(pix))
    # every part of the key matters
    extract_features(image, backbone, [mask], FeatureSettings(image_size=64), cache)  # settings
    assert calls["n"] == 2
    image2 = image.copy()
    image2[0, 0, 0] ^= 1
    extract_features(image2, backbone, [mask], settings, cache)  # image content
    assert calls["n"] == 3
    mask2 = mask.copy()
    mask2[5, 5] = True
    extract_features(image, backbone, [mask2], settings, cache)  # crop
    assert calls["n"] == 4
    other = create_backbone("tiny_test", seed=1)  # backbone config
    other_calls = _counting(other)
    extract_features(image, other, [mask], settings, cache)
    assert other_calls["n"] == 1
    assert cache.misses == 5 and cache.hits == 1
    # a corrupt entry is recomputed and replaced
    key_files = sorted((tmp_path / "features").glob("*.npy"))
    for p in key_files:
        p.write_bytes(b"garbage")
    extract_features(image, backbone, [mask], settings, cache)
    assert calls["n"] == 5
    extract_features(image, backbone, [mask], settings, cache)
    assert calls["n"] == 5


def test_nothing_cached_from_a_failed_forward(tmp_path):
    class Broken(PositionBackbone):
        def forward(self, images):
            raise RuntimeError("boom")

    class WrongShape(PositionBackbone):
        def forward(self, images):
            return torch.zeros(1, 3, 2, 2)

    cache = FeatureCache(tmp_path / "c")
    image = np.zeros((32, 32, 3), np.uint8)
    with pytest.raises(RuntimeError, match="boom"):
        extract_features(image, Broken(), None, FeatureSettings(crop=False), cache)
    with pytest.raises(ValueError, match="its contract says"):
        extract_features(image, WrongShape(), None, FeatureSettings(crop=False), cache)
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())
    with pytest.raises(ValueError, match="uint8 RGB"):
        extract_features(np.zeros((32, 32), np.uint8), PositionBackbone())


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert FeatureCache().dir == tmp_path / "semcorr" / "features"
