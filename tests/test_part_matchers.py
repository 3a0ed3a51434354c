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
from semcorr.testing.part_matchers import DEPTH_KEYS, IMAGE_KEYS, check_part_matcher, synthetic_pair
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


def _iou_benchmark():
    """``benchmarks/part_matcher_iou.py`` as a module (its simulated cases need PyBullet)."""
    pytest.importorskip("pybullet")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import part_matcher_iou
    finally:
        sys.path.pop(0)
    return part_matcher_iou


@pytest.mark.slow
def test_affcorrs_iou_on_simulated_novel_pairs(tmp_path):
    bench = _iou_benchmark()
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


# ------------------------------------------------------------------------------ 3-D registration matcher
def _depth_case():
    case = synthetic_pair()
    return case, {k: case[k] for k in DEPTH_KEYS}


def test_registration_follows_the_geometry_not_the_colour():
    """The novel box seen from behind (turned 180° about up): its red corner is flat, and the top-right corner
    is set 5 cm back, as the demo's proud corner looks from behind → that corner is the part."""
    from semcorr.types import DepthView

    case, depth = _depth_case()
    obj = case["novel_object_mask"]
    rows, cols = np.nonzero(obj)
    proud = np.zeros_like(obj)
    proud[rows.min():rows.min() + 24, cols.max() + 1 - 24:cols.max() + 1] = True
    novel_depth = np.where(obj, 0.6, 1.0).astype(np.float32)
    novel_depth[proud] = 0.65
    view = DepthView(novel_depth, case["novel_depth"].intrinsics, case["novel_depth"].up)
    m = create_part_matcher("registration")
    result = m.match(case["demo_image"], case["demo_roi_mask"], case["novel_image"], case["demo_object_mask"], obj,
                     demo_depth=case["demo_depth"], novel_depth=view)
    assert result.mask.any() and 0.0 < result.score <= 1.0
    assert (result.mask & proud).sum() / result.mask.sum() >= 0.8
    assert (result.mask & case["novel_roi_mask"]).sum() / result.mask.sum() <= 0.2
    # the same call with the flat red corner back on the geometry's side: the colour's corner again
    again = m.match(case["demo_image"], case["demo_roi_mask"], case["novel_image"], case["demo_object_mask"], obj,
                    **depth)
    assert (again.mask & case["novel_roi_mask"]).sum() / again.mask.sum() >= 0.8


def test_registration_rotations_any_also_finds_the_part():
    case, depth = _depth_case()
    m = create_part_matcher("registration", rotations="any", n_yaw=4)
    result = m.match(*(case[k] for k in IMAGE_KEYS), **depth)
    truth = case["novel_roi_mask"]
    assert (result.mask & truth).sum() / result.mask.sum() >= 0.7 and (result.mask & truth).sum() / truth.sum() >= 0.7


def test_registration_bad_inputs_and_settings():
    from semcorr.types import DepthView

    case, depth = _depth_case()
    m = create_part_matcher("registration")
    args = tuple(case[k] for k in IMAGE_KEYS)
    with pytest.raises(ValueError, match="demo_depth is required"):
        m.match(*args)
    with pytest.raises(ValueError, match="novel_object_mask is required"):
        m.match(*args[:4], None, **depth)
    short = DepthView(case["novel_depth"].depth[:-1], case["novel_depth"].intrinsics, case["novel_depth"].up)
    with pytest.raises(ValueError, match=r"novel_depth.depth has shape \(87, 120\)"):
        m.match(*args, demo_depth=depth["demo_depth"], novel_depth=short)
    millimetres = DepthView(case["demo_depth"].depth * 1000, case["demo_depth"].intrinsics, case["demo_depth"].up)
    with pytest.raises(ValueError, match="only 0 points with valid depth.*metres"):
        m.match(*args, demo_depth=millimetres, novel_depth=depth["novel_depth"])
    no_up = DepthView(case["demo_depth"].depth, case["demo_depth"].intrinsics, np.zeros(3))
    with pytest.raises(ValueError, match="demo_depth.up must be a finite non-zero"):
        m.match(*args, demo_depth=no_up, novel_depth=depth["novel_depth"])
    for kwargs, what in (({"rotations": "sideways"}, "rotations"), ({"radius": -1.0}, "radius"),
                         ({"n_yaw": 0}, "n_yaw"), ({"max_points": 8}, "max_points")):
        with pytest.raises(ValueError, match=what):
            create_part_matcher("registration", **kwargs)


