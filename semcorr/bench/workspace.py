"""The data of one ``semcorr bench TASK`` run, built lazily and memoised: the task's pools, demonstrations and
test scenes (with the run's depth noise), regions of interaction, training pairs and test regions."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.config import TEST_OBJECTS, BenchConfig
from semcorr.bench.methods import DEPTH_NOISE_SEED
from semcorr.bench.oneshot import oracle_regions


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
        return self.task.pairs(family or self.cfg.test_objects, p.n_objects, max(p.n_train_pairs, p.n_test_pairs))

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
        first-frame object clouds with the same demonstrated motion, or (``"cue"``) those with the region as a
        per-point cue (memoised)."""
        from semcorr.model.demo_data import training_pair
        from semcorr.perception.cue import CUE_CHANNELS

        def make():
            pair = training_pair(self.demo(i), self.roi(i), objects,
                                 self.backbone() if features else None,
                                 {"source": self.demo(i).name, "backbone": self.cfg.profile.model_backbone()[0]},
                                 feature_cache_dir=self.feature_cache,
                                 feature_copies=self.cfg.profile.feature_copies if features else 0)
            if not features:  # geometry only: no backbone channels (a region cue's own channel stays)
                keep = CUE_CHANNELS if objects == "cue" else 0
                pair = replace(pair, feats_a=pair.feats_a[:, pair.feature_dim - keep:],
                               feats_b=pair.feats_b[:, pair.feature_dim - keep:],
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
