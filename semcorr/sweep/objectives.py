"""What a trial measures: task success on validation pairs, a ``semcorr fit`` metric, or the user's function.

Each objective is built from the definition, checks what it can before the first trial (``check``: the bench
arguments through the bench's own parser, the fit config through the fit parser, the function's import), and is
called once per trial with a :class:`TrialContext`.

**success** trains each method of the ``bench`` arguments with the bench's own machinery
(:func:`semcorr.bench.run.run_one`: the same demonstrations, regions, training, refinement and evaluator) and
evaluates it on *validation pairs*: training-family pairs (``test_objects="training"``: new scenes of them) that
are none of the pairs any seed of the study trains on, and so never the benchmark's test pairs (the test family).
The objective is the mean success of the first method over the seeds (and shot counts); the others are recorded
beside it (``success`` of the trial). After each seed of the first method the running mean is reported, so a
pruner can stop a poor trial before its other seeds.

**fit** runs ``semcorr fit`` itself, in this process, with the definition's base configs and then the trial's
settings as its ``--config`` files, in ``TRIAL/fit`` (its run folder: config, ``checkpoints/last.ckpt``,
``fit.log``); a callback (:mod:`semcorr.sweep.fit_callback`) reports the metric at every validation
(``trainer.val_check_interval``) so the pruner can stop the fit, and the metric of the last one is the value.
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from semcorr.errors import InputError
from semcorr.paths import atomic_write_text
from semcorr.sweep.space import sample_params, trial_settings, write_settings

if TYPE_CHECKING:
    from semcorr.sweep.definition import SweepDefinition

#: the trial's settings, in its folder (the last ``--config`` of its fit, the ``--config`` of its bench)
SETTINGS_FILE = "overrides.yaml"


@dataclass
class TrialContext:
    """One trial as an objective sees it: ``number``, its folder ``dir``, its ``params`` (config key → value),
    the W&B run (None when the sweep has ``wandb: false``) and the Optuna ``trial``."""

    trial: Any
    dir: Path
    params: dict[str, Any]
    run: Any = None
    recorded: dict[str, Any] = field(default_factory=dict)

    @property
    def number(self) -> int:
        return self.trial.number

    @property
    def settings_file(self) -> Path:
        return self.dir / SETTINGS_FILE

    def report(self, value: float, step: int) -> None:
        """Report an intermediate value; raises ``optuna.TrialPruned`` when the pruner stops the trial."""
        import optuna

        self.trial.report(float(value), int(step))
        if self.trial.should_prune():
            raise optuna.TrialPruned(f"pruned at step {step} ({value:.4g})")

    def should_prune(self, value: float, step: int) -> bool:
        """Report an intermediate value and say whether the pruner would stop the trial (for callers that must
        stop on their own, e.g. inside a Lightning fit)."""
        self.trial.report(float(value), int(step))
        return self.trial.should_prune()

    def record(self, name: str, value: Any) -> None:
        """Keep ``value`` with the trial (its user attributes, the report) and in its W&B summary."""
        self.recorded[name] = value
        self.trial.set_user_attr(name, value)
        self.summary(name, value)

    def summary(self, name: str, value: Any) -> None:
        """Put ``value`` in the trial's W&B summary (nothing without W&B or once the run is closed)."""
        if self.run is not None:
            with contextlib.suppress(Exception):
                self.run.summary[name] = value


# ---------------------------------------------------------------------------- fit
def _semcorr(args: list[str], log: Path | None) -> tuple[int, str]:
    """``semcorr ARGS`` in this process, its output into ``log`` (or kept): (exit code, the output)."""
    from semcorr.cli import main

    buf = io.StringIO()
    stream = open(log, "a") if log is not None else buf  # noqa: SIM115 - closed below
    try:
        with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
            try:
                code = main(args)
            except SystemExit as exc:  # --print_config ends with exit 0
                code = 0 if exc.code in (None, 0) else (exc.code if isinstance(exc.code, int) else 2)
    finally:
        if log is not None:
            stream.close()
    text = log.read_text() if log is not None else buf.getvalue()
    return code, text


