"""``semcorr bench mug-pour|mug-rack``: the PyBullet benchmark of paper section V-A (Fig. 5, left).

For each method, shot count k and seed s: k training pairs are drawn at random (from seed and k only, so
every method sees the same data) from the training pool (5 train-family mugs → 25 ordered pairs for
Mug-Pour; for Mug-Rack, as in TAX-Pose / NDF, one rack with one peg standing at a fixed place and 5 mugs, each
in 5 scenes with their own initial mug pose — ``--racks N`` and ``--rack-placement random`` make it harder),
one demonstration each; a model is fitted (same steps, batch and
random SE(3) augmentation for every method) and evaluated on the test pairs (test-family mugs) in
simulation. Methods: ``semcorr`` (backbone features), ``semcorr-nosem`` (geometry only, C = 0), both on
the regions of interaction; ``taxpose``, the baseline as TAX-Pose works: geometry only, trained and tested
on the whole objects (no region of interaction, no part matcher, no re-estimation); ``taxpose-roi``: the
TAX-Pose model inside our region-of-interaction pipeline; ``semcorr-whole``: our model, geometry only, on
the whole objects like ``taxpose``; ``semcorr-whole-sem``: the same with the backbone's features (the
semantic ablation without the region of interaction and the part matcher).

Resumable: each finished (method, shots, seed) is written atomically to ``OUT/runs/<method>/shots<k>/
seed<s>.json`` and skipped on the next run when its config matches (a record or checkpoint that cannot be read
is computed again, with a warning naming it). SIGTERM or SIGINT stops the run, its ``--jobs`` workers
included, keeping the finished records; a worker writes nothing once its parent has stopped or gone.
Demonstrations, scenes and features are computed lazily, once per run (feature maps cached under
``OUT/cache/features``). Outputs: ``results.json``, ``results.md`` (with a failure-analysis table: where the
balls or the mug went, the mouth's offset and tilt error for Mug-Pour, success by how the test view of the
handle compares with the demonstrations' for Mug-Rack), ``success_vs_shots.png`` and a few prediction
pictures under ``pictures/``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.oneshot import (OneShotConfig, fit_pairs, model_is_se3_equivariant, observed_to_oracle_goal,
                                   oracle_regions, pose_diagnostics)
from semcorr.defaults import (DEFAULT_BACKBONE, DEFAULT_D_THRES, DEFAULT_REESTIMATE_FEATURES, DEFAULT_REESTIMATE_GEOMETRY,
                              DEFAULT_ROI_ESTIMATOR, DEFAULT_TEST_YAWS, DEFAULT_TRACKER, DEFAULT_VIEW_AUGMENT,
                              DEFAULT_YAW_FRAME, YAW_FRAMES, YAWS_HELP, check_prediction_flags, reestimate_rounds)
from semcorr.errors import CheckpointError, InputError, SemcorrError, run_command
from semcorr.paths import atomic_write_bytes, atomic_write_text
from semcorr.sim import DEFAULT_POUR_APPROACH, POUR_APPROACHES, RACK_PLACEMENTS


#: bumped when a change makes earlier per-seed results stale (resuming never mixes them in)
BENCH_VERSION = 2


@dataclass(frozen=True)
class Method:
    """A benchmarked method: a model plugin, whether it gets the backbone's features, and whether it sees
    the whole objects (as TAX-Pose does: no region of interaction in training, no part matcher and no
    region re-estimation on the test pairs) instead of the regions of interaction."""

    model: str
    features: bool
    label: str
    whole_objects: bool = False

    @property
    def objects(self) -> str:
        """The model's input kind (``semcorr.defaults.OBJECTS``)."""
        return "whole" if self.whole_objects else "region"

    @property
    def se3_equivariant(self) -> bool:
        """Whether the model follows rigid motions of its inputs by construction: trained without rotation
        augmentation, predicted without test-time yaws."""
        return model_is_se3_equivariant(self.model)


METHODS: dict[str, Method] = {
    "semcorr": Method("semcorr", True, "Ours (semantic)"),
    "semcorr-nosem": Method("semcorr", False, "Ours, no semantic features"),
    "taxpose": Method("taxpose", False, "TAX-Pose (whole objects)", whole_objects=True),
    "taxpose-roi": Method("taxpose", False, "TAX-Pose model on our regions of interaction"),
    "semcorr-whole": Method("semcorr", False, "Our model, geometry only, on the whole objects", whole_objects=True),
    "semcorr-whole-sem": Method("semcorr", True, "Our model with semantic features, on the whole objects",
                                whole_objects=True),
    "semcorr-vn": Method("semcorr_vn", True, "Equivariant model (Vector Neurons), semantic, on the regions"),
    "semcorr-vn-nosem": Method("semcorr_vn", False, "Equivariant model (Vector Neurons), geometry only, on the "
                                                    "regions"),
    "semcorr-vn-whole": Method("semcorr_vn", False, "Equivariant model (Vector Neurons), geometry only, on the whole "
                                                    "objects", whole_objects=True),
}


@dataclass
class Profile:
    """Data and model sizes. Lengths in metres."""

    backbone: str = DEFAULT_BACKBONE
    backbone_kwargs: dict = field(default_factory=dict)
    #: the image the feature methods' backbone runs on: "rgb" (the colour frame, the paper's), "shaded" (the
    #: view's depth shaded, no texture: the shaded_depth backbone around ``backbone``) or "rgb+shaded" (both,
    #: side by side). The part matcher keeps its own backbone.
    feature_image: str = "rgb"
    part_matcher: str = "affcorrs"
    part_matcher_kwargs: dict = field(default_factory=dict)
    n_mugs: int = 5  # per family
    #: Mug-Rack: racks 0..n_racks-1; the pool is mugs × racks, repeated (each copy with its own scene seed)
    #: up to the number of pairs
    n_racks: int = 1
    rack_pegs: int | None = 1  # pegs per rack (None: 1–3, drawn per rack)
    n_train_pairs: int = 25
    n_test_pairs: int = 25
    steps: int = 1000
    batch_size: int = 8
    num_points: int = 256
    lr: float = 1e-4
    #: training-time view augmentation (CrossPoseDataset.view_augment)
    view_augment: float = DEFAULT_VIEW_AUGMENT
    #: training-time scale augmentation of the whole scene (CrossPoseDataset.scale_augment; 0 = off)
    scale_augment: float = 0.0
    #: how every model's normalised input frame is yawed (CrossPoseModule.yaw_frame; "none" = the paper's)
    yaw_frame: str = DEFAULT_YAW_FRAME
    #: the loss weights that differ from CrossPoseModule's defaults (lambda_disp, lambda_corr, lambda_cons; eq 12),
    #: e.g. from `--config` (a sweep's best.yaml); empty = the defaults
    loss_weights: dict = field(default_factory=dict)
    #: the CPU profile (see OneShotConfig); taxpose sized to train at a similar speed
    model_kwargs: dict = field(default_factory=lambda: {
        "semcorr": {"emb_dim": 128, "ff_dim": 256},
        #: measured on the 2-core CPU (loaded): 1.46× the ms/step of semcorr's profile
        "taxpose": {"emb_dim": 128, "edge_widths": [32, 32, 64], "k": 10, "ff_dim": 256},
        #: the plugin's defaults are its CPU profile (docs/equivariant-model.md); the invariant frame named, so the
        #: checkpoints of the per-point frames (the first version) are not reused
        "semcorr_vn": {"invariant_frame": "object"},
    })

    def model_backbone(self) -> tuple[str, dict]:
        """(registry name, kwargs) of the backbone whose features the feature methods get (``feature_image``)."""
        if self.feature_image == "rgb":
            return self.backbone, dict(self.backbone_kwargs)
        return SHADED_BACKBONE, {"backbone": self.backbone, "image": self.feature_image,
                                 **({"backbone_kwargs": dict(self.backbone_kwargs)} if self.backbone_kwargs else {})}


#: the noise of demonstration i is drawn from seed DEPTH_NOISE_SEED + i, of test scene j from DEPTH_NOISE_SEED + 1000 + j
DEPTH_NOISE_SEED = 7_000_000

#: what --feature-image shaded|rgb+shaded wraps the profile's backbone in (a registry name)
SHADED_BACKBONE = "shaded_depth"
FEATURE_IMAGES = ("rgb", "shaded", "rgb+shaded")

PROFILES: dict[str, Profile] = {
    "cpu": Profile(),
    "smoke": Profile(
        backbone="tiny_test", part_matcher="nearest_neighbor", part_matcher_kwargs={"backbone": "tiny_test"},
        n_mugs=2, n_racks=1, n_train_pairs=2, n_test_pairs=2, steps=3, batch_size=2, num_points=64,
        model_kwargs={"semcorr": {"emb_dim": 32, "ff_dim": 64},
                      "taxpose": {"emb_dim": 32, "edge_widths": [16, 16, 32], "k": 8, "ff_dim": 64},
                      "semcorr_vn": {"emb_dim": 16, "vn_widths": [4, 8], "edge_k": 8, "edge_pool": 64, "ff_dim": 32,
                                     "residual_channels": 4}}),
}


