"""`semcorr fit|validate|test` as a user meets it: our options win over config files, errors are one line,
run folders hold one run each, signals stop a run with a checkpoint that a re-run resumes, W&B files stay in
the run folder, and a log file gets progress lines."""

from __future__ import annotations

import json
import os
import pty
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import lightning.pytorch  # noqa: F401 - at collection: Lightning's log handler keeps the stderr of its first import
import pytest
import yaml

from semcorr.cli import main

ROOT = Path(__file__).resolve().parents[1]
SMOKE = str(ROOT / "configs" / "smoke.yaml")
FIT = str(ROOT / "configs" / "fit.yaml")
TINY = ["--data.num_points", "32", "--data.batch_size", "2", "--data.val_transforms", "1",
        "--model.model_kwargs", "{emb_dim: 16, ff_dim: 16}"]


def _print_config(capsys, args):
    with pytest.raises(SystemExit) as done:
        main(["fit", *args, "--print_config"])
    assert done.value.code == 0
    return yaml.safe_load(capsys.readouterr().out)


# ---------------------------------------------------------------------------- our options and Lightning's
def test_plugin_and_max_steps_win_wherever_they_stand(capsys, tmp_path):
    """--plugin before a --config that sets data.backbone still picks the backbone; Lightning's spelling of the
    step count is ours."""
    assert _print_config(capsys, ["--plugin", "tiny_test", "--config", FIT])["data"]["backbone"] == "tiny_test"
    assert _print_config(capsys, ["--plugin=tiny_test", "--config", FIT])["data"]["backbone"] == "tiny_test"
    later = tmp_path / "later.yaml"
    later.write_text("data:\n  backbone: dino_vits8\n")
    cfg = _print_config(capsys, ["--plugin", "tiny_test", "--config", FIT, "--config", str(later),
                                 "--trainer.max_steps", "7"])
    assert cfg["data"]["backbone"] == "tiny_test" and cfg["data"]["steps"] == 7
    assert _print_config(capsys, ["--config", SMOKE, "--trainer.max_steps=9"])["data"]["steps"] == 9
    lightning_style = tmp_path / "max_steps.yaml"
    lightning_style.write_text("trainer:\n  max_steps: 11\n")  # in a config file too
    assert _print_config(capsys, ["--config", SMOKE, "--config", str(lightning_style)])["data"]["steps"] == 11
    # ordinary flags keep LightningCLI's order: a later --config wins over an earlier flag
    assert _print_config(capsys, ["--data.steps", "5", "--config", SMOKE])["data"]["steps"] == 40


def test_fit_help_starts_with_our_options(capsys):
    with pytest.raises(SystemExit) as done:
        main(["fit", "--help"])
    assert done.value.code == 0
    head = "\n".join(capsys.readouterr().out.splitlines()[:12])
    assert head.startswith("usage: semcorr fit [--plugin NAME] [--run_dir DIR]")
    assert re.search(r"^  --plugin NAME +the feature backbone", head, re.M), head
    assert re.search(r"^  --run_dir DIR +the run folder", head, re.M), head


@pytest.mark.parametrize("args,expected", [
    (["--config", SMOKE, "--plugin", "no_such_backbone"],
     r"unknown backbone 'no_such_backbone'.*Available: .*dinov2_vits14"),
    (["--config", SMOKE, "--plugin", "tiny_test"],
     r"--plugin tiny_test: .*smoke\.yaml trains on synthetic pairs.*uses no backbone"),
    (["--config", FIT], r"nothing to train on.*--data\.demos.*`semcorr make-demos mug-pour --out demos/`"),
    (["--config", FIT, "--data.demos", "[no/such/demo]"], r"data\.demos: no/such/demo is not a folder"),
    (["--config", SMOKE, "--data.steps", "0"], r"steps must be > 0, got 0"),
    (["--config", SMOKE, "--data.steps", "many"], r"--data\.steps: expected int, got many"),
    (["--config", SMOKE, "--data.stepz", "3"], r"unrecognized arguments: --data\.stepz 3"),
    (["--config", SMOKE, "--model.model", "semcor"], r"unknown model 'semcor'.*Did you mean: semcorr"),
    (["--config", SMOKE, "--ckpt_path", "no/such.ckpt"], r"--ckpt_path no/such\.ckpt: no such file"),
])
def test_input_errors_are_one_line_before_anything_is_written(args, expected, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["fit", *args, "--run_dir", str(run)]) == 2
    out, err = capsys.readouterr()
    assert err.startswith("semcorr fit: ") and err.count("\n") == 1, err
    assert re.search(expected, err), err
    assert "usage:" not in out + err and "Traceback" not in err
    assert not run.exists(), "a refused command created its run folder"