def _last_line(text: str) -> str:
    """The command's own last message (``semcorr fit: …``), else its output's last line."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    own = [line for line in lines if line.startswith("semcorr ")]
    return (own or lines or ["no output"])[-1]


class FitObjective:
    """``semcorr fit`` with the base configs and the trial's settings, in ``TRIAL/fit``; the value of ``metric``
    at its last validation. Its checkpoint is ``TRIAL/fit/checkpoints/last.ckpt``, its W&B run the trial's."""

    def __init__(self, definition: SweepDefinition, sweep_dir: Path) -> None:
        self.definition, self.sweep_dir = definition, sweep_dir
        self.metric = definition.objective.metric

    def _args(self, settings_file: Path) -> list[str]:
        quiet = ["--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false"]
        report = "--trainer.callbacks+=semcorr.sweep.fit_callback.ReportToTrial"
        return ["fit", *quiet, *(f"--config={c}" for c in self.definition.base_configs), f"--config={settings_file}",
                report]

    def check(self) -> None:
        """Parse one trial's config with `semcorr fit` itself (``--print_config``: nothing is built or run)."""
        d, sweep_dir = self.definition, self.sweep_dir
        if self.metric == "val/loss" and any(p.key.startswith("model.lambda_") for p in d.space):
            raise InputError(f"{d.at('objective.metric')}: val/loss is weighted by the λ's the space varies, so "
                             "the smallest λ's would win; optimise an unweighted metric (val/trans_err_mm_median, "
                             "val/rot_err_deg_median, val/disp, …)")
        settings = write_settings(sweep_dir / ".check" / SETTINGS_FILE, trial_settings(d, sample_params(d.space)))
        code, text = _semcorr([*self._args(settings), "--print_config"], None)
        if code != 0:
            raise InputError(f"{d.at('base')}: `semcorr fit` refuses a trial's config (the base configs, then "
                             f"base.settings and the space's values): {_last_line(text)}")

    def __call__(self, ctx: TrialContext) -> float:
        import optuna

        from semcorr.sweep import fit_callback, interrupts

        fit_dir = ctx.dir / "fit"
        fit_dir.mkdir(parents=True, exist_ok=True)
        fit_callback.ACTIVE = active = fit_callback.ActiveTrial(ctx, self.metric)
        try:
            with interrupts.deferred():  # a signal stops the fit at a batch's end, as `semcorr fit` does
                code, text = _semcorr([*self._args(ctx.settings_file), f"--run_dir={fit_dir}"], fit_dir / "fit.log")
        finally:
            fit_callback.ACTIVE = None
        if code in (130, 143) or interrupts.pending():
            interrupts.note("SIGTERM" if code == 143 else "SIGINT")
            raise KeyboardInterrupt(interrupts.pending())
        if code != 0:
            raise RuntimeError(f"semcorr fit failed (exit {code}): {_last_line(text)} (all of it in "
                               f"{fit_dir / 'fit.log'})")
        if active.pruned is not None:
            step, value = active.pruned
            raise optuna.TrialPruned(f"pruned at step {step} ({self.metric} {value:.4g})")
        if active.last is None:
            raise RuntimeError(f"the fit logged no {self.metric}; does its config validate (limit_val_batches)?")
        return active.last[1]


# ---------------------------------------------------------------------------- success
def _validation_config_class():
    """``BenchConfig`` whose test pairs are the sweep's validation pairs (defined on first use: the bench
    module is heavy to import)."""
    global _ValidationConfig
    if _ValidationConfig is None:
        from dataclasses import dataclass as _dataclass

        from semcorr.bench.config import BenchConfig

        @_dataclass
        class ValidationConfig(BenchConfig):
            """A bench configuration evaluated on ``validation`` (indices into the training-family test pool of
            ``test_objects="training"``) instead of its test pairs."""

            validation: tuple[int, ...] = ()

            def test_indices(self) -> list[int]:
                return list(self.validation)

        _ValidationConfig = ValidationConfig
    return _ValidationConfig


_ValidationConfig = None


