"""``semcorr bench TASK``: a task's PyBullet benchmark (paper section V-A, Fig. 5, left), for every task plugin
(``semcorr.tasks``; Mug-Pour and Mug-Rack are the first two).

For each method, shot count k and seed s: k training pairs are drawn at random (from seed and k only, so
every method sees the same data) from the task's training pool (Mug-Pour: 5 train-family mugs → 25 ordered
pairs; Mug-Rack, as in TAX-Pose / NDF: one rack with one peg standing at a fixed place and 5 mugs, each in 5
scenes with their own initial mug pose), one demonstration each; a model is fitted (same steps, batch and
random SE(3) augmentation for every method) and evaluated on the test pairs (test-family objects) in
simulation. Methods: ``semcorr`` (backbone features), ``semcorr-nosem`` (geometry only, C = 0), both on
the regions of interaction; ``taxpose``, the baseline as TAX-Pose works: geometry only, trained and tested
on the whole objects (no region of interaction, no part matcher, no re-estimation); ``taxpose-roi``: the
TAX-Pose model inside our region-of-interaction pipeline; ``semcorr-whole``: our model, geometry only, on
the whole objects like ``taxpose``; ``semcorr-whole-sem``: the same with the backbone's features (the
semantic ablation without the region of interaction and the part matcher); ``semcorr-cue`` and
``semcorr-cue-nosem``: our model on the whole objects with the regions as a per-point cue channel (with and
without the backbone's features); ``semcorr-vn*``: the equivariant model.

Resumable: each finished (method, shots, seed) is written atomically to ``OUT/runs/<method>/shots<k>/
seed<s>.json`` and skipped on the next run when its config matches (a record or checkpoint that cannot be read
is computed again, with a warning naming it). SIGTERM or SIGINT stops the run, its ``--jobs`` workers
included, keeping the finished records; a worker writes nothing once its parent has stopped or gone.
Demonstrations, scenes and features are computed lazily, once per run (feature maps cached under
``OUT/cache/features``). Outputs: ``results.json``, ``results.md`` (with a failure-analysis table: the
task's own, e.g. where the balls or the mug went), ``success_vs_shots.png`` and a few prediction pictures
under ``pictures/``.

The parts: :mod:`~semcorr.bench.methods` (methods, profiles), :mod:`~semcorr.bench.config` (a run's
settings and keys), :mod:`~semcorr.bench.workspace` (its data), :mod:`~semcorr.bench.run` (one model),
:mod:`~semcorr.bench.runner` (all of them, resumable, in parallel), :mod:`~semcorr.bench.report` (the
report) and this module (the command line).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.config import BenchConfig
from semcorr.bench.methods import FEATURE_IMAGES, METHODS, PROFILES
from semcorr.bench.runner import run_bench
from semcorr.defaults import (DEFAULT_D_THRES, DEFAULT_REESTIMATE_FEATURES, DEFAULT_REESTIMATE_GEOMETRY,
                              DEFAULT_REFINE_CONTACT_RADIUS, DEFAULT_TEST_YAWS, DEFAULT_VIEW_AUGMENT,
                              MAX_REFINE_CONTACT_RADIUS, YAW_FRAMES, YAWS_HELP, check_prediction_flags,
                              refine_contact_radius_ok)
from semcorr.errors import InputError, run_command


def _matcher_kwargs(matcher: str, text: str) -> dict[str, Any]:
    """``--part-matcher-kwargs``: a JSON object whose keys are keyword arguments of ``matcher``'s class
    (:class:`InputError` naming the bad key and the valid ones otherwise)."""
    import inspect

    from semcorr.registry import PART_MATCHERS

    try:
        kwargs = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"--part-matcher-kwargs must be a JSON object ({exc.msg} at character {exc.pos}); got "
                         f"{text!r}") from None
    if not isinstance(kwargs, dict):
        raise InputError(f"--part-matcher-kwargs must be a JSON object such as '{{\"input_size\": 448}}', got {text!r}")
    params = inspect.signature(PART_MATCHERS.load(matcher)).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        unknown = [k for k in kwargs if k not in params]
        if unknown:
            raise InputError(f"--part-matcher-kwargs: {matcher} takes no argument {', '.join(map(repr, unknown))}; it "
                             f"takes {', '.join(params)}")
    return kwargs


def _config_file(argv: list[str] | None):
    """The settings of ``--config FILE`` in ``argv`` (``semcorr.sweep.keys.BenchSettings``; the file and key named
    when it is wrong), None without it."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default=None)
    path = pre.parse_known_args(argv)[0].config
    if path is None:
        return None
    from semcorr.sweep.keys import bench_settings

    return bench_settings(path)


