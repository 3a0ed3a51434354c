"""`semcorr bench predict-speed`: bad flags fail at once; end to end it trains tiny models, times predict idle and
under a load it starts and stops itself, and reuses its checkpoints on a rerun."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from semcorr.bench import predict_speed
from semcorr.cli import main as cli_main
from semcorr.errors import InputError


@pytest.fixture
def no_work(monkeypatch):
    """Any subprocess (make-demos, fit, predict, the load) is a test failure: errors must come before any work."""

    def refuse(*args, **kwargs):
        raise AssertionError(f"a subprocess was started: {args}")

    monkeypatch.setattr(subprocess, "run", refuse)
    monkeypatch.setattr(subprocess, "Popen", refuse)


@pytest.mark.parametrize("flags, message", [
    (["--repeats", "0"], "--repeats 0: must be an integer >= 1"),
    (["--variants", "default", "nope"], "--variants nope: unknown variant"),
    (["--variants", "default", "default"], "given twice"),
    (["--threads", "0"], "--threads 0: must be an integer >= 1"),
    (["--steps", "0"], "--steps 0"),
    (["--warmup", "-1"], "--warmup -1"),
    (["--load-limit-s", "0"], "--load-limit-s"),
    (["--max-points", "0"], "--max-points 0: must be an integer >= 1"),
])
def test_bad_flags_are_input_errors_before_any_work(tmp_path, no_work, flags, message):
    out = tmp_path / "out"
    with pytest.raises(InputError, match=re.escape(message)):
        predict_speed.main(["--out", str(out), *flags])
    assert not out.exists()


def test_an_out_that_is_a_file_is_refused(tmp_path, no_work):
    path = tmp_path / "file.json"
    path.write_text("{}")
    with pytest.raises(InputError, match="exists and is a file"):
        predict_speed.main(["--out", str(path)])
    with pytest.raises(InputError, match="--ckpt-dir"):
        predict_speed.main(["--out", str(tmp_path / "out"), "--ckpt-dir", str(path)])
    assert not (tmp_path / "out").exists()


def test_the_command_line_prints_one_line_and_exits_2(tmp_path, no_work, capsys):
    rc = cli_main(["bench", "predict-speed", "--out", str(tmp_path / "out"), "--repeats", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "--repeats 0" in err


def test_without_the_repository_config_it_names_ckpt_dir(tmp_path, no_work, monkeypatch):
    monkeypatch.setattr(predict_speed, "fit_config", lambda: None)
    with pytest.raises(InputError, match="--ckpt-dir"):
        predict_speed.main(["--out", str(tmp_path / "out"), "--variants", "whole"])
    assert not (tmp_path / "out").exists()


def test_the_repository_config_is_found():
    config = predict_speed.fit_config()
    assert config is not None and config.name == "fit-cpu.yaml" and config.parent.name == "configs"


def test_a_failing_subprocess_is_an_error_with_the_end_of_its_stderr(tmp_path):
    cmd = [sys.executable, "-c", "import sys; print('the model is broken', file=sys.stderr); sys.exit(3)"]
    with pytest.raises(predict_speed.BenchError, match="exit 3") as caught:
        predict_speed._run(cmd, "semcorr predict (default, idle)", tmp_path / "p.log")
    assert "the model is broken" in str(caught.value) and "semcorr predict (default, idle)" in str(caught.value)


def test_stages_keep_their_order_with_the_prediction_stage_and_total_last():
    runs = [
        {"end_to_end_s": 3.0, "reestimation_rounds": 4,
         "timings_s": {"total": 2.0, "imports": 0.5, "prediction stage": 1.0, "model passes": 0.8}},
        {"end_to_end_s": 5.0, "reestimation_rounds": 2,
         "timings_s": {"imports": 0.7, "segmentation": 0.3, "prediction stage": 3.0, "total": 4.0},
         "model_passes_s": [0.1, 0.3]},
    ]
    assert predict_speed.stage_order(runs) == ["imports", "model passes", "segmentation", "prediction stage", "total"]
    summary = predict_speed.summarise(runs)
    assert summary["stages_s"]["imports"] == pytest.approx(0.6) and summary["stages_s"]["segmentation"] == 0.3
    assert summary["total_s"] == 3.0 and summary["prediction_stage_s"] == 2.0 and summary["end_to_end_s"] == 4.0
    assert summary["model_passes"] == {"count": 2, "median_pass_s": pytest.approx(0.2)}
    # a predict that writes no timings_s: the total is the process wall, and it says so
    bare = predict_speed.summarise([{"end_to_end_s": 7.0, "timings_s": {}}])
    assert bare["total_s"] == 7.0 and bare["stages_s"] == {} and "process wall" in bare["total_from"]


def test_the_table_and_summary_keys_from_a_report():
    from rich.console import Console

    def cond(total, stage):
        return {**predict_speed.summarise([{"end_to_end_s": total + 0.5, "reestimation_rounds": 4, "model_passes_s": [0.2],
                                            "timings_s": {"imports": 1.0, "prediction stage": stage, "total": total}}]),
                "other_processes_cores": 0.05}

    report = {"settings": {"repeats": 1, "threads": 2, "steps": 5}, "machine": {"available_cores": 2},
              "variants": {"default": {"idle": cond(4.0, 2.0), "loaded": {**cond(8.0, 5.0), "load": {
                  "steps": 10, "steps_per_s": 2.0}}}}}
    predict_speed._summary_keys(report)
    assert report["default_total_s"] == {"idle": 4.0, "loaded": 8.0, "loaded_over_idle": 2.0}
    assert report["default_prediction_stage_s"]["loaded_over_idle"] == 2.5
    console = Console(width=110, record=True)
    console.print(predict_speed._table(report, ["idle", "loaded"]))
    text = console.export_text()
    assert "loaded/idle" in text and "2.00×" in text and "2.50×" in text and "end to end" in text
    assert text.index("prediction stage") < text.index("total") and "10 at 2.00/s" in text


def test_the_cpu_meter_measures_other_processes():
    with predict_speed.CpuMeter() as meter:
        sum(range(10**6))
    assert meter.other_cores is None or meter.other_cores >= 0.0


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.slow
def test_end_to_end_idle_and_loaded_then_a_rerun_reuses_the_checkpoints(tmp_path, capsys):
    out = tmp_path / "bench"
    assert predict_speed.main(["--out", str(out), "--steps", "5", "--repeats", "1", "--warmup", "0",
                               "--variants", "default"]) == 0
    first_out = capsys.readouterr().out
    report = json.loads((out / "predict_speed.json").read_text())
    assert report["complete"] is True
    assert report["settings"]["steps"] == 5 and report["settings"]["repeats"] == 1 and report["settings"]["load"]
    machine = report["machine"]
    assert machine["available_cores"] >= 1 and machine["threads"] == machine["available_cores"] and machine["torch"]
    assert set(report["variants"]) == {"default"}
    for variant, entry in report["variants"].items():
        assert not report["prepared"]["checkpoints"][variant]["reused"]
        for cond in ("idle", "loaded"):
            summary = entry[cond]
            assert len(summary["repeats"]) == 1 and summary["end_to_end_s"] > 0 and summary["total_s"] > 0
            assert "other_processes_cores" in summary
            stages = list(summary["stages_s"])
            assert stages[0] == "start-up" and stages[-2:] == ["prediction stage", "total"]
            assert summary["repeats"][0]["threads"] == machine["threads"]
            assert 0 < summary["stages_s"]["total"] <= summary["end_to_end_s"]
        load = entry["loaded"]["load"]
        assert load["alive_until_stopped"] and load["steps"] >= 1 and _gone(load["pid"])
        assert set(entry["ratio_loaded_over_idle"]) == {"total", "prediction stage", "end_to_end"}
    total = report["default_total_s"]
    assert total["idle"] > 0 and total["loaded"] > 0 and total["loaded_over_idle"] == pytest.approx(
        total["loaded"] / total["idle"])
    assert "default_prediction_stage_s" in report
    assert "loaded/idle" in first_out and "default" in first_out and "speed of predict does not depend" in first_out

    fit_log = out / "logs" / "fit_default.log"
    mtime = fit_log.stat().st_mtime_ns
    assert predict_speed.main(["--out", str(out), "--steps", "5", "--repeats", "1", "--variants", "default",
                               "--no-load", "--warmup", "0"]) == 0
    assert "reusing the checkpoint" in capsys.readouterr().out
    again = json.loads((out / "predict_speed.json").read_text())
    assert again["prepared"]["checkpoints"]["default"]["reused"] is True
    assert again["prepared"]["checkpoints"]["default"]["fit_s"] is None and again["prepared"]["demos_made_s"] is None
    assert fit_log.stat().st_mtime_ns == mtime  # no fit ran
    assert "loaded" not in again["variants"]["default"] and set(again["default_total_s"]) == {"idle"}
    assert again["seconds"] < report["seconds"] / 2
