"""Running a study: its storage, resuming it, the workers' loop, interruptions, one W&B run per trial.

The storage is any Optuna RDB URL: by default a sqlite file in the sweep's folder (embedded, nothing to start);
a PostgreSQL URL lets processes on several machines work on one study, each running the same command. A worker
starts a trial while the study has fewer than its budget of finished (complete or pruned) and running trials,
so re-running a sweep continues it, and several workers stop together (each may start one trial more when they
ask at the same moment).

Interruptions: SIGINT or SIGTERM during a trial ends it as FAIL (``interrupted`` says which), queues a retry of
its parameters and stops the worker (exit 130). A worker that dies without a word (SIGKILL, a lost machine)
leaves its trial RUNNING; its heartbeat stops, and the next worker on the study marks it FAIL after the grace
period (two heartbeats) and queues the retry. A trial is retried at most :data:`MAX_RETRIES` times.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import sys
import time
import traceback
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from semcorr.errors import InputError, SemcorrError
from semcorr.paths import atomic_write_text
from semcorr.sweep import interrupts
from semcorr.sweep.definition import SweepDefinition
from semcorr.sweep.objectives import SETTINGS_FILE, TrialContext, make_objective
from semcorr.sweep.samplers import RESEEDED_PER_TRIAL, grid_size, make_pruner, make_sampler
from semcorr.sweep.space import suggest, trial_settings, write_settings

#: the study's user attribute holding the definition's fingerprint (space, objective, base)
FINGERPRINT_ATTR = "semcorr_sweep"
#: how often the parameters of an interrupted or lost trial are tried again
MAX_RETRIES = 2
#: a worker stops after this many failed trials in a row (a broken objective must not loop for ever)
MAX_FAILURES_IN_A_ROW = 3


class SweepError(SemcorrError):
    """A sweep that cannot go on (its trials keep failing)."""


class SweepInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the sweep (``signal_name``); the message says what became of the trial."""

    def __init__(self, signal_name: str, message: str) -> None:
        super().__init__(message)
        self.signal_name = signal_name

    def __str__(self) -> str:
        return str(self.args[0])

    @property
    def exit_code(self) -> int:
        return 128 + int(getattr(signal, self.signal_name, signal.SIGINT))


@dataclass
class SweepOptions:
    """The command line's choices over the definition's: ``trials`` (the budget), ``storage`` (URL),
    ``study`` (name), ``out`` (the sweep's folder), ``jobs`` (worker processes on this machine)."""

    trials: int | None = None
    storage: str | None = None
    study: str | None = None
    out: Path | None = None
    jobs: int = 1

    def resolve(self, definition: SweepDefinition) -> ResolvedSweep:
        from semcorr.sweep.definition import STUDY_NAME

        name = self.study or definition.study
        if not STUDY_NAME.match(name):
            raise InputError(f"--study must be a name of letters, digits, '_', '.' and '-', got {name!r}")
        out = Path(self.out or Path("runs") / f"sweep-{name}").resolve()
        if self.storage:
            url, place = self.storage, "--storage"
        elif definition.storage:
            url, place = definition.storage, definition.at("storage")
        else:
            url, place = f"sqlite:///{out / 'study.db'}", None
        budget = definition.trials if self.trials is None else self.trials
        if self.trials is not None and self.trials < 0:
            raise InputError(f"--trials must be >= 0 (0: only the report), got {self.trials}")
        if self.jobs < 1:
            raise InputError(f"--jobs must be >= 1, got {self.jobs}")
        size = grid_size(definition)
        note = None
        if size is not None and budget > size + len(definition.enqueue):  # enqueued trials are not grid points
            size += len(definition.enqueue)
            note = f"the grid has {size} points{' with the enqueued' if definition.enqueue else ''}: {budget} " \
                   f"trials capped at {size}"
            budget = size
        return ResolvedSweep(definition, name, out, url, place, budget, self.jobs, note)


@dataclass
class ResolvedSweep:
    definition: SweepDefinition
    study: str
    out: Path
    url: str
    url_place: str | None
    budget: int
    jobs: int
    note: str | None = None


# ---------------------------------------------------------------------------- storage and study
def mask_url(url: str) -> str:
    """``url`` with its password replaced by ``***``."""
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # not even a URL: say it without anything after a colon before the host
        import re

        return re.sub(r"//([^:/@]+):[^@]*@", r"//\1:***@", url)


