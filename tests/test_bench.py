"""``semcorr bench mug-pour|mug-rack``: smoke-profile runs end to end, resumability, bad input."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from semcorr.bench.config import train_indices
from semcorr.bench.methods import METHODS
from semcorr.bench.report import summarise
from semcorr.cli import main


def test_unknown_method_fails_listing_the_valid_ones(tmp_path, capsys):
    assert main(["bench", "mug-pour", "--profile", "smoke", "--methods", "semcorr,nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "'nope'" in err
    for name in METHODS:
        assert name in err
    assert not (tmp_path / "results.json").exists()


def test_shot_selection_is_shared_by_methods_and_seeded():
    assert train_indices(25, 5, 3) == train_indices(25, 5, 3)
    assert len(set(train_indices(25, 5, 3))) == 5
    assert train_indices(25, 5, 3) != train_indices(25, 5, 4)


def test_summary_statistics():
    s = summarise([0.2, 0.4, 0.6])
    assert s["mean"] == pytest.approx(0.4)
    assert s["stderr"] == pytest.approx(0.2 / 3 ** 0.5)
    assert summarise([0.5])["stderr"] == 0.0


@pytest.mark.slow
def test_too_many_shots_is_a_clear_error(tmp_path, capsys):
    assert main(["bench", "mug-pour", "--profile", "smoke", "--shots", "3", "--methods", "taxpose",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--shots 3" in err and "2 training pairs" in err


@pytest.mark.slow
def test_smoke_bench_end_to_end_and_resumable(tmp_path, capfd):
    out = tmp_path / "bench"
    args = ["bench", "mug-pour", "--profile", "smoke", "--shots", "1", "--seeds", "1",
            "--novel-roi", "oracle", "--methods", "semcorr,taxpose", "--out", str(out)]
    assert main(args) == 0
    log = "".join(capfd.readouterr())
    assert "git root" not in log  # the run folder exists before W&B starts, so it finds the code's commit quietly
    assert "weights_only" not in log  # the checkpoint is asked for whole, not defaulted with a log line
    results = json.loads((out / "results.json").read_text())
    assert {"task", "setting", "backbone", "methods", "oracle", "seconds"} <= set(results)
    assert results["task"] == "mug-pour" and results["backbone"] == "tiny_test"
    assert set(results["methods"]) == {"semcorr", "taxpose"}
    for res in results["methods"].values():
        one = res["shots"]["1"]
        assert {"mean", "stderr", "per_seed"} <= set(one)
        assert len(one["per_seed"]) == 1 and 0.0 <= one["mean"] <= 1.0
    assert 0.0 <= results["oracle"]["mean"] <= 1.0 and len(results["oracle"]["per_pair"]) == 2
    assert results["oracle"]["mean"] > 0.5  # the scripted pour works
    assert results["runs"] == {"trained": 2, "checkpoints_reused": 0, "resumed": 0}
    assert results["d_thres"] == 0.03 and results["yaw_frame"] == "none"
    assert results["training"] == {"batch_size": 2, "num_points": 64, "lr": 1e-4, "view_augment": 0.5,
                                   "scale_augment": 0.0, "model_kwargs": {"semcorr": {"emb_dim": 32, "ff_dim": 64},
                                   "taxpose": {"emb_dim": 32, "edge_widths": [16, 16, 32], "k": 8, "ff_dim": 64}}}
    assert (out / "success_vs_shots.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from semcorr.wandb_run import read_offline_run

    for method in ("semcorr", "taxpose"):  # every fit is a W&B offline run in its own folder, named and grouped
        run = read_offline_run(out / "runs" / method / "shots1" / "seed0")
        assert run["name"].startswith(f"bench-mug-pour-{method}-") and run["group"] == "bench-bench"
        assert "bench-mug-pour" in run["tags"] and method in run["tags"]
    md = (out / "results.md").read_text()
    assert "| method |" in md and "TAX-Pose" in md and "66 %" in md
    assert "`semcorr` oracle regions; `taxpose` whole objects" in md
    assert "| mouth offset | tilt error |" in md
    # the per-seed table: the seed's training pairs and each method's success on them
    pairs = results["train_pairs"]["1"]
    assert len(pairs) == 1 and pairs[0] == json.loads((out / "runs" / "semcorr" / "shots1" / "seed0.json")
                                                      .read_text())["train_pairs"]
    row = (f"| 1 | 0 | {', '.join(map(str, pairs[0]))} | "
           f"{100 * results['methods']['semcorr']['shots']['1']['mean']:.0f} % | "
           f"{100 * results['methods']['taxpose']['shots']['1']['mean']:.0f} % |")
    assert "Per seed (% of balls poured;" in md
    assert "| shots | seed | training pairs | `semcorr` | `taxpose` |" in md and row in md
    # success per test object: the smoke pool's two test pairs share the manipulator and differ in the target
    by = results["by_object"]
    targets = by["oracle"]["manipulandum"]
    assert len(targets) == 2 and len(by["oracle"]["manipulator"]) == 1
    per_pair = json.loads((out / "runs" / "semcorr" / "shots1" / "seed0.json").read_text())["per_pair"]
    assert sorted(by["semcorr"]["1"]["manipulandum"].values()) == pytest.approx(sorted(per_pair), abs=1e-4)
    assert "Success per test manipulandum" in md and "Success per test manipulator" not in md
    assert "| oracle pose | – | " + " | ".join(f"{100 * v:.0f} %" for v in targets.values()) + " |" in md
    for d in json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())["details"]:
        assert d["mouth_offset_mm"] >= 0 and -180 <= d["tilt_err_deg"] <= 180  # the mouth against the oracle's
    assert results["diagnostics"]["taxpose"]["1"]["predictions"] == 2
    # each record says how well its model fits its own training pairs; the table shows the medians
    fit = json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())["train_fit"]
    assert len(fit) == 1 and 0 <= fit[0]["rot_err_deg"] <= 180 and fit[0]["trans_err_mm"] >= 0
    assert results["diagnostics"]["taxpose"]["1"]["train_fit_median_rot_err_deg"] == round(fit[0]["rot_err_deg"], 1)
    assert "| fit on training pairs |" in md and f"{round(fit[0]['rot_err_deg'], 1)}° / " in md
    # and, for pouring, where it puts the mouth on those pairs when predicting as on the test pairs
    pour_fit = json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())["train_pour_fit"]
    assert pour_fit["yaws"] == results["yaws"] and len(pour_fit["pairs"]) == 1
    mouth = pour_fit["pairs"][0]["mouth_offset_mm"]
    assert mouth >= 0 and -180 <= pour_fit["pairs"][0]["tilt_err_deg"] <= 180
    assert results["diagnostics"]["taxpose"]["1"]["train_median_mouth_offset_mm"] == round(mouth, 1)
    assert "| mouth / tilt on training pairs |" in md and f"| {round(mouth, 1)} mm / " in md
    assert (out / "success_vs_shots.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pictures = list((out / "pictures").rglob("*.png"))
    assert pictures, "no prediction pictures written"
    run_file = out / "runs" / "semcorr" / "shots1" / "seed0.json"
    record = json.loads(run_file.read_text())
    assert record["errors"] == {} and len(record["per_pair"]) == 2
    assert record["train_pairs"] == json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())[
        "train_pairs"]  # like-for-like: same training data
    mtime = run_file.stat().st_mtime_ns

    # second run: everything is resumed, nothing trained, the per-seed files are untouched
    assert main(args) == 0
    again = json.loads((out / "results.json").read_text())
    assert again["runs"] == {"trained": 0, "checkpoints_reused": 0, "resumed": 2}
    assert again["methods"] == results["methods"]
    assert run_file.stat().st_mtime_ns == mtime
    assert again["seconds"] < results["seconds"] / 2

    # a changed config (part matcher instead of oracle regions) is not taken from the stored results; the
    # TAX-Pose baseline sees the whole objects whatever the regions, so its result is reused; the regions are
    # a test-time setting, so semcorr's model is evaluated again from its checkpoint, not trained again
    ckpt = run_file.with_suffix("") / "model.ckpt"
    ckpt_mtime = ckpt.stat().st_mtime_ns
    assert main([*args[:-6], "--methods", "semcorr,taxpose", "--out", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["runs"] == {"trained": 0, "checkpoints_reused": 1,
                                                                    "resumed": 1}
    assert ckpt.stat().st_mtime_ns == ckpt_mtime
    first = record
    record = json.loads(run_file.read_text())
    assert record["config"]["novel_roi"] == "matcher" and len(record["per_pair"]) == 2
    assert record["checkpoint_reused"] and record["train_seconds"] == first["train_seconds"]
    assert "`semcorr` `nearest_neighbor` matcher regions" in (out / "results.md").read_text()
    assert json.loads((out / "results.json").read_text())["part_matcher"] == "nearest_neighbor"
    baseline = json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())
    assert baseline["config"]["whole_objects"] and baseline["config"]["novel_roi"] == "whole"
    assert baseline["config"]["reestimate"] == 0 and baseline["config"]["matcher"] is None
    assert all(not d["reestimation"] for d in baseline["details"])

    # test-time yaw augmentation is a test-time setting too: both models are re-evaluated from their
    # checkpoints; a training setting (the step count) trains them again
    assert main([*args[:-6], "--methods", "semcorr,taxpose", "--yaws", "4", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["runs"] == {"trained": 0, "checkpoints_reused": 2, "resumed": 0} and results["yaws"] == 4
    assert json.loads(run_file.read_text())["config"]["yaws"] == 4
    assert json.loads(run_file.read_text())["train_pour_fit"]["yaws"] == 4  # measured again at the new yaws
    assert "test-time yaws: 4" in (out / "results.md").read_text()
    assert main([*args[:-6], "--methods", "semcorr,taxpose", "--yaws", "4", "--steps", "4", "--out", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["runs"] == {"trained": 2, "checkpoints_reused": 0,
                                                                    "resumed": 0}
    assert ckpt.stat().st_mtime_ns != ckpt_mtime


@pytest.mark.slow
def test_parallel_jobs_write_the_same_runs(tmp_path):
    """--jobs 2 trains the runs in two worker processes; each writes its own resumable record with the
    same training pairs and test pairs as a sequential run would, plus per-pair pose diagnostics."""
    out = tmp_path / "bench"
    args = ["bench", "mug-pour", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--novel-roi", "oracle",
            "--methods", "semcorr,taxpose", "--jobs", "2", "--out", str(out)]
    assert main(args) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["runs"] == {"trained": 2, "checkpoints_reused": 0, "resumed": 0}
    for method in ("semcorr", "taxpose"):
        record = json.loads((out / "runs" / method / "shots1" / "seed0.json").read_text())
        assert record["train_pairs"] == [0] or len(record["train_pairs"]) == 1
        assert len(record["details"]) == 2
        for d in record["details"]:
            assert d["rot_err_deg"] >= 0 and d["trans_err_mm"] >= 0 and 0 <= d["success"] <= 1
            assert "reestimation" in d and "refine_mm" in d
            if not d["collision"]:  # where the balls went: the three shares add up
                assert abs(d["success"] + d["left_in_a"] + d["spilled"] - 1) < 1e-6
    assert main(args) == 0  # resumed from the workers' records
    assert json.loads((out / "results.json").read_text())["runs"] == {"trained": 0, "checkpoints_reused": 0,
                                                                        "resumed": 2}


def test_bad_jobs_and_reestimate_are_clear_errors(tmp_path, capsys):
    for flag in (["--jobs", "0"], ["--reestimate", "-1"], ["--view-augment", "1.5"], ["--yaws", "0"],
                 ["--scale-augment", "-0.2"], ["--normals", "2"]):
        assert main(["bench", "mug-pour", "--profile", "smoke", *flag, "--out", str(tmp_path)]) == 2
        assert flag[0] in capsys.readouterr().err
    assert main(["bench", "mug-pour", "--profile", "smoke", "--part-matcher", "registraton", "--out",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown part matcher 'registraton'" in err and "Did you mean: registration" in err
    assert not (tmp_path / "results.json").exists()


def test_scale_augment_is_a_training_setting_absent_when_off(tmp_path):
    """``--scale-augment A`` retrains (it joins the train key, so no earlier checkpoint is reused) and is named
    in the report; off, the keys are those of a run without the option, so earlier records stay valid."""
    from semcorr.bench.command import parse

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    off, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--scale-augment", "0"])
    on, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--scale-augment", "0.25"])
    assert plain.train_key("semcorr-whole") == off.train_key("semcorr-whole")
    assert "scale_augment" not in plain.train_key("semcorr-whole")
    assert on.train_key("semcorr-whole") == {**plain.train_key("semcorr-whole"), "scale_augment": 0.25}
    assert on.profile.scale_augment == 0.25 and plain.profile.scale_augment == 0.0


def test_refine_contact_radius_is_a_test_time_setting(tmp_path, capsys, monkeypatch):
    """``--refine-contact-radius M`` re-evaluates (it joins the run key, not the train key, so the checkpoints are
    reused), reaches the refinement, and is absent from the keys when not given or when the refinement is off."""
    from semcorr.bench.command import main, parse
    from semcorr.refine import RefineSettings

    base = ["--profile", "smoke", "--out", str(tmp_path)]
    plain, _ = parse("mug-pour", base)
    narrow, _ = parse("mug-pour", [*base, "--refine-contact-radius", "0.006"])
    off, _ = parse("mug-pour", [*base, "--refine-contact-radius", "0.006", "--no-refine"])
    assert narrow.train_key("semcorr") == plain.train_key("semcorr")
    assert narrow.run_key("semcorr") == {**plain.run_key("semcorr"), "refine_contact_radius": 0.006}
    assert "refine_contact_radius" not in off.run_key("semcorr")
    assert narrow.refine_settings() == RefineSettings(contact_radius=0.006)
    assert plain.refine_settings() == RefineSettings()
    for bad in ("0", "-0.01", "0.5", "nan"):
        assert main(["--refine-contact-radius", bad, *base]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and "--refine-contact-radius must be in (0, 0.1] metres" in err

    import semcorr.inference

    seen, refine = [], semcorr.inference.refine_prediction

    def spy(prediction, points_a, points_b, up=None, settings=None):
        seen.append(settings)
        return refine(prediction, points_a, points_b, up=up, settings=settings)

    monkeypatch.setattr(semcorr.inference, "refine_prediction", spy)
    assert main([*base, "--methods", "semcorr-whole", "--shots", "1", "--seeds", "1", "--yaws", "1",  # no matcher
                 "--refine-contact-radius", "0.006"]) == 0
    assert seen and all(s.contact_radius == 0.006 for s in seen)
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["refine_contact_radius"] == 0.006
    assert "refine: on (contact radius 0.006 m)" in (tmp_path / "results.md").read_text()


def test_normals_is_a_setting_of_our_model_only(tmp_path):
    """``--normals K`` gives our model's embedder normal inputs: it retrains the methods of our model (their
    model kwargs change), leaves TAX-Pose's key alone, and is named in the report; 0 is the run without it."""
    from semcorr.bench.command import parse
    from semcorr.bench.report import _normals_text

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    off, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--normals", "0"])
    on, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--normals", "12"])
    for method in ("semcorr-whole", "semcorr", "taxpose"):
        assert plain.train_key(method) == off.train_key(method)
    assert on.train_key("taxpose") == plain.train_key("taxpose")
    assert on.train_key("semcorr-whole")["model_kwargs"] == {**plain.train_key("semcorr-whole")["model_kwargs"],
                                                             "normals_k": 12}
    assert _normals_text(plain) == "" and "12 neighbours" in _normals_text(on)
    assert "normals_k" not in parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])[0].profile.model_kwargs["semcorr"]


