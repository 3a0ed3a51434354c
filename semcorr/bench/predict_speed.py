"""Prediction-speed benchmark of ``semcorr predict``: seconds per stage, idle and beside a training job.

``semcorr bench predict-speed --out DIR``: for each variant (``--variants``) the bench times ``--repeats``
fresh ``semcorr predict`` processes on one novel Mug-Pour scene, after one untimed warm-up run (file caches):

* ``default``: the model ``semcorr demo`` trains (``configs/fit-cpu.yaml`` with ``--data.geometry_only true``:
  the regions of interaction, geometry only), predicted with the default ``semcorr predict`` flags (``affcorrs``
  regions, 8 test-time yaws, the re-estimation rounds, the collision-free refinement);
* ``whole``: the same trained on the whole objects (``--data.objects whole``: no part matcher, no re-estimation);
* ``layout``: the default with ``--model.yaw_frame layout`` (one forward pass instead of the 8 yaws).

Per stage it reports the median over the repeats of what each run wrote into its ``prediction.json``
(``timings_s``: start-up, imports, checks, model and backbone load, demonstration processing, part matching,
features, model passes, re-estimation, refinement, picture, writing; ``prediction stage``: what a robot waits
for once everything is loaded; ``total``: process start to written files), and the wall time of the whole
subprocess measured here. Every predict gets ``--threads N`` (default: the cores this process may use).

With ``--load`` (the default) the measurement is repeated while a concurrent load runs that the bench starts
itself: one process doing the real training step of the CPU profile (``CrossPoseModule``, 128 wide, 256 points
per object, batch 8, Adam, on random batches, with as many threads as cores), i.e. what a ``semcorr fit`` beside
the robot does. It is started just before a variant's measured runs and stopped right after (terminate, then
kill), in any case when the bench ends or is interrupted, and it stops itself after ``--load-limit-s`` seconds
or when the bench is gone. The table shows idle and loaded side by side, with loaded/idle.

The data and the checkpoints are made here, in ``--ckpt-dir`` (default ``DIR/models``): ``semcorr make-demos
mug-pour`` once, then one ``semcorr fit --config configs/fit-cpu.yaml --data.steps S`` per variant; a checkpoint
already there (a finished fit of that variant and ``S``) is reused. The speed does not depend on how long the
model was trained, but the count of re-estimation rounds can (a round stops early when a prediction leaves the
objects apart), so every run's rounds and model passes are recorded. The results (machine, settings, per variant
and condition the median stages, the raw repeats) go to ``DIR/predict_speed.json``, written atomically; the
default pipeline's total is under ``default_total_s``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import selectors
import shlex
import signal
import statistics
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from semcorr.errors import InputError, SemcorrError
from semcorr.paths import atomic_write_text, check_output_dir
from semcorr.timing import available_cores

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {"fit": [], "what": "regions of interaction, geometry only (semcorr demo, configs/fit-cpu.yaml)"},
    "whole": {"fit": ["--data.objects", "whole"], "what": "whole objects, geometry only (objects: whole)"},
    "layout": {"fit": ["--model.yaw_frame", "layout"], "what": "regions, geometry only, yaw_frame: layout"},
}
#: every fit of the bench: the model `semcorr demo` trains (geometry only; its backbone serves the part matcher)
FIT_FLAGS = ["--data.geometry_only", "true", "--trainer.logger", "false", "--trainer.enable_progress_bar", "false"]
FIT_CONFIG = "fit-cpu.yaml"
#: written into a variant's run folder once its fit has finished: what makes the checkpoint reusable
FIT_MARKER = "bench_fit.json"
RESULTS = "predict_speed.json"
#: the stages shown last, in this order (everything else in the order the runs wrote them)
LAST_STAGES = ("prediction stage", "total")
END_TO_END = "end to end (process wall)"
#: seconds to wait for a predict / fit / make-demos subprocess before giving up
SUBPROCESS_TIMEOUT_S = 3600
#: seconds the load gets to import torch and take its first step, and to exit once terminated
LOAD_READY_TIMEOUT_S = 180
LOAD_STOP_TIMEOUT_S = 10
#: cores of CPU used by other processes above which the idle runs are reported as not idle
BUSY_CORES = 0.2
LOAD_WHAT = "the CPU profile's training step (CrossPoseModule, 128 wide, 256 points, batch 8, Adam) on random batches"


class BenchError(SemcorrError):
    """A step of the bench (a predict, a fit, the load) failed: which, its command and the end of its stderr."""

    exit_code = 1


# ---------------------------------------------------------------------------------------------- the load
def load_worker(threads: int, limit_s: float, parent_pid: int) -> int:
    """The concurrent load: the CPU profile's real training step (forward, the paper's losses, backward, Adam) on
    random batches with ``threads`` torch threads, until SIGTERM/SIGINT, ``limit_s`` seconds, or the parent
    ``parent_pid`` is gone. Prints ``ready`` after the first step and, at the end, one JSON line (steps, seconds)."""
    stop = False

    def on_signal(signum: int, frame: Any) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    import torch

    from semcorr.bench.train_speed import _batch
    from semcorr.model.module import CrossPoseModule

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    module = CrossPoseModule(model="semcorr", model_kwargs={"emb_dim": 128, "ff_dim": 256}, feature_dim=0)
    module.train()
    opt = module.configure_optimizers()
    g = torch.Generator().manual_seed(0)
    batches = [_batch(8, 256, 0, g, torch.device("cpu")) for _ in range(4)]
    t0 = time.monotonic()
    steps = 0
    while not stop and time.monotonic() - t0 < limit_s and os.getppid() == parent_pid:
        losses, _, _ = module._step(batches[steps % len(batches)])
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        opt.step()
        steps += 1
        if steps == 1:
            print("ready", flush=True)
    seconds = time.monotonic() - t0
    reason = "signal" if stop else ("parent gone" if os.getppid() != parent_pid else "time limit")
    print(json.dumps({"steps": steps, "seconds": seconds, "stopped_by": reason}), flush=True)
    return 0


class Load:
    """The load process (:func:`load_worker`) as a context manager: started and ready on enter, stopped on exit."""

    def __init__(self, threads: int, limit_s: float, log_path: Path) -> None:
        self.threads, self.limit_s, self.log_path = threads, limit_s, log_path
        self.proc: subprocess.Popen | None = None
        self.info: dict[str, Any] = {}

    def __enter__(self) -> Load:
        code = ("import sys; from semcorr.bench.predict_speed import load_worker; "
                "sys.exit(load_worker(int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])))")
        cmd = [sys.executable, "-c", code, str(self.threads), str(self.limit_s), str(os.getpid())]
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log, stdin=subprocess.DEVNULL)
        self.info = {"pid": self.proc.pid, "threads": self.threads, "limit_s": self.limit_s,
                     "what": LOAD_WHAT}
        try:
            self._wait_ready()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_ready(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        deadline = time.monotonic() + LOAD_READY_TIMEOUT_S
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while time.monotonic() < deadline:
                if sel.select(timeout=1.0):
                    line = self.proc.stdout.readline()
                    if line.strip() == b"ready":
                        return
                    if not line:  # end of output: it exited
                        break
                if self.proc.poll() is not None:
                    break
        self._log.flush()
        raise BenchError(f"the load process did not start (exit {self.proc.poll()}, waited up to "
                         f"{LOAD_READY_TIMEOUT_S} s): {_tail(self.log_path)}")

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def __exit__(self, *exc: Any) -> None:
        proc = self.proc
        if proc is None:
            return
        self.info["alive_until_stopped"] = proc.poll() is None
        if proc.poll() is None:
            proc.terminate()
        try:
            out, _ = proc.communicate(timeout=LOAD_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            self.info["killed"] = True
        self.info["returncode"] = proc.returncode
        self._log.close()
        for line in (out or b"").decode(errors="replace").splitlines():
            if line.startswith("{"):
                try:
                    self.info.update(json.loads(line))
                except json.JSONDecodeError:
                    pass
        if self.info.get("seconds"):
            self.info["steps_per_s"] = self.info.get("steps", 0) / self.info["seconds"]
        self.proc = None


class CpuMeter:
    """How busy the machine's CPUs were, during a ``with`` block, with work the bench did not start: the busy
    CPU seconds of the whole machine (Linux ``/proc/stat``) less those of this process and of its finished
    children, per second of wall time (in cores; None where ``/proc/stat`` cannot be read). Near 0: the
    machine was idle but for the bench; the "idle" numbers are only idle when this is small."""

    def __enter__(self) -> CpuMeter:
        self.other_cores: float | None = None
        self._start = (time.perf_counter(), _machine_busy_s(), _own_cpu_s())
        return self

    def __exit__(self, *exc: Any) -> None:
        wall0, busy0, own0 = self._start
        wall, busy, own = time.perf_counter() - wall0, _machine_busy_s(), _own_cpu_s()
        if busy is not None and busy0 is not None and wall > 0:
            self.other_cores = max(0.0, (busy - busy0) - (own - own0)) / wall


def _machine_busy_s() -> float | None:
    """Busy CPU seconds of the whole machine since boot (user, nice, system, irq, softirq), or None."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        user, nice, system, _idle, _iowait, irq, softirq = (int(x) for x in fields[1:8])
        return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def _own_cpu_s() -> float:
    """CPU seconds of this process and of its children that have been waited for."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


# ---------------------------------------------------------------------------------------------- helpers
def _tail(path: Path | None, text: str | None = None, lines: int = 15) -> str:
    if text is None:
        try:
            text = Path(path).read_text(errors="replace") if path else ""
        except OSError:
            text = ""
    rest = [line for line in text.splitlines() if line.strip()][-lines:]
    return "\n".join(rest) if rest else "(no output)"


def _run(cmd: list[str], what: str, log: Path, env: dict[str, str] | None = None) -> float:
    """Run ``cmd`` (stdout and stderr to ``log``); its wall seconds. A non-zero exit is a :class:`BenchError`
    with the end of its output."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as fh:
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                  timeout=SUBPROCESS_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise BenchError(f"{what} ran past {SUBPROCESS_TIMEOUT_S} s and was stopped: {shlex.join(cmd)}") from None
        seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise BenchError(f"{what} failed (exit {proc.returncode}): {shlex.join(cmd)}\n"
                         f"--- last lines of its output ({log}) ---\n{_tail(log)}")
    return seconds


