"""One error style for every ``semcorr`` command.

A :class:`SemcorrError` is a user-facing error: its message says *what* is wrong, *where* (the file, the
field, the value) and *how to fix it*. The command line prints it as one line, ``semcorr <command>:
<message>``, with no traceback, and exits with :attr:`SemcorrError.exit_code` (2). ``--debug`` anywhere on
the command line (or ``SEMCORR_DEBUG=1`` in the environment, which child processes inherit) shows the
traceback as well. Any other exception is a bug: it is reported on one line naming its type, with a
pointer to ``--debug``, and exits 1.

Errors of the library's own modules (:class:`semcorr.perception.io.DataFormatError`,
:class:`semcorr.registry.PluginError`, …) derive from :class:`SemcorrError`, so callers catch one class.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

DEBUG_ENV = "SEMCORR_DEBUG"


class SemcorrError(Exception):
    """An error in what the user gave (a file, a flag, a config field): what, where and how to fix."""

    exit_code = 2

    def __str__(self) -> str:  # a KeyError subclass would quote the message
        return str(self.args[0]) if self.args else self.__class__.__name__


class InputError(SemcorrError, ValueError):
    """A bad value or file given by the user (a ``ValueError`` too, for callers that catch those)."""


class CheckpointError(InputError):
    """A checkpoint that cannot be used: missing, truncated, not a semcorr checkpoint, another model's."""


class RunFolderError(SemcorrError):
    """A run folder that belongs to another run (locked, or holding another run's files)."""


def where(path: str | os.PathLike[str] | None, field: str | None = None) -> str:
    """``"file.json"``, ``"file.json, field \"masks\""`` — the location part of a message."""
    parts = [str(Path(path))] if path is not None else []
    if field:
        parts.append(f'field "{field}"')
    return ", ".join(parts)


def debug_enabled() -> bool:
    return os.environ.get(DEBUG_ENV, "") not in ("", "0", "false", "no")


def pop_debug_flag(argv: list[str]) -> tuple[bool, list[str]]:
    """Take every ``--debug`` out of ``argv``; the flag may stand anywhere on the command line."""
    rest = [a for a in argv if a != "--debug"]
    return len(rest) != len(argv), rest


def run_command(prog: str, func: Callable[[], Any]) -> int:
    """Call ``func()`` and turn what it raises into the command line's one error style.

    Returns ``func``'s exit code (``None`` → 0). :class:`SemcorrError` → its message on stderr, exit 2;
    ``KeyboardInterrupt`` → "interrupted", 130; any other exception → one line naming it, exit 1. With
    debugging on (:func:`debug_enabled`) the traceback is printed first.
    """
    try:
        code = func()
    except SystemExit:
        raise
    except SemcorrError as exc:
        if debug_enabled():
            traceback.print_exc()
        print(f"{prog}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        if debug_enabled():
            traceback.print_exc()
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, not the user's input: say so, and how to see more
        if debug_enabled():
            traceback.print_exc()
            print(f"{prog}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        else:
            print(f"{prog}: internal error: {type(exc).__name__}: {exc} (run again with --debug for the traceback, "
                  "and report it)", file=sys.stderr)
        return 1
    return int(code or 0)