def test_feature_image_is_a_training_setting_of_the_feature_methods_only(tmp_path):
    """``--feature-image shaded`` retrains the methods with features on the shaded_depth backbone around the
    profile's (recorded in the checkpoint's hparams, so `semcorr predict` rebuilds it), leaves the geometry-only
    methods and the part matcher's key alone (their records stay valid) and is named in the report."""
    from semcorr.bench.command import parse
    from semcorr.bench.report import _feature_image_text

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    rgb, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--feature-image", "rgb"])
    shaded, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--feature-image", "shaded"])
    for method in METHODS:
        assert plain.run_key(method) == rgb.run_key(method)
    for method in ("semcorr-nosem", "taxpose", "semcorr-whole"):
        assert shaded.run_key(method) == plain.run_key(method)
    for method in ("semcorr", "semcorr-whole-sem"):
        key = shaded.train_key(method)
        assert key["backbone"] == "shaded_depth"
        assert key["backbone_kwargs"] == {"backbone": plain.profile.backbone, "image": "shaded"}
        assert {**key, "backbone": "x", "backbone_kwargs": "x"} == {**plain.train_key(method), "backbone": "x",
                                                                    "backbone_kwargs": "x"}
    assert _feature_image_text(plain) == "" and "shaded depth" in _feature_image_text(shaded)
    with pytest.raises(SystemExit):
        parse("mug-pour", ["--out", str(tmp_path), "--feature-image", "depth"])


