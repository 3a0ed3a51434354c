"""Simulated depth-camera noise (:mod:`semcorr.sim.depth_noise`) and the bench's ``--depth-noise``."""

from __future__ import annotations

import numpy as np
import pytest

from semcorr.sim.depth_noise import noisy_depth, with_depth_noise
from semcorr.types import Demonstration, Intrinsics, RGBDFrame, Scene


def test_noise_grows_with_the_range_squared_and_spares_missing_readings():
    depth = np.concatenate([np.full((200, 200), 0.5), np.full((200, 200), 1.0), np.full((200, 200), 2.0)], 1)
    depth = depth.astype(np.float32)
    depth[:10] = 0.0
    depth[10:20] = np.nan
    out = noisy_depth(depth, 0.002, np.random.default_rng(0))
    assert out.dtype == np.float32 and out.shape == depth.shape
    assert (out[:10] == 0).all() and np.isnan(out[10:20]).all()
    for k, z in enumerate((0.5, 1.0, 2.0)):
        err = out[20:, 200 * k: 200 * (k + 1)] - z
        assert abs(err.mean()) < 1e-4 * z * z * 10
        assert err.std() == pytest.approx(0.002 * z * z, rel=0.03)
    assert np.array_equal(out, noisy_depth(depth, 0.002, np.random.default_rng(0)), equal_nan=True)  # seeded
    assert np.array_equal(noisy_depth(depth, 0.0, np.random.default_rng(0))[20:], depth[20:])
    with pytest.raises(ValueError, match="non-negative"):
        noisy_depth(depth, -0.001, np.random.default_rng(0))


def test_demonstrations_and_scenes_get_noisy_copies():
    intr = Intrinsics(50.0, 50.0, 16.0, 12.0, 32, 24)
    color = np.zeros((24, 32, 3), np.uint8)
    frames = [RGBDFrame(color, np.full((24, 32), 0.8, np.float32)) for _ in range(3)]
    mask = np.ones((24, 32), bool)
    demo = Demonstration(frames, intr, mask, mask, name="d")
    noisy = with_depth_noise(demo, 0.002, seed=3)
    assert noisy is not demo and len(noisy.frames) == 3 and noisy.name == "d"
    assert all(not np.array_equal(f.depth, g.depth) for f, g in zip(noisy.frames, demo.frames))
    assert not np.array_equal(noisy.frames[0].depth, noisy.frames[1].depth)  # independent per frame
    assert (demo.frames[0].depth == 0.8).all()  # the original is untouched
    scene = Scene(frames[0], intr, mask, mask, name="s")
    assert not np.array_equal(with_depth_noise(scene, 0.002, seed=3).frame.depth, scene.frame.depth)
    assert with_depth_noise(scene, 0.0, seed=3) is scene


def test_bench_depth_noise_is_a_setting_of_every_method_absent_when_off(tmp_path, capsys):
    from semcorr.bench.command import parse
    from semcorr.bench.methods import METHODS
    from semcorr.bench.report import _depth_noise_text
    from semcorr.cli import main

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    zero, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--depth-noise", "0"])
    noisy, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--depth-noise", "0.002"])
    for method in METHODS:
        assert plain.run_key(method) == zero.run_key(method)
        assert noisy.train_key(method) == {**plain.train_key(method), "depth_noise": 0.002}
    assert _depth_noise_text(plain) == "" and "2 mm at 1 m" in _depth_noise_text(noisy)
    assert main(["bench", "mug-pour", "--profile", "smoke", "--out", str(tmp_path), "--depth-noise", "-1"]) == 2
    assert "--depth-noise must be" in capsys.readouterr().err


def test_bench_scenes_carry_the_noise(tmp_path):
    from semcorr.bench.command import parse
    from semcorr.bench.workspace import Workspace

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--quick", "--out", str(tmp_path)])
    noisy, _ = parse("mug-pour", ["--profile", "smoke", "--quick", "--out", str(tmp_path), "--depth-noise", "0.004"])
    a, b = Workspace(plain, tmp_path).scene(0), Workspace(noisy, tmp_path).scene(0)
    valid = a.frame.depth > 0
    assert np.array_equal(a.frame.color, b.frame.color)
    diff = (b.frame.depth - a.frame.depth)[valid] / a.frame.depth[valid] ** 2
    assert diff.std() == pytest.approx(0.004, rel=0.1)
