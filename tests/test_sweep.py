"""``semcorr sweep``: sweep files and their errors, studies on a real sqlite storage (resume, pruning, a known
optimum), the config keys shared by fit and bench, and the validation pairs of a success objective."""

from __future__ import annotations

import json
import socket
import textwrap
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml

from semcorr.cli import main
from semcorr.errors import InputError
from semcorr.sweep import load_sweep
from semcorr.sweep.keys import KEYS, bench_settings, nest

ROOT = Path(__file__).resolve().parents[1]

#: objectives of the studies below, written next to each sweep file (a ``file.py:function`` target)
OBJECTIVES = '''
import math, os, time
from pathlib import Path


def bowl(params, ctx):
    """Smallest (0) at lr = 10^-2.5 and view_augment = 0.7."""
    return (math.log10(params["model.lr"]) + 2.5) ** 2 + 4 * (params["data.view_augment"] - 0.7) ** 2


def climb(params, ctx):
    """Reports 5 intermediate values; a small learning rate is worse at every step."""
    score = abs(math.log10(params["model.lr"]) + 2.0)
    for step in range(5):
        ctx.report(score + 1.0 / (step + 1), step)
    return score


def sleepy(params, ctx):
    """Waits while the file BLOCK beside this file exists (a trial that is still running), then returns."""
    block = Path(__file__).with_name("BLOCK")
    ctx.record("pid", os.getpid())
    while block.exists():
        time.sleep(0.05)
    return params["model.lr"]


def rendezvous(params, ctx):
    """Every worker waits, on its first trial, until two workers have started one (so both work on the study)."""
    here = Path(__file__).parent
    mine = here / f"ready-{os.getpid()}"
    if not mine.exists():
        mine.touch()
        t0 = time.time()
        while len(list(here.glob("ready-*"))) < 2 and time.time() - t0 < 120:
            time.sleep(0.05)
    time.sleep(0.1)
    return (math.log10(params["model.lr"]) + 3.0) ** 2
'''


def write_sweep(folder: Path, text: str, name: str = "study.yaml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "objectives.py").write_text(OBJECTIVES)
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


BOWL = """
    study: bowl
    trials: 30
    objective: {kind: python, target: objectives.py:bowl, direction: minimize}
    space:
      model.lr: {low: 1.0e-7, high: 1.0, log: true}
      data.view_augment: {low: 0.0, high: 1.0}
    sampler: {name: tpe, seed: 0, n_startup_trials: 8}
    wandb: false
"""


def load(out: Path, name: str) -> optuna.Study:
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out / 'study.db'}")


# ---------------------------------------------------------------------------- studies on sqlite
def test_a_study_finds_the_known_best_region_within_its_budget(tmp_path, capsys):
    sweep = write_sweep(tmp_path, BOWL)
    out = tmp_path / "out"
    assert main(["sweep", str(sweep), "--out", str(out)]) == 0
    study = load(out, "bowl")
    assert len(study.trials) == 30 and all(t.state.name == "COMPLETE" for t in study.trials)
    best = study.best_trial.params  # the bowl's bottom: lr 10^-2.5, view_augment 0.7
    assert 10 ** -3.5 < best["model.lr"] < 10 ** -1.5 and 0.45 < best["data.view_augment"] < 0.95
    assert study.best_value < 0.25
    # a progress line per trial, then the table and the best parameters as a config
    printed = capsys.readouterr().out
    assert printed.count("[sweep bowl] trial ") == 30 and "30/30 finished" in printed
    assert yaml.safe_load((out / "best.yaml").read_text()) == nest(best)
    assert (out / "objective_vs_model.lr.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "objective_vs_data.view_augment.png").read_bytes()[:4] == b"\x89PNG"
    rows = json.loads((out / "trials.json").read_text())
    assert [r["number"] for r in rows] == list(range(30)) and "trial" in (out / "trials.txt").read_text()


def test_a_resumed_study_continues_its_trial_numbers_and_draws_what_one_run_would(tmp_path):
    sweep = write_sweep(tmp_path, BOWL.replace("n_startup_trials: 8", "n_startup_trials: 2"))
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "a"), "--trials", "3"]) == 0
    first = [(t.number, t.params) for t in load(tmp_path / "a", "bowl").trials]
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "a"), "--trials", "6"]) == 0
    resumed = load(tmp_path / "a", "bowl").trials
    assert [t.number for t in resumed] == list(range(6))
    assert [(t.number, t.params) for t in resumed[:3]] == first  # the first three are kept, not run again
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "b"), "--trials", "6"]) == 0
    straight = load(tmp_path / "b", "bowl").trials
    assert [t.params for t in resumed] == [t.params for t in straight]
    # re-running a finished study runs nothing more
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "a"), "--trials", "6"]) == 0
    assert len(load(tmp_path / "a", "bowl").trials) == 6


