"""LightningCLI for ``semcorr fit|validate|test``.

The model and data module are typed components configured from YAML (``configs/``) or flags. Each run
writes everything under one run folder (default ``runs/<command>-<timestamp>``, set with ``--run_dir``):
the resolved ``config.yaml``, ``checkpoints/last.ckpt``, the run record ``run.json`` and the Weights & Biases
offline run. The run folder always wins over a config's ``trainer.default_root_dir`` and its logger's
``save_dir`` (a config saved by an earlier run names that run's folder), and a folder holding another run is
refused (:mod:`semcorr.run_folder`).

Before anything is built, the inputs are checked (:func:`check_inputs`): the model and backbone names exist,
``--plugin`` is only given to a run that uses a backbone, and there is something to train on.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import logging
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from jsonargparse import DefaultHelpFormatter
from lightning.pytorch.callbacks import ProgressBar
from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

from semcorr.errors import InputError
from semcorr.model.callbacks import GracefulStop, ProgressLines, RunCheckpoint
from semcorr.model.demo_data import DemoDataModule
from semcorr.model.module import CrossPoseModule
from semcorr.paths import atomic_write_text

MAKE_DEMOS = "semcorr make-demos mug-pour --out demos/"

OPTIONS_HELP = """\
Options of semcorr (they win over any --config file, wherever they stand):
  --plugin NAME         the feature backbone, by registry name (`semcorr plugins list --kind backbones`), for a
                        run on demonstrations (data.demos); the same as --data.backbone NAME but never overridden
  --run_dir DIR         the run folder: config.yaml, run.json, checkpoints/last.ckpt and the W&B offline run
                        (default: a new runs/{command}-<time>); a folder that holds another run is refused
  --ckpt_path PATH      {ckpt_help}
{fit_only}  --debug               show the traceback of an error
On a terminal the progress is a bar; in a log file (stdout not a terminal) a line every 5 %.
Lightning's options follow; `--print_config` prints the resolved config.
"""

_INDENT = "\n" + " " * 24
FIT_ONLY_HELP = """\
  --checkpoint.every_n_steps N
                        write checkpoints/last.ckpt every N training steps (default 100), at the end, and when
                        Ctrl-C or SIGTERM stops the run (at the end of a batch; a second Ctrl-C stops at once)
  --trainer.max_steps N the same as --data.steps N (one epoch of N batches)
"""

CKPT_HELP = {
    "fit": "resume from a checkpoint; `last`: this run folder's checkpoints/last.ckpt" + _INDENT
           + "(rerunning the same command into the same --run_dir resumes on its own)",
    "validate": "the checkpoint to evaluate, e.g. runs/fit-<time>/checkpoints/last.ckpt",
    "test": "the checkpoint to evaluate, e.g. runs/fit-<time>/checkpoints/last.ckpt",
    "predict": "the checkpoint to use",
}


class _HelpFormatter(argparse.RawDescriptionHelpFormatter, DefaultHelpFormatter):
    """jsonargparse's help with the description printed as written."""


def parser_kwargs() -> dict[str, Any]:
    """LightningCLI ``parser_kwargs``: errors raise instead of printing the usage; each subcommand's help starts
    with semcorr's own options."""
    common = {"exit_on_error": False, "formatter_class": _HelpFormatter}  # jsonargparse gives subcommands the main's
    sub = {name: {**common,
                  "usage": f"semcorr {name} [--plugin NAME] [--run_dir DIR] [--config FILE] [--print_config] "
                           "[--SECTION.OPTION VALUE ...]",
                  "description": OPTIONS_HELP.format(command=name, ckpt_help=CKPT_HELP[name],
                                                     fit_only=FIT_ONLY_HELP if name == "fit" else "")}
           for name in LightningCLI.subcommands()}
    return {**common, "prog": "semcorr", **sub}


# ---------------------------------------------------------------------------- input checks
def _config_files(cfg: Any) -> str:
    files = [str(p) for p in (cfg.get("config") or []) if p is not None]
    return ", ".join(files) if files else "this run"


