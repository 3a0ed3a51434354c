"""Two ``semcorr sweep`` worker processes on one study in a real PostgreSQL server (the multi-worker recipe)."""

from __future__ import annotations

import re
import subprocess
import sys

import optuna
import pytest
import yaml

from pg import postgres_url  # noqa: F401 - the fixture
from test_sweep import write_sweep

SEMCORR = [sys.executable, "-m", "semcorr.cli"]


@pytest.mark.slow
def test_two_workers_on_postgresql_record_every_trial_once(tmp_path, postgres_url):  # noqa: F811
    sweep = write_sweep(tmp_path, """
        study: shared
        trials: 10
        objective: {kind: python, target: objectives.py:rendezvous, direction: minimize}
        space:
          model.lr: {low: 1.0e-5, high: 1.0e-1, log: true}
        sampler: {name: tpe, seed: 0, n_startup_trials: 4}
        heartbeat_s: 2
        wandb: false
    """)
    command = [*SEMCORR, "sweep", str(sweep), "--storage", postgres_url]
    workers = [subprocess.Popen([*command, "--out", str(tmp_path / f"worker{i}")], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True) for i in range(2)]
    outputs = []
    try:
        for w in workers:
            outputs.append(w.communicate(timeout=300)[0])
    finally:
        for w in workers:
            if w.poll() is None:
                w.kill()
    assert [w.returncode for w in workers] == [0, 0], outputs
    study = optuna.load_study(study_name="shared", storage=postgres_url)
    trials = study.get_trials()
    numbers = [t.number for t in trials]
    assert numbers == list(range(len(trials)))  # no number repeats, none is missing
    assert all(t.state.name == "COMPLETE" for t in trials) and 10 <= len(trials) <= 11
    # each trial was run by exactly one worker, and both worked
    ran = [{int(n) for n in re.findall(r"\] trial (\d+) COMPLETE", out)} for out in outputs]
    assert ran[0] and ran[1] and not ran[0] & ran[1] and ran[0] | ran[1] == set(numbers)
    assert len({t.user_attrs["worker"] for t in trials}) == 2
    # the study's best trial, read back from either worker: the same command with no trial left to run
    best = []
    for i in range(2):
        out = tmp_path / f"reader{i}"
        done = subprocess.run([*command, "--out", str(out)], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
        best.append(yaml.safe_load((out / "best.yaml").read_text()))
        assert f"best: trial {study.best_trial.number}," in done.stdout
    assert best[0] == best[1] == {"model": {"lr": study.best_params["model.lr"]}}
    assert len(optuna.load_study(study_name="shared", storage=postgres_url).trials) == len(trials)