def test_the_pruner_stops_poor_trials_on_their_reported_values(tmp_path):
    sweep = write_sweep(tmp_path, """
        study: climb
        trials: 12
        objective: {kind: python, target: objectives.py:climb, direction: minimize}
        space:
          model.lr: {low: 1.0e-5, high: 1.0e-1, log: true}
        sampler: {name: random, seed: 1}
        pruner: {name: median, n_startup_trials: 3}
        wandb: false
    """)
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "out")]) == 0
    trials = load(tmp_path / "out", "climb").trials
    pruned = [t for t in trials if t.state.name == "PRUNED"]
    complete = [t for t in trials if t.state.name == "COMPLETE"]
    assert len(pruned) + len(complete) == 12 and pruned
    # a pruned trial was worse, at the step it stopped, than the median of the trials before it
    for t in pruned:
        step = max(t.intermediate_values)
        earlier = [u.intermediate_values[step] for u in trials if u.number < t.number and step in u.intermediate_values]
        assert t.intermediate_values[step] > np.median(earlier)
        assert len(t.intermediate_values) < 5


def test_enqueued_parameters_run_first_and_a_grid_is_capped_at_its_size(tmp_path, capsys):
    sweep = write_sweep(tmp_path, """
        study: grid
        trials: 10
        objective: {kind: python, target: objectives.py:bowl, direction: minimize}
        space:
          model.lr: {choices: [0.001, 0.01]}
          data.view_augment: {low: 0.0, high: 1.0, step: 0.5}
        sampler: {name: grid, seed: 0}
        enqueue: [{model.lr: 0.01, data.view_augment: 0.5}]
        wandb: false
    """)
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "out")]) == 0
    assert "the grid has 7 points with the enqueued: 10 trials capped at 7" in capsys.readouterr().out
    trials = load(tmp_path / "out", "grid").trials
    assert trials[0].params == {"model.lr": 0.01, "data.view_augment": 0.5}
    assert sorted((t.params["model.lr"], t.params["data.view_augment"]) for t in trials[1:]) == [
        (a, b) for a in (0.001, 0.01) for b in (0.0, 0.5, 1.0)]  # then every point of the grid once