def bench_parser(task: str, summary: str = "") -> argparse.ArgumentParser:
    """The parser of the bench's own flags, the same for every task (``semcorr bench TASK``; ``summary``: the
    task's, first in the description)."""
    parser = argparse.ArgumentParser(prog=f"semcorr bench {task}",
                                     description=f"{summary + '. ' if summary else ''}{__doc__.split(chr(10) * 2)[0]}")
    parser.add_argument("--setting", choices=("upright", "arbitrary"), default="upright",
                        help="initial pose of the manipulator in the scenes")
    parser.add_argument("--shots", type=int, nargs="+", default=None,
                        help="training pairs per model, one model per count (default 1 2 5; 1 with --quick)")
    parser.add_argument("--seeds", type=int, default=5, help="models per shot count (seeds 0..N-1)")
    parser.add_argument("--methods", default="semcorr,taxpose,semcorr-nosem",
                        help=f"comma-separated, from: {', '.join(METHODS)}")
    parser.add_argument("--out", required=True, help="output folder (resumes what is already there)")
    parser.add_argument("--profile", choices=tuple(PROFILES), default="cpu",
                        help="cpu: the demo's CPU profile; smoke: tiny, for tests")
    parser.add_argument("--paper-size", action="store_true", help="the paper's model size (512 wide, 512 points)")
    parser.add_argument("--quick", action="store_true",
                        help="one seed, one shot count (1, unless --shots is given) and 5 test pairs (same training "
                             "settings): one model per method")
    parser.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                        help="collision-free refinement of each predicted pose (default on)")
    parser.add_argument("--refine-contact-radius", type=float, default=None, metavar="M",
                        help="the refinement's contact radius in metres: the deepest a manipulator point may lie behind "
                             "the manipulandum's observed surface to count as penetrating it (default "
                             f"{DEFAULT_REFINE_CONTACT_RADIUS}; a single view makes a thin wall look solid to that "
                             "depth: docs/stack.md); a test-time setting: trained checkpoints are reused")
    parser.add_argument("--yaws", type=int, default=DEFAULT_TEST_YAWS, metavar="K", help=YAWS_HELP)
    parser.add_argument("--reestimate", type=int, default=None, metavar="N",
                        help="rounds of re-estimating the test regions at the predicted pose, for every method (0 = "
                             f"none; default {DEFAULT_REESTIMATE_GEOMETRY} for geometry-only methods, "
                             f"{DEFAULT_REESTIMATE_FEATURES} for methods with feature input)")
    parser.add_argument("--novel-roi", choices=("matcher", "oracle", "whole"), default="matcher",
                        help="regions on the test pairs: transferred by the part matcher, the oracle's, or the "
                             "whole objects (narrowed by --reestimate N)")
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the profile's)")
    parser.add_argument("--part-matcher", default=None, metavar="NAME",
                        help="part matcher of --novel-roi matcher (default: the profile's, affcorrs for cpu; "
                             "`semcorr plugins list --kind part_matchers`)")
    parser.add_argument("--part-matcher-kwargs", default=None, metavar="JSON",
                        help="keyword arguments of the part matcher as a JSON object, over the profile's, e.g. "
                             "'{\"backbone\": \"shaded_depth\"}' (affcorrs on the shaded depth); a test-time setting "
                             "of the region methods: their checkpoints are reused")
    parser.add_argument("--view-augment", type=float, default=None, metavar="P",
                        help="probability of the training-time view augmentation per object (default: the "
                             f"profile's, {DEFAULT_VIEW_AUGMENT} for cpu)")
    parser.add_argument("--normals", type=int, default=None, metavar="K",
                        help="give our model's point-wise embedder each point's surface normal from its K nearest "
                             "neighbours as well (SemCorrModel normals_k; default: the profile's, 0 = off, the "
                             "paper's inputs); TAX-Pose's DGCNN sees neighbourhoods already")
    parser.add_argument("--scale-augment", type=float, default=None, metavar="A",
                        help="training-time scale augmentation: the whole scene is scaled by a factor log-uniform "
                             "in [1/(1+A), 1+A] (default: the profile's, 0 = off)")
    parser.add_argument("--d-thres", type=float, default=DEFAULT_D_THRES, metavar="M",
                        help="contact threshold of the regions of interaction (eq 3), metres: the demonstrations' "
                             f"regions, the test regions' re-estimation and the oracle regions (default "
                             f"{DEFAULT_D_THRES}); a training setting, used by the region methods (semcorr, semcorr-nosem, "
                             "taxpose-roi): run it with those, as the whole-object ones are retrained too")
    parser.add_argument("--yaw-frame", choices=YAW_FRAMES, default=None,
                        help="the yaw of every model's normalised input frame: none (the input's, as in the paper; "
                             "default) or layout (turned so the manipulator's centroid lies along +x from the "
                             "manipulandum's: the input no longer depends on the scene's yaw, and --yaws is moot)")
    parser.add_argument("--test-objects", default="novel", metavar="novel|training|FILE.json",
                        help="novel: the test family's pairs (the benchmark, default); training: the training "
                             "family's pairs in new scenes (new poses and views), to tell a failure across views "
                             "apart from one on new objects; FILE.json: your own objects (OBJ/URDF with their "
                             "geometry; format in docs/data-format.md), in the task's pairs (Mug-Pour: every "
                             "ordered pair of them; Mug-Rack: each on the rack)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs trained in parallel processes, each with (available cores)/jobs threads (default 1)")
    parser.add_argument("--feature-image", choices=FEATURE_IMAGES, default=None,
                        help="what the feature methods' backbone runs on (their features, not the part matcher's): rgb "
                             "(the colour image, the paper's; default), shaded (the view's depth, smoothed, its normals "
                             "lit from the camera, grey: no texture), rgb+shaded (both, features side by side) or "
                             "rgb-mean (the colour image's descriptors averaged over it and 8 photometric copies of "
                             "it, on the demonstrations and the new scenes alike); a training setting of the methods "
                             "with features")
    parser.add_argument("--feature-pca", type=int, default=None, metavar="K",
                        help="the feature methods' models see each object's descriptors projected onto the K "
                             "principal directions of that object's training descriptors (fitted on the "
                             "demonstrations, kept in the checkpoint) instead of all of them (default 0: all, the "
                             "paper's); a training setting of the methods with features")
    parser.add_argument("--feature-copies", type=int, default=None, metavar="K",
                        help="the feature methods train on their descriptors in K photometric copies of each "
                             "demonstration's image as well (objects retextured over the view's shaded depth, cut-outs, "
                             "colour jitter, grayscale, blur; semcorr.perception.photometric), one of the K + 1 drawn "
                             "per sample (default 0: the image as recorded); a training setting of the methods with "
                             "features")
    parser.add_argument("--feature-noise", type=float, default=None, metavar="S",
                        help="the feature methods train on descriptors turned by Gaussian noise of norm about S, "
                             "each kept at its own length (descriptors are unit vectors: 0.5 turns one by about 27 "
                             "degrees), drawn afresh per sample (default 0: off); a training setting of the methods "
                             "with features")
    parser.add_argument("--feature-dropout", type=float, default=None, metavar="P",
                        help="the feature methods train with all of a sample's descriptors zeroed with probability "
                             "P, so the model also learns the pose from shape alone (default 0: off); a training "
                             "setting of the methods with features")
    parser.add_argument("--depth-noise", type=float, default=0.0, metavar="M",
                        help="depth-camera noise on every simulated view (demonstrations and test scenes): standard "
                             "deviation in metres at 1 m, growing with the range squared, e.g. 0.002 (default 0: the "
                             "renderer's exact depth); a setting of every method's training and test")
    parser.add_argument("--max-points", type=int, default=None, metavar="N",
                        help="the models see at most N points per test region (evenly spaced), as `semcorr predict "
                             "--max-points`; a test-time setting: trained checkpoints are reused (default: all)")
    parser.add_argument("--config", default=None, metavar="FILE.yaml",
                        help="settings in `semcorr fit` config keys, e.g. the best.yaml of `semcorr sweep` "
                             "(data.roi_kwargs.d_thres, model.lr, model.lambda_disp/corr/cons, data.view_augment, "
                             "...: docs/sweeps.md); flags given as well override it")
    return parser