def no_data_message(command: str) -> str:
    what = "nothing to train on" if command == "fit" else "nothing to evaluate on"
    return (f"{what}: no demonstrations (data.demos) and no training pairs (data.pairs, data.synthetic_pairs). "
            f"Give demonstration folders with --data.demos '[DIR, ...]' (write some with `{MAKE_DEMOS}`, then "
            "--data.demos '[demos/demo_000]'), or run the synthetic smoke config: --config configs/smoke.yaml")


def check_inputs(command: str, cfg: Any, plugin: str | None) -> None:
    """Raise a one-line :class:`~semcorr.errors.SemcorrError` for inputs that cannot make a run, before
    anything is built: an unknown model or backbone, ``--plugin`` on a run that uses no backbone, no data, a
    missing demonstration folder, pair file or checkpoint."""
    from semcorr.registry import KINDS

    data, model = cfg.data, cfg.model
    demos, pairs = list(data.get("demos") or []), list(data.get("pairs") or [])
    synthetic = int(data.get("synthetic_pairs") or 0)
    KINDS["models"].canonical(model.model)
    if plugin is not None:
        KINDS["backbones"].canonical(plugin)
        if data.get("geometry_only"):
            raise InputError(f"--plugin {plugin}: this run uses no backbone (data.geometry_only is true: geometry "
                             "only); drop --plugin, or set --data.geometry_only false")
        if not demos and not pairs and synthetic:
            raise InputError(
                f"--plugin {plugin}: {_config_files(cfg)} trains on synthetic pairs (data.synthetic_pairs: "
                f"{synthetic}) "
                "whose features are made up, so it uses no backbone; drop --plugin, or train on demonstrations "
                f"with --config configs/fit-cpu.yaml (or configs/fit.yaml, the paper's model size) --data.demos '[DIR, ...]' (write some with `{MAKE_DEMOS}`)")
    elif demos and not data.get("geometry_only"):
        try:
            KINDS["backbones"].canonical(data.backbone)
        except Exception as exc:
            raise type(exc)(f"data.backbone: {exc}") from None
    if not demos and not pairs and not synthetic:
        raise InputError(no_data_message(command))
    for demo in demos:
        if not Path(demo).is_dir():
            raise InputError(f"data.demos: {demo} is not a folder (a demonstration is a folder with demo.json, "
                             f"docs/data-format.md); write some with `{MAKE_DEMOS}`")
    for pair in pairs:
        if not Path(pair).is_file():
            raise InputError(f"data.pairs: {pair} does not exist (a training pair is an .npz file written by "
                             "semcorr.model.data.save_pair)")
    ckpt = cfg.get("ckpt_path")
    if ckpt == "last" and command != "fit":
        raise InputError(f"--ckpt_path last names this run's own checkpoint, and `semcorr {command}` trains none: "
                         "give the checkpoint to evaluate, e.g. --ckpt_path runs/fit-<time>/checkpoints/last.ckpt")
    if ckpt not in (None, "last", "best", "hpc") and not Path(ckpt).is_file():
        raise InputError(f"--ckpt_path {ckpt}: no such file")


def _model_backbone(backbone: str | None, demos: list[str] | None, pairs: list[str] | None,
                    geometry_only: bool) -> str | None:
    """The backbone the model records (what ``semcorr predict`` computes features with): the data's backbone
    when the training features come from one (demonstrations, or pair files made with it), else None."""
    return backbone if (demos or pairs) and not geometry_only else None


def _model_backbone_kwargs(kwargs: dict | None, demos: list[str] | None, pairs: list[str] | None,
                           geometry_only: bool) -> dict | None:
    return kwargs if (demos or pairs) and not geometry_only else None


# ---------------------------------------------------------------------------- config helpers
def logger_specs(cfg: Any) -> list[Any]:
    """The ``class_path``/``init_args`` namespaces of ``trainer.logger`` (one or a list; none for False/None)."""
    value = cfg.trainer.get("logger")
    values = value if isinstance(value, list) else [value]
    return [v for v in values if hasattr(v, "class_path")]