def open_storage(sweep: ResolvedSweep):
    """The study's RDB storage, with heartbeats; :class:`InputError` with the URL (password masked) when it
    cannot be reached or used."""
    import optuna
    import sqlalchemy.exc

    url, hb = sweep.url, sweep.definition.heartbeat_s
    masked = mask_url(url)
    place = f"{sweep.url_place}: " if sweep.url_place else ""
    engine_kwargs: dict[str, Any] = {}
    if url.startswith("sqlite"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        engine_kwargs = {"connect_args": {"timeout": 60}}
    elif url.startswith("postgresql"):
        engine_kwargs = {"connect_args": {"connect_timeout": 10}, "pool_pre_ping": True}
    try:
        for attempt in range(10):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # heartbeat is experimental in some optuna releases
                    return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs, heartbeat_interval=hb,
                                                      grace_period=2 * hb,
                                                      heartbeat_stale_trial_callback=retry_lost_trial)
            except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError) as exc:
                # workers starting together on an empty database race to create its tables: the loser waits
                # for the winner's and finds them there
                if attempt == 9 or "already exists" not in str(exc):
                    raise
                time.sleep(0.5 + 0.5 * attempt)
    except (sqlalchemy.exc.ArgumentError, sqlalchemy.exc.NoSuchModuleError, ValueError) as exc:
        raise InputError(f"{place}storage {masked} is not a usable Optuna storage URL ({_reason(exc, url)}); give "
                         "sqlite:///FILE.db or postgresql+psycopg://USER[:PASSWORD]@HOST:PORT/DATABASE") from None
    except (sqlalchemy.exc.OperationalError, sqlalchemy.exc.InterfaceError, OSError, ImportError) as exc:
        raise InputError(f"{place}storage {masked} cannot be reached ({_reason(exc, url)}); start the database "
                         "server or correct the URL") from None
    except sqlalchemy.exc.DatabaseError as exc:  # reached, but refused (permissions, another schema)
        raise InputError(f"{place}storage {masked} cannot be used ({_reason(exc, url)}); give a database this user "
                         "may create tables in") from None


def _reason(exc: BaseException, url: str) -> str:
    """The first line of the driver's message, without the password."""
    orig = getattr(exc, "orig", None) or exc
    text = next((line.strip() for line in str(orig).splitlines() if line.strip()), type(orig).__name__)
    with contextlib.suppress(Exception):
        from sqlalchemy.engine import make_url

        password = make_url(url).password
        if password:
            text = text.replace(str(password), "***")
    return text[:300]


def open_study(sweep: ResolvedSweep, storage):
    """Create the study, or load it to resume; :class:`InputError` naming the file and key when a study of that
    name was made with another space, objective or base, or towards the other direction."""
    import optuna

    d = sweep.definition
    study = optuna.create_study(storage=storage, study_name=sweep.study, direction=d.objective.direction,
                                load_if_exists=True, sampler=make_sampler(d, d.seed), pruner=make_pruner(d))
    where_ = f"study {sweep.study!r} in {mask_url(sweep.url)}"
    if study.direction.name.lower() != d.objective.direction:
        raise InputError(f"{d.at('objective.direction')}: {where_} maximises the other way "
                         f"({study.direction.name.lower()}); give --study a new name")
    mine = _json(d.fingerprint())
    theirs = study.user_attrs.get(FINGERPRINT_ATTR)
    if theirs is None:
        if study.get_trials(deepcopy=False):
            raise InputError(f"{d.at('study')}: {where_} exists and was not made by `semcorr sweep`; give --study "
                             "a new name")
        study.set_user_attr(FINGERPRINT_ATTR, mine)
        study.set_user_attr("file", str(d.path))
        for params in d.enqueue:
            study.enqueue_trial(params, user_attrs={"enqueued": True})
    elif theirs != mine:
        section, detail = _first_difference(theirs, mine)
        raise InputError(f"{d.at(section)}: {where_} was made with another {section} ({detail}); resume it with "
                         "the same definition, or give --study a new name")
    return study


def _json(value: Any) -> Any:
    import json

    return json.loads(json.dumps(value))


def _first_difference(theirs: dict[str, Any], mine: dict[str, Any]) -> tuple[str, str]:
    """The first section (space, objective, base) and key where two fingerprints differ, in words."""
    from semcorr.sweep.keys import flatten

    for section in ("space", "objective", "base"):
        a, b = theirs.get(section), mine.get(section)
        if a == b:
            continue
        fa = flatten(a) if isinstance(a, dict) else {"": a}
        fb = flatten(b) if isinstance(b, dict) else {"": b}
        for key in list(dict.fromkeys([*fa, *fb])):
            if fa.get(key, "(none)") != fb.get(key, "(none)"):
                return section, f"{key}: {fa.get(key, '(none)')!r} there, {fb.get(key, '(none)')!r} here"
        return section, "differs"
    return "space", "differs"