#: ``BenchConfig.test_objects`` → the asset family its test pool is drawn from (any other value is the path of a
#: user objects file, :func:`semcorr.sim.assets.read_user_objects`)
TEST_OBJECTS = {"novel": "test", "training": "train"}


@dataclass
class BenchConfig:
    task: str  # "mug-pour" or "mug-rack"
    setting: str = "upright"
    shots: list[int] = field(default_factory=lambda: [1, 2, 5])
    seeds: int = 5
    methods: list[str] = field(default_factory=lambda: ["semcorr", "taxpose", "semcorr-nosem"])
    profile_name: str = "cpu"
    profile: Profile = field(default_factory=Profile)
    quick: bool = False
    refine: bool = True
    #: test-time yaw augmentation of every prediction (CrossPoseModule.predict_transform; 1 = off)
    yaws: int = DEFAULT_TEST_YAWS
    #: re-estimation rounds for every method; None = each method's default (semcorr.defaults.reestimate_rounds)
    reestimate: int | None = None
    novel_roi: str = "matcher"
    roi_estimator: str = DEFAULT_ROI_ESTIMATOR
    #: contact threshold of every region of interaction (eq 3), metres: a training setting of the region methods
    d_thres: float = DEFAULT_D_THRES
    tracker: str = DEFAULT_TRACKER
    n_pictures: int = 3  # prediction pictures per (method, shots) for seed 0
    #: Mug-Rack: where the rack stands in every scene (``semcorr.sim.DemoConfig.rack_placement``)
    rack_placement: str = "fixed"
    #: Mug-Pour: the side of the target the demonstrations (and the test oracle) pour from
    #: (``semcorr.sim.DemoConfig.pour_approach``)
    pour_approach: str = DEFAULT_POUR_APPROACH
    jobs: int = 1  # runs trained in parallel processes (each gets available cores // jobs threads)
    #: the model sees at most this many points per test region (``semcorr predict --max-points``); None = all
    max_points: int | None = None
    #: depth-camera noise of every simulated view, demonstrations and test scenes (``semcorr.sim.depth_noise``):
    #: standard deviation in metres at 1 m, growing with the square of the range; 0 = the renderer's exact depth
    depth_noise: float = 0.0
    #: objects of the test scenes: ``"novel"`` = the test family (the benchmark); ``"training"`` = the
    #: training family's pairs in new scenes (seeds 1000 + j: new poses and views), which tells a failure to
    #: generalise across views apart from a failure to transfer to new objects; or the path of a JSON file of
    #: the user's own mugs (:func:`semcorr.sim.assets.read_user_objects`): their ordered pairs (Mug-Pour) or
    #: each mug with the rack (Mug-Rack) are the test pool
    test_objects: str = "novel"
    #: the number of mugs in the user objects file and the file's hash with its meshes' (0 and "" otherwise);
    #: read once, from the file
    n_user_objects: int = field(default=0, init=False, repr=False)
    user_objects_sha256: str = field(default="", init=False, repr=False)

    def __post_init__(self) -> None:
        if self.pour_approach not in POUR_APPROACHES:
            raise InputError(f"BenchConfig: pour_approach must be one of {POUR_APPROACHES}, got {self.pour_approach!r}")
        if self.test_objects not in TEST_OBJECTS:
            if not self.test_objects.lower().endswith(".json"):
                raise InputError(f"BenchConfig: test_objects must be one of {tuple(TEST_OBJECTS)} or the path of a "
                                 f"user objects .json file, got {self.test_objects!r}")
            from semcorr.sim.assets import read_user_objects, user_objects_digest

            self.test_objects = str(Path(self.test_objects).resolve())
            entries = read_user_objects(self.test_objects)  # checked before any simulation
            self.n_user_objects = len(entries)
            check_user_objects(self, entries)  # what the oracle and the evaluators need of each object
            self.user_objects_sha256 = user_objects_digest(self.test_objects, entries)

    @property
    def user_objects(self) -> bool:
        """Whether the test objects are the user's (a user objects file)."""
        return self.test_objects not in TEST_OBJECTS

    def region_source(self, method: str) -> str:
        """Where ``method``'s test regions come from: ``"whole"`` for a whole-object method, else
        ``novel_roi``."""
        return "whole" if METHODS[method].whole_objects else self.novel_roi

    def yaws_for(self, method: str) -> int:
        """Test-time yaws of ``method``'s predictions: ``yaws``, or 1 for an equivariant model (each turned copy
        would give the same answer)."""
        return 1 if METHODS[method].se3_equivariant else self.yaws

    def rounds(self, method: str) -> int:
        """Region re-estimation rounds used for ``method`` (none for a whole-object method)."""
        m = METHODS[method]
        return 0 if m.whole_objects else reestimate_rounds(m.features, self.reestimate)

    def run_key(self, method: str) -> dict[str, Any]:
        """Everything a (method, shots, seed) result depends on besides shots and seed: what its training
        depends on (:meth:`train_key`) and the test-time settings."""
        p = self.profile
        return {
            **self.train_key(method),
            "matcher": (None if self.region_source(method) in ("oracle", "whole")
                        else [p.part_matcher, p.part_matcher_kwargs, p.backbone]),
            "novel_roi": self.region_source(method), "refine": self.refine, "reestimate": self.rounds(method),
            "test_pairs": self.test_indices(),
            **({"yaws": self.yaws_for(method)} if self.yaws_for(method) != 1 else {}),  # absent when off: earlier
            # records stay valid
            **({"max_points": self.max_points} if self.max_points is not None else {}),  # likewise
            **({"test_objects": ({"file": self.test_objects, "sha256": self.user_objects_sha256}
                                 if self.user_objects else self.test_objects)}
               if self.test_objects != "novel" else {}),
        }

    def train_key(self, method: str) -> dict[str, Any]:
        """What a (method, shots, seed) model depends on besides shots and seed: a finished run whose record
        has the same training part keeps its checkpoint when only test-time settings change."""
        p = self.profile
        return {
            "version": BENCH_VERSION,
            "task": self.task, "setting": self.setting, "method": method, "model": METHODS[method].model,
            "model_kwargs": p.model_kwargs.get(METHODS[method].model, {}),
            "backbone": p.model_backbone()[0] if METHODS[method].features else None,
            "backbone_kwargs": p.model_backbone()[1] if METHODS[method].features else None,
            "whole_objects": METHODS[method].whole_objects,
            "steps": p.steps, "batch_size": p.batch_size,
            "num_points": p.num_points, "lr": p.lr, "view_augment": p.view_augment, "n_mugs": p.n_mugs,
            **self.task_key(),
            "n_train_pairs": p.n_train_pairs,
            "roi": [self.roi_estimator, self.d_thres, self.tracker],
            **({"scale_augment": p.scale_augment} if p.scale_augment else {}),  # absent when off: records stay valid
            **({"yaw_frame": p.yaw_frame} if p.yaw_frame != DEFAULT_YAW_FRAME else {}),  # likewise
            **({"loss_weights": p.loss_weights} if p.loss_weights else {}),  # likewise
            **({"depth_noise": self.depth_noise} if self.depth_noise else {}),  # likewise (the test scenes too)
            **({"rotation_augment": "none"} if METHODS[method].se3_equivariant else {}),
        }

    def training_settings(self) -> dict[str, Any]:
        """The training settings every method of the run shares, besides the steps and the contact threshold
        (``results.json``'s ``training``; the model arguments of the run's models only): so runs can be told apart by them without their per-seed records."""
        p = self.profile
        models = {METHODS[m].model for m in self.methods if m in METHODS}
        return {"batch_size": p.batch_size, "num_points": p.num_points, "lr": p.lr, "view_augment": p.view_augment,
                "scale_augment": p.scale_augment,
                "model_kwargs": {k: v for k, v in p.model_kwargs.items() if k in models},
                **({"loss_weights": p.loss_weights} if p.loss_weights else {})}

    def task_plugin(self):
        """The ``semcorr.tasks`` plugin of ``task``, built with those of the bench's task settings (``pour_approach``,
        ``rack_placement``, the profile's ``n_racks`` and ``rack_pegs``) that its init arguments name."""
        import inspect

        from semcorr.registry import TASKS

        settings = {"pour_approach": self.pour_approach, "rack_placement": self.rack_placement,
                    "n_racks": self.profile.n_racks, "rack_pegs": self.profile.rack_pegs}
        accepted = inspect.signature(TASKS.load(self.task)).parameters
        return TASKS.create(self.task, **{k: v for k, v in settings.items() if k in accepted})

    def task_key(self) -> dict[str, Any]:
        """What the task's scenes depend on besides objects, seeds and setting (the task's ``config()``)."""
        return self.task_plugin().config()

    def rack_key(self) -> dict[str, Any]:
        """What the rack scenes depend on (empty for Mug-Pour)."""
        if self.task != "mug-rack":
            return {}
        return {"n_racks": self.profile.n_racks, "rack_pegs": self.profile.rack_pegs,
                "rack_placement": self.rack_placement}

    def pour_key(self) -> dict[str, Any]:
        """What the Mug-Pour demonstrations and oracle depend on besides the objects and seeds: empty for the
        default pour side, so every earlier record stays valid."""
        if self.task != "mug-pour" or self.pour_approach == DEFAULT_POUR_APPROACH:
            return {}
        return {"pour_approach": self.pour_approach}

    def test_indices(self) -> list[int]:
        n = self.profile.n_test_pairs
        if self.user_objects and self.task == "mug-pour":  # every ordered pair of the user's mugs, at most n
            n = min(n, self.n_user_objects ** 2)
        if self.quick and n > 5:
            return sorted(int(i) for i in np.random.default_rng(0).choice(n, 5, replace=False))
        return list(range(n))