def fit_config() -> Path | None:
    """``configs/fit-cpu.yaml`` of the repository semcorr is installed from (None when it is not there)."""
    import semcorr

    path = Path(semcorr.__file__).resolve().parents[1] / "configs" / FIT_CONFIG
    return path if path.is_file() else None


def run_dir(ckpt_dir: Path, variant: str, steps: int) -> Path:
    return ckpt_dir / f"{variant}-steps{steps}"


def reusable_checkpoint(ckpt_dir: Path, variant: str, steps: int) -> Path | None:
    """The checkpoint of a finished fit of ``variant`` with ``steps`` in ``ckpt_dir`` (None when there is none)."""
    folder = run_dir(ckpt_dir, variant, steps)
    ckpt = folder / "checkpoints" / "last.ckpt"
    return ckpt if (folder / FIT_MARKER).is_file() and ckpt.is_file() else None


def _median(values: list[float]) -> float | None:
    return float(statistics.median(values)) if values else None


def stage_order(runs: list[dict[str, Any]]) -> list[str]:
    """Every stage name found in the runs' ``timings_s``, in the order found, ``prediction stage`` and ``total``
    last."""
    seen: dict[str, None] = {}
    for run in runs:
        for key in run.get("timings_s") or {}:
            seen.setdefault(key, None)
    return [k for k in seen if k not in LAST_STAGES] + [k for k in LAST_STAGES if k in seen]


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median per stage and of the process wall over ``runs`` (a stage absent from some runs: over the others)."""
    stages = {k: _median([r["timings_s"][k] for r in runs if k in (r.get("timings_s") or {})])
              for k in stage_order(runs)}
    passes = [r["model_passes_s"] for r in runs if isinstance(r.get("model_passes_s"), list)]
    out: dict[str, Any] = {
        "stages_s": stages,
        "end_to_end_s": _median([r["end_to_end_s"] for r in runs]),
        "reestimation_rounds": _median([r["reestimation_rounds"] for r in runs if r.get("reestimation_rounds") is not None]),
        "repeats": runs,
    }
    if passes:
        out["model_passes"] = {"count": _median([len(p) for p in passes]),
                               "median_pass_s": _median([s for p in passes for s in p])}
    out["total_s"] = stages.get("total")
    out["total_from"] = "prediction.json timings_s" if "total" in stages else "process wall (no timings_s.total)"
    if out["total_s"] is None:
        out["total_s"] = out["end_to_end_s"]
    out["prediction_stage_s"] = stages.get("prediction stage")
    return out


# ---------------------------------------------------------------------------------------------- the bench
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="semcorr bench predict-speed", description=__doc__.split("\n\n")[0],
        epilog="The models are trained here (--steps, default 200): the speed of predict does not depend on how "
               "long a model was trained, but the count of re-estimation rounds can (a round stops early when a "
               "prediction leaves the objects apart); each run's rounds are recorded.")
    parser.add_argument("--out", default="runs/predict-speed", metavar="DIR",
                        help=f"output folder: {RESULTS}, the predictions and logs (default runs/predict-speed)")
    parser.add_argument("--ckpt-dir", default=None, metavar="DIR",
                        help="where the demonstration and the checkpoints are made and reused (default DIR/models)")
    parser.add_argument("--steps", type=int, default=200, metavar="S",
                        help="training steps of each variant's model (default 200; speed does not depend on it, the "
                             "re-estimation rounds' count can)")
    parser.add_argument("--repeats", type=int, default=3, metavar="R",
                        help="timed predict processes per variant and condition; the median is reported (default 3)")
    parser.add_argument("--warmup", type=int, default=1, metavar="W",
                        help="untimed predict runs per variant first (file caches; default 1)")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="`semcorr predict --threads N` (default: the cores this process may use, "
                             f"{available_cores()} here); the load uses as many threads as cores")
    parser.add_argument("--load", action=argparse.BooleanOptionalAction, default=True,
                        help="also measure beside a concurrent training load the bench starts and stops (default on)")
    parser.add_argument("--load-limit-s", type=float, default=600.0, metavar="SEC",
                        help="the load stops itself after this many seconds per variant, whatever happens (default "
                             "600); a variant whose loaded runs outlast it is an error")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), metavar="V",
                        help=f"which models: {', '.join(VARIANTS)} (default all)")
    parser.add_argument("--max-points", type=int, default=None, metavar="N",
                        help="`semcorr predict --max-points N` in every run (default: all points)")
    return parser


def _check_args(ns: argparse.Namespace) -> None:
    unknown = [v for v in ns.variants if v not in VARIANTS]
    if unknown:
        raise InputError(f"--variants {' '.join(unknown)}: unknown variant; choose from {', '.join(VARIANTS)}")
    if len(set(ns.variants)) != len(ns.variants):
        raise InputError(f"--variants {' '.join(ns.variants)}: a variant is given twice; give each once")
    for flag, value, least in (("--repeats", ns.repeats, 1), ("--steps", ns.steps, 1), ("--warmup", ns.warmup, 0)):
        if value < least:
            raise InputError(f"{flag} {value}: must be an integer >= {least}")
    if ns.threads is not None and ns.threads < 1:
        raise InputError(f"--threads {ns.threads}: must be an integer >= 1 (default: the {available_cores()} cores "
                         "this process may use)")
    if ns.max_points is not None and ns.max_points < 1:
        raise InputError(f"--max-points {ns.max_points}: must be an integer >= 1 (or leave it out for all points)")
    if not ns.load_limit_s > 0:
        raise InputError(f"--load-limit-s {ns.load_limit_s}: must be > 0 seconds")
    check_output_dir(ns.out, "--out")
    check_output_dir(Path(ns.ckpt_dir) if ns.ckpt_dir else Path(ns.out) / "models", "--ckpt-dir")


def main(argv: list[str] | None = None) -> int:
    """``semcorr bench predict-speed``; raises :class:`InputError` for bad flags before any work."""
    ns = _parser().parse_args(argv)
    _check_args(ns)
    out = Path(ns.out)
    ckpt_dir = Path(ns.ckpt_dir) if ns.ckpt_dir else out / "models"
    threads = ns.threads or available_cores()
    to_fit = [v for v in ns.variants if reusable_checkpoint(ckpt_dir, v, ns.steps) is None]
    config = fit_config()
    if to_fit and config is None:
        raise InputError(f"configs/{FIT_CONFIG} not found beside the installed semcorr package (it is not installed "
                         f"from its repository), so the {', '.join(to_fit)} model(s) cannot be trained here; run the "
                         f"bench from a repository checkout, or give --ckpt-dir with finished fits "
                         f"(DIR/<variant>-steps{ns.steps}/{FIT_MARKER})")

    previous = signal.getsignal(signal.SIGTERM)

    def on_term(signum: int, frame: Any) -> None:  # a terminated bench stops its load and subprocesses too
        raise KeyboardInterrupt

    in_main_thread = _in_main_thread()
    if in_main_thread:
        signal.signal(signal.SIGTERM, on_term)
    try:
        return _bench(ns, out, ckpt_dir, threads, config)
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _say(text: str) -> None:
    print(text, flush=True)


def _prepare(ns: argparse.Namespace, ckpt_dir: Path, config: Path | None, logs: Path) -> dict[str, Any]:
    """The demonstration, the scene and one checkpoint per variant (made, or reused); what was done."""
    py = [sys.executable, "-m", "semcorr.cli"]
    data = ckpt_dir / "demos"
    prepared: dict[str, Any] = {"demos": str(data), "checkpoints": {}}
    if (data / "make_demos.json").is_file() and (data / "demo_000").is_dir() and (data / "scene_000").is_dir():
        _say(f"reusing the demonstration and scene in {data}")
        prepared["demos_made_s"] = None
    else:
        _say(f"making the demonstration and a novel scene: semcorr make-demos mug-pour --out {data}")
        cmd = [*py, "make-demos", "mug-pour", "--out", str(data), "--scenes", "1", "--overwrite"]
        prepared["demos_made_s"] = round(_run(cmd, "semcorr make-demos", logs / "make_demos.log"), 2)
    for variant in ns.variants:
        ckpt = reusable_checkpoint(ckpt_dir, variant, ns.steps)
        folder = run_dir(ckpt_dir, variant, ns.steps)
        entry: dict[str, Any] = {"run_dir": str(folder), "what": VARIANTS[variant]["what"]}
        if ckpt is not None:
            marker = json.loads((folder / FIT_MARKER).read_text())
            _say(f"{variant}: reusing the checkpoint {ckpt} ({ns.steps} steps, trained in "
                 f"{marker.get('seconds', '?')} s earlier; no fit)")
            entry.update(reused=True, fit_s=None, command=marker.get("command"))
        else:
            assert config is not None
            cmd = [*py, "fit", "--config", str(config), "--data.demos", f"[{data / 'demo_000'}]",
                   "--data.steps", str(ns.steps), *FIT_FLAGS, *VARIANTS[variant]["fit"], "--run_dir", str(folder)]
            shown = "semcorr " + shlex.join(cmd[3:])
            _say(f"{variant}: training {ns.steps} steps ({VARIANTS[variant]['what']}): {shown}")
            seconds = _run(cmd, f"semcorr fit of the {variant} model", logs / f"fit_{variant}.log")
            ckpt = folder / "checkpoints" / "last.ckpt"
            if not ckpt.is_file():
                raise BenchError(f"semcorr fit of the {variant} model wrote no {ckpt}: {_tail(logs / f'fit_{variant}.log')}")
            marker = {"variant": variant, "steps": ns.steps, "command": shown, "seconds": round(seconds, 1)}
            atomic_write_text(folder / FIT_MARKER, json.dumps(marker, indent=1))
            entry.update(reused=False, fit_s=round(seconds, 1), command=shown)
        entry["ckpt"] = str(ckpt)
        prepared["checkpoints"][variant] = entry
    return prepared


def _predict_once(ckpt: Path, demo: Path, scene: Path, out: Path, threads: int, extra: list[str],
                  what: str, log: Path) -> dict[str, Any]:
    """One fresh ``semcorr predict`` process; its wall seconds and what its ``prediction.json`` says of time."""
    cmd = [sys.executable, "-m", "semcorr.cli", "predict", "--ckpt", str(ckpt), "--demo", str(demo),
           "--scene", str(scene), "--out", str(out), "--threads", str(threads), *extra]
    seconds = _run(cmd, f"semcorr predict ({what})", log)
    path = out / scene.name / "prediction.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BenchError(f"semcorr predict ({what}) exited 0 but {path} cannot be read: {exc}") from exc
    rounds = record.get("reestimation")
    return {"end_to_end_s": seconds, "timings_s": record.get("timings_s") or {},
            "model_passes_s": record.get("model_passes_s"), "threads": record.get("threads"),
            "device": record.get("device"), "reestimation_rounds": len(rounds) if isinstance(rounds, list) else None,
            "regions": (record.get("regions") or {}).get("source"), "out": str(out)}


def _measure(variant: str, condition: str, ckpt: Path, demo: Path, scene: Path, root: Path, ns: argparse.Namespace,
             threads: int, extra: list[str], load: Load | None = None) -> list[dict[str, Any]]:
    runs = []
    for i in range(ns.repeats):
        what = f"{variant}, {condition}, repeat {i + 1}/{ns.repeats}"
        run = _predict_once(ckpt, demo, scene, root / variant / condition / f"r{i}", threads, extra, what,
                            root / variant / condition / f"r{i}.log")
        if load is not None and not load.alive():
            raise BenchError(f"the load process ended during the {variant} loaded runs (after --load-limit-s "
                             f"{ns.load_limit_s} s, or it failed: {_tail(load.log_path)}); give a larger --load-limit-s")
        run["repeat"] = i
        runs.append(run)
        total = run["timings_s"].get("total")
        _say(f"  {what}: {run['end_to_end_s']:.1f} s end to end" + (f", total {total:.1f} s" if total else ""))
    return runs


def _bench(ns: argparse.Namespace, out: Path, ckpt_dir: Path, threads: int, config: Path | None) -> int:
    from rich.console import Console

    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    extra = [] if ns.max_points is None else ["--max-points", str(ns.max_points)]
    cores = available_cores()
    machine = {
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(), "cpu_count": os.cpu_count(), "available_cores": cores,
        "torch": metadata.version("torch"), "threads": threads,
        "threads_via": "semcorr predict --threads",
        "load_average_1min_at_start": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    settings = {"variants": ns.variants, "steps": ns.steps, "repeats": ns.repeats, "warmup": ns.warmup,
                "threads": threads, "max_points": ns.max_points, "load": ns.load, "load_limit_s": ns.load_limit_s,
                "ckpt_dir": str(ckpt_dir),
                "note": "the speed of predict does not depend on the training steps, but the count of re-estimation "
                        "rounds can (a round stops early when a prediction leaves the objects apart); see "
                        "reestimation_rounds"}
    report: dict[str, Any] = {"format": "semcorr.predict_speed/1", "complete": False, "machine": machine,
                              "settings": settings, "variants": {}}
    t_start = time.perf_counter()
    prepared = _prepare(ns, ckpt_dir, config, logs)
    report["prepared"] = prepared
    demo, scene = Path(prepared["demos"]) / "demo_000", Path(prepared["demos"]) / "scene_000"
    predictions = out / "predictions"
    conditions = ["idle", "loaded"] if ns.load else ["idle"]
    for variant in ns.variants:
        ckpt = Path(prepared["checkpoints"][variant]["ckpt"])
        for w in range(ns.warmup):
            _predict_once(ckpt, demo, scene, predictions / variant / f"warmup{w}", threads, extra,
                          f"{variant}, warm-up", predictions / variant / f"warmup{w}.log")
        _say(f"{variant}: {ns.warmup} warm-up run(s) done; timing {ns.repeats} run(s) per condition")
        entry: dict[str, Any] = {"what": VARIANTS[variant]["what"], "ckpt": str(ckpt)}
        load_avg = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        with CpuMeter() as idle_meter:
            runs = _measure(variant, "idle", ckpt, demo, scene, predictions, ns, threads, extra)
        entry["idle"] = summarise(runs)
        entry["idle"]["load_average_1min_before"] = load_avg
        entry["idle"]["other_processes_cores"] = idle_meter.other_cores
        if ns.load:
            with CpuMeter() as loaded_meter:
                with Load(cores, ns.load_limit_s, logs / f"load_{variant}.log") as load:
                    runs = _measure(variant, "loaded", ckpt, demo, scene, predictions, ns, threads, extra,
                                    load)
            entry["loaded"] = summarise(runs)
            entry["loaded"]["other_processes_cores"] = loaded_meter.other_cores
            entry["loaded"]["load"] = load.info
            entry["ratio_loaded_over_idle"] = {
                key: _ratio(entry["loaded"][field], entry["idle"][field])
                for key, field in (("total", "total_s"), ("prediction stage", "prediction_stage_s"),
                                   ("end_to_end", "end_to_end_s"))}
        report["variants"][variant] = entry
        _summary_keys(report)
        atomic_write_text(out / RESULTS, json.dumps(report, indent=2))  # after each variant: a partial result
    report["complete"] = True
    report["seconds"] = round(time.perf_counter() - t_start, 1)
    _summary_keys(report)
    atomic_write_text(out / RESULTS, json.dumps(report, indent=2))
    console = Console() if sys.stdout.isatty() else Console(width=110)  # a pipe or a log: no 80-column squeeze
    console.print(_table(report, conditions))
    _say(f"machine: {machine['processor']}, {cores} of {machine['cpu_count']} cores available, torch "
         f"{machine['torch']}, predict threads {threads} ({machine['threads_via']})")
    if ns.load:
        _say(f"load: one process, {LOAD_WHAT}, {cores} threads, started before and stopped after each variant's "
             "loaded runs")
    _say(settings["note"])
    busy = {v: e["idle"].get("other_processes_cores") for v, e in report["variants"].items()}
    busy = {v: c for v, c in busy.items() if c is not None and c > BUSY_CORES}
    if busy:
        _say("warning: the machine was not idle during the idle runs: processes the bench did not start used "
             + ", ".join(f"{c:.2f} cores ({v})" for v, c in busy.items())
             + " on average; those numbers are higher than on an idle machine")
    if not any(report["variants"][v]["idle"]["stages_s"] for v in ns.variants):
        _say("note: prediction.json has no timings_s (this semcorr predict does not time its stages): only the "
             "process wall is measured, and 'total' is that wall")
    _say(f"wrote {out / RESULTS} ({report['seconds']:.0f} s)")
    return 0


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def _summary_keys(report: dict[str, Any]) -> None:
    """Top-level ``<variant>_total_s`` / ``<variant>_prediction_stage_s`` / ``<variant>_end_to_end_s``:
    {"idle": …, "loaded": …, "loaded_over_idle": …}."""
    for variant, entry in report["variants"].items():
        for name, field in (("total", "total_s"), ("prediction_stage", "prediction_stage_s"),
                            ("end_to_end", "end_to_end_s")):
            values = {cond: entry[cond][field] for cond in ("idle", "loaded") if cond in entry}
            if "loaded" in values:
                values["loaded_over_idle"] = _ratio(values["loaded"], values["idle"])
            report[f"{variant}_{name}_s"] = values


def _fmt(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _table(report: dict[str, Any], conditions: list[str]) -> Any:
    from rich.table import Table

    s, m = report["settings"], report["machine"]
    table = Table(title=f"semcorr predict speed: seconds, median of {s['repeats']} fresh processes, "
                        f"{s['threads']} threads, {m['available_cores']} cores (models trained {s['steps']} steps)")
    table.add_column("variant")
    table.add_column("stage")
    for cond in conditions:
        table.add_column(f"{cond} s", justify="right")
    if "loaded" in conditions:
        table.add_column("loaded/idle", justify="right")
    for variant, entry in report["variants"].items():
        runs = [r for cond in conditions for r in entry[cond]["repeats"]]
        rows = [(k, {c: entry[c]["stages_s"].get(k) for c in conditions}) for k in stage_order(runs)]
        rows.append((END_TO_END, {c: entry[c]["end_to_end_s"] for c in conditions}))
        for i, (stage, values) in enumerate(rows):
            cells = [_fmt(values[c]) for c in conditions]
            if "loaded" in conditions:
                ratio = _ratio(values["loaded"], values["idle"]) if (values["idle"] or 0) >= 0.01 else None
                cells.append("–" if ratio is None else f"{ratio:.2f}×")
            bold = stage in LAST_STAGES or stage == END_TO_END
            table.add_row(variant if i == 0 else "", f"[bold]{stage}[/bold]" if bold else stage, *cells)
        idle = entry["idle"]
        notes = [f"re-estimation rounds {_fmt(idle['reestimation_rounds'], 0)}"]
        if idle.get("model_passes"):
            notes[0] += (f", {idle['model_passes']['count']:.0f} model passes of "
                         f"{idle['model_passes']['median_pass_s']:.2f} s (idle)")
        others = [f"{c} {entry[c]['other_processes_cores']:.2f}" for c in conditions
                  if entry[c].get("other_processes_cores") is not None]
        if others:
            notes.append(f"CPU of other processes, cores: {', '.join(others)}")
        load = entry.get("loaded", {}).get("load") or {}
        if load.get("steps_per_s"):
            notes.append(f"the load's training steps: {load['steps']} at {load['steps_per_s']:.2f}/s")
        for note in notes:
            table.add_row("", f"[dim]{note}[/dim]", *[""] * (len(conditions) + ("loaded" in conditions)))
        table.add_section()
    return table


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