def parse(task: str, argv: list[str] | None) -> tuple[BenchConfig, Path]:
    """The run's :class:`BenchConfig` and output folder from the flags ``argv`` of ``semcorr bench TASK``
    (``task`` a registered task: its own flags, ``Task.add_arguments``, join the bench's); :class:`InputError`
    for a bad value."""
    from semcorr.registry import TASKS

    task_class = TASKS.load(task)
    parser = bench_parser(task, task_class.summary)
    task_class.add_arguments(parser.add_argument_group(f"options of {task}"))
    config = _config_file(argv)
    if config is not None and config.d_thres is not None:
        parser.set_defaults(d_thres=config.d_thres)
    ns = parser.parse_args(argv)
    if ns.shots is None:
        ns.shots = [1] if ns.quick else [1, 2, 5]
    if ns.jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {ns.jobs}")
    if not (np.isfinite(ns.depth_noise) and 0.0 <= ns.depth_noise <= 0.05):
        raise InputError(f"--depth-noise must be metres at 1 m in [0, 0.05] (e.g. 0.002), got {ns.depth_noise}")
    if ns.refine_contact_radius is not None and not refine_contact_radius_ok(ns.refine_contact_radius):
        raise InputError(f"--refine-contact-radius must be in (0, {MAX_REFINE_CONTACT_RADIUS}] metres, got "
                         f"{ns.refine_contact_radius}")
    if ns.max_points is not None and ns.max_points < 1:
        raise InputError(f"--max-points must be >= 1, got {ns.max_points}")
    methods = [m.strip() for m in ns.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise InputError(f"--methods: unknown method(s) {', '.join(map(repr, unknown)) or '(none given)'}; "
                         f"valid: {', '.join(METHODS)}")
    check_prediction_flags(ns.reestimate, ns.yaws, ns.d_thres)
    if any(k < 1 for k in ns.shots) or ns.seeds < 1:
        raise InputError(f"--shots and --seeds must be >= 1, got --shots {ns.shots} --seeds {ns.seeds}")
    profile = replace(PROFILES[ns.profile])
    profile.model_kwargs = {k: dict(v) for k, v in profile.model_kwargs.items()}
    if config is not None:  # before the flags, which override it
        config.apply(profile)
    if ns.paper_size:
        profile.model_kwargs, profile.num_points = {}, 512
    if ns.steps is not None:
        if ns.steps < 1:
            raise InputError(f"--steps must be >= 1, got {ns.steps}")
        profile.steps = ns.steps
    if ns.part_matcher is not None and ns.part_matcher != profile.part_matcher:
        from semcorr.registry import PART_MATCHERS, PluginError

        try:
            profile.part_matcher, profile.part_matcher_kwargs = PART_MATCHERS.canonical(ns.part_matcher), {}
        except PluginError as exc:
            raise InputError(f"--part-matcher: {exc}") from None
    if ns.part_matcher_kwargs is not None:
        profile.part_matcher_kwargs = {**profile.part_matcher_kwargs,
                                       **_matcher_kwargs(profile.part_matcher, ns.part_matcher_kwargs)}
    if ns.view_augment is not None:
        if not 0.0 <= ns.view_augment <= 1.0:
            raise InputError(f"--view-augment must be a probability in [0, 1], got {ns.view_augment}")
        profile.view_augment = ns.view_augment
    if ns.normals is not None:
        if ns.normals != 0 and ns.normals < 3:
            raise InputError(f"--normals must be 0 (off) or >= 3 neighbours, got {ns.normals}")
        ours = profile.model_kwargs.setdefault("semcorr", {})
        ours.pop("normals_k", None)
        if ns.normals:  # absent when off: the model's key, and so every earlier record, stays the same
            ours["normals_k"] = ns.normals
    if ns.yaw_frame is not None:
        profile.yaw_frame = ns.yaw_frame
    if ns.feature_image is not None:
        profile.feature_image = ns.feature_image
    if ns.feature_copies is not None:
        if ns.feature_copies < 0:
            raise InputError(f"--feature-copies must be 0 (off) or a number of copies >= 1, got {ns.feature_copies}")
        profile.feature_copies = ns.feature_copies
    if ns.feature_noise is not None:
        if not ns.feature_noise >= 0:
            raise InputError(f"--feature-noise must be a norm >= 0 (0: off), e.g. 0.5, got {ns.feature_noise}")
        profile.feature_noise = ns.feature_noise
    if ns.feature_dropout is not None:
        if not 0.0 <= ns.feature_dropout < 1.0:
            raise InputError("--feature-dropout must be a probability in [0, 1) (0: off; at 1 no sample would keep "
                             f"its descriptors), got {ns.feature_dropout}")
        profile.feature_dropout = ns.feature_dropout
    if ns.feature_pca is not None:
        if ns.feature_pca < 0:
            raise InputError(f"--feature-pca must be 0 (off) or a number of directions >= 1, got {ns.feature_pca}")
        profile.feature_pca = ns.feature_pca
    cued = [m for m in methods if METHODS[m].features and METHODS[m].region_cue]
    for flag, on, does in (("--feature-pca", profile.feature_pca, "projects"),
                           ("--feature-noise", profile.feature_noise, "turns"),
                           ("--feature-dropout", profile.feature_dropout, "zeroes")):
        if on and cued:
            raise InputError(f"{flag} {does} the backbone's descriptors, and {', '.join(cued)} carry the region cue "
                             f"among them: run those without {flag}")
    if ns.scale_augment is not None:
        if not 0.0 <= ns.scale_augment <= 1.0:
            raise InputError(f"--scale-augment must be in [0, 1] (e.g. 0.2 for sizes 1/1.2–1.2), got {ns.scale_augment}")
        profile.scale_augment = ns.scale_augment
    try:
        task_options = task_class.options_from_arguments(ns)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    cfg = BenchConfig(task=task, setting=ns.setting, shots=sorted(set(ns.shots)), seeds=ns.seeds,
                      methods=list(dict.fromkeys(methods)), profile_name=ns.profile, profile=profile,
                      quick=ns.quick, refine=ns.refine, yaws=ns.yaws, reestimate=ns.reestimate,
                      novel_roi=ns.novel_roi, d_thres=ns.d_thres, jobs=ns.jobs, test_objects=ns.test_objects,
                      max_points=ns.max_points, depth_noise=ns.depth_noise, task_options=task_options,
                      refine_contact_radius=ns.refine_contact_radius)
    return cfg, Path(ns.out)


def main(argv: list[str] | None = None, task: str = "mug-pour") -> int:
    """``semcorr bench TASK``: an error is one line (``semcorr.errors.run_command``), exit 2; stopped by SIGTERM /
    SIGINT, one line and exit 128 + the signal's number."""
    return run_command(f"semcorr bench {task}", lambda: _main(argv, task))


def _main(argv: list[str] | None, task: str) -> int:
    cfg, out = parse(task, argv)
    summary = run_bench(cfg, out)
    for method, res in summary["methods"].items():
        cells = ", ".join(f"{k}-shot {100 * v['mean']:.0f}±{100 * v['stderr']:.0f}%" for k, v in res["shots"].items())
        print(f"{method}: {cells}")
    print(f"oracle {100 * summary['oracle']['mean']:.0f}%; {summary['seconds']:.0f} s; results: {out / 'results.md'}")
    return 0