def test_yaw_frame_is_a_training_setting_of_every_method(tmp_path):
    """``--yaw-frame layout`` retrains every method (its training key changes), reaches the trained module and is
    named in the report; the default leaves every key as it was."""
    from semcorr.bench.command import parse
    from semcorr.bench.report import _yaw_frame_text
    from semcorr.bench.oneshot import OneShotConfig, fit_pairs
    from semcorr.model.synthetic import make_synthetic_pair

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    layout, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--yaw-frame", "layout"])
    assert plain.profile.yaw_frame == "none" and _yaw_frame_text(plain) == ""
    for method in ("semcorr", "semcorr-whole", "taxpose"):
        assert "yaw_frame" not in plain.train_key(method)
        assert layout.train_key(method) == {**plain.train_key(method), "yaw_frame": "layout"}
    assert "fixed by the layout" in _yaw_frame_text(layout)
    pair = make_synthetic_pair(seed=1, feature_dim=0, n_points=32)
    module, _ = fit_pairs([pair], OneShotConfig(backbone=None, model_features=False, steps=2, batch_size=2,
                                                num_points=32, model_kwargs={"emb_dim": 16, "ff_dim": 32},
                                                yaw_frame="layout"), tmp_path / "run")
    assert module.hparams.yaw_frame == "layout"
    with pytest.raises(SystemExit):
        parse("mug-pour", ["--out", str(tmp_path), "--yaw-frame", "camera"])
    with pytest.raises(ValueError, match="yaw_frame must be one of"):
        OneShotConfig(yaw_frame="camera")


