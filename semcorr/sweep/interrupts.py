"""SIGINT and SIGTERM in a sweep's worker: the trial in progress ends as FAIL instead of being cut off RUNNING.

While :func:`on_signals` is active, either signal raises ``KeyboardInterrupt`` where the worker is, and the
trial fails through Optuna's own handling. Inside :func:`deferred` (a ``semcorr fit`` running in the worker) the
signal is only noted: the fit stops at the end of its batch, as ``semcorr fit`` does on a signal (its checkpoint
written, its run folder marked interrupted), and the sweep stops after it (:func:`pending`).
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from dataclasses import dataclass


@dataclass
class _State:
    signal: str | None = None  # the first signal received
    defer: bool = False


STATE = _State()


def pending() -> str | None:
    """The signal that stopped the worker (``"SIGTERM"``, ``"SIGINT"``), None while it runs."""
    return STATE.signal


def note(name: str) -> None:
    """Record ``name`` as the stopping signal (when the objective learnt of it another way)."""
    STATE.signal = STATE.signal or name


def _handler(signum, frame) -> None:
    """The first signal raises (or, deferred, is noted: a second one then raises, to stop at once)."""
    first = STATE.signal is None
    STATE.signal = STATE.signal or signal.Signals(signum).name
    if first != STATE.defer:
        raise KeyboardInterrupt(STATE.signal)


@contextlib.contextmanager
def on_signals() -> Iterator[None]:
    """Install the handlers for SIGINT and SIGTERM (main thread); the previous ones come back afterwards."""
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    STATE.signal, STATE.defer = None, False
    for s in previous:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Within the block a signal is noted, not raised (the code inside stops on :func:`pending` itself)."""
    before = STATE.defer
    STATE.defer = True
    try:
        yield
    finally:
        STATE.defer = before
