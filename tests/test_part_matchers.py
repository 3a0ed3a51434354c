"""Part matchers (paper IV-C): contract suite, input errors, empty results, IoU on a simulated pair.

Empty results: both matchers return ``PartMatch(all-False mask, score 0.0)`` (documented in their classes);
bad input raises ``ValueError`` naming the argument.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from semcorr.contracts import PartMatcher
from semcorr.registry import create_part_matcher, list_part_matchers
from semcorr.testing import check_plugin
from semcorr.testing.part_matchers import check_part_matcher, synthetic_pair
from semcorr.types import PartMatch

NAMES = ("affcorrs", "nearest_neighbor")
TINY = {"backbone": "tiny_test", "input_size": 64}


@pytest.fixture(scope="module")
def tiny_matchers():
    return {name: create_part_matcher(name, **TINY) for name in NAMES}


def test_registered():
    assert set(NAMES) <= set(list_part_matchers())


@pytest.mark.parametrize("name", NAMES)
def test_contract_suite(name):
    check_plugin("part_matchers", name)


def test_checker_rejects_a_matcher_that_returns_the_whole_object():
    class WholeObject(PartMatcher):
        def match(self, demo_image, demo_roi_mask, novel_image, demo_object_mask=None, novel_object_mask=None):
            mask = novel_object_mask if novel_object_mask is not None else np.ones(novel_image.shape[:2], bool)
            return PartMatch(np.asarray(mask, bool), 1.0)

    with pytest.raises(AssertionError, match="near the red part"):
        check_part_matcher(WholeObject())


@pytest.mark.parametrize("name", NAMES)
def test_bad_inputs_raise_clear_errors(tiny_matchers, name):
    m, case = tiny_matchers[name], synthetic_pair()
    args = (case["demo_image"], case["demo_roi_mask"], case["novel_image"])
    with pytest.raises(ValueError, match="demo_roi_mask is empty"):
        m.match(case["demo_image"], np.zeros_like(case["demo_roi_mask"]), case["novel_image"])
    with pytest.raises(ValueError, match=r"demo_roi_mask has shape \(95, 112\).*demo_image"):
        m.match(case["demo_image"], case["demo_roi_mask"][:-1], case["novel_image"])
    with pytest.raises(ValueError, match="novel_object_mask has shape"):
        m.match(*args, case["demo_object_mask"], case["demo_object_mask"])
    with pytest.raises(ValueError, match="novel_object_mask is empty"):
        m.match(*args, case["demo_object_mask"], np.zeros_like(case["novel_object_mask"]))
    with pytest.raises(ValueError, match="demo_image must have dtype uint8"):
        m.match(case["demo_image"].astype(np.float32), case["demo_roi_mask"], case["novel_image"])
    with pytest.raises(ValueError, match=r"novel_image must be an \(H, W, 3\)"):
        m.match(case["demo_image"], case["demo_roi_mask"], case["novel_image"][..., 0])


@pytest.mark.parametrize("name", NAMES)
def test_no_match_gives_empty_mask_and_zero_score(tiny_matchers, name):
    """The novel object has no red part at all → nothing matches the demo's red corner."""
    case = synthetic_pair()
    novel = case["novel_image"].copy()
    novel[case["novel_roi_mask"]] = novel[case["novel_object_mask"] & ~case["novel_roi_mask"]][:1]
    result = tiny_matchers[name].match(case["demo_image"], case["demo_roi_mask"], novel, case["demo_object_mask"],
                                       case["novel_object_mask"])
    assert result.mask.shape == novel.shape[:2] and result.mask.dtype == np.bool_
    assert not result.mask.any()
    assert result.score == 0.0


def test_mask_stays_inside_the_novel_object(tiny_matchers):
    case = synthetic_pair()
    result = tiny_matchers["affcorrs"].match(case["demo_image"], case["demo_roi_mask"], case["novel_image"],
                                             case["demo_object_mask"], case["novel_object_mask"])
    assert result.mask.any() and not (result.mask & ~case["novel_object_mask"]).any()


def test_affcorrs_rejects_bad_settings():
    with pytest.raises(ValueError, match="n_part_clusters"):
        create_part_matcher("affcorrs", **TINY, n_part_clusters=0)
    with pytest.raises(ValueError, match="temp_forward"):
        create_part_matcher("affcorrs", **TINY, temp_forward=-1.0)
    with pytest.raises(ValueError, match="input_size"):
        create_part_matcher("affcorrs", backbone="tiny_test", input_size=4)


def test_affcorrs_rejects_bad_context_and_area_settings():
    with pytest.raises(ValueError, match="context_radii"):
        create_part_matcher("affcorrs", **TINY, context_radii=[0])
    with pytest.raises(ValueError, match="context_radii"):
        create_part_matcher("affcorrs", **TINY, context_radii=2)
    with pytest.raises(ValueError, match="context_weight"):
        create_part_matcher("affcorrs", **TINY, context_weight=-1.0)
    with pytest.raises(ValueError, match="area_prior"):
        create_part_matcher("affcorrs", **TINY, area_prior=float("nan"))


