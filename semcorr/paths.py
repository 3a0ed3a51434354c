"""Where semcorr keeps files it makes: converted weights and feature caches.

The cache root is ``$XDG_CACHE_HOME/semcorr`` (``~/.cache/semcorr`` when unset), as for other tools
that keep converted model weights; every function that writes there also takes an explicit directory so
runs and tests can keep everything under their own folder.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def cache_root() -> Path:
    """Per-user cache folder of semcorr (created on first use by whoever writes there)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "semcorr"


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename, so readers
    never see a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it owner-only; give it the usual mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def check_output_dir(path: str | os.PathLike, flag: str, what: str = "a folder") -> None:
    """Raise :class:`~semcorr.errors.InputError` (naming ``flag``) unless ``path`` is, or can become, a
    folder: neither it nor any existing parent is a file, and the nearest existing folder is writable.
    ``what``: how the message names the folder wanted (e.g. "a folder for the predictions")."""
    from semcorr.errors import InputError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{flag} {path}: exists and is a file, not a folder; give {what} (it is created when missing)")
    parent = path
    while not parent.exists() and parent.parent != parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{flag} {path}: {parent} is a file, so the folder cannot be created; give another folder")
    if parent.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {path}: cannot write into {parent} (permission denied)")