def test_validate_needs_a_checkpoint_to_name(tmp_path, capsys):
    assert main(["validate", "--config", SMOKE, "--ckpt_path", "last", "--run_dir", str(tmp_path / "v")]) == 2
    assert "--ckpt_path last names this run's own checkpoint" in capsys.readouterr().err


# ---------------------------------------------------------------------------- run folders
def _holder(run_dir: Path) -> subprocess.Popen:
    code = ("import sys, time; from semcorr.run_folder import RunFolder; "
            f"f = RunFolder({str(run_dir)!r}, 'semcorr fit', ['--config', 'x.yaml']); f.acquire('h1'); "
            "print('locked', flush=True); time.sleep(120)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_run_folder_lock_names_its_owner_and_a_dead_owner_is_replaced(tmp_path):
    from semcorr.errors import RunFolderError
    from semcorr.run_folder import RunFolder

    run = tmp_path / "run"
    holder = _holder(run)
    try:
        with pytest.raises(RunFolderError, match=rf"in use by pid {holder.pid} on host .*semcorr fit --config x\.yaml"):
            RunFolder(run, "semcorr fit", []).acquire("h1")
    finally:
        holder.kill()
        holder.wait()
    assert (run / "run.lock").exists()  # killed: its lock file stays, held by no one
    other = RunFolder(run, "semcorr validate", [])
    with pytest.raises(RunFolderError, match="holds another run"):  # the dead run's record still names it
        other.acquire("h2")
    assert not other.acquired
    same = RunFolder(run, "semcorr fit", ["--config", "x.yaml"])
    resume = same.acquire("h1")
    try:
        assert resume.checkpoint is None
        assert f"taking over the run folder {run} from pid {holder.pid}" in resume.note
        assert "no longer running" in resume.note and "starting it again" in resume.note
        assert json.loads((run / "run.lock").read_text())["pid"] == os.getpid()
        same.finish("finished")
    finally:
        same.release()
    assert not (run / "run.lock").exists()
    with pytest.raises(RunFolderError, match="already holds this run, finished"):
        RunFolder(run, "semcorr fit", []).acquire("h1")
    stray = tmp_path / "stray"
    (stray / "checkpoints").mkdir(parents=True)
    with pytest.raises(RunFolderError, match=r"holds files of another run \(checkpoints\)"):
        RunFolder(stray, "semcorr fit", []).acquire("h1")


def _env(home: Path | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_") and k not in ("MPLCONFIGDIR",
                                                                                          "SEMCORR_DEBUG")}
    env["PYTHONUNBUFFERED"] = "1"
    if home is not None:
        env["HOME"] = str(home)
        env.pop("XDG_CACHE_HOME", None)
        env.pop("XDG_CONFIG_HOME", None)
        env.pop("XDG_DATA_HOME", None)
    return env


def _semcorr(*args: str) -> list[str]:
    return [sys.executable, "-m", "semcorr.cli", *args]