def retry_lost_trial(study, trial, reason: str = "its worker was lost (no heartbeat)") -> None:
    """Queue the parameters of a trial that failed through no fault of its own (interrupted, or its worker
    lost), at most :data:`MAX_RETRIES` times; the trial itself stays FAIL, the retry says why it exists
    (``retry_of``, ``retry_reason``)."""
    if not trial.params:
        return
    original = trial.user_attrs.get("retry_of", trial.number)
    retries = sum(1 for t in study.get_trials(deepcopy=False) if t.user_attrs.get("retry_of") == original)
    if retries < MAX_RETRIES:
        study.enqueue_trial(dict(trial.params), user_attrs={"retry_of": original, "retry_reason":
                                                            f"trial {trial.number}: {reason}"})


# ---------------------------------------------------------------------------- environment
@contextlib.contextmanager
def wandb_environment(out: Path) -> Iterator[None]:
    """W&B offline, its folders inside the sweep's (nothing under ``~/.cache/wandb`` or ``~/.config``), for the
    duration of the sweep (workers it starts inherit it); the environment is restored afterwards."""
    values = {"WANDB_MODE": "offline", "WANDB_DIR": str(out), "WANDB_CACHE_DIR": str(out / ".wandb" / "cache"),
              "WANDB_CONFIG_DIR": str(out / ".wandb" / "config"), "WANDB_DATA_DIR": str(out / ".wandb" / "data"),
              "WANDB_SILENT": os.environ.get("WANDB_SILENT", "true"), "WANDB_CONSOLE": "off"}
    saved = {k: os.environ.get(k) for k in values}
    for path in (values["WANDB_CACHE_DIR"], values["WANDB_CONFIG_DIR"], values["WANDB_DATA_DIR"]):
        Path(path).mkdir(parents=True, exist_ok=True)
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@contextlib.contextmanager
def quiet_libraries() -> Iterator[None]:
    """One progress line per trial instead of Optuna's, Lightning's and W&B's own chatter."""
    import optuna

    names = ("lightning.pytorch", "lightning.fabric", "lightning", "pytorch_lightning")
    levels = {n: logging.getLogger(n).level for n in names}
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    for n in names:
        logging.getLogger(n).setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*There is a wandb run already in progress.*")
            warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
            warnings.filterwarnings("ignore", message=".*does not have many workers.*")
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended")
            yield
    finally:
        optuna.logging.set_verbosity(verbosity)
        for n, level in levels.items():
            logging.getLogger(n).setLevel(level)