def check_user_objects(cfg: BenchConfig, entries: list[dict]) -> None:
    """Before any simulation: raise :class:`InputError` naming the object (``objects[i]``, its name) and what to
    change in the user objects file when the benchmark cannot test an entry of ``entries``
    (:func:`semcorr.sim.assets.read_user_objects`): for Mug-Pour, a manipulator of the run's test pairs whose
    cavity holds fewer balls than the pour evaluator fills it with; an object whose oracle pose cannot be made
    (Mug-Pour: poured from and into; Mug-Rack: hung on every peg of the benchmark's racks)."""
    from semcorr.sim.assets import ObjectAsset, sample_rack_params
    from semcorr.sim.oracle import hang_pose, pour_pose
    from semcorr.sim.pour import PourConfig, ball_grid

    pour = PourConfig()  # what the benchmark's evaluator uses
    manipulators = {j // len(entries) for j in cfg.test_indices()} if cfg.task == "mug-pour" else set()
    racks = [sample_rack_params(i, 0, cfg.profile.rack_pegs) for i in range(cfg.profile.n_racks)]
    for i, entry in enumerate(entries):
        where = f"user objects file {cfg.test_objects}: objects[{i}] ({entry['name']!r})"
        g = entry["geometry"]
        if i in manipulators:
            held = len(ball_grid(g, None, pour.ball_radius))
            if held < pour.n_balls:
                raise InputError(
                    f"{where}.geometry: its cavity (floor_height {g.floor_height:.3f} m to rim_height "
                    f"{g.rim_height:.3f} m, inner radius {g.inner_radius_bottom:.3f}–{g.inner_radius_top:.3f} m) holds "
                    f"{held} of the {pour.n_balls} balls ({1000 * pour.ball_radius:g} mm radius) the pour evaluator "
                    "fills a manipulator with; give the cavity of the mesh in metres (rim_height − floor_height, "
                    "inner_radius_bottom, inner_radius_top), or, for a cup that small, remove it from the file "
                    "(it cannot pour in Mug-Pour)")
        asset = ObjectAsset(entry["name"], "user", entry["path"], geometry=g)
        try:
            if cfg.task == "mug-pour":
                pour_pose(asset, asset, np.eye(4))
            else:
                for rack in racks:
                    for peg in range(len(rack.pegs)):
                        hang_pose(asset, rack, np.eye(4), peg=peg)
        except ValueError as exc:
            what = "pour from and into it" if cfg.task == "mug-pour" else "hang it on the benchmark's rack"
            raise InputError(f"{where}.geometry: the oracle cannot {what} ({exc}); check that the geometry is the "
                             "mesh's, in metres in its frame (outer_radius_top, inner radii, handle_center, "
                             "handle_opening), or remove the object from the file") from None


#: the convex parts of a user object may hold this much more volume than its mesh before a warning (an exact
#: decomposition's overlaps: at most 1.15× for the generated mugs; PyBullet's V-HACD of a thin-walled mug: ~2×)
PARTS_VOLUME_MARGIN = 1.3


def user_parts_warnings(cfg: BenchConfig) -> list[str]:
    """One line per object of the user objects file whose convex parts (its ``"parts"``, or the default V-HACD
    decomposition, computed and cached on the first call) hold more than :data:`PARTS_VOLUME_MARGIN` times its
    watertight mesh's volume: they fill part of its cavity or handle opening, so balls and pegs collide with
    them there."""
    from semcorr.sim.assets import convex_parts_volume, mesh_volume, read_user_objects, user_objects_from_file

    if not cfg.user_objects:
        return []
    lines = []
    entries = read_user_objects(cfg.test_objects)
    for i, (entry, obj) in enumerate(zip(entries, user_objects_from_file(cfg.test_objects))):
        if obj.parts_path is None or obj.is_urdf:
            continue
        mesh = mesh_volume(obj.mesh_path)
        parts = convex_parts_volume(obj.parts_path)
        if mesh is None or parts <= PARTS_VOLUME_MARGIN * mesh:
            continue
        source = (f'its "parts" ({obj.parts_path})' if entry["parts"] is not None
                  else f'its default V-HACD parts (no "parts" given; {obj.parts_path})')
        lines.append(f"user objects file {cfg.test_objects}: objects[{i}] ({entry['name']!r}): {source} hold "
                     f"{parts * 1e6:.0f} cm³ of convex hulls for a {mesh * 1e6:.0f} cm³ mesh, so they fill part of "
                     "its cavity or handle opening (balls, the target and pegs collide there); give as \"parts\" a "
                     "convex decomposition that leaves them open (one `o` block per convex part)")
    return lines


def _key_hash(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def train_indices(n_pool: int, shots: int, seed: int) -> list[int]:
    """The ``shots`` training pairs of seed ``seed``: the same for every method (like-for-like)."""
    return sorted(int(i) for i in np.random.default_rng([seed, shots]).choice(n_pool, shots, replace=False))


class Workspace:
    """Lazily built, memoised data of one benchmark run: object pairs, demos, scenes, RoIs, regions."""

    def __init__(self, cfg: BenchConfig, out: Path):
        from semcorr.registry import create_roi_estimator, create_tracker

        self.cfg, self.out = cfg, out
        self.task = cfg.task_plugin()
        self.feature_cache = out / "cache" / "features"
        self._memo: dict[Any, Any] = {}
        self.roi_estimator = create_roi_estimator(cfg.roi_estimator, d_thres=cfg.d_thres)
        self.tracker = create_tracker(cfg.tracker)
        self.train_pool = self._pool("train")[: cfg.profile.n_train_pairs]
        self.test_pool = self._pool(TEST_OBJECTS.get(cfg.test_objects))[: cfg.profile.n_test_pairs]

    def _pool(self, family: str | None) -> list[tuple[Any, Any]]:
        """The (manipulator, manipulandum) pairs of ``family``'s objects, or (None) of the user objects file's
        (the task's :meth:`~semcorr.contracts.task.Task.pairs`)."""
        p = self.cfg.profile
        return self.task.pairs(family or self.cfg.test_objects, p.n_mugs, max(p.n_train_pairs, p.n_test_pairs))

    def _get(self, key, make):
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    def backbone(self):
        from semcorr.registry import create_backbone

        p = self.cfg.profile
        name, kwargs = p.model_backbone()
        return self._get("backbone", lambda: create_backbone(name, **kwargs))

    def matcher(self):
        from semcorr.registry import create_part_matcher

        p = self.cfg.profile
        return self._get("matcher", lambda: create_part_matcher(p.part_matcher, **p.part_matcher_kwargs))

    def demo(self, i: int):
        from semcorr.sim.depth_noise import with_depth_noise

        return self._get(("demo", i), lambda: with_depth_noise(
            self.task.demonstration(*self.train_pool[i], seed=i, setting=self.cfg.setting), self.cfg.depth_noise,
            DEPTH_NOISE_SEED + i))

    def roi(self, i: int):
        """Region of interaction of training demo ``i`` with the backbone's features."""
        from semcorr.perception.pipeline import process_demonstration

        return self._get(("roi", i), lambda: process_demonstration(
            self.demo(i), self.backbone(), self.roi_estimator, self.tracker, feature_cache_dir=self.feature_cache))

    def pair(self, i: int, features: bool, objects: str = "region"):
        """Training pair of demo ``i``: its regions of interaction, or (``objects="whole"``) the whole
        first-frame object clouds with the same demonstrated motion (memoised)."""
        from semcorr.model.demo_data import training_pair

        def make():
            pair = training_pair(self.demo(i), self.roi(i), objects,
                                 self.backbone() if features else None,
                                 {"source": self.demo(i).name, "backbone": self.cfg.profile.model_backbone()[0]},
                                 feature_cache_dir=self.feature_cache)
            if not features:
                pair = replace(pair, feats_a=np.zeros((len(pair.points_a), 0), np.float32),
                               feats_b=np.zeros((len(pair.points_b), 0), np.float32),
                               meta={**pair.meta, "backbone": None})
            return pair

        return self._get(("pair", i, features, objects), make)

    def scene(self, j: int):
        from semcorr.sim.depth_noise import with_depth_noise

        return self._get(("scene", j), lambda: with_depth_noise(
            self.task.scene(*self.test_pool[j], seed=1000 + j, setting=self.cfg.setting), self.cfg.depth_noise,
            DEPTH_NOISE_SEED + 1000 + j))

    def regions(self, demo_index: int, j: int, source: str):
        """RoI masks on test scene ``j`` from ``source`` (:meth:`BenchConfig.region_source`): the oracle's
        (``"oracle"``), the whole objects (``"whole"``), or transferred from training demo ``demo_index``
        (``"matcher"``)."""
        from semcorr.inference import transfer_regions, whole_object_regions

        if source == "oracle":
            return self._get(("oracle_regions", j), lambda: oracle_regions(self.scene(j), self.roi_estimator))
        if source == "whole":
            return whole_object_regions(self.scene(j))
        demo = self.demo(demo_index)
        return self._get(("regions", demo_index, j), lambda: transfer_regions(
            self.matcher(), demo, self.roi(demo_index), self.scene(j), up=self.up(j)))

    def up(self, j: int) -> np.ndarray:
        """(3,) world-up of test scene ``j`` in its camera frame (the table normal, fitted once per scene)."""
        from semcorr.inference import scene_up

        return self._get(("up", j), lambda: scene_up(self.scene(j)))

    def full_clouds(self, j: int):
        from semcorr.perception.pipeline import cloud_from_scene

        s = self.scene(j)
        return self._get(("full", j), lambda: (cloud_from_scene(s, s.mask_a, None), cloud_from_scene(s, s.mask_b, None)))

    def evaluate(self, j: int, T_goal_from_observed: np.ndarray):
        """The task's verdict (:class:`~semcorr.contracts.task.TaskResult`) on test scene ``j`` with the
        manipulator moved by ``T_goal_from_observed`` (camera frame)."""
        return self.task.evaluate(self.scene(j), T_goal_from_observed)

    def score(self, j: int, T_goal_from_observed: np.ndarray) -> float:
        return float(self.evaluate(j, T_goal_from_observed).success)


def _progress():
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=Console(stderr=True), transient=False)


def run_one(ws: Workspace, method: str, shots: int, seed: int, progress, run_dir: Path,
            trained: dict[str, Any] | None = None, module=None, logger=None) -> dict[str, Any]:
    """Train ``method`` on ``shots`` pairs of seed ``seed`` and evaluate it on the test pairs. ``trained``: the
    record of an earlier run of the same model (same :meth:`BenchConfig.train_key`) whose checkpoint
    ``run_dir/model.ckpt`` is used instead of training again: ``module``, that checkpoint loaded (loaded here
    when None; :class:`CheckpointError` when it cannot be). ``logger``: the fit's Lightning logger (default: a W&B
    offline run of its own in ``run_dir``, finished after the fit)."""
    import cv2

    from semcorr.inference import draw_prediction, reestimate_regions, refine_prediction

    cfg, p, m = ws.cfg, ws.cfg.profile, METHODS[method]
    t0 = time.perf_counter()
    chosen = train_indices(len(ws.train_pool), shots, seed)

    def own_pairs():  # the training pairs (memoised by the Workspace; built only when needed)
        return [ws.pair(i, m.features, m.objects) for i in chosen]

    if trained is not None:  # the training pairs are not built again: only their names are recorded
        module = module if module is not None else load_checkpoint(run_dir / "model.ckpt")
        t_train, pair_names = float(trained["train_seconds"]), trained["train_pair_names"]
    else:
        pairs = own_pairs()
        pair_names = [pair.meta["source"] for pair in pairs]
        one = OneShotConfig(backbone=p.model_backbone()[0] if m.features else None,
                            backbone_kwargs=p.model_backbone()[1] if m.features else {},
                            model_features=m.features, model=m.model,
                            steps=p.steps, batch_size=p.batch_size, num_points=p.num_points, lr=p.lr,
                            model_kwargs=dict(p.model_kwargs.get(m.model, {})), seed=seed, setting=cfg.setting,
                            view_augment=p.view_augment, scale_augment=p.scale_augment, objects=m.objects,
                            yaw_frame=p.yaw_frame, loss_weights=dict(p.loss_weights),
                            wandb_command=f"bench {cfg.task}", wandb_group=f"bench-{ws.out.resolve().name}")
        t_train = time.perf_counter()
        module, _ = fit_pairs(pairs, one, run_dir, logger=logger)
        t_train = time.perf_counter() - t_train
        if logger is None:
            import wandb

            wandb.finish()  # the next fit gets its own offline run in its own folder
    train_fit = trained.get("train_fit") if trained is not None else None
    if train_fit is None:  # a fresh fit, or a record written before the fit was measured
        train_fit = training_fit(module, own_pairs())
    pour_fit = trained.get("train_pour_fit") if trained is not None else None
    yaws = cfg.yaws_for(method)
    if cfg.task == "mug-pour" and (pour_fit is None or pour_fit.get("yaws") != yaws):
        pour_fit = training_pour_fit(module, own_pairs(), [ws.demo(i) for i in chosen], yaws)
    backbone = ws.backbone() if m.features else None
    per_pair, errors, details = [], {}, []
    test = cfg.test_indices()
    bar = progress.add_task(f"  {method} {shots}-shot seed {seed}: test pairs", total=len(test))
    for n, j in enumerate(test):
        scene = ws.scene(j)
        try:
            regions = ws.regions(chosen[0], j, cfg.region_source(method))
            full_a, full_b = ws.full_clouds(j)
            pred, rounds = reestimate_regions(module, scene, regions, ws.roi_estimator, backbone, cfg.rounds(method),
                                              feature_cache_dir=ws.feature_cache, clouds=(full_a, full_b),
                                              up=ws.up(j), yaws=yaws, max_points=cfg.max_points)
        except ValueError as exc:  # e.g. the matcher found no region: counts as a failure
            per_pair.append(0.0)
            errors[scene.name] = str(exc)
            progress.advance(bar)
            continue
        detail = {"scene": scene.name, "reestimation": rounds,
                  **pose_error(pred.T_goal_from_observed, observed_to_oracle_goal(scene), full_a.points)}
        if cfg.refine:
            ref = refine_prediction(pred, full_a.points, full_b.points)
            detail["refine_mm"] = round(1000 * ref.distance, 1)
            detail["refine_resolved"] = bool(ref.resolved)
        result = ws.evaluate(j, pred.T_goal_from_observed)
        success = float(result.success)
        per_pair.append(success)
        details.append({**detail, **pose_diagnostics(scene, pred.T_goal_from_observed), **result.outcome(),
                        "success": success})
        if seed == 0 and n < cfg.n_pictures:
            picture = draw_prediction(scene, pred, full_a.points, text=f"{method} {shots}-shot: {100 * success:.0f}%")
            _, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
            atomic_write_bytes(ws.out / "pictures" / method / f"shots{shots}_{scene.name}.png", png.tobytes())
        progress.advance(bar)
    progress.remove_task(bar)
    return {
        "method": method, "shots": shots, "seed": seed, "train_pairs": chosen,
        "train_pair_names": pair_names,
        **({"train_handle_view_deg": [pose_diagnostics(ws.demo(i))["handle_view_deg"] for i in chosen]}
           if cfg.task == "mug-rack" else {}),
        "test_pairs": test, "per_pair": per_pair, "success": float(np.mean(per_pair)), "errors": errors,
        "details": details, "train_fit": train_fit,
        **({"train_pour_fit": pour_fit} if pour_fit is not None else {}),
        "train_seconds": round(t_train, 2), "seconds": round(time.perf_counter() - t0, 2),
    }


def training_fit(module, pairs) -> list[dict[str, float]]:
    """How well a trained ``CrossPoseModule`` fits its own training pairs as given (no augmentation, no
    test-time yaws): :func:`pose_error` of its prediction on each pair against the demonstrated motion.
    Errors near the test errors mean the model under-fits (too few steps for the pairs or for the
    augmentation), not that it fails to transfer."""
    fit = []
    for pair in pairs:
        T = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b, up=pair.up, yaws=1)
        fit.append(pose_error(T, pair.T_goal_from_start, pair.points_a))
    return fit