def config_hash(parser: Any, cfg: Any) -> str:
    """sha256 of the resolved config minus ``ckpt_path``, the config file names and the run folder's path: what
    makes a run the same run again."""
    clone = cfg.clone()
    for key in ("ckpt_path", "config"):
        if key in clone:
            clone[key] = None
    clone.trainer.default_root_dir = None  # the run folder itself (however its path is spelt)
    for spec in logger_specs(clone):
        if spec.get("init_args") is not None and "save_dir" in spec.init_args:
            spec.init_args.save_dir = None
    return hashlib.sha256(parser.dump(clone, skip_unset=False, skip_validation=True).encode()).hexdigest()


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class SaveRunConfig(SaveConfigCallback):
    """Writes the resolved config to ``RUN/config.yaml`` (atomically; skipped when a resumed run's own file is
    there) and logs it, nested as LightningCLI resolves it (trainer included), as every logger's
    hyper-parameters (``wandb.config``) in place of the module's and data module's flat ones."""

    def __init__(self, parser: Any, config: Any, run_dir: Path, saved_config: Any, write_file: bool = True) -> None:
        super().__init__(parser, config, overwrite=True)
        self.run_dir, self.saved_config, self.write_file = run_dir, saved_config, write_file

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        if self.already_saved:
            return
        if trainer.is_global_zero:
            if self.write_file or not (self.run_dir / self.config_filename).is_file():
                atomic_write_text(self.run_dir / self.config_filename,
                                  self.parser.dump(self.saved_config, skip_unset=False))
            self.save_config(trainer, pl_module, stage)
            self.already_saved = True
        self.already_saved = trainer.strategy.broadcast(self.already_saved)

    def save_config(self, trainer: Any, pl_module: Any, stage: str) -> None:
        if not trainer.loggers:
            return
        import yaml

        nested = yaml.safe_load(self.parser.dump(self.config, skip_unset=False, skip_link_targets=False))
        nested.pop("config", None)
        pl_module._log_hyperparams = False  # the nested config replaces the flat module/data hyper-parameters
        if trainer.datamodule is not None:
            trainer.datamodule._log_hyperparams = False
        for logger in trainer.loggers:
            logger.log_hyperparams(nested)


