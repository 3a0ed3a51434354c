"""Running ``semcorr bench TASK``: every (method, shots, seed) in turn or in ``--jobs`` worker processes, each
record written atomically and found again by its run key (resumable; a checkpoint reused when only test-time
settings change), SIGTERM / SIGINT stopping the run and its workers, then ``results.json`` and the report."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from semcorr.bench.config import BenchConfig, key_hash, train_indices, user_parts_warnings
from semcorr.bench.methods import METHODS
from semcorr.bench.report import by_object, diagnostics, summarise, write_report
from semcorr.bench.run import load_checkpoint, oracle_success, progress_display, run_one
from semcorr.bench.workspace import Workspace
from semcorr.errors import CheckpointError, InputError, SemcorrError
from semcorr.paths import atomic_write_text


def _record_path(out: Path, method: str, shots: int, seed: int) -> Path:
    return out / "runs" / method / f"shots{shots}" / f"seed{seed}.json"


def _warn(cfg: BenchConfig, message: str) -> None:
    print(f"semcorr bench {cfg.task}: warning: {message}", file=sys.stderr, flush=True)


def read_record(cfg: BenchConfig, path: Path) -> dict[str, Any] | None:
    """The run record at ``path``; None when there is none, or (with a warning naming the file) when it cannot
    be read: that run is then computed again and the file replaced."""
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problem = f"not valid JSON ({exc})" if isinstance(exc, json.JSONDecodeError) else f"unreadable ({exc})"
    else:
        if isinstance(record, dict) and {"config_hash", "success"} <= set(record):
            return record
        problem = 'not a run record (no "config_hash" and "success")'
    _warn(cfg, f"{path}: {problem}; computing that run again (the file will be replaced)")
    return None


#: in a ``--jobs`` worker process: the parent's pid and the parent's stop flag (empty in the parent)
_WORKER: dict[str, Any] = {}


def _worker_init(parent_pid: int, stop_flag) -> None:
    """Initialiser of a ``--jobs`` worker: it dies with its parent (``PR_SET_PDEATHSIG`` on Linux, and a thread
    watching ``os.getppid()`` everywhere), exits at once on SIGTERM (Lightning calls that handler after its
    own, which only notes the signal), and leaves SIGINT to the parent, which stops the workers."""
    _WORKER.update(parent=parent_pid, stop=stop_flag)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: os._exit(128 + signum))
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent went before the line above took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="semcorr-bench-parent-watch", daemon=True).start()


def _still_wanted() -> bool:
    """False in a ``--jobs`` worker whose parent has stopped the run or is gone: it must not write a record."""
    if not _WORKER:
        return True
    return os.getppid() == _WORKER["parent"] and not _WORKER["stop"].is_set()


def _write_record(path: Path, record: dict[str, Any]) -> None:
    """Write a run record atomically (a temporary file renamed into place), and only while the run is still
    wanted: a worker whose parent has stopped or gone exits instead, writing nothing."""
    pending = atomic_write_text(path.with_name(f".{path.name}.pending"), json.dumps(record, indent=1))
    if not _still_wanted():
        pending.unlink(missing_ok=True)
        os._exit(128 + signal.SIGTERM)
    os.replace(pending, path)


def _reusable(previous: dict[str, Any] | None, train_key: dict[str, Any], run_dir: Path) -> dict[str, Any] | None:
    """``previous``, the finished record of an earlier configuration of this run, when its model was trained as
    ``train_key`` says and its checkpoint is still in ``run_dir`` (the record is written after the checkpoint,
    so the checkpoint is whole), else None."""
    if previous is None or not (run_dir / "model.ckpt").exists():
        return None
    config = previous.get("config") or {}
    same = all(config.get(k) == v for k, v in json.loads(json.dumps(train_key)).items())
    return previous if same and "train_seconds" in previous else None


def _run_and_save(ws: Workspace, method: str, shots: int, seed: int, progress,
                  previous: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one (method, shots, seed) and write its record atomically (what resuming reads). ``previous``: the
    record the run left under another configuration, whose checkpoint is reused when only test-time settings
    differ (trained again, with a warning, when it cannot be loaded)."""
    path = _record_path(ws.out, method, shots, seed)
    key = ws.cfg.run_key(method)
    run_dir = path.with_suffix("")
    trained = _reusable(previous, ws.cfg.train_key(method), run_dir)
    module = None
    if trained is not None:
        try:
            module = load_checkpoint(run_dir / "model.ckpt")
        except CheckpointError as exc:
            _warn(ws.cfg, f"{exc}; training {method} {shots}-shot seed {seed} again instead")
            trained = None
    if trained is None:  # the record of another configuration must not outlive its checkpoint, replaced now
        path.unlink(missing_ok=True)
    record = run_one(ws, method, shots, seed, progress, run_dir, trained, module)
    record.update(config_hash=key_hash(key), config=key, checkpoint_reused=trained is not None)
    _write_record(path, record)
    return record


