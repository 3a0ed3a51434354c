"""Stopping ``semcorr bench … --jobs N``: real processes and signals. SIGTERM or SIGINT to the parent stops its
workers (one line, exit 128 + the signal); SIGKILL to the parent takes its workers down with it; no run record
is written once the parent has gone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SEMCORR = Path(sys.executable).with_name("semcorr")


def _proc_stat(pid: int) -> tuple[int, str, int] | None:
    """(ppid, state, start time) of a live process, None when it is gone (a zombie counts as gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()  # after "pid (comm) "
    state, ppid, start = fields[0], int(fields[1]), int(fields[19])
    return None if state in ("Z", "X") else (ppid, state, start)


def _descendants(pid: int) -> dict[int, int]:
    """Live descendants of ``pid``: pid → start time (so a reused pid is not mistaken for one of them)."""
    children: dict[int, list[int]] = {}
    starts: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (stat := _proc_stat(int(entry.name))) is not None:
            children.setdefault(stat[0], []).append(int(entry.name))
            starts[int(entry.name)] = stat[2]
    out, todo = {}, [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out[child] = starts[child]
            todo.append(child)
    return out


def _alive(procs: dict[int, int]) -> list[int]:
    return [pid for pid, start in procs.items() if (stat := _proc_stat(pid)) is not None and stat[2] == start]


def _records(out: Path) -> dict[str, int]:
    """Every file under the run records' folder that is not a training log: name → mtime."""
    runs = out / "runs"
    return {str(p.relative_to(runs)): p.stat().st_mtime_ns for p in runs.rglob("*")
            if p.is_file() and "wandb" not in p.parts and "lightning_logs" not in p.parts} if runs.exists() else {}


def _start_training(out: Path):
    """A smoke-profile ``semcorr bench mug-pour --jobs 2`` whose two runs train far longer than the test
    lasts; returns the process once both workers are training."""
    args = [str(SEMCORR), "bench", "mug-pour", "--profile", "smoke", "--shots", "1", "--seeds", "1",
            "--novel-roi", "oracle", "--methods", "semcorr-nosem,taxpose", "--steps", "1000000", "--jobs", "2",
            "--out", str(out)]
    with open(out.parent / "stderr.txt", "w") as err:  # a file, not a pipe: nothing blocks on a full buffer
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True)  # a signal meant for the test runner does not reach it
    training = [out / "runs" / m / "shots1" / "seed0" / "wandb" for m in ("semcorr-nosem", "taxpose")]
    deadline = time.monotonic() + 240
    while not all(p.exists() for p in training):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"the bench did not start training (exit {proc.poll()}): {_stderr(out)[-2000:]}")
        time.sleep(0.5)
    time.sleep(2.0)  # inside trainer.fit, where Lightning has its own SIGTERM handler
    return proc


def _stderr(out: Path) -> str:
    return (out.parent / "stderr.txt").read_text()


def _wait_gone(procs: dict[int, int], timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    while (left := _alive(procs)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def _cleanup(procs: dict[int, int]) -> None:
    for pid in _alive(procs):  # only what this test started
        os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_to_the_parent_stops_its_workers(tmp_path, sig):
    out = tmp_path / "bench"
    proc = _start_training(out)
    family = _descendants(proc.pid)
    try:
        assert len([p for p in family if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()]) == 2
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == 128 + sig
        err = _stderr(out)
        lines = [line for line in err.splitlines() if line.startswith("semcorr bench mug-pour:")]
        assert len(lines) == 1 and f"stopped by {sig.name}: 0 of the 2 runs" in lines[0]
        assert "run the same command again to resume" in lines[0] and "Traceback" not in err
        assert _wait_gone(family, 15) == []  # workers and their helpers (wandb) with them
        before = _records(out)
        assert not [name for name in before if name.endswith(".json")]
        time.sleep(3)
        assert _records(out) == before
    finally:
        proc.kill()
        _cleanup(family)


@pytest.mark.slow
def test_workers_die_with_a_killed_parent(tmp_path):
    """SIGKILL cannot be handled: the workers notice that their parent is gone (PR_SET_PDEATHSIG on Linux,
    a watching thread elsewhere) and die too, writing nothing."""
    out = tmp_path / "bench"
    proc = _start_training(out)
    family = _descendants(proc.pid)
    try:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert _wait_gone(family, 15) == []
        before = _records(out)
        assert not [name for name in before if name.endswith(".json")]
        time.sleep(3)
        assert _records(out) == before
    finally:
        _cleanup(family)
