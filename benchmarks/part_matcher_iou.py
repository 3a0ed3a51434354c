"""How well do the part matchers transfer a demo's regions of interaction onto novel mugs? (paper IV-C)

One simulated Mug-Pour training demonstration (``generate_mugs("train")``, mugs ``--train-pair``) is
processed into 2-D RoI masks (ground-truth tracker, ``closest_contact`` RoI, geometry only). Each novel pair
of test-family mugs gets its own oracle demonstration, processed the same way: its first frame is the
novel image, its RoI masks are the truth. Every matcher transfers the training demo's manipulator (A) and
manipulandum (B) RoI masks onto the novel first image, object masks given; reported: IoU per role, mean
IoU, precision / recall of the predicted mask, score and seconds per match, and two references: the IoU
of predicting the whole novel object, and ``registration at the true rotation`` — the ``registration``
matcher's 3-D transfer started from the simulator's true rotation between the two objects (one hypothesis,
ICP still fits translation and scale). The latter bounds what any transfer of the demo's single view can
reach: the demo shows only part of the region, and a novel mug of other proportions has its own region.

    OMP_NUM_THREADS=1 python benchmarks/part_matcher_iou.py --pairs 10 --out /tmp/part_matcher_iou.json
    # the 3-D matcher alone, rotations searched over the whole sphere instead of about the table's up:
    OMP_NUM_THREADS=1 python benchmarks/part_matcher_iou.py --pairs 10 --matchers registration \
        --matcher-kwargs '{"registration": {"rotations": "any"}}'
    # plain AffCorrs (no spatial context, no area prior), for comparison:
    OMP_NUM_THREADS=1 python benchmarks/part_matcher_iou.py --pairs 10 --matchers affcorrs \
        --matcher-kwargs '{"affcorrs": {"context_weight": 0, "area_prior": 0}}'

Writes JSON (``--out``, atomically) and prints a table. Assets go to a temporary folder unless
``--asset-dir`` is given.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from semcorr.inference import mask_iou
from semcorr.paths import atomic_write_text
from semcorr.types import DepthView

ROLES = ("manipulator", "manipulandum")
WHOLE = "whole_object (reference)"
TRUE_ROTATION = "registration at the true rotation (reference)"


@dataclass
class RoICase:
    """First-frame image of a simulated pour demo with object masks and 2-D RoI masks ((H, W) bool), its depth
    (with the table normal as up) and the true (4, 4) ``T_camera_from_object`` of each role."""

    name: str
    image: np.ndarray
    object_masks: dict[str, np.ndarray]
    roi_masks: dict[str, np.ndarray]
    depth: DepthView
    T_camera_from_object: dict[str, np.ndarray]


def make_case(family: str, index_a: int, index_b: int, seed: int, asset_dir: str, n_mugs: int = 5) -> RoICase:
    """Pour demo with mugs ``index_a`` (manipulator) and ``index_b`` of ``family``, processed into RoI masks."""
    from semcorr.perception.pipeline import process_demonstration
    from semcorr.registry import create_roi_estimator, create_tracker
    from semcorr.sim.assets import generate_mugs
    from semcorr.sim.demos import DemoConfig, make_pour_demo

    mugs = generate_mugs(family, max(n_mugs, index_a + 1, index_b + 1), 0, asset_dir, decompose=False)
    demo = make_pour_demo(mugs[index_a], mugs[index_b], seed=seed, config=DemoConfig(render_trajectory=False))
    roi = process_demonstration(demo, None, create_roi_estimator("closest_contact"), create_tracker("ground_truth"),
                                feature_cache_dir=False)
    return RoICase(demo.name, demo.frames[0].color, {"manipulator": demo.mask_a, "manipulandum": demo.mask_b},
                   {"manipulator": roi.mask_a, "manipulandum": roi.mask_b},
                   DepthView(demo.frames[0].depth, demo.intrinsics, roi.up),
                   {"manipulator": demo.poses_a[0], "manipulandum": demo.poses_b[0]})


def _row(pred: np.ndarray, truth: np.ndarray, score: float, seconds: float) -> dict:
    hit = float(np.logical_and(pred, truth).sum())
    return {"iou": mask_iou(pred, truth), "score": float(score), "precision": hit / max(1, int(pred.sum())),
            "recall": hit / max(1, int(truth.sum())), "pred_pixels": int(pred.sum()), "true_pixels": int(truth.sum()),
            "seconds": seconds}


def transfer(matcher, demo: RoICase, novel: RoICase, role: str) -> dict:
    """Transfer ``demo``'s RoI of ``role`` onto ``novel``; IoU against ``novel``'s own RoI."""
    t0 = time.perf_counter()
    depth = {"demo_depth": demo.depth, "novel_depth": novel.depth} if matcher.needs_depth else {}
    result = matcher.match(demo.image, demo.roi_masks[role], novel.image, demo.object_masks[role],
                           novel.object_masks[role], **depth)
    return _row(result.mask, novel.roi_masks[role], result.score, time.perf_counter() - t0)


def true_rotation_transfer(matcher, demo: RoICase, novel: RoICase, role: str) -> dict:
    """Reference: the ``registration`` ``matcher`` with the true rotation as its only start hypothesis."""
    from semcorr_plugins.part_matchers.registration import gravity_frame

    t0 = time.perf_counter()
    R_novel_from_demo = novel.T_camera_from_object[role][:3, :3] @ demo.T_camera_from_object[role][:3, :3].T
    R = gravity_frame(novel.depth.up) @ R_novel_from_demo @ gravity_frame(demo.depth.up).T
    result = matcher.match(demo.image, demo.roi_masks[role], novel.image, demo.object_masks[role],
                           novel.object_masks[role], demo_depth=demo.depth, novel_depth=novel.depth,
                           hypotheses=R[None])
    return _row(result.mask, novel.roi_masks[role], result.score, time.perf_counter() - t0)


def novel_pairs(n: int, n_mugs: int = 5) -> list[tuple[int, int]]:
    """The first ``n`` ordered pairs (a, b), a ≠ b, of ``n_mugs`` test mugs, spread over manipulators."""
    pairs = [(a, (a + k) % n_mugs) for k in range(1, n_mugs) for a in range(n_mugs)]
    return pairs[:n]


def run(matchers: dict, train_pair=(0, 1), n_pairs: int = 5, seed: int = 0, asset_dir: str | None = None) -> dict:
    """Evaluate ``matchers`` ({name: PartMatcher}); returns per-transfer rows and per-matcher summaries."""
    with tempfile.TemporaryDirectory(prefix="semcorr_pm_") as tmp:
        folder = asset_dir or tmp
        demo = make_case("train", train_pair[0], train_pair[1], seed, folder)
        novels = [make_case("test", a, b, seed + 1 + k, folder) for k, (a, b) in enumerate(novel_pairs(n_pairs))]
    from semcorr.registry import create_part_matcher

    rows = []
    reference = create_part_matcher("registration")
    for name, matcher in matchers.items():
        for novel in novels:
            for role in ROLES:
                rows.append({"matcher": name, "novel": novel.name, "role": role,
                             **transfer(matcher, demo, novel, role)})
    for novel in novels:  # references: the whole novel object; the 3-D transfer at the true rotation
        for role in ROLES:
            rows.append({"matcher": WHOLE, "novel": novel.name, "role": role,
                         **_row(novel.object_masks[role], novel.roi_masks[role], 1.0, 0.0)})
            rows.append({"matcher": TRUE_ROTATION, "novel": novel.name, "role": role,
                         **true_rotation_transfer(reference, demo, novel, role)})
    summary = {}
    for name in [*matchers, WHOLE, TRUE_ROTATION]:
        mine = [r for r in rows if r["matcher"] == name]
        summary[name] = {
            "mean_iou": float(np.mean([r["iou"] for r in mine])),
            **{f"iou_{role}": float(np.mean([r["iou"] for r in mine if r["role"] == role])) for role in ROLES},
            "mean_precision": float(np.mean([r["precision"] for r in mine])),
            "mean_recall": float(np.mean([r["recall"] for r in mine])),
            "mean_score": float(np.mean([r["score"] for r in mine])),
            "seconds_per_match": float(np.mean([r["seconds"] for r in mine])),
        }
    return {"demo": demo.name, "novel": [n.name for n in novels], "rows": rows, "summary": summary}


def main(argv=None) -> dict:
    from semcorr.registry import create_part_matcher

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--matchers", nargs="+", default=["registration", "affcorrs", "nearest_neighbor"])
    parser.add_argument("--matcher-kwargs", default="{}",
                        help='JSON {matcher name: {init kwargs}}, e.g. \'{"affcorrs": {"input_size": 448}}\'')
    parser.add_argument("--pairs", type=int, default=5, help="number of novel test-family pairs")
    parser.add_argument("--train-pair", type=int, nargs=2, default=(0, 1))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--asset-dir", default=None)
    parser.add_argument("--out", default=None, help="JSON output path")
    args = parser.parse_args(argv)
    try:
        extra = json.loads(args.matcher_kwargs)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--matcher-kwargs must be JSON ({exc}); got {args.matcher_kwargs!r}") from None
    matchers = {name: create_part_matcher(name, **extra.get(name, {})) for name in args.matchers}
    result = run(matchers, tuple(args.train_pair), args.pairs, args.seed, args.asset_dir)
    result["config"] = {name: m.config() for name, m in matchers.items()}
    result["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                         "omp_threads": os.environ.get("OMP_NUM_THREADS")}
    print(f"demo {result['demo']} → {len(result['novel'])} novel pairs")
    print(f"{'matcher':<48}{'mean IoU':>10}{'IoU A':>8}{'IoU B':>8}{'prec.':>8}{'recall':>8}{'score':>8}"
          f"{'s/match':>9}")
    for name, s in result["summary"].items():
        print(f"{name:<48}{s['mean_iou']:>10.3f}{s['iou_manipulator']:>8.3f}{s['iou_manipulandum']:>8.3f}"
              f"{s['mean_precision']:>8.3f}{s['mean_recall']:>8.3f}{s['mean_score']:>8.3f}"
              f"{s['seconds_per_match']:>9.2f}")
    if args.out:
        atomic_write_text(args.out, json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