# ---------------------------------------------------------------------------- the CLI
class SemcorrLightningCLI(LightningCLI):
    """``args``: ``[command, *options]``. ``run_dir``: the run folder. ``plugin``: ``--plugin NAME`` (appended
    after every other option, so it wins over any ``--config``). ``run_folder``: the
    :class:`~semcorr.run_folder.RunFolder` to lock and record the run in (None: no locking, for tests)."""

    def __init__(self, args: list[str], run_dir: str | Path, plugin: str | None = None, run_folder: Any = None,
                 graceful: GracefulStop | None = None, state: dict[str, Any] | None = None, **kwargs: Any) -> None:
        if state is not None:
            state["cli"] = self  # the caller reads the trainer even when the run raises
        self.run_dir = Path(run_dir)
        self.plugin = plugin
        self.run_folder = run_folder
        self.graceful = graceful or GracefulStop()
        self.resumed_from: Path | None = None
        self.resumed_step: int | None = None
        self.config_sha256: str | None = None
        self._generated: list[tuple[int, str]] = []
        self._save_config_cb: SaveRunConfig | None = None
        trainer_defaults = {
            "default_root_dir": str(run_dir),
            "max_epochs": 1,
            "log_every_n_steps": 10,
            # validate/test under no_grad, not inference_mode: roma caches a constant tensor on first use, and one
            # made in inference mode breaks any later training in the same process (a notebook, a test suite)
            "inference_mode": False,
            "logger": {
                "class_path": "lightning.pytorch.loggers.WandbLogger",
                "init_args": {"offline": True, "save_dir": str(run_dir), "project": "semcorr"},
            },
        }
        trainer_defaults.update(kwargs.pop("trainer_defaults", {}))
        args = [*args, f"--data.backbone={plugin}"] if plugin is not None else list(args)
        super().__init__(
            CrossPoseModule,
            DemoDataModule,
            args=args,
            trainer_defaults=trainer_defaults,
            save_config_callback=None,  # SaveRunConfig, added in instantiate_trainer
            parser_kwargs={**parser_kwargs(), **kwargs.pop("parser_kwargs", {})},
            **kwargs,
        )

    def add_arguments_to_parser(self, parser: Any) -> None:
        parser.add_lightning_class_args(RunCheckpoint, "checkpoint")
        parser.link_arguments("data.steps", "trainer.max_steps")
        parser.link_arguments(("data.backbone", "data.demos", "data.pairs", "data.geometry_only"), "model.backbone",
                              compute_fn=_model_backbone)
        parser.link_arguments(("data.backbone_kwargs", "data.demos", "data.pairs", "data.geometry_only"),
                              "model.backbone_kwargs", compute_fn=_model_backbone_kwargs)
        parser.link_arguments("data.objects", "model.objects")
        parser.link_arguments("data.feature_dim", "model.feature_dim", apply_on="instantiate")

    # ------------------------------------------------------------------ before anything is built
    def parse_arguments(self, parser: Any, args: Any) -> None:
        super().parse_arguments(parser, args)
        command = self.config.get("subcommand")
        if command:  # checked before the seed is set and anything is built
            check_inputs(command, self.config[command], self.plugin)

    def before_instantiate_classes(self) -> None:
        cfg = self.config[self.subcommand]
        parser = self._parser(self.subcommand)
        self.config_sha256 = config_hash(parser, cfg)
        # the run folder wins over what a config says (a config saved by a run names that run's folder)
        cfg.trainer.default_root_dir = str(self.run_dir)
        from semcorr.wandb_run import wandb_logger_kwargs

        backbone = _model_backbone(cfg.data.backbone, cfg.data.demos, cfg.data.pairs, cfg.data.geometry_only)
        names = wandb_logger_kwargs(self.subcommand, cfg.model.model, backbone, cfg.data.objects, self.run_dir)
        self._generated = []
        for i, spec in enumerate(logger_specs(cfg)):
            init = spec.get("init_args")
            if init is not None and "save_dir" in init:
                init.save_dir = str(self.run_dir)
            if str(spec.class_path).endswith("WandbLogger") and init is not None:
                extra = dict(spec.get("dict_kwargs") or {})
                for key in ("name", "group", "tags"):
                    if key in init or key == "name":  # wandb.init's own arguments are init_args here
                        if init.get(key) is None:
                            init[key] = names[key]
                            self._generated.append((i, f"init_args.{key}"))
                    elif extra.get(key) is None:
                        extra[key] = names[key]
                        self._generated.append((i, f"dict_kwargs.{key}"))
                if extra:
                    spec.dict_kwargs = extra

    def _saved_config(self) -> Any:
        """The config as config.yaml keeps it: without the W&B names generated for this run (a later run from
        this file gets its own)."""
        saved = self.config[self.subcommand].clone()
        specs = logger_specs(saved)
        for i, key in self._generated:
            section, _, name = key.partition(".")
            target = specs[i].get(section)
            if target is None:
                continue
            if section == "dict_kwargs":
                target = dict(target)
                target.pop(name, None)
                specs[i].dict_kwargs = target or None
            else:
                target[name] = None
        return saved

    # ------------------------------------------------------------------ after the objects, before the run
    def after_instantiate_classes(self) -> None:
        for logger in self.trainer.loggers:  # Lightning passes anonymous=None, which wandb warns about
            init = getattr(logger, "_wandb_init", None)
            if isinstance(init, dict) and init.get("anonymous") is None:
                init.pop("anonymous", None)
        if self.run_folder is None:
            return
        from semcorr.run_folder import note

        resume = self.run_folder.acquire(self.config_sha256 or "")
        note(resume.note)
        ckpt = self.config[self.subcommand].get("ckpt_path")
        if self.subcommand != "fit":
            return
        if resume.checkpoint is not None and ckpt in (None, "last"):
            self.resumed_from = resume.checkpoint
            self.resumed_step = _checkpoint_step(resume.checkpoint)
            self.config_init[self.subcommand]["ckpt_path"] = str(resume.checkpoint)
            if self._save_config_cb is not None:  # config.yaml there is this run's own
                self._save_config_cb.write_file = False
            step = f"step {self.resumed_step}" if self.resumed_step is not None else "its last checkpoint"
            print(f"semcorr fit: resuming {self.run_dir} from {step} of {self.config[self.subcommand].data.steps} "
                  f"({resume.checkpoint})", file=sys.stderr, flush=True)
        elif ckpt == "last":
            note(f"semcorr fit: --ckpt_path last: {self.run_dir} has no checkpoints/last.ckpt yet; training from the "
                 "start")
            self.config_init[self.subcommand]["ckpt_path"] = None

    def instantiate_trainer(self, **kwargs: Any) -> Any:
        trainer_config = {**self._get(self.config_init, "trainer", default={}), **kwargs}
        callbacks = [self._get(self.config_init, c) for c in self._parser(self.subcommand).callback_keys]
        if trainer_config.get("enable_checkpointing") is False:
            callbacks = [c for c in callbacks if not isinstance(c, RunCheckpoint)]
        own = trainer_config.get("callbacks") or []
        own = own if isinstance(own, list) else [own]
        if trainer_config.get("enable_progress_bar") is None and not _isatty(sys.stdout) \
                and not any(isinstance(c, ProgressBar) for c in own):
            trainer_config["enable_progress_bar"] = False
            callbacks.append(ProgressLines())
        callbacks.append(self.graceful)
        if not trainer_config.get("fast_dev_run"):
            self._save_config_cb = SaveRunConfig(self._parser(self.subcommand), self.config[self.subcommand],
                                                 self.run_dir, self._saved_config())
            callbacks.append(self._save_config_cb)
        return self._instantiate_trainer(trainer_config, callbacks)

    @property
    def checkpoint(self) -> Path | None:
        """The run's ``last.ckpt`` once written (None before, or without :class:`RunCheckpoint`)."""
        cb = next((c for c in self.trainer.callbacks if isinstance(c, RunCheckpoint)), None)
        if cb is None or not cb.last_model_path:
            return None
        path = Path(cb.last_model_path)
        return path if path.is_file() else None


