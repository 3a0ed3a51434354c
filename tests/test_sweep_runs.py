"""``semcorr sweep`` end to end: the shipped smoke study with real training (W&B runs, report, best.yaml used by
`semcorr fit` and `semcorr bench`), a success study on the bench's smoke profile, workers stopped by real signals,
and several worker processes on one sqlite study."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from semcorr.cli import main
from semcorr.sweep.keys import nest
from test_sweep import ROOT, load, write_sweep

SEMCORR = [sys.executable, "-m", "semcorr.cli"]


def wandb_summary(trial_dir: Path) -> dict:
    """The summary of the offline W&B run in ``trial_dir`` (read from its .wandb file)."""
    from wandb.proto import wandb_internal_pb2 as pb

    from semcorr.wandb_run import _records, find_offline_run

    summary = {}
    for raw in _records(find_offline_run(trial_dir / "wandb")):
        record = pb.Record()
        record.ParseFromString(raw)
        if record.WhichOneof("record_type") == "summary":
            for item in record.summary.update:
                summary[item.key or "/".join(item.nested_key)] = json.loads(item.value_json)
    return summary


def wait_for(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None):
    t0 = time.time()
    while time.time() - t0 < timeout:
        value = predicate()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            out = proc.stdout.read() if proc.stdout else ""
            pytest.fail(f"the worker exited ({proc.returncode}) before {what}: {out[-2000:]}")
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def trials_of(out: Path, name: str):
    try:
        return load(out, name).trials
    except Exception:  # the storage is not created yet
        return []


@pytest.mark.slow
def test_the_smoke_study_trains_logs_reports_and_its_best_config_is_accepted(tmp_path, monkeypatch, capsys):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))  # nothing of W&B may land in the home folder
    for var in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    out = tmp_path / "sweep"
    assert main(["sweep", str(ROOT / "sweeps" / "smoke.yaml"), "--out", str(out), "--trials", "3"]) == 0
    study = load(out, "smoke")
    finished = [t for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]
    assert len(study.trials) == 3 and len(finished) == 3
    printed = capsys.readouterr().out
    assert printed.count("[sweep smoke] trial ") == 3
    assert not any(home.rglob("*")), list(home.rglob("*"))
    from semcorr.wandb_run import read_offline_run

    for t in study.trials:
        trial_dir = Path(t.user_attrs["dir"])
        run = read_offline_run(trial_dir / "wandb")
        assert run["group"] == "smoke" and run["name"] == f"smoke-trial-{t.number:04d}"
        assert run["config"]["model.lr"] == t.params["model.lr"] and run["config"]["sweep"]["trial"] == t.number
        assert run["config"]["model"]["lr"] == t.params["model.lr"]  # the fit logged its resolved config there
        summary = wandb_summary(trial_dir)
        assert summary["state"] == t.state.name
        assert Path(summary["checkpoint"]).is_file() and summary["checkpoint"] == t.user_attrs["checkpoint"]
        if t.state.name == "COMPLETE":
            assert summary["objective"] == pytest.approx(t.value)
            assert t.value == pytest.approx(t.intermediate_values[max(t.intermediate_values)])
        assert sorted(t.intermediate_values) == [10, 20][:len(t.intermediate_values)]
    # the report
    best = study.best_trial
    best_yaml = out / "best.yaml"
    assert yaml.safe_load(best_yaml.read_text()) == nest(best.params)
    assert "semcorr fit --config" in best_yaml.read_text()
    assert {f"objective_vs_{k}.png" for k in best.params} <= {p.name for p in out.iterdir()}
    assert "smoke" in (out / "trials.txt").read_text()
    # best.yaml as it is: a smoke fit, and the bench
    fit_dir = tmp_path / "fit"
    assert main(["fit", "--config", str(ROOT / "configs" / "smoke.yaml"), "--config", str(best_yaml),
                 "--data.steps", "2", "--run_dir", str(fit_dir)]) == 0
    resolved = yaml.safe_load((fit_dir / "config.yaml").read_text())
    assert resolved["model"]["lr"] == best.params["model.lr"]
    assert resolved["model"]["lambda_cons"] == best.params["model.lambda_cons"]
    from semcorr.bench.command import parse

    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path / "b"), "--config", str(best_yaml)])
    assert cfg.profile.lr == best.params["model.lr"]
    assert cfg.profile.loss_weights == {"lambda_cons": best.params["model.lambda_cons"]}
    # --trials 0: the report again, no trial
    assert main(["sweep", str(ROOT / "sweeps" / "smoke.yaml"), "--out", str(out), "--trials", "0"]) == 0
    assert len(load(out, "smoke").trials) == 3


@pytest.mark.slow
def test_a_success_study_measures_the_bench_on_validation_pairs(tmp_path):
    sweep = write_sweep(tmp_path, """
        study: threshold
        trials: 1
        objective:
          kind: success
          bench: mug-pour --profile smoke --shots 1 --seeds 1 --methods semcorr,semcorr-nosem --novel-roi oracle --yaws 1
          validation_pairs: 1
        space:
          data.roi_kwargs.d_thres: {low: 0.02, high: 0.06, log: true}
        base:
          settings: {model: {lr: 0.001}}
        sampler: {name: random, seed: 0}
    """)
    out = tmp_path / "out"
    assert main(["sweep", str(sweep), "--out", str(out)]) == 0
    study = load(out, "threshold")
    assert [t.state.name for t in study.trials] == ["COMPLETE"]
    from semcorr.bench.config import train_indices

    for t in study.trials:
        trial_dir = Path(t.user_attrs["dir"])
        success = t.user_attrs["success"]
        assert set(success) == {"semcorr", "semcorr-nosem"}
        assert t.value == pytest.approx(success["semcorr"]["1"][0])  # the first method is the objective
        for method in success:
            record = json.loads((trial_dir / method / "shots1" / "seed0" / "record.json").read_text())
            assert record["success"] == pytest.approx(success[method]["1"][0])
            assert record["test_pairs"] == t.user_attrs["validation_pairs"]  # evaluated on the validation pairs
            assert not set(record["test_pairs"]) & set(record["train_pairs"])
            assert all("train" in name for name in record["train_pair_names"])
            assert [d["scene"] for d in record["details"]] and all("mug_train" in d["scene"] for d in record["details"])
            assert (trial_dir / method / "shots1" / "seed0" / "model.ckpt").is_file()
        summary = wandb_summary(trial_dir)
        assert summary["objective"] == pytest.approx(t.value)
        assert "semcorr-nosem/shots1/seed0/success" in summary
        assert "semcorr/shots1/seed0-val/loss" in summary  # the fits log into the trial's run
    # the trial's parameters and base settings reached the bench's training
    config = yaml.safe_load((Path(study.trials[0].user_attrs["dir"]) / "overrides.yaml").read_text())
    assert config == {"model": {"lr": 0.001}, "data": {"roi_kwargs": {"d_thres": study.trials[0].params[
        "data.roi_kwargs.d_thres"]}}}
    from semcorr.sweep import load_sweep
    from semcorr.sweep.objectives import SuccessObjective

    cfg = SuccessObjective(load_sweep(sweep), out).bench_config(Path(study.trials[0].user_attrs["dir"]) /
                                                                "overrides.yaml", out / "bench")
    assert cfg.d_thres == study.trials[0].params["data.roi_kwargs.d_thres"] and cfg.profile.lr == 0.001
    # Fig. 5 right: success against the contact threshold, with and without features
    fig = json.loads((out / "success_vs_threshold.json").read_text())
    assert set(fig["curves"]) == {"semcorr/1", "semcorr-nosem/1"}
    assert (out / "success_vs_threshold.png").read_bytes()[:4] == b"\x89PNG"
    best_yaml = (out / "best.yaml").read_text()
    assert "semcorr bench mug-pour --profile smoke" in best_yaml and "--config" in best_yaml


@pytest.mark.slow
def test_sigterm_ends_the_running_trial_as_fail_and_queues_it_again(tmp_path):
    """A real worker process training a real model, stopped by a real SIGTERM."""
    sweep = write_sweep(tmp_path, f"""
        study: stopped
        trials: 3
        objective: {{kind: fit, metric: val/trans_err_mm_median}}
        base:
          configs: [{ROOT / 'configs' / 'smoke.yaml'}]
          settings: {{data: {{steps: 100000}}, checkpoint: {{every_n_steps: 5}}}}
        space:
          model.lr: {{low: 1.0e-4, high: 1.0e-2, log: true}}
        heartbeat_s: 1
    """)
    out = tmp_path / "out"
    proc = subprocess.Popen([*SEMCORR, "sweep", str(sweep), "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        wait_for(lambda: any(t.state.name == "RUNNING" for t in trials_of(out, "stopped"))
                 and (out / "trials" / "0000" / "fit" / "checkpoints" / "last.ckpt").is_file(), 240,
                 "a trial's training to be under way", proc)
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, output
    assert "semcorr sweep: stopped by SIGTERM during trial 0, now FAIL" in output
    trials = load(out, "stopped").trials
    assert trials[0].state.name == "FAIL" and trials[0].user_attrs["interrupted"] == "stopped by SIGTERM"
    assert trials[1].state.name == "WAITING" and len(trials) == 2  # its parameters again, run on resuming
    assert trials[1].system_attrs["fixed_params"] == trials[0].params and trials[1].user_attrs["retry_of"] == 0
    assert trials[1].user_attrs["retry_reason"] == "trial 0: stopped by SIGTERM"
    # the fit itself stopped at a batch's end, as `semcorr fit` does on SIGTERM
    assert json.loads((out / "trials" / "0000" / "fit" / "run.json").read_text())["status"] == "interrupted"


@pytest.mark.slow
def test_a_killed_workers_trial_ends_as_fail_and_its_parameters_run_again(tmp_path):
    """SIGKILL leaves no chance to clean up: the next worker finds the trial's heartbeat stale."""
    sweep = write_sweep(tmp_path, """
        study: killed
        trials: 2
        objective: {kind: python, target: objectives.py:sleepy, direction: minimize}
        space:
          model.lr: {low: 1.0e-4, high: 1.0e-2, log: true}
        heartbeat_s: 1
        wandb: false
    """)
    (tmp_path / "BLOCK").touch()
    out = tmp_path / "out"
    proc = subprocess.Popen([*SEMCORR, "sweep", str(sweep), "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        wait_for(lambda: any(t.state.name == "RUNNING" and "pid" in t.user_attrs for t in trials_of(out, "killed")),
                 120, "a running trial", proc)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    lost = load(out, "killed").trials[0]
    assert lost.state.name == "RUNNING"  # nobody could mark it
    params = lost.params
    time.sleep(3.0)  # longer than the grace period (two heartbeats)
    (tmp_path / "BLOCK").unlink()
    assert main(["sweep", str(sweep), "--out", str(out)]) == 0
    trials = load(out, "killed").trials
    assert trials[0].state.name == "FAIL"
    assert trials[1].params == params and trials[1].user_attrs["retry_of"] == 0 and trials[1].state.name == "COMPLETE"
    assert trials[1].user_attrs["retry_reason"] == "trial 0: its worker was lost (no heartbeat)"
    assert "its worker was lost (no heartbeat)" in (out / "trials.txt").read_text()
    assert [t.state.name for t in trials] == ["FAIL", "COMPLETE", "COMPLETE"] and [t.number for t in trials] == [0, 1, 2]


@pytest.mark.slow
def test_jobs_run_worker_processes_that_share_the_study(tmp_path, capsys):
    sweep = write_sweep(tmp_path, """
        study: jobs
        trials: 8
        objective: {kind: python, target: objectives.py:rendezvous, direction: minimize}
        space:
          model.lr: {low: 1.0e-5, high: 1.0e-1, log: true}
        wandb: false
    """)
    out = tmp_path / "out"
    assert main(["sweep", str(sweep), "--out", str(out), "--jobs", "2"]) == 0
    trials = load(out, "jobs").trials
    assert [t.number for t in trials] == list(range(len(trials))) and 8 <= len(trials) <= 9
    assert all(t.state.name == "COMPLETE" for t in trials)
    assert len({t.user_attrs["worker"] for t in trials}) == 2
    printed = capsys.readouterr().out
    assert "[sweep jobs] best: trial" in printed