def validation_config(cfg, validation: tuple[int, ...] = ()):
    """The bench configuration ``cfg`` moved to the validation pairs: test scenes of training-family pairs
    (``test_objects="training"``), evaluated on ``validation`` only, no pictures, one process."""
    cls = _validation_config_class()
    values = {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.init}
    values.update(test_objects="training", quick=False, n_pictures=0, jobs=1)
    return cls(**values, validation=tuple(validation))


def _pair_names(pair) -> tuple[str, str]:
    return (pair[0].name, pair[1].name)


def validation_pairs(ws, shots: list[int], seeds: list[int], count: int, place: str = "objective") -> list[int]:
    """``count`` indices into ``ws.test_pool`` (a workspace of :func:`validation_config`: the training family's
    pairs) whose objects are none of the training pairs of any (shots, seed): drawn at random with a fixed seed,
    the same for every trial. :class:`InputError` naming ``place`` when fewer are left."""
    import numpy as np

    from semcorr.bench.config import train_indices

    used = {_pair_names(ws.train_pool[i]) for k in shots for s in seeds
            for i in train_indices(len(ws.train_pool), k, s)}
    free = [j for j, pair in enumerate(ws.test_pool) if _pair_names(pair) not in used]
    if count > len(free):
        raise InputError(f"{place}: {count} validation pairs asked for, but only {len(free)} training-family pairs "
                         f"of the pool are not trained on by a seed; lower validation_pairs to {len(free)} or less")
    return sorted(int(j) for j in np.random.default_rng(0).choice(free, count, replace=False))


class SuccessObjective:
    """Task success of ``methods[0]`` on the validation pairs (see the module's docstring)."""

    def __init__(self, definition: SweepDefinition, sweep_dir: Path) -> None:
        self.definition, self.sweep_dir = definition, sweep_dir
        self.task = definition.objective.task
        self.validation: tuple[int, ...] = ()

    def bench_config(self, settings_file: Path, bench_dir: Path):
        """The bench configuration of the ``bench`` arguments with ``settings_file`` as its ``--config``, parsed by
        the bench's own parser; :class:`InputError` naming ``objective.bench`` when it refuses them."""
        from semcorr.bench.command import parse

        place = self.definition.at("objective.bench")
        argv = [*self.definition.objective.bench[1:], "--out", str(bench_dir), "--config", str(settings_file)]
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                cfg, _ = parse(self.task, argv)
        except SystemExit:
            lines = [line for line in err.getvalue().splitlines() if line.strip()]
            raise InputError(f"{place}: `semcorr bench {self.task}` refuses the arguments "
                             f"({lines[-1] if lines else 'see its --help'})") from None
        except ValueError as exc:  # InputError is one too
            raise InputError(f"{place}: {exc}") from None
        return cfg

    def workspace(self, cfg, bench_dir: Path):
        from semcorr.bench.workspace import Workspace

        return Workspace(validation_config(cfg, self.validation), bench_dir)

    def check(self) -> None:
        """Parse the bench arguments with a trial's settings and choose the validation pairs (this builds the
        object pools, which also makes the simulation assets before any worker needs them)."""
        d, sweep_dir = self.definition, self.sweep_dir
        settings = write_settings(sweep_dir / ".check" / SETTINGS_FILE, trial_settings(d, sample_params(d.space)))
        cfg = self.bench_config(settings, sweep_dir / "bench")
        from semcorr.bench.methods import METHODS

        if max(cfg.shots) > cfg.profile.n_train_pairs:
            raise InputError(f"{d.at('objective.bench')}: --shots {max(cfg.shots)} is more than the "
                             f"{cfg.profile.n_train_pairs} training pairs of profile {cfg.profile_name!r}")
        ws = self.workspace(cfg, sweep_dir / "bench")
        self.validation = tuple(validation_pairs(ws, cfg.shots, list(range(cfg.seeds)),
                                                 d.objective.validation_pairs, d.at("objective.validation_pairs")))
        assert all(m in METHODS for m in cfg.methods)  # the bench's parser checked them

    def __call__(self, ctx: TrialContext) -> float:
        import numpy as np
        from rich.progress import Progress

        if not self.validation:
            self.check()
        cfg = self.bench_config(ctx.settings_file, self.sweep_dir / "bench")
        ws = self.workspace(cfg, self.sweep_dir / "bench")  # its feature cache is shared by the trials
        first = cfg.methods[0]
        success: dict[str, dict[str, list[float]]] = {m: {str(k): [] for k in cfg.shots} for m in cfg.methods}
        checkpoints: dict[str, str] = {}
        ctx.record("validation_pairs", list(self.validation))
        step = 0
        with Progress(disable=True) as quiet:
            for seed in range(cfg.seeds):
                for shots in cfg.shots:
                    for method in cfg.methods:
                        name = f"{method}/shots{shots}/seed{seed}"
                        run_dir = ctx.dir / method / f"shots{shots}" / f"seed{seed}"
                        logger = self._logger(ctx, name)
                        t0 = time.perf_counter()
                        record = _run_one(ws, method, shots, seed, quiet, run_dir, logger)
                        atomic_write_text(run_dir / "record.json", json.dumps(record, indent=1))
                        success[method][str(shots)].append(float(record["success"]))
                        checkpoints[name] = str(run_dir / "model.ckpt")
                        ctx.record("success", success)
                        ctx.record("checkpoints", checkpoints)
                        if ctx.run is not None:
                            ctx.run.log({f"{name}/success": record["success"],
                                         f"{name}/seconds": time.perf_counter() - t0})
                        if method == first:
                            ctx.report(float(np.mean([v for vs in success[first].values() for v in vs])), step)
                            step += 1
        ctx.record("checkpoint", checkpoints[f"{first}/shots{cfg.shots[0]}/seed0"])
        return float(np.mean([v for vs in success[first].values() for v in vs]))

    @staticmethod
    def _logger(ctx: TrialContext, prefix: str):
        """The fit's logger: the trial's W&B run, its metrics under ``prefix``; False without W&B."""
        if ctx.run is None:
            return False
        from lightning.pytorch.loggers import WandbLogger

        return WandbLogger(experiment=ctx.run, prefix=prefix)