def test_transfer_regions_gives_depth_only_to_matchers_that_need_it():
    """A 2-D matcher keeps its five-argument signature; a needs_depth matcher gets both images' DepthView, the
    demo's with the demonstration's table normal as up, the scene's with its own table normal or the caller's up."""
    from semcorr.inference import scene_up, transfer_regions
    from semcorr.types import Demonstration, ObjectCloud, RegionOfInteraction, RGBDFrame, Scene

    case, depth = _depth_case()
    up = np.array([0.0, -1.0, 0.0])
    empty = ObjectCloud(np.zeros((0, 3)), np.zeros((0, 2), np.int64), np.zeros((0, 0), np.float32))
    demo = Demonstration([RGBDFrame(case["demo_image"], depth["demo_depth"].depth)], depth["demo_depth"].intrinsics,
                         case["demo_object_mask"], case["demo_object_mask"])
    roi = RegionOfInteraction(empty, empty, np.eye(4), case["demo_roi_mask"], case["demo_roi_mask"], 0,
                              np.zeros((2, 3)), 0.01, up=up)
    scene = Scene(RGBDFrame(case["novel_image"], depth["novel_depth"].depth), depth["novel_depth"].intrinsics,
                  case["novel_object_mask"], case["novel_object_mask"])
    seen = []

    class Flat(PartMatcher):
        def match(self, demo_image, demo_roi_mask, novel_image, demo_object_mask=None, novel_object_mask=None):
            seen.append("flat")
            return PartMatch(np.asarray(novel_object_mask, bool), 0.5)

    class Deep(Flat):
        needs_depth = True

        def match(self, *args, demo_depth=None, novel_depth=None):
            seen.append((demo_depth, novel_depth))
            return PartMatch(np.asarray(args[4], bool), 0.5)

    regions = transfer_regions(Flat(), demo, roi, scene)
    assert seen == ["flat", "flat"] and regions.mask_a.sum() == case["novel_object_mask"].sum()
    transfer_regions(Deep(), demo, roi, scene)
    demo_view, novel_view = seen[-1]
    assert np.array_equal(demo_view.up, up) and np.allclose(novel_view.up, scene_up(scene))
    assert demo_view.depth is demo.frames[0].depth and novel_view.intrinsics == scene.intrinsics
    # the scene's table normal faces the camera (the flat background), and an up given by the caller is used as is
    assert novel_view.up[2] < -0.99
    given = np.array([0.0, -0.6, -0.8])
    transfer_regions(Deep(), demo, roi, scene, up=given)
    assert np.array_equal(seen[-1][1].up, given)


#: measured with the defaults (benchmarks/part_matcher_iou.py, 2-core CPU): novel pair test 0→1 seed 1,
#: manipulator IoU 0.45, manipulandum 0.52 (the true-rotation reference: 0.41, 0.51). Mean over 10 pairs 0.31.
REGISTRATION_IOU_FLOORS = {"manipulator": 0.38, "manipulandum": 0.42}


@pytest.mark.slow
def test_registration_iou_on_a_simulated_novel_pair(tmp_path):
    bench = _iou_benchmark()
    demo = bench.make_case("train", 0, 1, 0, str(tmp_path))
    novel = bench.make_case("test", 0, 1, 1, str(tmp_path))
    matcher = create_part_matcher("registration")
    for role, floor in REGISTRATION_IOU_FLOORS.items():
        row = bench.transfer(matcher, demo, novel, role)
        assert row["iou"] >= floor, f"{role} IoU {row['iou']:.3f} < {floor}"
        assert 0.0 < row["score"] <= 1.0 and row["pred_pixels"] < 0.6 * int(novel.object_masks[role].sum()), row
    reference = bench.true_rotation_transfer(matcher, demo, novel, "manipulandum")
    assert reference["iou"] >= 0.4, reference


@pytest.mark.parametrize("name", NAMES)
def test_demonstration_descriptors_from_the_disk_cache(tmp_path, name):
    """With a descriptor cache, a fresh matcher (a new process) takes the demonstration's crop descriptors from
    disk instead of the backbone, and matches exactly as the matcher that computed them; a corrupt entry is
    computed again and replaced."""
    from semcorr.perception.features import FeatureCache

    case = synthetic_pair()
    args = (case["demo_image"], case["demo_roi_mask"], case["novel_image"], case["demo_object_mask"],
            case["novel_object_mask"])
    plain = create_part_matcher(name, **TINY).match(*args)

    def counted(matcher):
        calls = []
        forward = matcher.backbone.forward
        matcher.backbone.forward = lambda x: calls.append(tuple(x.shape)) or forward(x)
        return calls

    first = create_part_matcher(name, **TINY)
    first.use_descriptor_cache(FeatureCache(tmp_path))
    first_calls = counted(first)
    result = first.match(*args)
    entries = sorted(tmp_path.glob("*.npy"))
    assert len(first_calls) == 2 and len(entries) == 1  # demo and novel crops; the demo's is kept
    np.testing.assert_array_equal(result.mask, plain.mask)

    again = create_part_matcher(name, **TINY)
    again.use_descriptor_cache(FeatureCache(tmp_path))
    again_calls = counted(again)
    repeat = again.match(*args)
    assert len(again_calls) == 1 and again.descriptor_cache.hits == 1  # the novel crop only
    np.testing.assert_array_equal(repeat.mask, plain.mask)
    assert repeat.score == pytest.approx(plain.score, abs=0.0)

    entries[0].write_bytes(b"not an array")
    mended = create_part_matcher(name, **TINY)
    mended.use_descriptor_cache(FeatureCache(tmp_path))
    mended_calls = counted(mended)
    np.testing.assert_array_equal(mended.match(*args).mask, plain.mask)
    assert len(mended_calls) == 2
    assert np.load(entries[0]).dtype == np.float32  # replaced by a readable entry


def test_an_unwritable_descriptor_cache_is_a_warning(tmp_path, caplog):
    from semcorr.perception.features import FeatureCache

    case = synthetic_pair()
    args = (case["demo_image"], case["demo_roi_mask"], case["novel_image"], case["demo_object_mask"],
            case["novel_object_mask"])
    blocked = tmp_path / "not-a-folder"
    blocked.write_text("a file where the cache folder would be")
    matcher = create_part_matcher("affcorrs", **TINY)
    matcher.use_descriptor_cache(FeatureCache(blocked))
    with caplog.at_level("WARNING"):
        result = matcher.match(*args)
    np.testing.assert_array_equal(result.mask, create_part_matcher("affcorrs", **TINY).match(*args).mask)
    assert "could not keep the demonstration's descriptors" in caplog.text and str(blocked) in caplog.text