def training_pour_fit(module, pairs, demos, yaws: int) -> dict[str, Any]:
    """Where a trained ``CrossPoseModule`` puts the manipulator's mouth on its own Mug-Pour training pairs,
    predicted as the test pairs are (``yaws`` test-time yaws; no refinement): ``{"yaws": yaws, "pairs": [{
    "mouth_offset_mm", "tilt_err_deg"}, ...]}`` against the demonstrated (oracle) pose, one per pair of ``demos``.
    Unlike :func:`training_fit`, the spin about the mug's own axis, which pouring does not feel, does not count.
    """
    fit = []
    for pair, demo in zip(pairs, demos):
        T = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b, up=pair.up, yaws=yaws)
        d = pose_diagnostics(demo, T)
        fit.append({"mouth_offset_mm": d["mouth_offset_mm"], "tilt_err_deg": d["tilt_err_deg"]})
    return {"yaws": int(yaws), "pairs": fit}


def pose_error(T_pred: np.ndarray, T_oracle: np.ndarray, points_a: np.ndarray) -> dict[str, float]:
    """Distance of a predicted goal motion from the oracle's (both (4, 4), camera frame) before any
    refinement, as ``CrossPoseModule.pose_errors`` measures it: rotation angle (deg) and distance (mm)
    between A's observed centroid ((N, 3) metres) moved by each."""
    import torch

    from semcorr.model.module import CrossPoseModule

    rot, trans = CrossPoseModule.pose_errors(*(torch.as_tensor(np.asarray(x, np.float64))[None]
                                              for x in (T_pred, T_oracle, points_a)))
    return {"rot_err_deg": round(float(rot[0]), 2), "trans_err_mm": round(float(trans[0]), 1)}