@pytest.mark.slow
def test_smoke_fit_into_a_log_file_then_validate_elsewhere(tmp_path):
    """A fit whose stdout is a file: progress lines, none of the three noisy messages, one final line; W&B
    named, grouped, tagged, the nested config readable offline; nothing written under HOME but
    ~/.cache/semcorr. Then validate from the run's saved config into another folder."""
    home, run = tmp_path / "home", tmp_path / "run"
    home.mkdir()
    log = tmp_path / "fit.log"
    with log.open("w") as out:
        done = subprocess.run(_semcorr("fit", "--config", SMOKE, "--data.steps", "20", "--data.val_transforms", "2",
                                       "--run_dir", str(run)), stdout=out, stderr=subprocess.PIPE, text=True,
                              env=_env(home), cwd=tmp_path, timeout=300)
    stdout = log.read_text()
    assert done.returncode == 0, done.stderr[-3000:]
    line = r"^step (\d+)/20 \(\d+%\)  loss [\d.]+  \d:\d\d:\d\d elapsed  .*  ETA \d:\d\d:\d\d$"
    steps = [int(m) for m in re.findall(line, stdout, re.M)]
    assert steps == list(range(1, 21)), stdout
    last = stdout.strip().splitlines()[-1]
    assert last.startswith("semcorr fit: done, 20 steps in ") and \
        last.endswith(f"; checkpoint {run / 'checkpoints' / 'last.ckpt'}; run folder {run}"), last
    both = stdout + done.stderr
    for noise in ("not recommended to provide both", "💡 Tip", "git root", "anonymous setting"):
        assert noise not in both, noise
    written = [p.relative_to(home).as_posix() for p in home.rglob("*")]
    leftovers = sorted(p for p in written if p != ".cache" and not p.startswith(".cache/semcorr"))
    assert leftovers == [], leftovers

    from semcorr.wandb_run import read_offline_run

    wb = read_offline_run(run)
    assert re.fullmatch(r"fit-semcorr-no-backbone-\d{8}-\d{6}", wb["name"]) and wb["group"] == "run"
    assert wb["tags"] == ["fit", "semcorr", "no-backbone", "region"]
    assert wb["config"]["trainer"]["max_steps"] == 20 and wb["config"]["data"]["steps"] == 20
    assert wb["config"]["model"]["model"] == "semcorr" and wb["config"]["model"]["backbone"] is None  # nested
    assert wb["config"]["trainer"]["default_root_dir"] == str(run)
    record = json.loads((run / "run.json").read_text())
    assert record["status"] == "finished" and record["step"] == 20 and not (run / "run.lock").exists()
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["last.ckpt"]  # no temporary file left

    saved = (run / "config.yaml").read_bytes()
    assert yaml.safe_load(saved)["trainer"]["logger"]["init_args"]["name"] is None  # a later run names its own
    new, last_ckpt = tmp_path / "validate", str(run / "checkpoints" / "last.ckpt")
    assert main(["validate", "--config", str(run / "config.yaml"), "--ckpt_path", last_ckpt,
                 "--trainer.logger", "false", "--run_dir", str(new)]) == 0
    assert (run / "config.yaml").read_bytes() == saved, "validate rewrote the training run's config.yaml"
    assert yaml.safe_load((new / "config.yaml").read_text())["trainer"]["default_root_dir"] == str(new)
    assert main(["test", "--config", str(run / "config.yaml"), "--ckpt_path", last_ckpt,
                 "--trainer.logger", "false", "--run_dir", str(tmp_path / "test")]) == 0
    assert main(["validate", "--config", str(run / "config.yaml"), "--trainer.logger", "false",
                 "--run_dir", str(run)]) == 2  # into the training run's folder: refused
    assert (run / "config.yaml").read_bytes() == saved


