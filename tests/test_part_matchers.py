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


def test_config_is_json(tiny_matchers):
    import json

    for m in tiny_matchers.values():
        cfg = json.loads(json.dumps(m.config()))
        assert cfg["backbone"] == "tiny_test" and cfg["input_size"] == 64


# ------------------------------------------------------------------------------ simulated RoI transfer
#: measured on this pair with the defaults (dinov2_vits14, 224², 2-core CPU, benchmarks/part_matcher_iou.py):
#: manipulandum IoU 0.559, manipulator 0.0 (the demo's rim sector faces the other way on this novel pair)
MANIPULANDUM_IOU_FLOOR = 0.4


@pytest.mark.slow
def test_affcorrs_iou_on_a_simulated_novel_pair(tmp_path):
    pytest.importorskip("pybullet")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import part_matcher_iou as bench
    finally:
        sys.path.pop(0)
    demo = bench.make_case("train", 0, 1, 0, str(tmp_path))
    novel = bench.make_case("test", 0, 1, 1, str(tmp_path))
    matcher = create_part_matcher("affcorrs")
    row = bench.transfer(matcher, demo, novel, "manipulandum")
    assert row["iou"] >= MANIPULANDUM_IOU_FLOOR, f"manipulandum IoU {row['iou']:.3f} < {MANIPULANDUM_IOU_FLOOR}"
    assert row["precision"] >= 0.5 and 0.0 < row["score"] <= 1.0, row
    other = bench.transfer(matcher, demo, novel, "manipulator")
    assert 0.0 <= other["iou"] <= 1.0 and 0.0 <= other["score"] <= 1.0