# ---------------------------------------------------------------------------- the worker
@dataclass
class Worker:
    """The loop of one worker process on a study."""

    sweep: ResolvedSweep
    study: Any
    objective: Any
    log: Any = print
    ran: list[int] = field(default_factory=list)
    current: Any = None  # the Optuna trial in progress

    def counts(self) -> dict[str, int]:
        from collections import Counter

        return dict(Counter(t.state.name for t in self.study.get_trials(deepcopy=False)))

    def run(self) -> list[int]:
        """Run trials until the study's budget is met; returns the numbers of the trials this worker ran."""
        from optuna.storages import fail_stale_trials

        failures = 0
        with interrupts.on_signals():
            while True:
                fail_stale_trials(self.study)
                n = self.counts()
                finished = n.get("COMPLETE", 0) + n.get("PRUNED", 0)
                if not n.get("WAITING") and finished + n.get("RUNNING", 0) >= self.sweep.budget:
                    break
                d = self.sweep.definition
                reseed = d.sampler.name in RESEEDED_PER_TRIAL  # the next trial's number, as far as we know
                self.study.sampler = make_sampler(d, d.seed + sum(n.values()) if reseed else d.seed)
                self.current = None
                try:
                    self.study.optimize(self._trial, n_trials=1, catch=(Exception,))
                except KeyboardInterrupt as exc:
                    interrupts.note(exc.args[0] if exc.args and str(exc.args[0]).startswith("SIG") else "SIGINT")
                    what = self._interrupted()
                    name = interrupts.pending()
                    raise SweepInterrupted(name, f"stopped by {name}{what}; run the same command to resume") from exc
                frozen = self.study._storage.get_trial(self.current._trial_id) if self.current else None
                if frozen is None:
                    continue
                self.ran.append(frozen.number)
                self.log(progress_line(self.sweep, self.study, frozen))
                failures = failures + 1 if frozen.state.name == "FAIL" else 0
                if failures >= MAX_FAILURES_IN_A_ROW:
                    raise SweepError(f"{MAX_FAILURES_IN_A_ROW} trials in a row failed; the last: "
                                     f"{frozen.user_attrs.get('error', '?')} (its folder: "
                                     f"{frozen.user_attrs.get('dir')}; the whole error in its error.txt)")
        return self.ran

    def _interrupted(self) -> str:
        """The trial a signal stopped: FAIL (optuna marks it so), noted, its parameters queued again. Returns
        what became of it, in words (empty when no trial was running)."""
        from optuna.trial import TrialState

        if self.current is None:
            return ""
        frozen = self.study._storage.get_trial(self.current._trial_id)
        if frozen.state == TrialState.RUNNING:  # stopped between optuna's own handling and ours
            self.study.tell(self.current, state=TrialState.FAIL)
            frozen = self.study._storage.get_trial(self.current._trial_id)
        if frozen.state != TrialState.FAIL:
            return ""
        retry_lost_trial(self.study, frozen, f"stopped by {interrupts.pending() or 'SIGINT'}")
        self.log(progress_line(self.sweep, self.study, self.study._storage.get_trial(frozen._trial_id)))
        return f" during trial {frozen.number}, now FAIL (its parameters are queued to run again)"

    def _trial(self, trial) -> float:
        import optuna

        self.current = trial
        d = self.sweep.definition
        if d.sampler.name in RESEEDED_PER_TRIAL:  # the draws depend on the trial's number, not on the worker
            self.study.sampler = make_sampler(d, d.seed + trial.number)
        params = suggest(trial, d.space)
        trial_dir = self.sweep.out / "trials" / f"{trial.number:04d}"
        trial_dir.mkdir(parents=True, exist_ok=True)
        write_settings(trial_dir / SETTINGS_FILE, trial_settings(d, params))
        trial.set_user_attr("dir", str(trial_dir))
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        run = start_wandb_run(self.sweep, trial.number, params, trial_dir) if d.wandb else None
        ctx = TrialContext(trial=trial, dir=trial_dir, params=params, run=run)
        t0 = time.perf_counter()
        state, value = "FAIL", None
        try:
            value = self.objective(ctx)
            state = "COMPLETE"
            return value
        except optuna.TrialPruned:
            state = "PRUNED"
            raise
        except SystemExit as exc:  # Lightning turns a KeyboardInterrupt during a fit into sys.exit(1)
            if interrupts.pending():
                trial.set_user_attr("interrupted", f"stopped by {interrupts.pending()}")
                raise KeyboardInterrupt(interrupts.pending()) from exc
            raise
        except KeyboardInterrupt as exc:  # from our handler, or the objective's own report of a signal
            interrupts.note(exc.args[0] if exc.args and str(exc.args[0]).startswith("SIG") else "SIGINT")
            trial.set_user_attr("interrupted", f"stopped by {interrupts.pending()}")
            raise
        except Exception as exc:
            if interrupts.pending():  # the signal surfaced as another error (e.g. a fit's exit 1)
                trial.set_user_attr("interrupted", f"stopped by {interrupts.pending()}")
                raise KeyboardInterrupt(interrupts.pending()) from exc
            message = " ".join(f"{type(exc).__name__}: {exc}".split())[:500]
            trial.set_user_attr("error", message)
            atomic_write_text(trial_dir / "error.txt", traceback.format_exc())
            raise
        finally:
            trial.set_user_attr("seconds", round(time.perf_counter() - t0, 2))
            if run is not None:
                finish_wandb_run(run, state, value, ctx.recorded)


def start_wandb_run(sweep: ResolvedSweep, number: int, params: dict[str, Any], trial_dir: Path):
    """The trial's W&B offline run in its folder: grouped by the study, its parameters as its config."""
    import wandb

    if wandb.run is not None:
        wandb.finish()
    return wandb.init(mode="offline", dir=str(trial_dir), project="semcorr", group=sweep.study,
                      job_type="sweep-trial", name=f"{sweep.study}-trial-{number:04d}",
                      config={**params, "sweep": {"study": sweep.study, "trial": number,
                                                  "file": str(sweep.definition.path),
                                                  "objective": sweep.definition.objective.as_dict()}},
                      settings=wandb.Settings(console="off", silent=True))


def finish_wandb_run(run, state: str, value: float | None, recorded: dict[str, Any]) -> None:
    """The trial's outcome in its W&B summary (state, objective, checkpoint paths), then close the run."""
    with contextlib.suppress(Exception):
        run.summary["state"] = state
        if value is not None:
            run.summary["objective"] = value
        for key, v in recorded.items():
            run.summary[key] = v
    run.finish(exit_code=0 if state != "FAIL" else 1)