def test_d_thres_sets_every_region_of_interaction(tmp_path, capsys):
    """``--d-thres M`` is the contact threshold of the regions (eq 3): it retrains the methods (training key),
    widens the demonstration's regions and the oracle's, and is named in the report; the default leaves every
    key as it was; a threshold that is not a positive distance fails with the flag's name."""
    from semcorr.bench.command import main, parse
    from semcorr.bench.report import _d_thres_text
    from semcorr.bench.workspace import Workspace
    from semcorr.defaults import DEFAULT_D_THRES

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    wide, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--d-thres", "0.06"])
    assert plain.d_thres == DEFAULT_D_THRES and _d_thres_text(plain) == ""
    assert plain.train_key("semcorr")["roi"][1] == DEFAULT_D_THRES  # the key earlier records were written with
    for method in ("semcorr", "semcorr-nosem", "taxpose-roi"):
        assert wide.train_key(method) != plain.train_key(method)
        assert wide.train_key(method)["roi"][1] == 0.06
    assert "6 cm" in _d_thres_text(wide)
    narrow_ws, wide_ws = Workspace(plain, tmp_path / "a"), Workspace(wide, tmp_path / "b")
    assert wide_ws.roi_estimator.d_thres == 0.06
    narrow, broad = narrow_ws.roi(0), wide_ws.roi(0)
    assert broad.d_thres == 0.06 and narrow.d_thres == DEFAULT_D_THRES
    for obj in ("mask_a", "mask_b"):
        small, large = getattr(narrow, obj), getattr(broad, obj)
        assert large.sum() > 1.5 * small.sum() and (small & ~large).sum() == 0  # the wider region contains the other
    assert wide_ws.regions(0, 0, "oracle").mask_b.sum() > narrow_ws.regions(0, 0, "oracle").mask_b.sum()
    for bad in ("0", "-0.02", "nan"):
        assert main(["--profile", "smoke", "--out", str(tmp_path / "x"), "--d-thres", bad]) == 2
        assert "--d-thres must be a positive distance in metres" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_pour_approach_is_a_setting_of_the_demonstrations(tmp_path):
    """``--pour-approach toward_manipulator`` changes the demonstrated goal (and so every method's training key
    and the oracle), not the first frame; the default leaves every key as it was and the report silent."""
    from semcorr.bench.command import parse
    from semcorr.bench.config import BenchConfig
    from semcorr.bench.workspace import Workspace

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    toward, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--pour-approach",
                                    "toward_manipulator"])
    assert plain.task_plugin().pour_approach == "away_from_handle" and plain.task_key() == {}
    assert plain.task_plugin().describe() == ""
    for method in ("semcorr", "semcorr-whole", "taxpose"):
        assert "pour_approach" not in plain.train_key(method)
        assert toward.train_key(method) == {**plain.train_key(method), "pour_approach": "toward_manipulator"}
        assert toward.run_key(method)["pour_approach"] == "toward_manipulator"
    assert "towards the manipulator" in toward.task_plugin().describe()
    demos = [Workspace(cfg, tmp_path / name).demo(0) for cfg, name in ((plain, "a"), (toward, "b"))]
    np.testing.assert_allclose(demos[0].meta["T_world_from_a"], demos[1].meta["T_world_from_a"])
    np.testing.assert_allclose(demos[0].frames[0].depth, demos[1].frames[0].depth)
    goals = [np.asarray(d.meta["T_world_from_a_goal"]) for d in demos]
    assert np.abs(goals[0] - goals[1]).max() > 1e-3
    # towards A's start: the goal's mouth lies on the side of B that faces A's initial position
    b, a0 = np.asarray(demos[1].meta["T_world_from_b"])[:2, 3], np.asarray(demos[1].meta["T_world_from_a"])[:2, 3]
    assert (goals[1][:2, 3] - b) @ (a0 - b) > 0
    with pytest.raises(ValueError, match="task 'mug-pour': MugPour: pour_approach must be one of"):
        BenchConfig(task="mug-pour", task_options={"pour_approach": "sideways"})
    with pytest.raises(ValueError, match="task 'mug-pour'.*pour_approachh"):  # an init argument it does not take
        BenchConfig(task="mug-pour", task_options={"pour_approachh": "toward_manipulator"})
    with pytest.raises(SystemExit):
        parse("mug-pour", ["--out", str(tmp_path), "--pour-approach", "sideways"])
    with pytest.raises(SystemExit):  # a Mug-Pour setting only
        parse("mug-rack", ["--out", str(tmp_path), "--pour-approach", "toward_manipulator"])


