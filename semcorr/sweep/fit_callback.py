"""The Lightning callback a sweep's ``fit`` trial adds to ``semcorr fit`` (``--trainer.callbacks+=…``).

It reports the objective's metric to the trial in progress at every validation (so the pruner can stop a poor
trial early: the fit then stops at once, as on an early stop) and, when training ends, writes the outcome into
the trial's W&B run while it is still open. Outside a sweep's trial (:data:`ACTIVE` unset) it does nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lightning.pytorch.callbacks import Callback


@dataclass
class ActiveTrial:
    """The trial a fit belongs to: its :class:`~semcorr.sweep.objectives.TrialContext` and the metric."""

    ctx: Any
    metric: str
    last: tuple[int, float] | None = None
    pruned: tuple[int, float] | None = None


#: set by the fit objective for the length of one ``semcorr fit``
ACTIVE: ActiveTrial | None = None


class ReportToTrial(Callback):
    """Reports the sweep's metric after every validation and stops the fit when the pruner says so, or at the end
    of a batch once the sweep's worker has received SIGINT or SIGTERM (as ``semcorr fit`` itself stops)."""

    @staticmethod
    def _stop_on_signal(trainer: Any) -> None:
        from semcorr.sweep import interrupts

        name = interrupts.pending() if ACTIVE is not None else None
        if name:
            from semcorr.model.callbacks import TrainingInterrupted

            raise TrainingInterrupted(name, trainer.global_step)

    def on_train_batch_end(self, trainer: Any, *args: Any) -> None:
        self._stop_on_signal(trainer)

    def on_validation_batch_end(self, trainer: Any, *args: Any) -> None:
        self._stop_on_signal(trainer)

    def on_validation_end(self, trainer: Any, pl_module: Any) -> None:
        active = ACTIVE
        if active is None or trainer.sanity_checking or active.metric not in trainer.callback_metrics:
            return
        step, value = int(trainer.global_step), float(trainer.callback_metrics[active.metric])
        active.last = (step, value)
        if active.pruned is None and active.ctx.should_prune(value, step):
            active.pruned = (step, value)
            trainer.should_stop = True

    def on_train_end(self, trainer: Any, pl_module: Any) -> None:
        active = ACTIVE
        if active is None:
            return
        ckpt = Path(trainer.default_root_dir) / "checkpoints" / "last.ckpt"
        active.ctx.record("checkpoint", str(ckpt))
        active.ctx.summary("state", "PRUNED" if active.pruned else "COMPLETE")
        if active.last is not None and active.pruned is None:
            active.ctx.summary("objective", active.last[1])