def progress_line(sweep: ResolvedSweep, study, trial) -> str:
    """One line per finished trial: number, state, value, the best so far, parameters, time, progress."""
    n = {s: 0 for s in ("COMPLETE", "PRUNED")}
    for t in study.get_trials(deepcopy=False):
        if t.state.name in n:
            n[t.state.name] += 1
    value = f"{trial.value:.4g}" if trial.value is not None else "–"
    if trial.state.name == "PRUNED" and trial.intermediate_values:
        step = max(trial.intermediate_values)
        value = f"{trial.intermediate_values[step]:.4g} at step {step}"
    best = ""
    with contextlib.suppress(ValueError):
        b = study.best_trial
        best = f" (best {b.value:.4g}, trial {b.number})"
    params = " ".join(f"{k}={_fmt(v)}" for k, v in trial.params.items())
    why = trial.user_attrs.get("error") or trial.user_attrs.get("interrupted") or ""
    seconds = trial.user_attrs.get("seconds")
    parts = [f"[sweep {sweep.study}] trial {trial.number} {trial.state.name} {value}{best}", params,
             f"{seconds:.1f} s" if seconds is not None else "", why,
             f"{n['COMPLETE'] + n['PRUNED']}/{sweep.budget} finished"]
    return "  ".join(p for p in parts if p)


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


# ---------------------------------------------------------------------------- several workers here
def _job(sweep: ResolvedSweep, threads: int) -> int:
    """A ``--jobs`` worker process: its share of the CPU threads, its own storage connection."""
    import torch

    torch.set_num_threads(threads)
    with quiet_libraries():
        storage = open_storage(sweep)
        study = open_study(sweep, storage)
        objective = make_objective(sweep.definition, sweep.out)
        objective.check()
        try:
            Worker(sweep, study, objective, log=lambda line: print(line, flush=True)).run()
        except SweepInterrupted as exc:
            print(f"semcorr sweep: worker {os.getpid()}: {exc}", file=sys.stderr, flush=True)
            sys.exit(exc.exit_code)
    return 0


def run_jobs(sweep: ResolvedSweep, log=print) -> None:
    """``--jobs N``: N worker processes on this machine, each with cpu_count // N threads; SIGINT or SIGTERM
    stops them all (each ends its trial as FAIL)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // sweep.jobs)
    procs = [ctx.Process(target=_job, args=(sweep, threads), name=f"sweep-worker-{i}") for i in range(sweep.jobs)]
    for p in procs:
        p.start()
    try:
        with interrupts.on_signals():
            for p in procs:
                p.join()
    except KeyboardInterrupt as exc:
        for p in procs:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)
        for p in procs:
            p.join()
        name = interrupts.pending() or "SIGINT"
        raise SweepInterrupted(name, f"stopped by {name}: the workers' trials in progress are now FAIL (their "
                                     "parameters queued to run again); run the same command to resume") from exc
    bad = [p.exitcode for p in procs if p.exitcode not in (0, None)]
    if bad:
        raise SweepError(f"{len(bad)} of {len(procs)} workers failed (exit codes {bad}); their trials' error.txt "
                         f"under {sweep.out / 'trials'} say why")


# ---------------------------------------------------------------------------- the whole sweep
def run_sweep(definition: SweepDefinition, options: SweepOptions, log=print) -> dict[str, Any]:
    """Check everything, create or resume the study, run the workers, write the report. Returns the report's
    summary (``semcorr.sweep.report.write_report``)."""
    from semcorr.sweep.report import write_report

    sweep = options.resolve(definition)
    sweep.out.mkdir(parents=True, exist_ok=True)
    with wandb_environment(sweep.out), quiet_libraries():
        storage = open_storage(sweep)
        study = open_study(sweep, storage)
        objective = make_objective(definition, sweep.out)
        objective.check()
        if sweep.note:
            log(f"[sweep {sweep.study}] {sweep.note}")
        log(f"[sweep {sweep.study}] {definition.path}: storage {mask_url(sweep.url)}, folder {sweep.out}, budget "
            f"{sweep.budget} trials, {len(study.get_trials(deepcopy=False))} in the study")
        try:
            if sweep.jobs > 1:
                run_jobs(sweep, log)
            else:
                Worker(sweep, study, objective, log=log).run()
        finally:
            if study.get_trials(deepcopy=False):
                summary = write_report(study, sweep, log=log)
            else:
                summary = {}
    return summary