def _warm(ws: Workspace, pending: list[tuple[int, int, str]]) -> None:
    """Build what parallel workers would otherwise race to write: assets (done by the Workspace), and the
    training demos' features (and those of their photometric copies) in the on-disk cache."""
    for seed, shots, method in pending:
        if METHODS[method].features:
            for i in train_indices(len(ws.train_pool), shots, seed):
                ws.roi(i)
                if ws.cfg.profile.feature_copies:
                    ws.pair(i, True, METHODS[method].objects)


def _run_job(cfg: BenchConfig, out: Path, seed: int, shots: int, method: str,
             previous: dict[str, Any] | None) -> dict[str, Any]:
    """Worker process of ``--jobs N``: its share of the CPU threads, its own workspace, no live display."""
    import torch
    from rich.progress import Progress

    from semcorr.timing import available_cores

    torch.set_num_threads(max(1, available_cores() // cfg.jobs))
    with Progress(disable=True) as quiet:
        return _run_and_save(Workspace(cfg, out), method, shots, seed, quiet, previous)


class BenchStopped(SemcorrError):
    """The run was stopped by a signal (SIGTERM, SIGINT); exit status 128 + the signal's number."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.exit_code = 128 + int(signum)


class _Stop(BaseException):
    """Raised in the main thread by SIGTERM / SIGINT during :func:`run_bench`. Not a ``KeyboardInterrupt``:
    Lightning answers that with ``sys.exit(1)``; this it re-raises."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _stop_on_signals():
    """For the block's duration (main thread only), SIGTERM and SIGINT raise :class:`_Stop`; a second signal
    while the first is handled is ignored, so stopping the workers is not cut short."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def handler(signum, frame):
        if not received:
            received.append(signum)
            raise _Stop(signum)

    saved = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, old in saved.items():
            signal.signal(sig, old)


#: seconds the stopped workers get to exit on SIGTERM before they are killed
STOP_GRACE_S = 3.0


def _stop_workers(pool, stop_flag, workers) -> None:
    """Stop a ``--jobs`` pool at once: raise the stop flag (no worker writes a record after it), cancel what has
    not started, SIGTERM the workers, wait up to :data:`STOP_GRACE_S`, SIGKILL the rest."""
    stop_flag.set()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        with contextlib.suppress(OSError, ValueError):
            proc.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    for proc in workers:
        proc.join(max(0.0, deadline - time.monotonic()))
    for proc in workers:
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)


def _run_parallel(cfg: BenchConfig, out: Path, pending, previous, on_done) -> None:
    """The ``pending`` runs in ``cfg.jobs`` worker processes; ``on_done(job, record)`` as each finishes. On any
    exception (a run's error, SIGTERM / SIGINT as :class:`_Stop`) the workers are stopped before it propagates."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    stop_flag = ctx.Event()
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(cfg.jobs, mp_context=ctx, initializer=_worker_init,
                               initargs=(os.getpid(), stop_flag))
    try:
        futures = {pool.submit(_run_job, cfg, out, *job, previous.get(job)): job for job in pending}
        for future in as_completed(futures):
            on_done(futures[future], future.result())
    except BaseException:
        _stop_workers(pool, stop_flag, [p for p in multiprocessing.active_children() if p not in before])
        raise
    pool.shutdown(wait=True)


def run_bench(cfg: BenchConfig, out: Path) -> dict[str, Any]:
    """Run (or resume) the benchmark into ``out``; returns the ``results.json`` content. SIGTERM / SIGINT stop
    it (and its workers) with :class:`BenchStopped`, the finished runs' records kept."""
    with _stop_on_signals():
        return _run_bench(cfg, out)


def _run_bench(cfg: BenchConfig, out: Path) -> dict[str, Any]:
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    ws = Workspace(cfg, out)
    if max(cfg.shots) > len(ws.train_pool):
        raise InputError(f"--shots {max(cfg.shots)} is more than the {len(ws.train_pool)} training pairs of "
                         f"profile {cfg.profile_name!r}; use --shots up to {len(ws.train_pool)}")
    for line in user_parts_warnings(cfg):
        _warn(cfg, line)
    seeds = [0] if cfg.quick else list(range(cfg.seeds))
    jobs = [(s, k, m) for s in seeds for k in cfg.shots for m in cfg.methods]
    records: dict[tuple[int, int, str], dict[str, Any]] = {}
    previous: dict[tuple[int, int, str], dict[str, Any]] = {}  # records of another configuration
    for seed, shots, method in jobs:
        record = read_record(cfg, _record_path(out, method, shots, seed))
        if record is not None:
            same = record.get("config_hash") == key_hash(cfg.run_key(method))
            (records if same else previous)[(seed, shots, method)] = record
    pending = [j for j in jobs if j not in records]
    done, trained = len(records), 0
    try:
        with progress_display() as progress:
            bar = progress.add_task(f"{cfg.task} ({cfg.setting})", total=len(jobs), completed=done)

            def finished(job, record) -> None:
                nonlocal trained
                records[job] = record
                trained += 1
                progress.advance(bar)

            if cfg.jobs > 1 and len(pending) > 1:
                _warm(ws, pending)  # assets, demos and cached features once, before the workers share them
                progress.update(bar, description=f"{cfg.task}: {len(pending)} runs, {cfg.jobs} in parallel")
                _run_parallel(cfg, out, pending, previous, finished)
            else:
                for seed, shots, method in pending:
                    progress.update(bar, description=f"{cfg.task}: {method} {shots}-shot seed {seed}")
                    finished((seed, shots, method), _run_and_save(ws, method, shots, seed, progress,
                                                                   previous.get((seed, shots, method))))
            oracle = oracle_success(ws)
    except _Stop as stop:
        name = signal.Signals(stop.signum).name
        left = len(pending) - trained
        raise BenchStopped(f"stopped by {name}: {trained} of the {len(pending)} runs to do finished and kept their "
                           f"records under {out / 'runs'}, {left} stopped without writing one; run the same "
                           "command again to resume", stop.signum) from None
    reused = sum(bool(records[j].get("checkpoint_reused")) for j in pending)
    results: dict[str, dict[str, list[float]]] = {m: {str(k): [] for k in cfg.shots} for m in cfg.methods}
    for seed, shots, method in jobs:
        results[method][str(shots)].append(records[(seed, shots, method)]["success"])
    summary = {
        "task": cfg.task, "setting": cfg.setting, "backbone": cfg.profile.backbone,
        **({"feature_image": cfg.profile.feature_image} if cfg.profile.feature_image != "rgb" else {}),
        **({"feature_pca": cfg.profile.feature_pca} if cfg.profile.feature_pca else {}),
        **({"feature_copies": cfg.profile.feature_copies} if cfg.profile.feature_copies else {}),
        **({"feature_noise": cfg.profile.feature_noise} if cfg.profile.feature_noise else {}),
        **({"feature_dropout": cfg.profile.feature_dropout} if cfg.profile.feature_dropout else {}),
        "profile": cfg.profile_name,
        "quick": cfg.quick, "refine": cfg.refine, "refine_contact_radius": cfg.refine_contact_radius, "yaws": cfg.yaws, "max_points": cfg.max_points, "reestimate": {m: cfg.rounds(m) for m in cfg.methods}, "novel_roi": cfg.novel_roi,
        "test_objects": cfg.test_objects, "part_matcher": cfg.profile.part_matcher, "steps": cfg.profile.steps,
        "d_thres": cfg.d_thres, "yaw_frame": cfg.profile.yaw_frame, "training": cfg.training_settings(),
        "n_test_pairs": len(cfg.test_indices()), **({"task_config": config} if (config := cfg.task_key()) else {}),
        "methods": {m: {"shots": {k: summarise(v) for k, v in by_k.items()}} for m, by_k in results.items()},
        "diagnostics": {m: {str(k): diagnostics(ws.task, [records[(seed, k, m)] for seed in seeds])
                            for k in cfg.shots} for m in cfg.methods},
        "train_pairs": {str(k): [records[(seed, k, cfg.methods[0])]["train_pairs"] for seed in seeds]
                        for k in cfg.shots},
        "by_object": {"oracle": by_object(ws.test_pool, [{"test_pairs": cfg.test_indices(), **oracle}]),
                      **{m: {str(k): by_object(ws.test_pool, [records[(seed, k, m)] for seed in seeds]) for k in cfg.shots}
                         for m in cfg.methods}},
        "oracle": oracle, "runs": {"trained": trained - reused, "checkpoints_reused": reused, "resumed": done},
        "seconds": round(time.perf_counter() - t0, 1),
    }
    atomic_write_text(out / "results.json", json.dumps(summary, indent=2))
    write_report(cfg, out, summary)
    return summary