@pytest.mark.slow
def test_smoke_rack_bench_uses_one_fixed_rack(tmp_path):
    """Mug-Rack as in TAX-Pose / NDF by default: one rack with one peg at a fixed place, the pool filled
    with scenes of the mugs at their own poses; ``--rack-placement random`` moves the rack again."""
    from semcorr.bench.command import parse
    from semcorr.bench.config import BenchConfig
    from semcorr.bench.workspace import Workspace

    out = tmp_path / "rack"
    assert main(["bench", "mug-rack", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--methods",
                 "taxpose,semcorr-whole-sem,semcorr-vn-whole", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["task"] == "mug-rack"
    assert results["task_config"] == {"n_racks": 1, "rack_pegs": 1, "rack_placement": "fixed"}
    assert results["oracle"]["mean"] == 1.0  # the scripted hang works on every test pair
    assert "Racks: 1, 1 peg each, standing at a fixed place." in (out / "results.md").read_text()
    record = json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())
    assert record["config"]["rack_placement"] == "fixed" and len(record["per_pair"]) == 2
    assert all({"on_rack", "touches_table", "at_rest", "handle_view_deg", "rot_err_body_deg",
                "err_axis_from_handle_deg", "err_axis_from_mug_axis_deg"} <= set(d) for d in record["details"])
    for d in record["details"]:  # the body-frame angle is the same rotation error as the camera frame's
        assert d["rot_err_body_deg"] == pytest.approx(d["rot_err_deg"], abs=0.2)
    assert len(record["train_handle_view_deg"]) == 1 and 0 <= record["train_handle_view_deg"][0] <= 180
    # features on the whole objects: trained and tested with the backbone, no matcher
    sem = json.loads((out / "runs" / "semcorr-whole-sem" / "shots1" / "seed0.json").read_text())
    assert sem["config"]["backbone"] == "tiny_test" and sem["config"]["whole_objects"] is True
    assert sem["config"]["matcher"] is None and len(sem["per_pair"]) == 2 and not sem["errors"]
    # the equivariant model: trained without rotation augmentation, one yaw, and hung or not like the others
    vn = json.loads((out / "runs" / "semcorr-vn-whole" / "shots1" / "seed0.json").read_text())
    assert vn["config"]["model"] == "semcorr_vn" and vn["config"]["rotation_augment"] == "none"
    assert "yaws" not in vn["config"] and len(vn["per_pair"]) == 2 and not vn["errors"]
    assert "equivariant by construction" in (out / "results.md").read_text()
    diag = results["diagnostics"]["taxpose"]["1"]
    assert diag["predictions"] == 2 and diag["n_near_view"] + diag["n_far_view"] == 2
    md = (out / "results.md").read_text()
    assert "success, near view" in md and "Per seed (% of mugs hung;" in md

    cfg, _ = parse("mug-rack", ["--profile", "smoke", "--out", str(out), "--rack-placement", "random",
                                 "--racks", "2", "--rack-pegs", "0"])
    assert cfg.task_options == {"rack_placement": "random", "n_racks": 2, "rack_pegs": None}
    ws = Workspace(cfg, tmp_path / "ws")
    assert len({r.name for _, r in ws.train_pool}) == 2
    fixed = Workspace(BenchConfig(task="mug-rack", profile=replace(cfg.profile, n_train_pairs=3)), tmp_path / "ws2")
    assert len(fixed.train_pool) == 3 and len({r.name for _, r in fixed.train_pool}) == 1
    poses = [np.asarray(fixed.demo(i).meta["T_world_from_b"]) for i in range(2)]
    np.testing.assert_allclose(poses[0], poses[1])
    with pytest.raises(ValueError, match="--racks"):
        parse("mug-rack", ["--out", str(out), "--racks", "0"])


def test_training_fit_is_the_pose_error_on_the_pairs_as_given():
    """``training_fit`` compares the model's prediction on each training pair (no yaws) with the pair's motion:
    0° when the pair's motion is what the model predicts, 90° when it is turned by 90° more."""
    import torch
    from scipy.spatial.transform import Rotation

    from semcorr.bench.run import training_fit
    from semcorr.model.data import TrainingPair
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    module = CrossPoseModule(model_kwargs={"emb_dim": 32, "ff_dim": 64}, feature_dim=0)
    a = rng.normal(0, 0.03, (64, 3)).astype(np.float32)
    b = (rng.normal(0, 0.03, (80, 3)) + [0.2, 0, 0]).astype(np.float32)
    none = np.zeros((64, 0), np.float32), np.zeros((80, 0), np.float32)
    up = np.array([0.0, 0.0, 1.0])
    T = module.predict_transform(a, none[0], b, none[1], up=up, yaws=1)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    moved_c = T[:3, :3] @ a.mean(0) + T[:3, 3]
    turn[:3, 3] = moved_c - turn[:3, :3] @ moved_c  # about A's moved centroid: no translation error
    pairs = [TrainingPair(a, none[0], b, none[1], T_goal, {}, up=up) for T_goal in (T, turn @ T)]
    exact, turned = training_fit(module, pairs)
    assert exact["rot_err_deg"] < 0.1 and exact["trans_err_mm"] < 0.1
    assert turned["rot_err_deg"] == pytest.approx(90, abs=0.1) and turned["trans_err_mm"] < 0.1


def test_test_objects_training_gives_new_scenes_of_the_training_pairs(tmp_path):
    """``--test-objects training``: the test pool is the training family's pairs, scenes at new seeds (so
    new poses and views), a key of its own (the checkpoints are shared, the records are not)."""
    from semcorr.bench.command import parse
    from semcorr.bench.config import BenchConfig
    from semcorr.bench.workspace import Workspace

    novel, _ = parse("mug-rack", ["--profile", "smoke", "--out", str(tmp_path)])
    same, _ = parse("mug-rack", ["--profile", "smoke", "--out", str(tmp_path), "--test-objects", "training"])
    assert (novel.test_objects, same.test_objects) == ("novel", "training")
    assert novel.train_key("semcorr-whole") == same.train_key("semcorr-whole")
    assert {k: v for k, v in same.run_key("semcorr-whole").items() if k != "test_objects"} == novel.run_key("semcorr-whole")
    ws = Workspace(same, tmp_path / "ws")
    assert [(a.name, b.name) for a, b in ws.test_pool] == [(a.name, b.name) for a, b in ws.train_pool]
    assert all("train" in a.name for a, _ in ws.test_pool)
    scene, demo = ws.scene(0), ws.demo(0)
    assert "mug_train" in scene.name and scene.name != demo.name
    assert not np.allclose(scene.frame.depth, demo.frames[0].depth)  # a new pose and view of the same pair
    assert all("test" in a.name for a, _ in Workspace(novel, tmp_path / "ws2").test_pool)
    with pytest.raises(ValueError, match="test_objects must be one of"):
        BenchConfig(task="mug-rack", test_objects="train")


def _user_objects_file(folder, names=("my_cup", "my_jug"), **changes):
    """A user objects file naming generated test-family mugs' files (their mesh, texture, parts and geometry)."""
    from semcorr.sim import generate_mugs

    entries = [{"path": str(m.mesh_path), "name": n, "texture": str(m.texture_path), "parts": str(m.parts_path),
                "geometry": m.geometry.to_json()} for m, n in zip(generate_mugs("test", len(names), seed=0), names)]
    entries[0].update(changes)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "objects.json"
    path.write_text(json.dumps({"objects": entries}))
    return path


@pytest.mark.slow
def test_user_objects_are_the_test_pool(tmp_path, capsys):
    """``--test-objects FILE.json``: the user's mugs, every ordered pair for Mug-Pour (at most the profile's
    test pairs), each with the rack for Mug-Rack; scored against the oracle their geometry defines."""
    from semcorr.bench.command import parse
    from semcorr.bench.workspace import Workspace

    spec = _user_objects_file(tmp_path / "mine")
    data = json.loads(spec.read_text())  # the target-only mug's parts fill its cavity: warned about, once
    data["objects"][1]["parts"] = str(_hull_parts(data["objects"][1]["path"], tmp_path / "mine"))
    spec.write_text(json.dumps(data))
    out = tmp_path / "bench"
    assert main(["bench", "mug-pour", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--novel-roi", "oracle",
                 "--methods", "semcorr-whole", "--test-objects", str(spec), "--out", str(out)]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning:" in line]
    assert len(warnings) == 1 and "objects[1] ('my_jug')" in warnings[0] and "cm³ of convex hulls" in warnings[0]
    results = json.loads((out / "results.json").read_text())
    assert results["test_objects"] == str(spec.resolve()) and results["n_test_pairs"] == 2
    assert set(results["by_object"]["oracle"]["manipulator"]) == {"my_cup"}  # pairs 0, 1: (cup, cup), (cup, jug)
    assert set(results["by_object"]["oracle"]["manipulandum"]) == {"my_cup", "my_jug"}
    assert results["oracle"]["mean"] > 0.8  # the oracle of the user's geometry pours
    assert "the user's mugs of" in (out / "results.md").read_text()
    rack, _ = parse("mug-rack", ["--profile", "smoke", "--out", str(tmp_path / "r"), "--test-objects", str(spec)])
    ws = Workspace(rack, tmp_path / "r")
    assert [(a.name, b.kind) for a, b in ws.test_pool] == [("my_cup", "rack"), ("my_jug", "rack")]
    # editing the file (here: a name) gives the records a new key, so they are evaluated again
    before = rack.run_key("semcorr-whole")
    _user_objects_file(tmp_path / "mine", names=("my_cup", "my_bowl"))
    assert parse("mug-rack", ["--profile", "smoke", "--out", str(tmp_path / "r"), "--test-objects",
                               str(spec)])[0].run_key("semcorr-whole") != before


@pytest.mark.parametrize("case, message", [
    ("no_file", "does not exist; give a JSON file"),
    ("not_json", "not valid JSON"),
    ("no_objects", 'expected {"objects": [ENTRY, ...]}'),
    ("missing_mesh", "objects[0].path: "),
    ("wrong_suffix", "must be an .obj or .urdf file"),
    ("no_geometry", "objects[0].geometry: missing; the oracle pose and the evaluators need"),
    ("missing_field", "objects[0].geometry: missing ['mass']"),
    ("bad_value", "expected 0 <= floor_height < rim_height"),
    ("unknown_field", "unknown field(s) ['colour']"),
    ("same_name", "'my_cup' is also the name of objects[0]"),
    ("not_a_file_kind", "or the path of a user objects .json file"),
])
def test_bad_user_objects_files_are_clear_errors(tmp_path, capsys, case, message):
    spec = _user_objects_file(tmp_path / "mine")
    entries = json.loads(spec.read_text())["objects"]
    geometry = dict(entries[0]["geometry"])
    if case == "no_file":
        spec = tmp_path / "nope.json"
    elif case == "not_json":
        spec.write_text("{objects: [")
    elif case == "no_objects":
        spec.write_text(json.dumps({"objects": []}))
    elif case == "missing_mesh":
        spec = _user_objects_file(tmp_path / "mine", path=str(tmp_path / "gone.obj"))
    elif case == "wrong_suffix":
        (tmp_path / "mesh.stl").write_text("solid")
        spec = _user_objects_file(tmp_path / "mine", path=str(tmp_path / "mesh.stl"))
    elif case == "no_geometry":
        spec = _user_objects_file(tmp_path / "mine", geometry=None)
    elif case == "missing_field":
        spec = _user_objects_file(tmp_path / "mine", geometry={k: v for k, v in geometry.items() if k != "mass"})
    elif case == "bad_value":
        spec = _user_objects_file(tmp_path / "mine", geometry={**geometry, "floor_height": 0.5})
    elif case == "unknown_field":
        spec = _user_objects_file(tmp_path / "mine", colour="red")
    elif case == "same_name":
        spec = _user_objects_file(tmp_path / "mine", names=("my_cup", "my_cup"))
    elif case == "not_a_file_kind":
        spec = tmp_path / "objects.yaml"
    out = tmp_path / "bench"
    assert main(["bench", "mug-pour", "--profile", "smoke", "--test-objects", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err
    if case not in ("not_a_file_kind",):
        assert str(spec.name) in err  # the file is named
    assert not out.exists()  # refused before anything is written


def test_quick_trains_one_shot_count_unless_shots_are_given(tmp_path, capsys):
    """``--quick``: one model per method (one seed, 1 shot); ``--shots`` still chooses; the help says so."""
    from semcorr.bench.command import parse as bench_parse

    def parse(*flags):
        return bench_parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), *flags])[0]

    assert parse("--quick").shots == [1]
    assert parse("--quick", "--shots", "2", "1").shots == [1, 2]
    assert parse().shots == [1, 2, 5]
    with pytest.raises(SystemExit):
        parse("--help")
    text = " ".join(capsys.readouterr().out.split())
    assert "one shot count (1, unless --shots is given)" in text and "(default 1 2 5; 1 with --quick)" in text


def test_bad_flags_are_input_errors_on_one_line(tmp_path, capsys):
    """The command line's checks raise ``InputError`` (what, where, fix); ``semcorr`` prints one line, exit 2."""
    from semcorr.bench.command import parse
    from semcorr.errors import InputError

    for flags in (["--jobs", "0"], ["--methods", "nope"], ["--yaws", "0"], ["--d-thres", "-1"],
                  ["--part-matcher", "registraton"], ["--test-objects", "objects.yaml"]):
        with pytest.raises(InputError):
            parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), *flags])
        assert main(["bench", "mug-pour", "--profile", "smoke", "--out", str(tmp_path / "x"), *flags]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and err.startswith("semcorr bench mug-pour: ") and "Traceback" not in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("task, index, changes, message", [
    ("mug-pour", 0, {"rim_height": 0.03},
     "objects[0] ('my_cup').geometry: its cavity (floor_height"),
    ("mug-rack", 1, {"outer_radius_top": 0.2},
     "objects[1] ('my_jug').geometry: the oracle cannot hang it on the benchmark's rack (peg 0"),
])
def test_user_objects_the_benchmark_cannot_test_are_refused_up_front(tmp_path, capsys, task, index, changes,
                                                                     message):
    """Before any simulation, per object: a Mug-Pour manipulator whose cavity cannot hold the evaluator's balls,
    a mug the rack oracle cannot hang; the message names the object and the fields to change in the file."""
    spec = _user_objects_file(tmp_path / "mine")
    data = json.loads(spec.read_text())
    data["objects"][index]["geometry"].update(changes)
    spec.write_text(json.dumps(data))
    out = tmp_path / "bench"
    assert main(["bench", task, "--profile", "smoke", "--test-objects", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and message in err and str(spec.resolve()) in err
    if task == "mug-pour":
        assert "of the 100 balls" in err and "rim_height − floor_height" in err and "PourConfig" not in err
    assert "remove the object from the file" in err or "remove it from the file" in err
    assert not out.exists()


def test_a_small_cup_that_only_receives_is_accepted(tmp_path):
    """Only the run's manipulators pour: a cup too small to pour from may still be a target (smoke pairs:
    (cup, cup), (cup, jug))."""
    from semcorr.bench.command import parse

    spec = _user_objects_file(tmp_path / "mine")
    data = json.loads(spec.read_text())
    data["objects"][1]["geometry"]["rim_height"] = 0.03
    spec.write_text(json.dumps(data))
    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--test-objects", str(spec), "--out", str(tmp_path / "b")])
    assert cfg.n_user_objects == 2


def _hull_parts(mesh_path, folder):
    """A one-part "decomposition" of a mug: the convex hull of its mesh, cavity and handle opening filled."""
    import trimesh

    hull = trimesh.load(str(mesh_path), force="mesh").convex_hull
    path = folder / "hull_parts.obj"
    path.write_text("o hull\n" + "".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in hull.vertices)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in hull.faces))
    return path


def test_parts_filling_the_cavity_are_warned_about_once_per_object(tmp_path):
    """Convex parts holding far more than the mesh's volume (here the hull of the whole mug) are named, one line
    per object; the generated mugs' exact decomposition is not."""
    from semcorr.bench.command import parse
    from semcorr.bench.config import user_parts_warnings
    from semcorr.sim.assets import convex_parts_volume, mesh_volume

    spec = _user_objects_file(tmp_path / "mine")
    data = json.loads(spec.read_text())
    exact = data["objects"][1]["parts"]
    data["objects"][1]["parts"] = str(_hull_parts(data["objects"][1]["path"], tmp_path / "mine"))
    spec.write_text(json.dumps(data))
    assert 1.0 < convex_parts_volume(exact) / mesh_volume(data["objects"][1]["path"]) < 1.15
    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--test-objects", str(spec), "--out", str(tmp_path / "b")])
    lines = user_parts_warnings(cfg)
    assert len(lines) == 1
    assert "objects[1] ('my_jug')" in lines[0] and 'its "parts"' in lines[0] and "hull_parts.obj" in lines[0]
    assert "cm³ of convex hulls for a" in lines[0] and 'give as "parts" a convex decomposition' in lines[0]


@pytest.mark.slow
def test_damaged_checkpoint_and_record_are_computed_again(tmp_path, capsys):
    """A truncated ``model.ckpt`` that a test-time change would reuse, and a run record that is not valid JSON,
    are named in a warning and that run is computed again (instead of a crash)."""
    from semcorr.model.checkpoint import load_module

    out = tmp_path / "bench"
    args = ["bench", "mug-pour", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--novel-roi", "oracle",
            "--methods", "taxpose", "--yaws", "1", "--out", str(out)]
    assert main(args) == 0
    record_path = out / "runs" / "taxpose" / "shots1" / "seed0.json"
    ckpt = record_path.with_suffix("") / "model.ckpt"
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 3])
    capsys.readouterr()
    assert main([*args[:-4], "--yaws", "2", "--out", str(out)]) == 0  # a test-time change: would reuse it
    err = capsys.readouterr().err
    assert f"warning: checkpoint {ckpt}" in err and "training taxpose 1-shot seed 0 again instead" in err
    assert json.loads((out / "results.json").read_text())["runs"] == {"trained": 1, "checkpoints_reused": 0,
                                                                    "resumed": 0}
    load_module(ckpt)  # whole again
    text = record_path.read_text()
    record_path.write_text(text[: text.index('"train_pair_names"') + 25])  # cut inside a string
    assert main([*args[:-4], "--yaws", "2", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"warning: {record_path}: not valid JSON (Unterminated string" in err
    assert "computing that run again" in err
    assert json.loads((out / "results.json").read_text())["runs"]["trained"] == 1
    assert json.loads(record_path.read_text())["config"]["yaws"] == 2


def test_part_matcher_kwargs_reach_the_matcher_key_only_and_bad_ones_are_clear_errors(tmp_path, capsys):
    """``--part-matcher-kwargs JSON`` is merged over the profile's matcher kwargs: the region methods' run key
    changes (re-evaluated), their training key and the whole-object methods' keys do not."""
    from semcorr.bench.command import parse

    plain, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    other, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path), "--part-matcher-kwargs",
                                   '{"mutual": false}'])
    assert other.profile.part_matcher_kwargs == {**plain.profile.part_matcher_kwargs, "mutual": False}
    assert other.run_key("semcorr") != plain.run_key("semcorr")
    assert other.train_key("semcorr") == plain.train_key("semcorr")
    assert other.run_key("semcorr-whole") == plain.run_key("semcorr-whole")
    for bad, message in (("{mutual: 1}", "must be a JSON object"), ("[1]", "must be a JSON object"),
                         ('{"mutal": false}', "takes no argument 'mutal'")):
        code = main(["bench", "mug-pour", "--profile", "smoke", "--out", str(tmp_path), "--part-matcher-kwargs", bad])
        err = capsys.readouterr().err
        assert code == 2 and message in err and "Traceback" not in err, err