def oracle_success(ws: Workspace) -> dict[str, Any]:
    """Mean success of the oracle interaction pose on the test pairs (cached under OUT/cache)."""
    key = {"task": ws.cfg.task, "setting": ws.cfg.setting, "test_pairs": ws.cfg.test_indices(),
           "n_mugs": ws.cfg.profile.n_mugs, **ws.cfg.task_key()}
    path = ws.out / "cache" / "oracle.json"
    with contextlib.suppress(OSError, UnicodeDecodeError, ValueError, TypeError, KeyError):  # no usable cache
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            return cached["result"]
    per_pair = [ws.score(j, observed_to_oracle_goal(ws.scene(j))) for j in ws.cfg.test_indices()]
    result = {"mean": float(np.mean(per_pair)), "per_pair": per_pair}
    atomic_write_text(path, json.dumps({"key": key, "result": result}, indent=1))
    return result


def summarise(per_seed: list[float]) -> dict[str, Any]:
    x = np.asarray(per_seed, float)
    stderr = float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0
    return {"mean": float(x.mean()), "stderr": stderr, "per_seed": [float(v) for v in x]}


def by_object(ws: Workspace, runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean success per test object over ``runs`` (records with ``test_pairs`` and ``per_pair``): for each
    role (``"manipulator"``, ``"manipulandum"``), object name → mean over the test pairs it is in."""
    scores: dict[str, dict[str, list[float]]] = {"manipulator": {}, "manipulandum": {}}
    for r in runs:
        for j, success in zip(r["test_pairs"], r["per_pair"]):
            for role, obj in zip(scores, ws.test_pool[j]):
                scores[role].setdefault(obj.name, []).append(float(success))
    return {role: {name: round(float(np.mean(v)), 4) for name, v in sorted(by.items())} for role, by in scores.items()}


#: a test scene sees the handle "as a demonstration did" when their handle_view_deg differ by at most this
NEAR_VIEW_DEG = 45.0


def diagnostics(task: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Failure analysis over the per-prediction ``details`` of ``runs`` (one method and shot count, all
    seeds). Mug-Pour: median mouth offset (mm) and absolute tilt error (deg), mean balls left in A and
    spilled, collisions, and the first two on the models' own training pairs (:func:`training_pour_fit`).
    Mug-Rack: outcome counts, and the success rate on test scenes that see the handle
    within :data:`NEAR_VIEW_DEG` of a training demonstration's view (``near``) or not (``far``). Both: the
    median pose error of the models on their own training pairs (:func:`training_fit`)."""
    details = [d for r in runs for d in r.get("details", [])]
    if not details:
        return {}
    out: dict[str, Any] = {"predictions": len(details), "collisions": sum(bool(d.get("collision")) for d in details)}
    fit = [f for r in runs for f in r.get("train_fit") or []]  # absent from records of earlier versions
    for key in ("rot_err_deg", "trans_err_mm"):
        out[f"train_fit_median_{key}"] = round(float(np.median([f[key] for f in fit])), 1) if fit else None
    if task == "mug-pour":
        pour_fit = [f for r in runs for f in (r.get("train_pour_fit") or {}).get("pairs", [])]
        for key, name in (("mouth_offset_mm", "median_mouth_offset_mm"), ("tilt_err_deg", "median_abs_tilt_err_deg")):
            vals = [abs(d[key]) for d in details if key in d]
            out[name] = round(float(np.median(vals)), 1) if vals else None
            out[f"train_{name}"] = round(float(np.median([abs(f[key]) for f in pour_fit])), 1) if pour_fit else None
        for key in ("left_in_a", "spilled"):
            vals = [d[key] for d in details if key in d]
            out[f"mean_{key}"] = round(float(np.mean(vals)), 3) if vals else None
        return out
    out["on_rack"] = sum(bool(d.get("on_rack")) for d in details)
    out["touches_table"] = sum(bool(d.get("touches_table")) for d in details)
    split: dict[str, list[float]] = {"near": [], "far": []}
    for r in runs:
        train = r.get("train_handle_view_deg") or []
        for d in r.get("details", []):
            if train and "handle_view_deg" in d:
                near = min(abs(d["handle_view_deg"] - t) for t in train) <= NEAR_VIEW_DEG
                split["near" if near else "far"].append(float(d["success"]))
    for name, vals in split.items():
        out[f"n_{name}_view"] = len(vals)
        out[f"success_{name}_view"] = round(float(np.mean(vals)), 3) if vals else None
    return out


def _per_seed_lines(results: dict[str, Any]) -> list[str]:
    """The per-seed table of ``results.md``: each seed's training pairs (shared by all methods) and each
    method's success on them."""
    methods = list(results["methods"])
    from semcorr.registry import TASKS

    what = TASKS.load(results["task"]).success_noun
    lines = [f"Per seed (% of {what}; every method trains on the same pairs):", "",
             "| shots | seed | training pairs | " + " | ".join(f"`{m}`" for m in methods) + " |",
             "|---|---|---|" + "---|" * len(methods)]
    for k, per_seed_pairs in results.get("train_pairs", {}).items():
        for seed, pairs in enumerate(per_seed_pairs):
            cells = [f"{100 * results['methods'][m]['shots'][k]['per_seed'][seed]:.0f} %" for m in methods]
            lines.append(f"| {k} | {seed} | {', '.join(str(i) for i in pairs)} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _by_object_lines(results: dict[str, Any]) -> list[str]:
    """``results.md`` tables of success per test object, one per role with more than one object (e.g. per
    target mug for Mug-Pour), with the oracle pose's row as the ceiling."""
    table = results.get("by_object", {})
    oracle = table.get("oracle", {})
    lines: list[str] = []
    for role, of_role in oracle.items():
        names = list(of_role)
        if len(names) < 2:
            continue
        lines += [f"Success per test {role} (all seeds; the mean over the test pairs it is in):", "",
                  "| method | shots | " + " | ".join(f"`{n}`" for n in names) + " |",
                  "|---|---|" + "---|" * len(names),
                  "| oracle pose | – | " + " | ".join(f"{100 * of_role[n]:.0f} %" for n in names) + " |"]
        for method, by_k in table.items():
            if method == "oracle":
                continue
            for k, by_role in by_k.items():
                row = by_role.get(role, {})
                lines.append(f"| `{method}` | {k} | " + " | ".join(f"{100 * row[n]:.0f} %" if n in row else "–"
                                                                  for n in names) + " |")
        lines.append("")
    return lines


def _diagnostics_lines(cfg: BenchConfig, results: dict[str, Any]) -> list[str]:
    diag = results.get("diagnostics", {})
    rows = [(m, k, diag[m][k]) for m in diag for k in diag[m] if diag[m][k]]
    if not rows:
        return []
    pct = lambda v: "–" if v is None else f"{100 * v:.0f} %"  # noqa: E731

    def fit(d: dict[str, Any]) -> str:
        rot, trans = d.get("train_fit_median_rot_err_deg"), d.get("train_fit_median_trans_err_mm")
        return "–" if rot is None else f"{rot}° / {trans} mm"

    if cfg.task == "mug-pour":
        def pour_fit(d: dict[str, Any]) -> str:
            mouth, tilt = d.get("train_median_mouth_offset_mm"), d.get("train_median_abs_tilt_err_deg")
            return "–" if mouth is None else f"{mouth} mm / {tilt}°"

        lines = ["Where the balls go (all seeds; medians of the mouth's horizontal offset and of the tilt error "
                 "against the oracle pose). \"Mouth / tilt on training pairs\": the same two medians on the models' "
                 "own training pairs, predicted as the test pairs are (same yaws); when they are as large as on the "
                 "test pairs, the model has under-fit its demonstrations. \"Fit on training pairs\": the whole "
                 "pose on those pairs (no augmentation, no yaws); it also counts the spin about the mug's axis, "
                 "which pouring does not feel.", "",
                 "| method | shots | mouth offset | tilt error | mouth / tilt on training pairs | left in A | spilled | collisions | "
                 "fit on training pairs |",
                 "|---|---|---|---|---|---|---|---|---|"]
        for m, k, d in rows:
            lines.append(f"| `{m}` | {k} | {d['median_mouth_offset_mm']} mm | {d['median_abs_tilt_err_deg']}° | "
                         f"{pour_fit(d)} | {pct(d['mean_left_in_a'])} | {pct(d['mean_spilled'])} | "
                         f"{d['collisions']}/{d['predictions']} | {fit(d)} |")
    else:
        fit_note = ("The last column is the models' median error on their own training pairs (no augmentation, no "
                    "yaws): near the test errors, the model under-fits rather than fails to transfer.")
        lines = [f"Where the mugs go (all seeds), and success split by whether the test scene sees the handle within "
                 f"{NEAR_VIEW_DEG:.0f}° of a demonstration's view (handle_view_deg). " + fit_note, "",
                 "| method | shots | on rack | touches table | collisions | success, near view | success, far view | "
                 "fit on training pairs |",
                 "|---|---|---|---|---|---|---|---|"]
        for m, k, d in rows:
            lines.append(f"| `{m}` | {k} | {d['on_rack']}/{d['predictions']} | {d['touches_table']}/{d['predictions']} | "
                         f"{d['collisions']}/{d['predictions']} | {pct(d['success_near_view'])} (n={d['n_near_view']}) | "
                         f"{pct(d['success_far_view'])} (n={d['n_far_view']}) | {fit(d)} |")
    return [*lines, ""]


def _inputs_text(cfg: BenchConfig) -> str:
    """Each method's test input: where its regions come from and its re-estimation rounds."""
    def one(m: str) -> str:
        if METHODS[m].whole_objects:
            return f"`{m}` whole objects"
        rounds, source = cfg.rounds(m), cfg.region_source(m)
        source = f"`{cfg.profile.part_matcher}` matcher" if source == "matcher" else source
        return f"`{m}` {source} regions{f' + {rounds} re-estimation rounds' if rounds else ''}"

    return "; ".join(one(m) for m in cfg.methods)


def _rack_text(cfg: BenchConfig) -> str:
    """The Mug-Rack scenes in words (empty for Mug-Pour)."""
    if cfg.task != "mug-rack":
        return ""
    p = cfg.profile
    pegs = "1–3 pegs each" if p.rack_pegs is None else f"{p.rack_pegs} peg{'s' if p.rack_pegs != 1 else ''} each"
    where = "at a fixed place" if cfg.rack_placement == "fixed" else "at a random place and yaw per scene"
    return f" Racks: {p.n_racks}, {pegs}, standing {where}."


def _pour_text(cfg: BenchConfig) -> str:
    """The Mug-Pour demonstrations' pour side in words (empty for the default)."""
    if not cfg.pour_key():
        return ""
    return " **Pour side: towards the manipulator's initial position** (demonstrations and oracle), not away from the target's handle."


def _test_objects_text(cfg: BenchConfig) -> str:
    """The test scenes' objects in words (empty for the benchmark's novel test family)."""
    if cfg.test_objects == "novel":
        return ""
    if cfg.user_objects:
        return (f" **Test objects: the user's mugs of `{cfg.test_objects}`** ({cfg.n_user_objects} objects), not the"
                " novel test family.")
    return (" **Test objects: the training family** (new scenes of the training pairs, seeds 1000 + j), not the"
            " novel test family.")


def _max_points_text(cfg: BenchConfig) -> str:
    return f"; at most {cfg.max_points} model points per test region" if cfg.max_points is not None else ""


def _scale_text(cfg: BenchConfig) -> str:
    """The training-time scale augmentation in words (empty when off)."""
    a = cfg.profile.scale_augment
    return f", scale augmentation: 1/{1 + a:g}–{1 + a:g}" if a else ""


def _yaw_frame_text(cfg: BenchConfig) -> str:
    """The models' input yaw in words (empty for the default)."""
    if cfg.profile.yaw_frame == DEFAULT_YAW_FRAME:
        return ""
    return ", input yaw: fixed by the layout (the manipulator's centroid on +x; test-time yaws skipped)"


def _d_thres_text(cfg: BenchConfig) -> str:
    """The regions' contact threshold in words (empty for the default)."""
    if cfg.d_thres == DEFAULT_D_THRES:
        return ""
    return f", contact threshold: {100 * cfg.d_thres:g} cm (default {100 * DEFAULT_D_THRES:g} cm)"


def _feature_image_text(cfg: BenchConfig) -> str:
    """What the feature methods' backbone runs on, in words (empty for the colour image)."""
    image = cfg.profile.feature_image
    if image == "rgb":
        return ""
    what = "the shaded depth" if image == "shaded" else "the colour image and the shaded depth, side by side"
    return f", feature methods' backbone on {what}"


def _depth_noise_text(cfg: BenchConfig) -> str:
    """The simulated depth noise in words (empty when off)."""
    if not cfg.depth_noise:
        return ""
    return f", depth noise: {1000 * cfg.depth_noise:g} mm at 1 m (growing with the range squared)"


def _equivariant_text(cfg: BenchConfig) -> str:
    """Which methods' models are equivariant by construction, in words (empty when none is)."""
    names = [m for m in cfg.methods if METHODS[m].se3_equivariant]
    if not names:
        return ""
    return (f" ({', '.join(f'`{m}`' for m in names)}: equivariant by construction, so 1 yaw and no rotation "
            f"augmentation in training)")


def _normals_text(cfg: BenchConfig) -> str:
    """Our model's normal inputs in words (empty when off)."""
    k = cfg.profile.model_kwargs.get("semcorr", {}).get("normals_k", 0)
    return f", our model's inputs: points and normals ({k} neighbours)" if k else ""


def write_report(cfg: BenchConfig, out: Path, results: dict[str, Any]) -> None:
    """``results.md`` (table beside the paper's numbers) and ``success_vs_shots.png`` (Fig. 5 left)."""
    paper = cfg.task_plugin().paper.get(cfg.setting, {})
    cols = [str(k) for k in cfg.shots]
    lines = [f"# {cfg.task} ({cfg.setting}), profile {cfg.profile_name}{', quick' if cfg.quick else ''}", "",
             f"Success rate (mean ± standard error over seeds, {len(cfg.test_indices())} test pairs each); "
             f"backbone `{cfg.profile.backbone}`, {cfg.profile.steps} steps, refine: {'on' if cfg.refine else 'off'}, "
             f"test-time yaws: {cfg.yaws}{_equivariant_text(cfg)}{_max_points_text(cfg)}{_scale_text(cfg)}{_feature_image_text(cfg)}{_depth_noise_text(cfg)}{_normals_text(cfg)}{_yaw_frame_text(cfg)}{_d_thres_text(cfg)}; "
             f"test input: {_inputs_text(cfg)}.{_rack_text(cfg)}{_pour_text(cfg)}{_test_objects_text(cfg)} Oracle pose: {100 * results['oracle']['mean']:.0f} %.", "",
             "| method | " + " | ".join(f"{k}-shot" for k in cols) + " | paper |",
             "|---|" + "---|" * (len(cols) + 1)]
    for method, res in results["methods"].items():
        cells = [f"{100 * res['shots'][k]['mean']:.0f} ± {100 * res['shots'][k]['stderr']:.0f} %"
                 f" (n={len(res['shots'][k]['per_seed'])})" if k in res["shots"] else "–" for k in cols]
        ref = paper.get(method, {})
        ref_text = ", ".join(f"{k + '-shot ' if k else ''}{100 * v:.0f} %" for k, v in ref.items()) or "–"
        lines.append(f"| {METHODS[method].label} (`{method}`) | " + " | ".join(cells) + f" | {ref_text} |")
    lines += ["", "Paper (Fig. 5 / section V-B): Mug-Pour 66/68/78 % vs TAX-Pose 53/55/56 % (1/2/5 shots); "
              "Mug-Rack arbitrary 78 % vs 41 %, upright 100 % both.", ""]
    lines += _per_seed_lines(results)
    lines += _by_object_lines(results)
    lines += _diagnostics_lines(cfg, results)
    atomic_write_text(out / "results.md", "\n".join(lines))
    curves = {METHODS[m].label: [(int(k), res["shots"][k]) for k in cols if k in res["shots"]]
              for m, res in results["methods"].items()}
    plot_success(curves, "number of demonstrations", f"{cfg.task} ({cfg.setting})", out / "success_vs_shots.png")


def plot_success(curves: dict[str, list[tuple[float, dict[str, float]]]], xlabel: str, title: str,
                 path: Path) -> None:
    """A success-rate figure with standard-error bands (as the paper's Fig. 5), written atomically as PNG.

    ``curves``: label → [(x, summary)], ``summary`` as :func:`summarise` gives it (success as a fraction 0–1);
    the x values are the ticks."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for label, points in curves.items():
        xs = [x for x, _ in points]
        mean = np.array([s["mean"] for _, s in points])
        err = np.array([s["stderr"] for _, s in points])
        line, = ax.plot(xs, 100 * mean, marker="o", label=label)
        ax.fill_between(xs, 100 * (mean - err), 100 * (mean + err), color=line.get_color(), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (%)")
    ax.set_xticks(sorted({x for points in curves.values() for x, _ in points}))
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _record_path(out: Path, method: str, shots: int, seed: int) -> Path:
    return out / "runs" / method / f"shots{shots}" / f"seed{seed}.json"


def _warn(cfg: BenchConfig, message: str) -> None:
    print(f"semcorr bench {cfg.task}: warning: {message}", file=sys.stderr, flush=True)


def read_record(cfg: BenchConfig, path: Path) -> dict[str, Any] | None:
    """The run record at ``path``; None when there is none, or (with a warning naming the file) when it cannot
    be read: that run is then computed again and the file replaced."""
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problem = f"not valid JSON ({exc})" if isinstance(exc, json.JSONDecodeError) else f"unreadable ({exc})"
    else:
        if isinstance(record, dict) and {"config_hash", "success"} <= set(record):
            return record
        problem = 'not a run record (no "config_hash" and "success")'
    _warn(cfg, f"{path}: {problem}; computing that run again (the file will be replaced)")
    return None


def load_checkpoint(path: Path):
    """The ``CrossPoseModule`` saved at ``path``; :class:`CheckpointError` naming the file when it cannot be
    used (missing, truncated, not a checkpoint of this model: :func:`semcorr.model.checkpoint.load_module`)."""
    from semcorr.model.checkpoint import load_module

    return load_module(path, map_location="cpu")


#: in a ``--jobs`` worker process: the parent's pid and the parent's stop flag (empty in the parent)
_WORKER: dict[str, Any] = {}


def _worker_init(parent_pid: int, stop_flag) -> None:
    """Initialiser of a ``--jobs`` worker: it dies with its parent (``PR_SET_PDEATHSIG`` on Linux, and a thread
    watching ``os.getppid()`` everywhere), exits at once on SIGTERM (Lightning calls that handler after its
    own, which only notes the signal), and leaves SIGINT to the parent, which stops the workers."""
    _WORKER.update(parent=parent_pid, stop=stop_flag)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: os._exit(128 + signum))
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent went before the line above took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="semcorr-bench-parent-watch", daemon=True).start()


def _still_wanted() -> bool:
    """False in a ``--jobs`` worker whose parent has stopped the run or is gone: it must not write a record."""
    if not _WORKER:
        return True
    return os.getppid() == _WORKER["parent"] and not _WORKER["stop"].is_set()


def _write_record(path: Path, record: dict[str, Any]) -> None:
    """Write a run record atomically (a temporary file renamed into place), and only while the run is still
    wanted: a worker whose parent has stopped or gone exits instead, writing nothing."""
    pending = atomic_write_text(path.with_name(f".{path.name}.pending"), json.dumps(record, indent=1))
    if not _still_wanted():
        pending.unlink(missing_ok=True)
        os._exit(128 + signal.SIGTERM)
    os.replace(pending, path)


def _reusable(previous: dict[str, Any] | None, train_key: dict[str, Any], run_dir: Path) -> dict[str, Any] | None:
    """``previous``, the finished record of an earlier configuration of this run, when its model was trained as
    ``train_key`` says and its checkpoint is still in ``run_dir`` (the record is written after the checkpoint,
    so the checkpoint is whole), else None."""
    if previous is None or not (run_dir / "model.ckpt").exists():
        return None
    config = previous.get("config") or {}
    same = all(config.get(k) == v for k, v in json.loads(json.dumps(train_key)).items())
    return previous if same and "train_seconds" in previous else None


def _run_and_save(ws: Workspace, method: str, shots: int, seed: int, progress,
                  previous: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one (method, shots, seed) and write its record atomically (what resuming reads). ``previous``: the
    record the run left under another configuration, whose checkpoint is reused when only test-time settings
    differ (trained again, with a warning, when it cannot be loaded)."""
    path = _record_path(ws.out, method, shots, seed)
    key = ws.cfg.run_key(method)
    run_dir = path.with_suffix("")
    trained = _reusable(previous, ws.cfg.train_key(method), run_dir)
    module = None
    if trained is not None:
        try:
            module = load_checkpoint(run_dir / "model.ckpt")
        except CheckpointError as exc:
            _warn(ws.cfg, f"{exc}; training {method} {shots}-shot seed {seed} again instead")
            trained = None
    if trained is None:  # the record of another configuration must not outlive its checkpoint, replaced now
        path.unlink(missing_ok=True)
    record = run_one(ws, method, shots, seed, progress, run_dir, trained, module)
    record.update(config_hash=_key_hash(key), config=key, checkpoint_reused=trained is not None)
    _write_record(path, record)
    return record


def _warm(ws: Workspace, pending: list[tuple[int, int, str]]) -> None:
    """Build what parallel workers would otherwise race to write: assets (done by the Workspace), and the
    training demos' features in the on-disk cache."""
    for seed, shots, method in pending:
        if METHODS[method].features:
            for i in train_indices(len(ws.train_pool), shots, seed):
                ws.roi(i)


def _run_job(cfg: BenchConfig, out: Path, seed: int, shots: int, method: str,
             previous: dict[str, Any] | None) -> dict[str, Any]:
    """Worker process of ``--jobs N``: its share of the CPU threads, its own workspace, no live display."""
    import torch
    from rich.progress import Progress

    from semcorr.timing import available_cores

    torch.set_num_threads(max(1, available_cores() // cfg.jobs))
    with Progress(disable=True) as quiet:
        return _run_and_save(Workspace(cfg, out), method, shots, seed, quiet, previous)


class BenchStopped(SemcorrError):
    """The run was stopped by a signal (SIGTERM, SIGINT); exit status 128 + the signal's number."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.exit_code = 128 + int(signum)


class _Stop(BaseException):
    """Raised in the main thread by SIGTERM / SIGINT during :func:`run_bench`. Not a ``KeyboardInterrupt``:
    Lightning answers that with ``sys.exit(1)``; this it re-raises."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _stop_on_signals():
    """For the block's duration (main thread only), SIGTERM and SIGINT raise :class:`_Stop`; a second signal
    while the first is handled is ignored, so stopping the workers is not cut short."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def handler(signum, frame):
        if not received:
            received.append(signum)
            raise _Stop(signum)

    saved = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, old in saved.items():
            signal.signal(sig, old)


#: seconds the stopped workers get to exit on SIGTERM before they are killed
STOP_GRACE_S = 3.0


def _stop_workers(pool, stop_flag, workers) -> None:
    """Stop a ``--jobs`` pool at once: raise the stop flag (no worker writes a record after it), cancel what has
    not started, SIGTERM the workers, wait up to :data:`STOP_GRACE_S`, SIGKILL the rest."""
    stop_flag.set()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        with contextlib.suppress(OSError, ValueError):
            proc.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    for proc in workers:
        proc.join(max(0.0, deadline - time.monotonic()))
    for proc in workers:
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)


def _run_parallel(cfg: BenchConfig, out: Path, pending, previous, on_done) -> None:
    """The ``pending`` runs in ``cfg.jobs`` worker processes; ``on_done(job, record)`` as each finishes. On any
    exception (a run's error, SIGTERM / SIGINT as :class:`_Stop`) the workers are stopped before it propagates."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    stop_flag = ctx.Event()
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(cfg.jobs, mp_context=ctx, initializer=_worker_init,
                               initargs=(os.getpid(), stop_flag))
    try:
        futures = {pool.submit(_run_job, cfg, out, *job, previous.get(job)): job for job in pending}
        for future in as_completed(futures):
            on_done(futures[future], future.result())
    except BaseException:
        _stop_workers(pool, stop_flag, [p for p in multiprocessing.active_children() if p not in before])
        raise
    pool.shutdown(wait=True)


def run_bench(cfg: BenchConfig, out: Path) -> dict[str, Any]:
    """Run (or resume) the benchmark into ``out``; returns the ``results.json`` content. SIGTERM / SIGINT stop
    it (and its workers) with :class:`BenchStopped`, the finished runs' records kept."""
    with _stop_on_signals():
        return _run_bench(cfg, out)


def _run_bench(cfg: BenchConfig, out: Path) -> dict[str, Any]:
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    ws = Workspace(cfg, out)
    if max(cfg.shots) > len(ws.train_pool):
        raise InputError(f"--shots {max(cfg.shots)} is more than the {len(ws.train_pool)} training pairs of "
                         f"profile {cfg.profile_name!r}; use --shots up to {len(ws.train_pool)}")
    for line in user_parts_warnings(cfg):
        _warn(cfg, line)
    seeds = [0] if cfg.quick else list(range(cfg.seeds))
    jobs = [(s, k, m) for s in seeds for k in cfg.shots for m in cfg.methods]
    records: dict[tuple[int, int, str], dict[str, Any]] = {}
    previous: dict[tuple[int, int, str], dict[str, Any]] = {}  # records of another configuration
    for seed, shots, method in jobs:
        record = read_record(cfg, _record_path(out, method, shots, seed))
        if record is not None:
            same = record.get("config_hash") == _key_hash(cfg.run_key(method))
            (records if same else previous)[(seed, shots, method)] = record
    pending = [j for j in jobs if j not in records]
    done, trained = len(records), 0
    try:
        with _progress() as progress:
            bar = progress.add_task(f"{cfg.task} ({cfg.setting})", total=len(jobs), completed=done)

            def finished(job, record) -> None:
                nonlocal trained
                records[job] = record
                trained += 1
                progress.advance(bar)

            if cfg.jobs > 1 and len(pending) > 1:
                _warm(ws, pending)  # assets, demos and cached features once, before the workers share them
                progress.update(bar, description=f"{cfg.task}: {len(pending)} runs, {cfg.jobs} in parallel")
                _run_parallel(cfg, out, pending, previous, finished)
            else:
                for seed, shots, method in pending:
                    progress.update(bar, description=f"{cfg.task}: {method} {shots}-shot seed {seed}")
                    finished((seed, shots, method), _run_and_save(ws, method, shots, seed, progress,
                                                                   previous.get((seed, shots, method))))
            oracle = oracle_success(ws)
    except _Stop as stop:
        name = signal.Signals(stop.signum).name
        left = len(pending) - trained
        raise BenchStopped(f"stopped by {name}: {trained} of the {len(pending)} runs to do finished and kept their "
                           f"records under {out / 'runs'}, {left} stopped without writing one; run the same "
                           "command again to resume", stop.signum) from None
    reused = sum(bool(records[j].get("checkpoint_reused")) for j in pending)
    results: dict[str, dict[str, list[float]]] = {m: {str(k): [] for k in cfg.shots} for m in cfg.methods}
    for seed, shots, method in jobs:
        results[method][str(shots)].append(records[(seed, shots, method)]["success"])
    summary = {
        "task": cfg.task, "setting": cfg.setting, "backbone": cfg.profile.backbone,
        **({"feature_image": cfg.profile.feature_image} if cfg.profile.feature_image != "rgb" else {}),
        "profile": cfg.profile_name,
        "quick": cfg.quick, "refine": cfg.refine, "yaws": cfg.yaws, "max_points": cfg.max_points, "reestimate": {m: cfg.rounds(m) for m in cfg.methods}, "novel_roi": cfg.novel_roi,
        "test_objects": cfg.test_objects, "part_matcher": cfg.profile.part_matcher, "steps": cfg.profile.steps,
        "d_thres": cfg.d_thres, "yaw_frame": cfg.profile.yaw_frame, "training": cfg.training_settings(),
        "n_test_pairs": len(cfg.test_indices()), **({"rack": rack} if (rack := cfg.rack_key()) else {}),
        **cfg.pour_key(),
        "methods": {m: {"shots": {k: summarise(v) for k, v in by_k.items()}} for m, by_k in results.items()},
        "diagnostics": {m: {str(k): diagnostics(cfg.task, [records[(seed, k, m)] for seed in seeds])
                            for k in cfg.shots} for m in cfg.methods},
        "train_pairs": {str(k): [records[(seed, k, cfg.methods[0])]["train_pairs"] for seed in seeds]
                        for k in cfg.shots},
        "by_object": {"oracle": by_object(ws, [{"test_pairs": cfg.test_indices(), **oracle}]),
                      **{m: {str(k): by_object(ws, [records[(seed, k, m)] for seed in seeds]) for k in cfg.shots}
                         for m in cfg.methods}},
        "oracle": oracle, "runs": {"trained": trained - reused, "checkpoints_reused": reused, "resumed": done},
        "seconds": round(time.perf_counter() - t0, 1),
    }
    atomic_write_text(out / "results.json", json.dumps(summary, indent=2))
    write_report(cfg, out, summary)
    return summary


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


def _parse(task: str, argv: list[str] | None) -> tuple[BenchConfig, Path]:
    parser = argparse.ArgumentParser(prog=f"semcorr bench {task}", description=__doc__.split("\n\n")[0])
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
    if task == "mug-rack":
        parser.add_argument("--rack-placement", choices=RACK_PLACEMENTS, default="fixed",
                            help="fixed: the rack stands at one place with its peg towards the camera's right, as in "
                                 "TAX-Pose / NDF (default); random: random place and yaw in every scene")
        parser.add_argument("--racks", type=int, default=None, metavar="N",
                            help="racks 0..N-1 in the pool (default: the profile's, 1 for cpu)")
        parser.add_argument("--rack-pegs", type=int, default=None, metavar="K",
                            help="pegs per rack (default: the profile's, 1 for cpu; 0 = 1–3 drawn per rack)")
    if task == "mug-pour":
        parser.add_argument("--pour-approach", choices=POUR_APPROACHES, default=DEFAULT_POUR_APPROACH,
                            help="the side of the target that the demonstrations and the test oracle pour from: "
                                 "away_from_handle (opposite its handle, a semantic part; default) or "
                                 "toward_manipulator (the side facing the manipulator's initial position)")
    parser.add_argument("--test-objects", default="novel", metavar="novel|training|FILE.json",
                        help="novel: the test family's pairs (the benchmark, default); training: the training "
                             "family's pairs in new scenes (new poses and views), to tell a failure across views "
                             "apart from one on new objects; FILE.json: your own mugs (OBJ/URDF with their "
                             "geometry; format in docs/data-format.md), every ordered pair of them for Mug-Pour, "
                             "each on the rack for Mug-Rack")
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs trained in parallel processes, each with (available cores)/jobs threads (default 1)")
    parser.add_argument("--feature-image", choices=FEATURE_IMAGES, default=None,
                        help="what the feature methods' backbone runs on (their features, not the part matcher's): rgb "
                             "(the colour image, the paper's; default), shaded (the view's depth, smoothed, its normals "
                             "lit from the camera, grey: no texture) or rgb+shaded (both, features side by side); a "
                             "training setting of the methods with features")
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
    if ns.scale_augment is not None:
        if not 0.0 <= ns.scale_augment <= 1.0:
            raise InputError(f"--scale-augment must be in [0, 1] (e.g. 0.2 for sizes 1/1.2–1.2), got {ns.scale_augment}")
        profile.scale_augment = ns.scale_augment
    if task == "mug-rack":
        if ns.racks is not None:
            if ns.racks < 1:
                raise InputError(f"--racks must be >= 1, got {ns.racks}")
            profile.n_racks = ns.racks
        if ns.rack_pegs is not None:
            if ns.rack_pegs < 0:
                raise InputError(f"--rack-pegs must be >= 0 (0 = drawn), got {ns.rack_pegs}")
            profile.rack_pegs = ns.rack_pegs or None
    cfg = BenchConfig(task=task, setting=ns.setting, shots=sorted(set(ns.shots)), seeds=ns.seeds,
                      methods=list(dict.fromkeys(methods)), profile_name=ns.profile, profile=profile,
                      quick=ns.quick, refine=ns.refine, yaws=ns.yaws, reestimate=ns.reestimate,
                      novel_roi=ns.novel_roi, d_thres=ns.d_thres, jobs=ns.jobs, test_objects=ns.test_objects,
                      max_points=ns.max_points, depth_noise=ns.depth_noise, **{k: getattr(ns, k) for k in ("rack_placement", "pour_approach") if hasattr(ns, k)})
    return cfg, Path(ns.out)


def main(argv: list[str] | None = None, task: str = "mug-pour") -> int:
    """``semcorr bench mug-pour|mug-rack``: an error is one line (``semcorr.errors.run_command``), exit 2;
    stopped by SIGTERM / SIGINT, one line and exit 128 + the signal's number."""
    return run_command(f"semcorr bench {task}", lambda: _main(argv, task))


def _main(argv: list[str] | None, task: str) -> int:
    cfg, out = _parse(task, argv)
    summary = run_bench(cfg, out)
    for method, res in summary["methods"].items():
        cells = ", ".join(f"{k}-shot {100 * v['mean']:.0f}±{100 * v['stderr']:.0f}%" for k, v in res["shots"].items())
        print(f"{method}: {cells}")
    print(f"oracle {100 * summary['oracle']['mean']:.0f}%; {summary['seconds']:.0f} s; results: {out / 'results.md'}")
    return 0


def main_pour(argv: list[str] | None = None) -> int:
    return main(argv, "mug-pour")


def main_rack(argv: list[str] | None = None) -> int:
    return main(argv, "mug-rack")
