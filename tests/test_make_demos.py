"""``semcorr make-demos``: simulated demonstrations and novel scenes in the documented format, read back with
the loaders a user's own recordings go through."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semcorr.cli import main
from semcorr.perception.io import load_demonstration, load_scene


def test_writes_a_demonstration_and_a_scene_the_loaders_read(tmp_path, capsys):
    out = tmp_path / "demos"
    assert main(["make-demos", "mug-pour", "--out", str(out), "--demos", "1", "--scenes", "1"]) == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert sorted(p.name for p in out.iterdir()) == ["demo_000", "make_demos.json", "scene_000"]
    assert [p.name for p in tmp_path.iterdir()] == ["demos"]  # no temporary folder left beside it

    demo = load_demonstration(out / "demo_000")
    assert len(demo.frames) == 15 and demo.poses_a.shape == (15, 4, 4) and demo.mask_a.any() and demo.mask_b.any()
    assert demo.meta["task"] == "pour" and demo.meta["seed"] == 0 and demo.meta["setting"] == "upright"
    assert demo.meta["asset_a"]["name"].startswith("mug_train")
    scene = load_scene(out / "scene_000")
    assert scene.mask_a is not None and scene.mask_b is not None and scene.mask_a.any()
    assert scene.meta["seed"] == 1000 and scene.meta["asset_a"]["name"].startswith("mug_test")
    assert np.asarray(scene.meta["T_world_from_a_goal"]).shape == (4, 4)  # the oracle's pose travels with it

    # the benchmark's objects and seeds: the first frame is the one `semcorr bench mug-pour` trains on
    from semcorr.sim import DemoConfig, generate_mugs, make_pour_demo

    mug = generate_mugs("train", 1, seed=0)[0]
    bench = make_pour_demo(mug, mug, seed=0, config=DemoConfig(render_trajectory=False))
    valid = bench.frames[0].depth > 0
    assert np.abs(demo.frames[0].depth[valid] - bench.frames[0].depth[valid]).max() < 0.001  # stored in mm

    manifest = json.loads((out / "make_demos.json").read_text())
    assert manifest["task"] == "mug-pour" and [d["folder"] for d in manifest["demos"]] == ["demo_000"]
    assert manifest["scenes"][0] == {"folder": "scene_000", "manipulator": "mug_test_s0_00",
                                     "manipulandum": "mug_test_s0_00", "seed": 1000,
                                     "simulated": "pour_mug_test_s0_00__mug_test_s0_00_upright_s1000"}
    assert f"{out / 'demo_000'} demonstration, 15 frames: mug_train_s0_00 pours into mug_train_s0_00" in printed
    assert f"{out / 'scene_000'} novel scene: manipulator mug_test_s0_00" in printed
    assert f"semcorr fit --config configs/fit-cpu.yaml --data.demos '[{out / 'demo_000'}]'" in printed
    assert f"semcorr predict --ckpt runs/fit-demos/checkpoints/last.ckpt --demo {out / 'demo_000'} " \
           f"--scene {out / 'scene_000'} --out {out / 'predictions'}" in printed


def test_an_existing_folder_is_replaced_only_with_overwrite(tmp_path, capsys):
    out = tmp_path / "demos"
    args = ["make-demos", "mug-pour", "--out", str(out), "--scenes", "0"]
    assert main(args) == 0
    before = (out / "make_demos.json").read_text()
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and f"--out {out}: the folder exists and is not empty" in err
    assert "--overwrite" in err and (out / "make_demos.json").read_text() == before
    assert main([*args, "--overwrite", "--seed", "7"]) == 0
    assert json.loads((out / "make_demos.json").read_text())["seed"] == 7
    assert load_demonstration(out / "demo_000").meta["seed"] == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos"]

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    capsys.readouterr()
    assert main(["make-demos", "mug-pour", "--out", str(mine), "--overwrite"]) == 2
    assert "replaces only a folder written by `semcorr make-demos`" in capsys.readouterr().err
    assert (mine / "notes.txt").read_text() == "keep me"
    (tmp_path / "empty").mkdir()
    assert main(["make-demos", "mug-pour", "--out", str(tmp_path / "empty"), "--scenes", "0"]) == 0


def test_rack_demonstrations_in_the_arbitrary_setting(tmp_path):
    out = tmp_path / "rack"
    assert main(["make-demos", "mug-rack", "--setting", "arbitrary", "--out", str(out), "--scenes", "1",
                 "--family", "train"]) == 0
    demo, scene = load_demonstration(out / "demo_000"), load_scene(out / "scene_000")
    assert demo.meta["task"] == scene.meta["task"] == "rack" and scene.meta["setting"] == "arbitrary"
    assert demo.meta["asset_b"]["kind"] == "rack" and scene.meta["asset_a"]["name"].startswith("mug_train")
    tilt = np.degrees(np.arccos(np.clip(np.asarray(scene.meta["T_world_from_a"])[2, 2], -1, 1)))
    assert tilt > 1.0  # not standing upright


@pytest.mark.parametrize("flags, message", [(["--demos", "0"], "--demos must be >= 1"),
                                            (["--scenes", "-1"], "--scenes >= 0")])
def test_bad_counts_are_one_line_errors(tmp_path, capsys, flags, message):
    assert main(["make-demos", "mug-pour", "--out", str(tmp_path / "d"), *flags]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and message in err and not (tmp_path / "d").exists()


def test_listed_by_the_command_line(capsys):
    assert main(["--help"]) == 0
    assert "make-demos" in capsys.readouterr().out
    assert main(["make-demo"]) == 2
    assert "Did you mean `semcorr make-demos`?" in capsys.readouterr().err
    assert main(["make-demos", "mug-stack", "--out", "x"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "task 'mug-stack': not a registered task" in err and "bottle-pour" in err


def _registered_tasks() -> list[str]:
    from semcorr.registry import TASKS

    return TASKS.list()


@pytest.mark.parametrize("task", _registered_tasks())
def test_every_task_records_the_benchmarks_demonstration_as_a_video(task, tmp_path):
    """Any registered task: the video's first and last frames are the two the bench trains on (its
    ``demonstration``), the scene is the bench's test scene, and the loaders read both back."""
    from semcorr.bench.make_demos import make_demos
    from semcorr.registry import create_task

    out = tmp_path / "demos"
    manifest = make_demos(task, out, demos=1, scenes=1)
    demo, scene = load_demonstration(out / "demo_000"), load_scene(out / "scene_000")
    plugin = create_task(task)
    a, b = plugin.pairs("train", 5, 1)[0]
    bench = plugin.demonstration(a, b, 0, "upright")
    assert len(demo.frames) == 15 and len(bench.frames) == 2 and manifest["demos"][0]["manipulator"] == a.name
    for mine, theirs in ((demo.frames[0], bench.frames[0]), (demo.frames[-1], bench.frames[-1])):
        valid = theirs.depth > 0
        assert np.abs(mine.depth[valid] - theirs.depth[valid]).max() < 0.001  # stored in mm
    assert np.allclose(demo.poses_a[[0, -1]], bench.poses_a, atol=1e-6)
    ta, tb = plugin.pairs("test", 5, 1)[0]
    assert scene.meta["asset_a"]["name"] == ta.name and scene.meta["asset_b"]["name"] == tb.name
    assert np.allclose(scene.meta["T_world_from_a_goal"], plugin.scene(ta, tb, 1000, "upright").meta["T_world_from_a_goal"])