def test_a_study_of_that_name_with_another_space_is_refused_before_any_trial(tmp_path, capsys):
    sweep = write_sweep(tmp_path, BOWL.replace("trials: 30", "trials: 2"))
    out = tmp_path / "out"
    assert main(["sweep", str(sweep), "--out", str(out)]) == 0
    other = write_sweep(tmp_path, BOWL.replace("high: 1.0,", "high: 0.1,"), "other.yaml")
    capsys.readouterr()
    assert main(["sweep", str(other), "--out", str(out), "--study", "bowl", "--trials", "4"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "other.yaml" in err and 'field "space"' in err
    assert "model.lr.high: 1.0 there, 0.1 here" in err and "--study" in err
    assert len(load(out, "bowl").trials) == 2  # nothing ran
    # under a new name it is a new study
    assert main(["sweep", str(other), "--out", str(out), "--study", "bowl-narrow", "--trials", "1"]) == 0


# ---------------------------------------------------------------------------- bad input, before any trial
def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


BAD = {
    "unknown key": ("space:\n  model.lambda_foo: {low: 0.1, high: 1.0}", 'field "space.model.lambda_foo"',
                    "not a key a sweep can set"),
    "empty range": ("space:\n  model.lr: {low: 0.01, high: 0.01}", 'field "space.model.lr"', "empty range"),
    "inverted range": ("space:\n  model.lr: {low: 0.1, high: 0.01}", 'field "space.model.lr"', "inverted range"),
    "log range with 0": ("space:\n  model.lambda_corr: {low: 0.0, high: 10.0, log: true}",
                         'field "space.model.lambda_corr"', "a log range must lie above 0"),
    "value outside the key's domain": ("space:\n  data.view_augment: {low: 0.0, high: 1.5}",
                                       'field "space.data.view_augment.high"', "must be a number in [0, 1]"),
    "unknown sampler": ("sampler: {name: annealing}", 'field "sampler"', "unknown sampler 'annealing'"),
    "unknown pruner": ("pruner: {name: early}", 'field "pruner"', "unknown pruner 'early'"),
    "sampler argument": ("sampler: {name: tpe, n_startup: 3}", 'field "sampler.n_startup"',
                         "not an argument of optuna's TPESampler"),
    "grid of a range": ("sampler: grid", 'field "space.data.view_augment"', "the grid sampler needs a finite set"),
    "unknown top-level key": ("trails: 3", 'field "trails"', "unknown key"),
    "fit metric": ("objective: {kind: fit, metric: val/accuracy}", 'field "objective.metric"', "not logged by"),
    "bench flag of the sweep": ("objective: {kind: success, bench: mug-pour --out x}", 'field "objective.bench"',
                                "--out is set by the sweep"),
    "objective file": ("objective: {kind: python, target: nowhere.py:f, direction: minimize}",
                       'field "objective.target"', "does not exist"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_sweep_files_are_one_line_errors_naming_the_file_and_key(tmp_path, capsys, case):
    change, where, what = BAD[case]
    data = yaml.safe_load(textwrap.dedent(BOWL))
    data.update(yaml.safe_load(change))
    path = write_sweep(tmp_path, yaml.safe_dump(data))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("semcorr sweep: ") and str(path) in err and where in err and what in err, err
    assert not (out / "trials").exists()


def test_an_unreachable_storage_is_named_with_its_password_masked(tmp_path, capsys):
    path = write_sweep(tmp_path, BOWL)
    port = _closed_port()
    url = f"postgresql+psycopg://sweeper:s3cret@127.0.0.1:{port}/optuna"
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--storage", url]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "s3cret" not in err
    assert f"--storage: storage postgresql+psycopg://sweeper:***@127.0.0.1:{port}/optuna cannot be reached" in err
    assert not (tmp_path / "out" / "trials").exists()
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--storage", "nosuchdb://x/y"]) == 2
    assert "is not a usable Optuna storage URL" in capsys.readouterr().err


def test_the_shipped_sweep_files_are_valid():
    for name in ("smoke", "contact_threshold", "loss_weights"):
        d = load_sweep(ROOT / "sweeps" / f"{name}.yaml")
        assert d.study == name and d.trials >= 1 and d.space
    threshold = load_sweep(ROOT / "sweeps" / "contact_threshold.yaml")
    assert [p.key for p in threshold.space] == ["data.roi_kwargs.d_thres"]
    assert threshold.space[0].log and (threshold.space[0].low, threshold.space[0].high) == (0.01, 0.1)
    assert threshold.objective.kind == "success" and "semcorr-nosem" in " ".join(threshold.objective.bench)
    weights = load_sweep(ROOT / "sweeps" / "loss_weights.yaml")
    assert {p.key for p in weights.space} == {"model.lambda_disp", "model.lambda_corr", "model.lambda_cons"}


# ---------------------------------------------------------------------------- the keys fit and bench share
def _every_key() -> dict:
    values = {"data.roi_kwargs.d_thres": 0.055, "model.lambda_disp": 2.0, "model.lambda_corr": 0.5,
              "model.lambda_cons": 1.0, "model.lr": 0.002, "model.yaw_frame": "layout", "data.view_augment": 0.25,
              "data.scale_augment": 0.1, "data.steps": 7, "data.batch_size": 3, "data.num_points": 96}
    assert set(values) == set(KEYS)
    return values


def test_every_sweep_key_is_a_fit_config_key(tmp_path, capsys):
    values = _every_key()
    best = tmp_path / "best.yaml"
    best.write_text(yaml.safe_dump(nest(values)))
    with pytest.raises(SystemExit) as done:
        main(["fit", "--config", str(ROOT / "configs" / "fit.yaml"), "--config", str(best), "--print_config"])
    assert done.value.code in (0, None)
    resolved = yaml.safe_load(capsys.readouterr().out)
    for key, value in values.items():
        node = resolved
        for part in key.split("."):
            node = node[part]
        assert node == value, key


def test_the_bench_takes_a_config_of_sweep_keys_and_its_flags_win(tmp_path):
    from semcorr.bench.command import parse

    values = _every_key()
    best = tmp_path / "best.yaml"
    best.write_text(yaml.safe_dump(nest(values)))
    cfg, _ = parse("mug-pour", ["--out", str(tmp_path / "b"), "--config", str(best)])
    p = cfg.profile
    assert cfg.d_thres == 0.055 and p.lr == 0.002 and p.yaw_frame == "layout" and p.view_augment == 0.25
    assert (p.scale_augment, p.steps, p.batch_size, p.num_points) == (0.1, 7, 3, 96)
    assert p.loss_weights == {"lambda_disp": 2.0, "lambda_corr": 0.5}  # the default weight is left out
    assert cfg.train_key("semcorr")["loss_weights"] == p.loss_weights
    assert cfg.training_settings()["loss_weights"] == p.loss_weights
    flags, _ = parse("mug-pour", ["--out", str(tmp_path / "b"), "--config", str(best), "--d-thres", "0.04",
                                   "--steps", "9", "--view-augment", "0.0"])
    assert (flags.d_thres, flags.profile.steps, flags.profile.view_augment) == (0.04, 9, 0.0)
    # default weights give the default run's training key (earlier records stay valid)
    plain, _ = parse("mug-pour", ["--out", str(tmp_path / "b")])
    ones = tmp_path / "ones.yaml"
    ones.write_text("model: {lambda_disp: 1.0, lambda_corr: 1, lambda_cons: 1.0}\n")
    same, _ = parse("mug-pour", ["--out", str(tmp_path / "b"), "--config", str(ones)])
    assert same.train_key("semcorr") == plain.train_key("semcorr") and "loss_weights" not in plain.train_key("semcorr")


@pytest.mark.parametrize("text,where", [("model: {lambda_foo: 1.0}\n", 'field "model.lambda_foo"'),
                                        ("data: {view_augment: 2.0}\n", 'field "data.view_augment"'),
                                        ("- 1\n", "must be a mapping")])
def test_a_bad_bench_config_is_one_line_naming_the_file_and_key(tmp_path, capsys, text, where):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    assert main(["bench", "mug-pour", "--config", str(bad), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and where in err, err
    with pytest.raises(InputError):
        bench_settings(bad)


def test_the_bench_trains_with_the_loss_weights_it_is_given(tmp_path):
    from semcorr.bench.oneshot import OneShotConfig, fit_pairs
    from semcorr.model.synthetic import make_synthetic_pair

    pair = make_synthetic_pair(0, 0, 64)
    cfg = OneShotConfig(backbone=None, steps=1, batch_size=1, num_points=32, model_kwargs={"emb_dim": 16, "ff_dim": 32},
                        loss_weights={"lambda_disp": 2.5, "lambda_cons": 0.5})
    module, ckpt = fit_pairs([pair], cfg, tmp_path, logger=False)
    assert (module.hparams.lambda_disp, module.hparams.lambda_corr, module.hparams.lambda_cons) == (2.5, 1.0, 0.5)
    assert ckpt.is_file() and not (tmp_path / "wandb").exists()  # logger=False: no W&B run of its own


# ---------------------------------------------------------------------------- validation pairs
@pytest.mark.parametrize("task,profile,shots,seeds,count", [("mug-pour", "cpu", [1, 2], 5, 8),
                                                            ("mug-rack", "cpu", [1], 3, 6),
                                                            ("mug-pour", "smoke", [1], 1, 1)])
def test_validation_pairs_are_training_family_pairs_no_seed_trains_on(tmp_path, task, profile, shots, seeds, count):
    from semcorr.bench.command import parse
    from semcorr.bench.config import train_indices
    from semcorr.bench.workspace import Workspace
    from semcorr.sweep.objectives import validation_config, validation_pairs

    cfg, _ = parse(task, ["--profile", profile, "--out", str(tmp_path), "--shots", *map(str, shots),
                           "--seeds", str(seeds)])
    val = validation_config(cfg)
    ws = Workspace(val, tmp_path)
    chosen = validation_pairs(ws, cfg.shots, list(range(seeds)), count)
    assert chosen == validation_pairs(ws, cfg.shots, list(range(seeds)), count)  # the same for every trial
    assert len(set(chosen)) == count
    names = {(ws.test_pool[j][0].name, ws.test_pool[j][1].name) for j in chosen}
    trained = {(ws.train_pool[i][0].name, ws.train_pool[i][1].name) for k in cfg.shots for s in range(seeds)
               for i in train_indices(len(ws.train_pool), k, s)}
    assert not names & trained
    assert all("train" in a and "train" in b or task == "mug-rack" and "train" in a for a, b in names)
    test_pool = Workspace(cfg, tmp_path).test_pool  # the benchmark's own test pairs
    assert not names & {(a.name, b.name) for a, b in test_pool}
    assert all("test" in a.name for a, _ in test_pool)
    # run_one evaluates a validation configuration on exactly these pairs
    assert validation_config(cfg, tuple(chosen)).test_indices() == chosen
    with pytest.raises(InputError, match="validation pairs asked for"):
        validation_pairs(ws, cfg.shots, list(range(seeds)), len(ws.test_pool))