@pytest.mark.slow
def test_prediction_only_model_arguments_reuse_the_checkpoint_and_observe_its_pairs_again(tmp_path, monkeypatch):
    """``semcorr_rev``'s ``template_frame`` and ``anchor`` change only prediction (the templates kept, the point
    their pose carries over): they are not part of the training key, so a run with other values evaluates the same
    checkpoint again, its training pair observed again with the new values (the record says which), instead of
    training again."""
    import torch

    from semcorr.bench.command import parse
    from semcorr.bench.run import load_checkpoint
    from semcorr.bench.runner import run_bench
    from semcorr.model.module import CrossPoseModule

    observed = []  # the template frame each observation of the training pairs ran with
    original = CrossPoseModule.observe_pairs

    def spy(self, pairs):
        observed.append((self.model.template_frame, self.model.anchor, [p.later_a is not None for p in pairs]))
        return original(self, pairs)

    monkeypatch.setattr(CrossPoseModule, "observe_pairs", spy)

    out = tmp_path / "rack"
    cfg, _ = parse("mug-rack", ["--profile", "smoke", "--shots", "1", "--seeds", "1", "--methods", "semcorr-rev-whole",
                                "--out", str(out)])
    assert cfg.model_kwargs("semcorr-rev-whole")[1] == {"template_frame": "views"}
    first_kwargs = {"anchor": "contact", "template_frame": "view"}
    view = replace(cfg, profile=replace(cfg.profile, model_kwargs={
        **cfg.profile.model_kwargs, "semcorr_rev": {**cfg.profile.model_kwargs["semcorr_rev"], **first_kwargs}}))
    assert view.train_key("semcorr-rev-whole") == cfg.train_key("semcorr-rev-whole")
    assert view.run_key("semcorr-rev-whole") != cfg.run_key("semcorr-rev-whole")
    run_bench(view, out)
    record_path = out / "runs" / "semcorr-rev-whole" / "shots1" / "seed0.json"
    first = json.loads(record_path.read_text())
    assert first["config"]["prediction_kwargs"] == first_kwargs and not first["checkpoint_reused"]
    assert observed == [("view", "contact", [True])]  # the fit's: the whole-object pair carries its interaction view
    ckpt = record_path.with_suffix("") / "model.ckpt"
    mtime = ckpt.stat().st_mtime_ns
    results = run_bench(cfg, out)
    assert results["runs"] == {"trained": 0, "checkpoints_reused": 1, "resumed": 0}
    again = json.loads(record_path.read_text())
    assert again["checkpoint_reused"] and again["config"]["prediction_kwargs"] == {"template_frame": "views"}
    assert again["train_seconds"] == first["train_seconds"] and ckpt.stat().st_mtime_ns == mtime
    # observed again, with the run's values: the one it does not name at the model's default, not as trained
    assert observed[1:] == [("views", "origin", [True])]
    module = load_checkpoint(ckpt)  # as trained: the view's frame, its template's correction the identity
    assert module.model.template_frame == "view" and module.model.anchor == "contact"
    torch.testing.assert_close(module.model.template_correction, torch.eye(4)[None])