def _checkpoint_step(path: Path) -> int | None:
    import torch

    try:
        return int(torch.load(path, map_location="cpu", weights_only=True).get("global_step"))
    except Exception:  # an unreadable checkpoint fails with its own message when Lightning loads it
        return None


# ---------------------------------------------------------------------------- running a command
class _DropTips:
    """A logging filter dropping Lightning's advertising tips ("💡 Tip: …")."""

    def filter(self, record: Any) -> bool:
        return not str(record.getMessage()).lstrip().startswith("💡 Tip")


_TIP_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")


@contextlib.contextmanager
def quiet_lightning() -> Any:
    """Silence three messages every run would print: LightningCLI's warning about ``args`` given together with a
    command line (we give it the parsed command line on purpose), and Lightning's tips about its cloud
    products. (W&B's "git root … does not exist" is avoided by creating the run folder before W&B starts.)"""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"LightningCLI's args parameter is intended")
        drop = _DropTips()
        loggers = [logging.getLogger(name) for name in _TIP_LOGGERS]
        for lg in loggers:
            lg.addFilter(drop)
        try:
            yield
        finally:
            for lg in loggers:
                lg.removeFilter(drop)


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def run(command: str, args: list[str], run_dir: str | Path, plugin: str | None = None,
        run_dir_given: bool = True) -> int:
    """Run ``semcorr <command>`` (fit/validate/test) with ``args`` (semcorr's own options already taken out)
    in the run folder ``run_dir``: lock it, run, record how it ended, print one line saying so. Returns the
    exit code (130/143 when SIGINT/SIGTERM stopped it); input errors raise :class:`~semcorr.errors.SemcorrError`."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from semcorr.lightning_args import one_line_error
    from semcorr.model.callbacks import TrainingInterrupted, interrupted_exit_code
    from semcorr.run_folder import RunFolder
    from semcorr.wandb_run import finish_wandb, wandb_dirs

    prog = f"semcorr {command}"
    folder = RunFolder(run_dir, prog, [*args, *([f"--plugin={plugin}"] if plugin else [])])
    state: dict[str, Any] = {}
    graceful = GracefulStop()
    t0 = time.perf_counter()
    code = 1
    graceful.install()
    try:
        with quiet_lightning(), wandb_dirs(run_dir):
            try:
                SemcorrLightningCLI([command, *args], run_dir=run_dir, plugin=plugin, run_folder=folder,
                                    graceful=graceful, state=state)
            except argparse.ArgumentError as exc:
                raise InputError(one_line_error(str(exc), command)) from exc
            except SystemExit as exc:
                # Lightning turns a KeyboardInterrupt inside trainer.fit (a second Ctrl-C, or one while the data are
                # prepared) into exit 1
                if exc.code not in (0, None) and graceful.sigint_count:
                    raise KeyboardInterrupt from exc
                raise
        code = 0
        finish_wandb(exit_code=0)  # W&B's footer before our last line
    except (TrainingInterrupted, SIGTERMException, KeyboardInterrupt) as exc:
        code = interrupted_exit_code(exc)
        finish_wandb(exit_code=code)
        _report_interrupt(prog, command, exc, state.get("cli"), folder, run_dir, run_dir_given)
        return code
    except BaseException as exc:
        if not (isinstance(exc, SystemExit) and exc.code in (0, None)):
            folder.finish("failed", error=f"{type(exc).__name__}: {exc}"[:500])
        raise
    else:
        _report_done(prog, command, state["cli"], folder, run_dir, time.perf_counter() - t0)
        return 0
    finally:
        finish_wandb(exit_code=code)
        folder.release()
        graceful.uninstall()


def _report_interrupt(prog: str, command: str, exc: BaseException, cli: Any, folder: Any, run_dir: Any,
                      run_dir_given: bool) -> None:
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    name = getattr(exc, "signal_name", "SIGTERM" if isinstance(exc, SIGTERMException) else "SIGINT")
    trainer = getattr(cli, "trainer", None)
    step = trainer.global_step if trainer is not None and command == "fit" else None
    ckpt = cli.checkpoint if trainer is not None else None
    if ckpt is None and folder.acquired and folder.last_checkpoint.is_file():
        ckpt = folder.last_checkpoint
    folder.finish("interrupted", signal=name, step=step, checkpoint=None if ckpt is None else str(ckpt))
    where = f" at step {step}" if step is not None else ""
    if command == "fit" and ckpt is not None:
        again = "run the same command again" + ("" if run_dir_given else f" with --run_dir {run_dir}")
        print(f"{prog}: stopped by {name}{where}; checkpoint {ckpt}; to resume, {again}", file=sys.stderr, flush=True)
    else:
        print(f"{prog}: stopped by {name}{where}" + (f"; run folder {run_dir}" if folder.acquired else ""),
              file=sys.stderr, flush=True)


def _report_done(prog: str, command: str, cli: Any, folder: Any, run_dir: Any, seconds: float) -> None:
    elapsed = _clock(seconds)
    if command == "fit":
        trainer, ckpt = cli.trainer, cli.checkpoint
        folder.finish("finished", step=trainer.global_step, checkpoint=None if ckpt is None else str(ckpt))
        saved = f"checkpoint {ckpt}" if ckpt is not None else "no checkpoint (trainer.enable_checkpointing is false)"
        print(f"{prog}: done, {trainer.global_step} steps in {elapsed}; {saved}; run folder {run_dir}", flush=True)
    else:
        folder.finish("finished")
        print(f"{prog}: done in {elapsed}; run folder {run_dir}", flush=True)