def _run_one(ws, method: str, shots: int, seed: int, progress, run_dir: Path, logger) -> dict[str, Any]:
    from semcorr.bench.run import run_one

    return run_one(ws, method, shots, seed, progress, run_dir, logger=logger)


# ---------------------------------------------------------------------------- python
class PythonObjective:
    """The user's function ``target`` (``module:function`` or ``/path/file.py:function``), called as
    ``function(params, context)`` with the trial's parameters (config key → value) and its
    :class:`TrialContext` (``context.report(value, step)`` for the pruner, ``context.dir``, ``context.record``)."""

    def __init__(self, definition: SweepDefinition, sweep_dir: Path) -> None:
        self.definition, self.sweep_dir = definition, sweep_dir
        self.function: Callable[..., float] | None = None

    def check(self) -> None:
        self.function = load_function(self.definition.objective.target, self.definition.at("objective.target"))

    def __call__(self, ctx: TrialContext) -> float:
        if self.function is None:
            self.check()
        return float(self.function(dict(ctx.params), ctx))


def load_function(target: str, place: str) -> Callable[..., float]:
    """The function named by ``module:function`` or ``file.py:function``; :class:`InputError` naming ``place``."""
    import importlib
    import importlib.util

    module_name, _, name = target.rpartition(":")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name)
            if not path.is_file():
                raise InputError(f"{place}: {path} does not exist")
            spec = importlib.util.spec_from_file_location(f"semcorr_sweep_objective_{path.stem}", path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{place}: cannot import {module_name} ({type(exc).__name__}: {exc})") from None
    function = getattr(module, name, None)
    if not callable(function):
        raise InputError(f"{place}: {module_name} has no function {name!r}")
    return function


OBJECTIVES = {"fit": FitObjective, "success": SuccessObjective, "python": PythonObjective}


def make_objective(definition: SweepDefinition, sweep_dir: Path):
    """The objective of ``definition`` for a sweep in ``sweep_dir`` (call its ``check()`` before the first
    trial)."""
    return OBJECTIVES[definition.objective.kind](definition, sweep_dir)
