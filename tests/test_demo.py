"""The README's main job, `semcorr demo`, end to end with a couple of training steps."""

import json

import pytest

from semcorr.cli import main


@pytest.mark.slow
def test_demo_writes_result_picture_and_checkpoint(tmp_path, capsys):
    run = tmp_path / "demo"
    assert main(["demo", "--steps", "2", "--run_dir", str(run)]) == 0
    out = capsys.readouterr().out
    assert "one-shot Mug-Pour on novel mugs:" in out
    assert "step 2/2 (100%)" in out  # stdout is not a terminal: progress lines instead of the bar
    result = json.loads((run / "result.json").read_text())
    assert 0.0 <= result["success"] <= 1.0 and result["oracle_success"] >= 0.9
    assert result["config"]["backbone"] == "dinov2_vits14" and result["config"]["steps"] == 2
    prediction = json.loads((run / "prediction.json").read_text())
    assert len(prediction["T_goal_from_observed"]) == 4 and prediction["refinement"] is not None
    assert (run / "prediction.png").stat().st_size > 10_000
    assert (run / "model.ckpt").is_file() and (run / "demo" / "demo.json").is_file()


@pytest.mark.parametrize("flags,message", [(["--steps", "0"], "--steps must be >= 1"),
                                           (["--view-augment", "-0.1"], "--view-augment must be a probability"),
                                           (["--yaws", "0"], "--yaws must be an integer >= 1"),
                                           (["--objects", "whole", "--novel-roi", "oracle"], "drop --novel-roi")])
def test_demo_rejects_bad_settings(capsys, flags, message):
    with pytest.raises(SystemExit) as err:
        main(["demo", *flags])
    assert err.value.code == 2
    assert message in capsys.readouterr().err
