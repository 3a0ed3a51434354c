"""Wall-clock time per stage of a command: where a prediction's seconds go.

A :class:`StageTimes` collects seconds per named stage. Code deep in the pipeline records into whichever
one is active (:func:`recording`) through :func:`stage`, so no timer is threaded through every call; with
none active, :func:`stage` costs one context-variable lookup. A stage entered several times (e.g. the
features of every re-estimation round) adds up; ``stage(name, each=True)`` also keeps each entry's time
in :attr:`StageTimes.each` (e.g. every model pass).

:func:`process_uptime` says how long the process has existed (Linux: from ``/proc``), so a command can
report its start-up (interpreter and imports before its own code ran) next to its stages.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import time
from collections.abc import Iterator

_ACTIVE: contextvars.ContextVar[StageTimes | None] = contextvars.ContextVar("semcorr_stage_times", default=None)


class StageTimes:
    """Seconds per stage, in the order the stages were first entered.

    ``stages``: {name: total seconds}; ``each``: {name: [seconds of each entry]} for stages entered with
    ``each=True``."""

    def __init__(self) -> None:
        self.stages: dict[str, float] = {}
        self.each: dict[str, list[float]] = {}

    def add(self, name: str, seconds: float, each: bool = False) -> None:
        """Add ``seconds`` to stage ``name`` (created at the end of the order when new)."""
        self.stages[name] = self.stages.get(name, 0.0) + float(seconds)
        if each:
            self.each.setdefault(name, []).append(float(seconds))

    @contextlib.contextmanager
    def stage(self, name: str, each: bool = False) -> Iterator[None]:
        """Time the ``with`` block as (part of) stage ``name``; an exception still records the time."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start, each)

    def total(self, names: list[str] | tuple[str, ...]) -> float:
        """The sum of the given stages' seconds (absent ones count 0)."""
        return float(sum(self.stages.get(n, 0.0) for n in names))

    def rounded(self, digits: int = 4) -> dict[str, float]:
        """``stages`` with the seconds rounded (for JSON)."""
        return {k: round(v, digits) for k, v in self.stages.items()}


@contextlib.contextmanager
def recording(times: StageTimes) -> Iterator[StageTimes]:
    """Make ``times`` the target of :func:`stage` inside the ``with`` block (this thread/context)."""
    token = _ACTIVE.set(times)
    try:
        yield times
    finally:
        _ACTIVE.reset(token)


def active() -> StageTimes | None:
    """The :class:`StageTimes` that :func:`stage` records into now, or None."""
    return _ACTIVE.get()


@contextlib.contextmanager
def stage(name: str, each: bool = False) -> Iterator[None]:
    """Time the ``with`` block into the active :class:`StageTimes` (nothing when none is active)."""
    times = _ACTIVE.get()
    if times is None:
        yield
        return
    with times.stage(name, each):
        yield


def process_uptime() -> float | None:
    """Seconds since this process was created (``/proc/self/stat`` start time against ``/proc/uptime``), or
    None where ``/proc`` is not available."""
    try:
        with open("/proc/self/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()  # the command name may hold spaces: cut after ')'
        start_ticks = int(fields[19])  # field 22 of stat(5); fields[0] is field 3
        with open("/proc/uptime") as fh:
            uptime = float(fh.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


_COMMAND_LINE = False


def note_command_line() -> None:
    """Say that this process was started to run one command from the command line (``semcorr.cli.main``
    with the process's own arguments): :func:`command_line_uptime` then reports its start-up."""
    global _COMMAND_LINE
    _COMMAND_LINE = True


def command_line_uptime() -> float | None:
    """:func:`process_uptime` when the process runs a command from the command line
    (:func:`note_command_line`), else None (a command called in-process has no start-up of its own)."""
    return process_uptime() if _COMMAND_LINE else None


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask; ``os.cpu_count()`` where unknown)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


__all__ = ["StageTimes", "active", "available_cores", "command_line_uptime", "note_command_line", "process_uptime",
           "recording", "stage"]
