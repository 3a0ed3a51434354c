"""Behavioural contract checks for ``semcorr.part_matchers`` plugins.

:func:`check_part_matcher` runs on any :class:`~semcorr.contracts.PartMatcher` on a small constructed case
(:func:`synthetic_pair`): two images of different sizes, each with a blue box "object" whose one corner is a
red square "part" on a grey, lightly noisy background. Cheap with a small backbone (``tiny_test``). For a
matcher with ``needs_depth`` the case has depth too: a wall 1 m from the camera, the box 0.6 m away, its red
corner standing 5 cm proud of it (so geometry alone tells the part from the other corners).
"""

from __future__ import annotations

import numpy as np

from semcorr.contracts.part_matcher import PartMatcher
from semcorr.types import DepthView, Intrinsics, PartMatch


def _scene(shape: tuple[int, int], box: tuple[int, int, int, int], part: int, rng: np.random.Generator):
    H, W = shape
    r0, c0, h, w = box
    image = np.full((H, W, 3), 128.0) + rng.normal(0.0, 6.0, (H, W, 3))
    obj = np.zeros((H, W), bool)
    obj[r0:r0 + h, c0:c0 + w] = True
    roi = np.zeros((H, W), bool)
    roi[r0:r0 + part, c0:c0 + part] = True
    image[obj] = (40, 70, 200)
    image[roi] = (220, 30, 30)
    image[obj] += rng.normal(0.0, 6.0, (int(obj.sum()), 3))
    return np.clip(image, 0, 255).astype(np.uint8), obj, roi


def _depth_view(obj: np.ndarray, roi: np.ndarray) -> DepthView:
    H, W = obj.shape
    depth = np.full((H, W), 1.0, np.float32)
    depth[obj] = 0.6
    depth[roi] = 0.55
    return DepthView(depth, Intrinsics(100.0, 100.0, W / 2, H / 2, W, H), up=np.array([0.0, -1.0, 0.0]))


def synthetic_pair(seed: int = 0) -> dict[str, np.ndarray]:
    """Demo (96 × 112) and novel (88 × 120) images with object and part masks (see module docstring).

    Keys: ``demo_image``, ``demo_object_mask``, ``demo_roi_mask``, ``novel_image``, ``novel_object_mask``,
    ``novel_roi_mask`` (the true transferred region), and ``demo_depth`` / ``novel_depth``
    (:class:`~semcorr.types.DepthView`, see the module docstring)."""
    rng = np.random.default_rng(seed)
    d_img, d_obj, d_roi = _scene((96, 112), (20, 24, 56, 64), 26, rng)
    n_img, n_obj, n_roi = _scene((88, 120), (14, 40, 50, 60), 24, rng)
    return {"demo_image": d_img, "demo_object_mask": d_obj, "demo_roi_mask": d_roi,
            "novel_image": n_img, "novel_object_mask": n_obj, "novel_roi_mask": n_roi,
            "demo_depth": _depth_view(d_obj, d_roi), "novel_depth": _depth_view(n_obj, n_roi)}


#: the five positional arguments of ``match``, and the two depth keyword arguments of a ``needs_depth`` matcher
IMAGE_KEYS = ("demo_image", "demo_roi_mask", "novel_image", "demo_object_mask", "novel_object_mask")
DEPTH_KEYS = ("demo_depth", "novel_depth")


def _check_result(result, shape, name: str, what: str) -> None:
    assert isinstance(result, PartMatch), f"{name}: match returned {type(result).__name__}, not a PartMatch ({what})"
    assert isinstance(result.mask, np.ndarray), f"{name}: mask is a {type(result.mask).__name__} ({what})"
    assert result.mask.dtype == np.bool_, f"{name}: mask dtype {result.mask.dtype}, expected bool ({what})"
    assert result.mask.shape == shape, f"{name}: mask shape {result.mask.shape}, novel image is {shape} ({what})"
    score = result.score
    assert isinstance(score, (float, np.floating)) and np.isfinite(score) and 0.0 <= score <= 1.0, (
        f"{name}: score {score!r} is not a float in [0, 1] ({what})")
    if not result.mask.any():
        assert score == 0.0, f"{name}: empty mask with score {score} (an empty result must score 0) ({what})"


def check_part_matcher(matcher: PartMatcher) -> None:
    """Assert the behaviour the :class:`PartMatcher` contract promises. Raises ``AssertionError``."""
    name = type(matcher).__name__
    assert isinstance(matcher, PartMatcher), f"{name} is not a semcorr PartMatcher"
    case = synthetic_pair()
    depth = {k: case[k] for k in DEPTH_KEYS} if matcher.needs_depth else {}
    inputs = {k: case[k].copy() for k in IMAGE_KEYS}
    shape = case["novel_image"].shape[:2]

    result = matcher.match(*(inputs[k] for k in IMAGE_KEYS), **depth)
    _check_result(result, shape, name, "obvious case")
    for key in IMAGE_KEYS:
        assert np.array_equal(inputs[key], case[key]), f"{name}: match modified its input {key} in place"
    pred, truth = result.mask, case["novel_roi_mask"]
    assert pred.any(), f"{name}: empty mask on the obvious case (a red corner on a blue box)"
    near = np.zeros_like(truth)
    rows, cols = np.nonzero(truth)
    near[max(0, rows.min() - 8):rows.max() + 9, max(0, cols.min() - 8):cols.max() + 9] = True
    precision = (pred & near).sum() / pred.sum()
    recall = (pred & truth).sum() / truth.sum()
    assert precision >= 0.5, f"{name}: only {precision:.0%} of the predicted mask lies on/near the red part"
    assert recall >= 0.3, f"{name}: the predicted mask covers only {recall:.0%} of the red part"
    assert score_ok(result.score), f"{name}: score {result.score} on the obvious case should be > 0"

    again = matcher.match(*(case[k] for k in IMAGE_KEYS), **depth)
    assert np.array_equal(again.mask, result.mask) and abs(again.score - result.score) < 1e-6, (
        f"{name}: two identical calls gave different results (must be deterministic)")

    bare_args = (case["demo_image"], case["demo_roi_mask"], case["novel_image"])
    if matcher.needs_object_masks:
        try:
            matcher.match(*bare_args, **depth)
        except ValueError:
            pass
        else:
            raise AssertionError(f"{name}: needs_object_masks is set but a call without them did not raise ValueError")
    else:
        _check_result(matcher.match(*bare_args, **depth), shape, name, "without object masks")
    if matcher.needs_depth:
        try:
            matcher.match(*(case[k] for k in IMAGE_KEYS))
        except ValueError:
            pass
        else:
            raise AssertionError(f"{name}: needs_depth is set but a call without depth did not raise ValueError")

    for bad, why in (
        ({"demo_roi_mask": np.zeros_like(case["demo_roi_mask"])}, "empty demo_roi_mask"),
        ({"demo_roi_mask": case["demo_roi_mask"][:-1]}, "demo_roi_mask of the wrong shape"),
        ({"novel_object_mask": case["novel_object_mask"][:, :-1]}, "novel_object_mask of the wrong shape"),
        ({"demo_object_mask": case["novel_object_mask"]}, "demo_object_mask of the novel image's shape"),
    ):
        kwargs = {**{k: case[k] for k in IMAGE_KEYS}, **depth, **bad}
        try:
            matcher.match(**kwargs)
        except ValueError:
            continue
        raise AssertionError(f"{name}: {why} did not raise ValueError")


def score_ok(score: float) -> bool:
    return 0.0 < float(score) <= 1.0