@pytest.mark.slow
def test_the_printed_next_commands_train_and_predict(tmp_path, capsys, monkeypatch):
    """The two commands make-demos prints work as printed (the fit shortened to two small steps): `semcorr fit`
    on the demonstration, then `semcorr predict` with its checkpoint on the scene."""
    import shlex
    from pathlib import Path

    config = Path(__file__).resolve().parents[1] / "configs" / "fit-cpu.yaml"
    monkeypatch.chdir(tmp_path)  # the printed run folder, runs/fit-demos, is relative
    assert main(["make-demos", "mug-pour", "--out", "demos", "--scenes", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    fit, predict = (shlex.split(line)[1:] for line in lines[lines.index("next:") + 1:])
    assert fit[:2] == ["fit", "--config"] and predict[0] == "predict"
    fit[2] = str(config)
    assert main([*fit, "--data.steps", "2", "--data.num_points", "64", "--data.batch_size", "2"]) == 0
    assert (tmp_path / "runs" / "fit-demos" / "checkpoints" / "last.ckpt").is_file()
    assert main(predict) == 0
    prediction = json.loads((tmp_path / "demos" / "predictions" / "scene_000" / "prediction.json").read_text())
    assert np.asarray(prediction["T_goal_from_observed"]).shape == (4, 4)