# ---------------------------------------------------------------------------- signals, resume, progress
class _Lines:
    """The lines a process writes to a pipe, read on a thread."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self._queue.put(line)
        self._queue.put(None)

    def wait_for(self, pattern: str, timeout: float = 180.0) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                break
            self.lines.append(line)
            if m := re.search(pattern, line):
                return m
        raise AssertionError(f"no line matching {pattern!r} in:\n{''.join(self.lines)}")

    def rest(self) -> str:
        while (line := self._queue.get(timeout=60)) is not None:
            self.lines.append(line)
        return "".join(self.lines)


def _step(ckpt: Path) -> int:
    import torch

    return int(torch.load(ckpt, map_location="cpu", weights_only=True)["global_step"])


@pytest.mark.slow
def test_signals_stop_with_a_checkpoint_and_the_same_command_resumes(tmp_path, capsys):
    """SIGTERM, then SIGINT, stop a fit at a batch boundary with checkpoints/last.ckpt of that step; the same
    command into the same --run_dir resumes from it (while a run holds the folder, a second is refused), and
    the resumed training ends where an uninterrupted one does. The last run has a terminal: a progress bar."""
    # 200 steps of ~50 ms: the signals land well before the end even on a loaded machine
    run, n = tmp_path / "run", 200
    args = ["fit", "--config", SMOKE, "--data.steps", str(n), *TINY, "--checkpoint.every_n_steps", "5",
            "--trainer.logger", "false", "--run_dir", str(run)]
    ckpt = run / "checkpoints" / "last.ckpt"

    first = subprocess.Popen(_semcorr(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
                             cwd=tmp_path)
    try:
        _Lines(first.stdout).wait_for(rf"^step (\d+)/{n}")
        assert main(args) == 2  # the folder is in use
        assert f"in use by pid {first.pid} on host " in capsys.readouterr().err
        first.send_signal(signal.SIGTERM)
        err = first.communicate(timeout=120)[1]
    finally:
        first.kill()
    assert first.returncode == 143, err[-3000:]
    stop = re.search(rf"semcorr fit: stopped by SIGTERM at step (\d+); checkpoint {re.escape(str(ckpt))}; to resume, "
                     r"run the same command again$", err, re.M)
    assert stop, err[-3000:]
    k1 = int(stop[1])
    assert 0 < k1 < n and _step(ckpt) == k1
    assert json.loads((run / "run.json").read_text())["status"] == "interrupted"

    # SIGINT as at a terminal, even where this test was started with SIGINT ignored (`nohup … &`)
    second = subprocess.Popen(_semcorr(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
                              cwd=tmp_path, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        lines = _Lines(second.stdout)
        while int(lines.wait_for(rf"^step (\d+)/{n}")[1]) < k1 + 2:  # a step or more after the resume
            pass
        second.send_signal(signal.SIGINT)
        err = second.communicate(timeout=120)[1]
    finally:
        second.kill()
    assert second.returncode == 130, err[-3000:]
    assert f"semcorr fit: resuming {run} from step {k1} of {n} ({ckpt})" in err
    stop = re.search(r"semcorr fit: stopped by SIGINT at step (\d+); checkpoint", err)
    assert stop, err[-3000:]
    k2 = int(stop[1])
    assert k1 < k2 < n and _step(ckpt) == k2
    assert "resuming from a checkpoint that ended before the epoch ended" not in err

    master, slave = pty.openpty()
    third = subprocess.Popen(_semcorr(*args), stdout=slave, stderr=subprocess.PIPE, env={**_env(), "TERM": "xterm"},
                             cwd=tmp_path)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    err = third.communicate(timeout=120)[1].decode()
    tty = b"".join(chunks).decode(errors="replace")
    assert third.returncode == 0, err[-3000:]
    assert f"semcorr fit: resuming {run} from step {k2} of {n}" in err
    assert "━" in tty and not re.search(rf"^step \d+/{n} \(", tty, re.M), tty[-2000:]
    assert f"semcorr fit: done, {n} steps in " in tty and _step(ckpt) == n

    # the same training without interruptions ends with the same weights (in a process of its own, as the
    # interrupted ones: this one's thread count and other state may differ)
    import torch

    whole = tmp_path / "whole"
    straight_run = subprocess.run(_semcorr(*args[:-1], str(whole)), capture_output=True, text=True, env=_env(),
                                  cwd=tmp_path, timeout=300)
    assert straight_run.returncode == 0, straight_run.stderr[-3000:]
    resumed = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
    straight = torch.load(whole / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)["state_dict"]
    for name, value in straight.items():
        torch.testing.assert_close(resumed[name], value, rtol=1e-5, atol=1e-6,
                                   msg=lambda m, name=name: f"{name} (stopped at steps {k1} and {k2}): {m}")


# ---------------------------------------------------------------------------- --plugin on demonstrations
@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    from semcorr.perception.io import save_demonstration
    from semcorr.sim import DemoConfig, generate_mugs, make_pour_demo

    root = tmp_path_factory.mktemp("fit_demo")
    mugs = generate_mugs("train", 2, cache_dir=root / "assets")
    save_demonstration(make_pour_demo(mugs[0], mugs[1], seed=0, config=DemoConfig(render_trajectory=False)),
                       root / "demo")
    return root / "demo"


@pytest.mark.slow
def test_plugin_before_the_config_is_what_the_run_trains_and_saves(demo_dir, tmp_path):
    from semcorr.model.module import CrossPoseModule

    run = tmp_path / "run"
    assert main(["fit", "--plugin", "tiny_test", "--config", FIT, "--data.demos", f"[{demo_dir}]", "--data.steps", "2",
                 *TINY, "--data.feature_cache_dir", str(tmp_path / "features"), "--trainer.logger", "false",
                 "--run_dir", str(run)]) == 0
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["data"]["backbone"] == "tiny_test"
    module = CrossPoseModule.load_from_checkpoint(run / "checkpoints" / "last.ckpt", map_location="cpu")
    assert module.hparams.backbone == "tiny_test" and module.feature_dim == 16