def test_a_methods_own_model_arguments_go_over_the_profiles_and_into_its_training_key():
    """``semcorr-rev-ab-whole`` is ``semcorr_rev`` with B turned into its frame too: the profile's arguments for
    the model with the method's own over them, in its training key (its own checkpoints) and in the run's
    training settings, which say nothing of them for a run without such a method."""
    from semcorr.bench.command import parse

    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--methods", "semcorr-rev-whole,semcorr-rev-ab-whole",
                                "--out", "x"])
    train, prediction = cfg.model_kwargs("semcorr-rev-ab-whole")
    assert train == {**cfg.model_kwargs("semcorr-rev-whole")[0], "b_frame": "revolution"}
    assert prediction == cfg.model_kwargs("semcorr-rev-whole")[1]
    assert "b_frame" not in cfg.profile.model_kwargs["semcorr_rev"]  # the profile itself is not changed
    assert cfg.train_key("semcorr-rev-ab-whole")["model_kwargs"]["b_frame"] == "revolution"
    assert "b_frame" not in cfg.train_key("semcorr-rev-whole")["model_kwargs"]
    assert cfg.training_settings()["method_model_kwargs"] == {"semcorr-rev-ab-whole": {"b_frame": "revolution"}}
    plain, _ = parse("mug-pour", ["--profile", "smoke", "--methods", "semcorr-rev-whole", "--out", "x"])
    assert "method_model_kwargs" not in plain.training_settings()


def test_the_revolution_frame_models_semantic_row_is_its_twin_with_the_backbone():
    """``semcorr-rev-whole-sem``: ``semcorr-rev-whole``'s model, arguments and objects, with the backbone's
    descriptors (and the feature methods' settings, here ``--feature-copies``) in its training key."""
    from semcorr.bench.command import parse

    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--methods", "semcorr-rev-whole,semcorr-rev-whole-sem",
                                "--feature-copies", "2", "--out", "x"])
    sem, geo = cfg.train_key("semcorr-rev-whole-sem"), cfg.train_key("semcorr-rev-whole")
    assert sem["backbone"] == cfg.profile.backbone and geo["backbone"] is None
    assert sem["feature_copies"] == 2 and "feature_copies" not in geo
    assert sem["model"] == geo["model"] == "semcorr_rev" and sem["whole_objects"] and geo["whole_objects"]
    assert cfg.model_kwargs("semcorr-rev-whole-sem") == cfg.model_kwargs("semcorr-rev-whole")
    assert METHODS["semcorr-rev-whole-sem"].se3_equivariant == METHODS["semcorr-rev-whole"].se3_equivariant
