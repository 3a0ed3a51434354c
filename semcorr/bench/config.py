"""A ``semcorr bench TASK`` run's settings (:class:`BenchConfig`), the keys its records and checkpoints are found
by, the training pairs of a seed, and the warnings on a user objects file's convex parts."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.methods import BENCH_VERSION, METHODS, Profile
from semcorr.defaults import (DEFAULT_D_THRES, DEFAULT_ROI_ESTIMATOR, DEFAULT_TEST_YAWS, DEFAULT_TRACKER,
                              DEFAULT_YAW_FRAME, reestimate_rounds)
from semcorr.errors import InputError

#: ``BenchConfig.test_objects`` → the asset family its test pool is drawn from (any other value is the path of a
#: user objects file, :func:`semcorr.sim.assets.read_user_objects`)
TEST_OBJECTS = {"novel": "test", "training": "train"}


@dataclass
class BenchConfig:
    """One ``semcorr bench TASK`` run's settings: what every (method, shots, seed) trains and tests with, and
    the keys its records are found by."""

    task: str  # a registered ``semcorr.tasks`` plugin, e.g. "mug-pour"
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
    #: init arguments of the task plugin (its own flags, ``Task.options_from_arguments``; e.g. Mug-Rack's
    #: ``n_racks``, Mug-Pour's ``pour_approach``); empty = the task's defaults
    task_options: dict = field(default_factory=dict)
    jobs: int = 1  # runs trained in parallel processes (each gets available cores // jobs threads)
    #: the model sees at most this many points per test region (``semcorr predict --max-points``); None = all
    max_points: int | None = None
    #: the collision-free refinement's contact radius (``semcorr.refine.RefineSettings.contact_radius``, metres);
    #: None = its default
    refine_contact_radius: float | None = None
    #: depth-camera noise of every simulated view, demonstrations and test scenes (``semcorr.sim.depth_noise``):
    #: standard deviation in metres at 1 m, growing with the square of the range; 0 = the renderer's exact depth
    depth_noise: float = 0.0
    #: objects of the test scenes: ``"novel"`` = the test family (the benchmark); ``"training"`` = the
    #: training family's pairs in new scenes (seeds 1000 + j: new poses and views), which tells a failure to
    #: generalise across views apart from a failure to transfer to new objects; or the path of a JSON file of
    #: the user's own objects (:func:`semcorr.sim.assets.read_user_objects`): the task's pairs of them are the
    #: test pool (``Task.pairs``; Mug-Pour: every ordered pair, Mug-Rack: each mug with the rack)
    test_objects: str = "novel"
    #: the number of objects in the user objects file and the file's hash with its meshes' (0 and "" otherwise);
    #: read once, from the file
    n_user_objects: int = field(default=0, init=False, repr=False)
    user_objects_sha256: str = field(default="", init=False, repr=False)

    def __post_init__(self) -> None:
        try:
            self.task_plugin()  # its options checked before anything runs
        except (ValueError, TypeError) as exc:  # a bad value; an option it does not take
            raise InputError(f"BenchConfig: task {self.task!r}: {exc}") from None
        if self.test_objects not in TEST_OBJECTS:
            if not self.test_objects.lower().endswith(".json"):
                raise InputError(f"BenchConfig: test_objects must be one of {tuple(TEST_OBJECTS)} or the path of a "
                                 f"user objects .json file, got {self.test_objects!r}")
            from semcorr.sim.assets import read_user_objects, user_objects_digest

            self.test_objects = str(Path(self.test_objects).resolve())
            entries = read_user_objects(self.test_objects)  # checked before any simulation
            self.n_user_objects = len(entries)
            try:  # what the task's oracle and evaluator need of each object
                self.task_plugin().check_test_objects(entries, self.test_indices())
            except ValueError as exc:
                raise InputError(f"user objects file {self.test_objects}: {exc}") from None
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
        return 0 if m.whole_objects else reestimate_rounds(m.features, self.reestimate, m.objects)

    def model_kwargs(self, method: str) -> tuple[dict[str, Any], dict[str, Any]]:
        """``method``'s model arguments (the profile's for its model, then the method's own over them), split into
        those its training depends on and those only its prediction does (the model class's
        ``prediction_kwargs``: a checkpoint trained with other values is reused, set to these, its training pairs
        observed again)."""
        from semcorr.bench.oneshot import model_prediction_kwargs

        model = METHODS[method].model
        kwargs = {**self.profile.model_kwargs.get(model, {}), **METHODS[method].model_kwargs}
        later = set(model_prediction_kwargs(model)) & set(kwargs)
        return ({k: v for k, v in kwargs.items() if k not in later}, {k: kwargs[k] for k in sorted(later)})

    def run_key(self, method: str) -> dict[str, Any]:
        """Everything a (method, shots, seed) result depends on besides shots and seed: what its training
        depends on (:meth:`train_key`) and the test-time settings."""
        p = self.profile
        prediction = self.model_kwargs(method)[1]
        return {
            **self.train_key(method),
            "matcher": (None if self.region_source(method) in ("oracle", "whole")
                        else [p.part_matcher, p.part_matcher_kwargs, p.backbone]),
            "novel_roi": self.region_source(method), "refine": self.refine, "reestimate": self.rounds(method),
            "test_pairs": self.test_indices(),
            **({"prediction_kwargs": prediction} if prediction else {}),  # absent when none: earlier records stay valid
            **({"yaws": self.yaws_for(method)} if self.yaws_for(method) != 1 else {}),  # absent when off: earlier
            # records stay valid
            **({"max_points": self.max_points} if self.max_points is not None else {}),  # likewise
            **({"refine_contact_radius": self.refine_contact_radius}
               if self.refine and self.refine_contact_radius is not None else {}),  # likewise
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
            "model_kwargs": self.model_kwargs(method)[0],
            "backbone": p.model_backbone()[0] if METHODS[method].features else None,
            "backbone_kwargs": p.model_backbone()[1] if METHODS[method].features else None,
            "whole_objects": METHODS[method].whole_objects,
            "steps": p.steps, "batch_size": p.batch_size,
            "num_points": p.num_points, "lr": p.lr, "view_augment": p.view_augment, "n_mugs": p.n_objects,
            **self.task_key(),
            "n_train_pairs": p.n_train_pairs,
            "roi": [self.roi_estimator, self.d_thres, self.tracker],
            **({"scale_augment": p.scale_augment} if p.scale_augment else {}),  # absent when off: records stay valid
            **({"yaw_frame": p.yaw_frame} if p.yaw_frame != DEFAULT_YAW_FRAME else {}),  # likewise
            **({"loss_weights": p.loss_weights} if p.loss_weights else {}),  # likewise
            **({"depth_noise": self.depth_noise} if self.depth_noise else {}),  # likewise (the test scenes too)
            **({"feature_pca": p.feature_pca} if p.feature_pca and METHODS[method].features else {}),  # likewise
            **({"feature_copies": p.feature_copies} if p.feature_copies and METHODS[method].features else {}),  # likewise
            **({"feature_noise": p.feature_noise} if p.feature_noise and METHODS[method].features else {}),  # likewise
            **({"feature_dropout": p.feature_dropout} if p.feature_dropout and METHODS[method].features else {}),
            **({"rotation_augment": "none"} if METHODS[method].se3_equivariant else {}),
        }

    def training_settings(self) -> dict[str, Any]:
        """The training settings every method of the run shares, besides the steps and the contact threshold
        (``results.json``'s ``training``; the model arguments of the run's models only, and those its methods set
        over them): so runs can be told apart by them without their per-seed records."""
        p = self.profile
        models = {METHODS[m].model for m in self.methods if m in METHODS}
        own = {m: dict(METHODS[m].model_kwargs) for m in self.methods if m in METHODS and METHODS[m].model_kwargs}
        return {"batch_size": p.batch_size, "num_points": p.num_points, "lr": p.lr, "view_augment": p.view_augment,
                "scale_augment": p.scale_augment,
                "model_kwargs": {k: v for k, v in p.model_kwargs.items() if k in models},
                **({"method_model_kwargs": own} if own else {}),  # absent when none: earlier results compare equal
                **({"loss_weights": p.loss_weights} if p.loss_weights else {})}

    def task_plugin(self):
        """The ``semcorr.tasks`` plugin of ``task``, built with ``task_options``."""
        from semcorr.registry import TASKS

        return TASKS.create(self.task, **self.task_options)

    def task_key(self) -> dict[str, Any]:
        """What the task's scenes depend on besides objects, seeds and setting (the task's ``config()``)."""
        return self.task_plugin().config()

    def refine_settings(self):
        """The collision-free refinement's :class:`~semcorr.refine.RefineSettings` (its defaults but for
        :attr:`refine_contact_radius`)."""
        from semcorr.refine import RefineSettings

        if self.refine_contact_radius is None:
            return RefineSettings()
        return RefineSettings(contact_radius=float(self.refine_contact_radius))

    def test_indices(self) -> list[int]:
        """The test pairs of the run: the pool's first ``n_test_pairs`` (fewer when a user objects file gives
        fewer pairs, ``Task.max_pairs``), 5 of them drawn with ``quick``."""
        n = self.profile.n_test_pairs
        most = self.task_plugin().max_pairs(self.n_user_objects) if self.user_objects else None
        if most is not None:
            n = min(n, most)
        if self.quick and n > 5:
            return sorted(int(i) for i in np.random.default_rng(0).choice(n, 5, replace=False))
        return list(range(n))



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


def key_hash(key: dict) -> str:
    """The short hash of a run key by which a record is found again (sorted JSON, SHA-256)."""
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def train_indices(n_pool: int, shots: int, seed: int) -> list[int]:
    """The ``shots`` training pairs of seed ``seed``: the same for every method (like-for-like)."""
    return sorted(int(i) for i in np.random.default_rng([seed, shots]).choice(n_pool, shots, replace=False))