def test_context_descriptors_pool_only_over_the_object():
    import torch

    from semcorr_plugins.part_matchers.affcorrs import context_descriptors

    gen = torch.Generator().manual_seed(0)
    feats = torch.nn.functional.normalize(torch.randn(9, 11, 8, generator=gen), dim=-1)
    mask = np.zeros((9, 11), bool)
    mask[2:7, 3:9] = True
    out = context_descriptors(feats, mask, (1, 3), 2.0)
    assert out.shape == (9, 11, 24)
    assert torch.allclose(out.norm(dim=-1), torch.ones(9, 11), atol=1e-5)
    # the cell's own descriptor keeps weight 1 against 2 per pooled one: first block = f / sqrt(1 + 2² · 2)
    assert torch.allclose(out[4, 5, :8], feats[4, 5] / 3.0, atol=1e-5)
    # changing cells off the object leaves the object cells' descriptors unchanged ...
    other = feats.clone()
    other[~torch.from_numpy(mask)] = torch.nn.functional.normalize(torch.randn(int((~mask).sum()), 8, generator=gen),
                                                                   dim=-1)
    out2 = context_descriptors(other, mask, (1, 3), 2.0)
    assert torch.allclose(out[torch.from_numpy(mask)], out2[torch.from_numpy(mask)], atol=1e-6)
    # ... while changing an object cell changes its neighbours' context
    other[4, 5] = -other[4, 5]
    assert not torch.allclose(context_descriptors(other, mask, (1, 3), 2.0)[4, 6], out2[4, 6], atol=1e-3)
    assert context_descriptors(feats, mask, (), 2.0) is feats and context_descriptors(feats, mask, (1,), 0.0) is feats


def test_rescale_to_share_keeps_the_order_and_the_share():
    from semcorr_plugins.part_matchers.affcorrs import rescale_to_share

    rng = np.random.default_rng(0)
    cells = rng.uniform(0, 1, (12, 12)).astype(np.float32)
    cells /= cells.max()
    fg = np.zeros((12, 12), bool)
    fg[2:10, 1:11] = True  # 80 cells
    out = rescale_to_share(cells, fg, 0.25)
    assert int((out[fg] >= 0.5).sum()) == 20
    assert out.min() >= 0.0 and out.max() <= 1.0 + 1e-6
    order = np.argsort(cells[fg], kind="stable")
    assert np.all(np.diff(out[fg][order]) >= -1e-7)  # monotone
    assert np.isclose(out.max(), 1.0)


def test_config_is_json(tiny_matchers):
    import json

    for m in tiny_matchers.values():
        cfg = json.loads(json.dumps(m.config()))
        assert cfg["backbone"] == "tiny_test" and cfg["input_size"] == 64


# ------------------------------------------------------------------------------ simulated RoI transfer
#: measured with the defaults (dinov2_vits14, 224², context (1, 3) × 2, area_prior 1.5; 2-core CPU,
#: benchmarks/part_matcher_iou.py): novel pair test 0→1 seed 1, manipulandum IoU 0.43 (plain AffCorrs 0.50);
#: novel pair test 1→2 seed 2, manipulator IoU 0.37 (plain AffCorrs 0.27). Other pairs: see affcorrs.py.
MANIPULANDUM_IOU_FLOOR = 0.38
MANIPULATOR_IOU_FLOOR = 0.33


@pytest.mark.slow
def test_affcorrs_iou_on_simulated_novel_pairs(tmp_path):
    pytest.importorskip("pybullet")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import part_matcher_iou as bench
    finally:
        sys.path.pop(0)
    demo = bench.make_case("train", 0, 1, 0, str(tmp_path))
    matcher = create_part_matcher("affcorrs")
    novel = bench.make_case("test", 0, 1, 1, str(tmp_path))
    row = bench.transfer(matcher, demo, novel, "manipulandum")
    assert row["iou"] >= MANIPULANDUM_IOU_FLOOR, f"manipulandum IoU {row['iou']:.3f} < {MANIPULANDUM_IOU_FLOOR}"
    assert row["precision"] >= 0.45 and 0.0 < row["score"] <= 1.0, row
    other = bench.transfer(matcher, demo, novel, "manipulator")
    assert 0.0 <= other["iou"] <= 1.0 and 0.0 <= other["score"] <= 1.0
    novel2 = bench.make_case("test", 1, 2, 2, str(tmp_path))
    row2 = bench.transfer(matcher, demo, novel2, "manipulator")
    assert row2["iou"] >= MANIPULATOR_IOU_FLOOR, f"manipulator IoU {row2['iou']:.3f} < {MANIPULATOR_IOU_FLOOR}"
    # the part stays a part: about area_prior × the demo part's share of the object, not the whole object
    assert row2["pred_pixels"] < 0.5 * int(novel2.object_masks["manipulator"].sum()), row2
