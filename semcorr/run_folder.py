"""One run folder per run: a lock while the run is alive, a record of which run it holds.

``semcorr fit|validate|test`` write everything of a run into one folder (``runs/<command>-<time>`` or
``--run_dir``). This module makes sure no command writes into a folder that holds another run:

- ``run.lock`` is held (``flock``) while a run is alive and names its owner (pid, host, command, start
  time). A second run into the folder is refused with that owner in the message. A lock left by a run that
  died without cleaning up (killed, power cut) is not held by anyone: it is taken over with a note.
- ``run.json`` records the run the folder holds: its command, its arguments, a hash of its resolved
  config and its status (``running``, ``finished``, ``interrupted``, ``failed``). A later command into the
  folder may only be the *same* run again: the same command with the same resolved config. A ``fit`` of that
  kind that did not finish resumes from ``checkpoints/last.ckpt``; any other command is refused.

Both files are written through a temporary file and a rename, so a reader never sees half of one.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from semcorr.errors import RunFolderError
from semcorr.paths import atomic_write_text

LOCK_NAME = "run.lock"
RECORD_NAME = "run.json"
#: files and folders only a run writes: a folder holding one of them holds a run
RUN_FILES = ("config.yaml", "checkpoints", "wandb", RECORD_NAME)

try:  # POSIX; elsewhere the lock falls back to the recorded pid
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]


def _now() -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    except OSError:
        return False
    return True


def describe_owner(owner: dict[str, Any]) -> str:
    """``pid 123 on host h (`semcorr fit …`, started 2026-…)`` from a lock's or a record's contents."""
    command = owner.get("command_line") or owner.get("command") or "?"
    return (f"pid {owner.get('pid', '?')} on host {owner.get('host', '?')} (`{command}`, started "
            f"{owner.get('started', '?')})")


@dataclass
class Resume:
    """What :meth:`RunFolder.acquire` found: a checkpoint to resume from (or None) and a note to print."""

    checkpoint: Path | None = None
    note: str | None = None


class RunFolder:
    """The run folder ``path`` of one command (``command``: e.g. ``"semcorr fit"``; ``argv``: its arguments).

    :meth:`acquire` locks the folder and checks what it holds; :meth:`finish` records how the run ended;
    :meth:`release` drops the lock. Usable as a context manager around :meth:`acquire`/:meth:`release`.
    """

    def __init__(self, path: str | os.PathLike[str], command: str, argv: list[str]) -> None:
        self.path = Path(path)
        self.command = command
        self.argv = list(argv)
        self.record: dict[str, Any] | None = None
        self._fd: int | None = None
        self._created = self._claimed = False

    # ------------------------------------------------------------------ files
    @property
    def lock_path(self) -> Path:
        return self.path / LOCK_NAME

    @property
    def record_path(self) -> Path:
        return self.path / RECORD_NAME

    @property
    def last_checkpoint(self) -> Path:
        return self.path / "checkpoints" / "last.ckpt"

    @property
    def acquired(self) -> bool:
        return self._fd is not None

    def read_record(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.record_path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise RunFolderError(f"{self.record_path}: unreadable run record ({exc}); this folder holds a run "
                                 "semcorr cannot identify: choose another --run_dir") from exc

    def _owner(self) -> dict[str, Any]:
        return {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                "command_line": " ".join([self.command, *self.argv]), "started": _now()}

    # ------------------------------------------------------------------ lock
    def _lock(self) -> dict[str, Any] | None:
        """Take ``run.lock`` (flock); returns what a dead owner left in it (None: nothing). RunFolderError when a
        live run holds it. The file is not written yet: :meth:`_claim` does, once the folder is checked."""
        self.path.mkdir(parents=True, exist_ok=True)
        for _ in range(10):  # retried while another process replaces the lock file under us
            created = not self.lock_path.exists()
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                previous = self._read_lock(fd)
                if fcntl is not None:
                    try:
                        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except BlockingIOError:
                        raise RunFolderError(self._busy_message(previous)) from None
                elif previous and previous.get("pid") != os.getpid() and _pid_alive(int(previous.get("pid", -1))):
                    raise RunFolderError(self._busy_message(previous))  # pragma: no cover - no flock
                try:  # the file we locked must still be the folder's lock file (not one unlinked meanwhile)
                    same = os.path.samestat(os.fstat(fd), os.stat(self.lock_path))
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
            except BaseException:
                with contextlib.suppress(OSError):
                    os.close(fd)
                raise
            self._fd, self._created = fd, created
            return previous
        raise RunFolderError(f"{self.lock_path}: could not take the lock (it kept changing); try again")

    def _claim(self) -> None:
        """Write this run as the lock's owner."""
        assert self._fd is not None
        os.ftruncate(self._fd, 0)
        os.lseek(self._fd, 0, os.SEEK_SET)
        os.write(self._fd, (json.dumps(self._owner(), indent=1) + "\n").encode())
        os.fsync(self._fd)
        self._claimed = True

    @staticmethod
    def _read_lock(fd: int) -> dict[str, Any] | None:
        data = b""
        while chunk := os.read(fd, 65536):
            data += chunk
        os.lseek(fd, 0, os.SEEK_SET)
        if not data.strip():
            return None
        try:
            return json.loads(data)
        except ValueError:
            return {"pid": "?", "host": "?", "command": data[:80].decode(errors="replace").strip()}

    def _busy_message(self, owner: dict[str, Any] | None) -> str:
        who = describe_owner(owner) if owner else "another process"
        return (f"the run folder {self.path} is in use by {who}; wait for that run to end, or give this one "
                "another --run_dir (or leave --run_dir out for a new runs/<command>-<time> folder)")

    # ------------------------------------------------------------------ acquire
    def acquire(self, config_hash: str) -> Resume:
        """Lock the folder and check it holds nothing but this run. Returns what to resume from.

        ``config_hash``: identifies the resolved config; the same command with the same hash into a folder
        whose ``fit`` did not finish resumes it (when it saved ``checkpoints/last.ckpt``)."""
        previous_owner = self._lock()
        try:
            resume = self._check(config_hash)
        except BaseException:
            self.release()  # leaves a dead owner's lock file as it was
            raise
        self._claim()
        takeover = None
        if previous_owner:
            takeover = (f"{self.command}: taking over the run folder {self.path} from "
                        f"{describe_owner(previous_owner)}, which is no longer running")
        notes = [n for n in (takeover, resume.note) if n]
        resume.note = "\n".join(notes) or None
        self.record = {**self._owner(), "argv": self.argv, "config_sha256": config_hash, "status": "running",
                       "resumed_from": None if resume.checkpoint is None else str(resume.checkpoint)}
        previous = self.read_record()
        if previous and previous.get("config_sha256") == config_hash:
            self.record["first_started"] = previous.get("first_started", previous.get("started"))
        atomic_write_text(self.record_path, json.dumps(self.record, indent=1) + "\n")
        return resume

    def _check(self, config_hash: str) -> Resume:
        previous = self.read_record()
        if previous is None:
            held = sorted(name for name in RUN_FILES if (self.path / name).exists())
            if held:
                raise RunFolderError(
                    f"the run folder {self.path} holds files of another run ({', '.join(held)}) and no run record: "
                    "choose another --run_dir (or leave it out for a new runs/<command>-<time> folder)")
            return Resume()
        what = describe_owner(previous)
        if previous.get("command") != self.command or previous.get("config_sha256") != config_hash:
            raise RunFolderError(
                f"the run folder {self.path} holds another run: {what}, {previous.get('status', '?')}; "
                f"a run folder takes one run (rerunning that same command there resumes it): choose another "
                "--run_dir (or leave it out for a new runs/<command>-<time> folder)")
        if self.command.endswith(" fit"):
            last = self.last_checkpoint
            if previous.get("status") == "finished":
                raise RunFolderError(
                    f"the run folder {self.path} already holds this run, finished (checkpoint {last}); to train "
                    "again choose another --run_dir (or leave it out for a new runs/<command>-<time> folder)")
            if last.is_file():
                return Resume(last)
            status = previous.get("status", "?")
            status = "stopped" if status == "running" else status  # its process is gone (we hold the lock)
            return Resume(note=f"{self.command}: {self.path} holds this run, {status} before its first checkpoint; "
                               "starting it again")
        return Resume()  # the same validate/test again: it rewrites its own files

    # ------------------------------------------------------------------ end
    def finish(self, status: str, **extra: Any) -> None:
        """Record how the run ended (``finished``, ``interrupted``, ``failed``) and anything else to keep."""
        if not self.acquired or self.record is None:
            return
        self.record.update(status=status, ended=_now(), **extra)
        atomic_write_text(self.record_path, json.dumps(self.record, indent=1) + "\n")

    def release(self) -> None:
        """Remove ``run.lock`` and drop the lock (idempotent)."""
        if self._fd is None:
            return
        if self._claimed or self._created:  # ours; a dead owner's file stays when this run was refused
            with contextlib.suppress(OSError):
                self.lock_path.unlink()
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = None
        self._claimed = self._created = False

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def unique_run_dir(base: str | os.PathLike[str]) -> Path:
    """``base``, or ``base-2``, ``base-3``, … : the first that does not exist yet."""
    base = Path(base)
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def note(message: str | None) -> None:
    if message:
        print(message, file=sys.stderr, flush=True)
