"""Lightning callbacks of ``semcorr fit|validate|test``: the run's checkpoint, a graceful stop on a signal, and
progress lines for logs.

- :class:`RunCheckpoint` keeps ``RUN/checkpoints/last.ckpt``: written every ``every_n_steps`` training steps,
  when training ends and when a run is stopped by a signal, always through a temporary file and a rename.
  ``--ckpt_path last`` resumes from it.
- :class:`GracefulStop`: the first SIGINT (Ctrl-C) or a SIGTERM stops the run at the end of the current
  batch, where the model and optimiser are consistent (the checkpoint is written then); a second SIGINT stops
  at once. Lightning's own SIGTERM handling (``trainer.received_sigterm``) is used for SIGTERM.
- :class:`ProgressLines` replaces the progress bar when the output is not a terminal (a log file, CI): one
  line every few percent with the step, the loss, the time so far, the rate and the time left.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.utilities.exceptions import SIGTERMException

from semcorr.errors import InputError


class TrainingInterrupted(Exception):
    """A run stopped by a signal at a batch boundary (``signal_name``: ``"SIGINT"`` / ``"SIGTERM"``)."""

    def __init__(self, signal_name: str, step: int) -> None:
        super().__init__(f"stopped by {signal_name} at step {step}")
        self.signal_name, self.step = signal_name, step

    @property
    def exit_code(self) -> int:
        return 128 + int(getattr(signal, self.signal_name, signal.SIGINT))


def interrupted_exit_code(exc: BaseException) -> int:
    """Shell convention: 128 + the signal number (130 for SIGINT, 143 for SIGTERM)."""
    if isinstance(exc, TrainingInterrupted):
        return exc.exit_code
    return 128 + int(signal.SIGTERM) if isinstance(exc, SIGTERMException) else 128 + int(signal.SIGINT)


class RunCheckpoint(ModelCheckpoint):
    """``last.ckpt`` in ``RUN/checkpoints`` (the trainer's ``default_root_dir``, which is the run folder):
    every ``every_n_steps`` training steps, at the end of training, and when a signal stops the run."""

    def __init__(self, every_n_steps: int = 100) -> None:
        if isinstance(every_n_steps, bool) or not isinstance(every_n_steps, int) or every_n_steps <= 0:
            raise InputError(f"checkpoint.every_n_steps must be a whole number of steps > 0, got {every_n_steps!r} "
                             "(--checkpoint.every_n_steps N)")
        super().__init__(dirpath=None, save_last=True, save_top_k=0, every_n_train_steps=every_n_steps,
                         enable_version_counter=False)
        self.every_n_steps = every_n_steps

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        if self.dirpath is None:
            self.dirpath = os.path.abspath(os.path.join(trainer.default_root_dir, "checkpoints"))
        super().setup(trainer, pl_module, stage)

    @property
    def last_path(self) -> Path | None:
        return Path(self.last_model_path) if self.last_model_path else None

    def _save_checkpoint(self, trainer: Any, filepath: str) -> None:
        """As ModelCheckpoint's, but written to a temporary name and renamed: never half a checkpoint."""
        path = Path(filepath)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            trainer.save_checkpoint(str(tmp), self.save_weights_only)
            if trainer.is_global_zero:
                os.replace(tmp, path)
        finally:
            if trainer.is_global_zero:
                tmp.unlink(missing_ok=True)
        trainer.strategy.barrier("RunCheckpoint._save_checkpoint")
        self._last_global_step_saved = trainer.global_step
        self._last_checkpoint_saved = filepath
        if trainer.is_global_zero:
            from weakref import proxy

            for logger in trainer.loggers:
                logger.after_save_checkpoint(proxy(self))

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if state_dict.get("dirpath", self.dirpath) != self.dirpath:
            return  # another run folder's checkpoint (validate, test, or a fit started from it): its paths are not ours
        super().load_state_dict(state_dict)

    def save_last_now(self, trainer: Any) -> None:
        """Write ``last.ckpt`` for the current step unless it is already written."""
        if trainer.global_step > 0 and self._last_global_step_saved != trainer.global_step:
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    def on_train_end(self, trainer: Any, pl_module: Any) -> None:
        self.save_last_now(trainer)

    def on_exception(self, trainer: Any, pl_module: Any, exception: BaseException) -> None:
        # only a stop at a batch boundary leaves a consistent model; an error or a second Ctrl-C (which stops
        # anywhere) keeps the last periodic checkpoint
        from lightning.pytorch.trainer.states import TrainerFn

        if isinstance(exception, (TrainingInterrupted, SIGTERMException)) and trainer.state.fn == TrainerFn.FITTING \
                and not trainer.sanity_checking:
            self.save_last_now(trainer)


class GracefulStop(Callback):
    """Stop at the next batch boundary on the first SIGINT or on SIGTERM (raises :class:`TrainingInterrupted`
    there, so :class:`RunCheckpoint` saves a consistent state). A second SIGINT, or one while no batches run
    (while the data are prepared, say), raises ``KeyboardInterrupt`` at once, as Python's default does.

    :meth:`install` sets the SIGINT handler (the command line does so for the whole command; otherwise
    :meth:`setup` does, and :meth:`teardown` restores the previous one)."""

    def __init__(self) -> None:
        self.requested: str | None = None
        self.sigint_count = 0
        self.armed = False
        self._previous: Any = None
        self._installed = False
        self._owned = False

    def _on_sigint(self, signum: int, frame: Any) -> None:
        self.sigint_count += 1
        if not self.armed or self.requested:
            raise KeyboardInterrupt
        self.requested = "SIGINT"
        os.write(2, b"\nsemcorr: stopping at the end of this batch (Ctrl-C again to stop at once) ...\n")

    def install(self) -> bool:
        """Set the SIGINT handler (main thread only, and not where SIGINT is ignored); True when this call set it."""
        if self._installed or threading.current_thread() is not threading.main_thread():
            return False
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # started ignoring SIGINT (nohup, `cmd &`): keep it so
            return False
        self._previous = signal.signal(signal.SIGINT, self._on_sigint)
        self._installed = True
        return True

    def uninstall(self) -> None:
        if self._installed:
            previous = self._previous if self._previous is not None else signal.default_int_handler
            signal.signal(signal.SIGINT, previous)
            self._installed = self._owned = False

    def _check(self, trainer: Any) -> None:
        name = self.requested or ("SIGTERM" if getattr(trainer, "received_sigterm", False) else None)
        if name:
            self.armed = False
            raise TrainingInterrupted(name, trainer.global_step)

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        self.requested = None
        self._owned = self._owned or self.install()
        self.armed = True

    def teardown(self, trainer: Any, pl_module: Any, stage: str) -> None:
        self.armed = False
        if self._owned:
            self.uninstall()

    def on_exception(self, trainer: Any, pl_module: Any, exception: BaseException) -> None:
        self.armed = False

    def on_train_batch_end(self, trainer: Any, *args: Any) -> None:
        self._check(trainer)

    def on_validation_batch_end(self, trainer: Any, *args: Any) -> None:
        self._check(trainer)

    def on_test_batch_end(self, trainer: Any, *args: Any) -> None:
        self._check(trainer)


def _clock(seconds: float) -> str:
    seconds = int(round(max(seconds, 0.0)))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class ProgressLines(Callback):
    """One line on ``stream`` (stdout) every ``percent`` % of the training steps (and of the batches of a
    stand-alone validate/test): ``step 50/1000 (5%)  loss 0.4321  0:00:12 elapsed  4.1 steps/s  ETA 0:03:50``."""

    def __init__(self, percent: float = 5.0, stream: Any = None) -> None:
        self.percent = percent
        self.stream = stream
        self._t0 = 0.0
        self._start_step = 0
        self._next = 0.0
        self._eval_t0 = 0.0
        self._eval_next = 0.0

    def _print(self, line: str) -> None:
        stream = self.stream or sys.stdout
        print(line, file=stream, flush=True)

    # ------------------------------------------------------------------ training
    def on_train_start(self, trainer: Any, pl_module: Any) -> None:
        self._t0 = time.perf_counter()
        self._start_step = trainer.global_step
        self._next = self._threshold(trainer.global_step, self._total(trainer))

    def _total(self, trainer: Any) -> int:
        if trainer.max_steps and trainer.max_steps > 0:
            return int(trainer.max_steps)
        batches = trainer.num_training_batches
        return int(batches * max(trainer.max_epochs or 1, 1)) if batches != float("inf") else 0

    def _threshold(self, done: int, total: int) -> float:
        step = max(total * self.percent / 100.0, 1.0)
        return (int(done // step) + 1) * step

    def on_train_batch_end(self, trainer: Any, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        step, total = trainer.global_step, self._total(trainer)
        if step < self._next and step != total:
            return
        self._next = self._threshold(step, total)
        elapsed = time.perf_counter() - self._t0
        done = step - self._start_step
        rate = done / elapsed if elapsed > 0 else 0.0
        parts = [f"step {step}/{total}" + (f" ({100.0 * step / total:.0f}%)" if total else "")]
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        if loss is not None:
            try:
                parts.append(f"loss {float(loss):.4g}")
            except (TypeError, ValueError):
                pass
        parts.append(f"{_clock(elapsed)} elapsed")
        parts.append(f"{rate:.3g} steps/s" if rate >= 1 else (f"{1 / rate:.3g} s/step" if rate > 0 else "-"))
        if total and rate > 0:
            parts.append(f"ETA {_clock((total - step) / rate)}")
        self._print("  ".join(parts))

    # ------------------------------------------------------------------ stand-alone validate / test
    def _eval_start(self, trainer: Any) -> None:
        self._eval_t0 = time.perf_counter()
        self._eval_next = 0.0

    def _eval_batch_end(self, trainer: Any, what: str, batches: Any, batch_idx: int, dataloader_idx: int) -> None:
        total = int(sum(batches)) if isinstance(batches, (list, tuple)) else int(batches)
        done = batch_idx + 1 + (int(sum(batches[:dataloader_idx])) if isinstance(batches, (list, tuple)) else 0)
        if done < self._eval_next and done != total:
            return
        self._eval_next = self._threshold(done, total)
        elapsed = time.perf_counter() - self._eval_t0
        self._print(f"{what} batch {done}/{total} ({100.0 * done / max(total, 1):.0f}%)  {_clock(elapsed)} elapsed")

    def on_validation_start(self, trainer: Any, pl_module: Any) -> None:
        self._eval_start(trainer)

    def on_test_start(self, trainer: Any, pl_module: Any) -> None:
        self._eval_start(trainer)

    def on_validation_batch_end(self, trainer: Any, pl_module: Any, outputs: Any, batch: Any, batch_idx: int,
                                dataloader_idx: int = 0) -> None:
        from lightning.pytorch.trainer.states import TrainerFn

        if trainer.state.fn == TrainerFn.VALIDATING:  # not the validation inside fit
            self._eval_batch_end(trainer, "validate", trainer.num_val_batches, batch_idx, dataloader_idx)

    def on_test_batch_end(self, trainer: Any, pl_module: Any, outputs: Any, batch: Any, batch_idx: int,
                          dataloader_idx: int = 0) -> None:
        self._eval_batch_end(trainer, "test", trainer.num_test_batches, batch_idx, dataloader_idx)
