"""Weights & Biases runs of semcorr: their name, group and tags, their files inside the run folder, and
reading an offline run back.

Every semcorr run logs to W&B offline (nothing leaves the machine; ``wandb sync RUN/wandb/offline-run-*``
uploads one later). A run is

- named ``<command>-<model>-<backbone>-<time>`` (:func:`run_name`), e.g. ``fit-semcorr-dinov2_vits14-20261217-095538``;
- grouped by the run folder's name, or by what the caller passes (a benchmark run, a sweep's study);
- tagged with the command, the model, the backbone and the objects it trains on (:func:`run_tags`).

:func:`wandb_dirs` points every folder W&B writes to (its run files, cache, settings, staging and artifact
folders) into the run folder before W&B starts, so nothing lands in ``~/.cache/wandb``, ``~/.config/wandb`` or
``~/.local/share/wandb``. A variable the user has set is left as it is.

:func:`read_offline_run` reads an offline run's name, group, tags and config from its ``.wandb`` file, the only
place an offline run keeps them (``files/config.yaml`` is written on upload): ``python -m semcorr.wandb_run
RUN`` prints them as JSON.

Callers outside the command line (the benchmarks) use the same helpers::

    with wandb_dirs(run_dir):
        logger = WandbLogger(offline=True, save_dir=str(run_dir), project="semcorr",
                             **wandb_logger_kwargs("bench mug-pour", model, backbone, objects, run_dir, group=study))
        ...
        finish_wandb()
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

PROJECT = "semcorr"

#: environment variable → folder inside the run folder (``WANDB_DIR`` is the run folder: W&B adds ``wandb/``)
WANDB_DIR_VARS = {
    "WANDB_DIR": ".",
    "WANDB_CACHE_DIR": "wandb/cache",
    "WANDB_CONFIG_DIR": "wandb/settings",
    "WANDB_DATA_DIR": "wandb/data",
    "WANDB_ARTIFACT_DIR": "wandb/artifacts",
}


@contextlib.contextmanager
def wandb_dirs(run_dir: str | os.PathLike[str]) -> Iterator[dict[str, str]]:
    """Within the block, W&B keeps every file under ``run_dir`` (the variables of :data:`WANDB_DIR_VARS` the
    user has not set point there); the environment is restored afterwards. Yields the variables it set.

    It makes no folder, so a command refused inside the block leaves nothing behind; the caller makes ``run_dir``
    before W&B starts, which looks for the code's git commit from there."""
    root = Path(run_dir).resolve()
    changed = {name: str((root / sub).resolve()) for name, sub in WANDB_DIR_VARS.items() if not os.environ.get(name)}
    os.environ.update(changed)
    try:
        yield changed
    finally:
        for name in changed:
            os.environ.pop(name, None)


def _label(value: Any, none: str) -> str:
    return str(value) if value not in (None, "") else none


def run_name(command: str, model: str | None, backbone: str | None, when: float | None = None) -> str:
    """``fit-semcorr-dinov2_vits14-20261217-095538`` (``command`` words joined by ``-``; no backbone:
    ``no-backbone``)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(time.time() if when is None else when))
    words = [*str(command).split(), _label(model, "model"), _label(backbone, "no-backbone"), stamp]
    return "-".join(w.replace(" ", "_") for w in words)


def run_tags(command: str, model: str | None, backbone: str | None, objects: str | None) -> list[str]:
    """``[command, model, backbone, objects]`` (W&B tags, at most 64 characters each)."""
    tags = ["-".join(str(command).split()), _label(model, "model"), _label(backbone, "no-backbone"),
            _label(objects, "region")]
    return [t[:64] for t in dict.fromkeys(tags)]


def wandb_logger_kwargs(command: str, model: str | None, backbone: str | None, objects: str | None,
                        run_dir: str | os.PathLike[str], group: str | None = None,
                        when: float | None = None) -> dict[str, Any]:
    """``name``/``group``/``tags`` for a ``WandbLogger`` (or ``wandb.init``): the group defaults to the run
    folder's name."""
    return {"name": run_name(command, model, backbone, when), "group": group or Path(run_dir).resolve().name,
            "tags": run_tags(command, model, backbone, objects)}


def finish_wandb(exit_code: int = 0) -> None:
    """Finish the process's W&B run, if one is open (the next run in this process gets its own)."""
    wandb = sys.modules.get("wandb")
    if wandb is not None and getattr(wandb, "run", None) is not None:
        wandb.finish(exit_code=exit_code)


# ---------------------------------------------------------------------------- reading an offline run
_BLOCK = 32768
_HEADER = 7  # ":W&B", magic 0xBEE1, version


def _records(path: Path) -> Iterator[bytes]:
    """The serialised records of a ``.wandb`` file (a LevelDB-style log: 32 KiB blocks of chunks with a
    7-byte header — checksum, length, type 1 full / 2 first / 3 middle / 4 last)."""
    data = path.read_bytes()
    if data[:4] != b":W&B":
        raise ValueError(f"{path}: not a W&B run file (no :W&B header)")
    pos, pending = _HEADER, b""
    while pos + 7 <= len(data):
        left = _BLOCK - pos % _BLOCK
        if left < 7:  # block trailer
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        pos += 7
        if kind == 0 and length == 0:  # zero padding to the block's end
            pos += left - 7
            continue
        chunk, pos = data[pos:pos + length], pos + length
        if kind == 1:
            yield chunk
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        elif kind == 4:
            yield pending + chunk
            pending = b""


def _set(config: dict[str, Any], item: Any) -> None:
    keys = list(item.nested_key) or [item.key]
    value = json.loads(item.value_json)
    if len(keys) == 1 and isinstance(value, dict) and "value" in value and set(value) <= {"value", "desc"}:
        value = value["value"]  # run records wrap each top-level value as {"value": ...}
    target = config
    for key in keys[:-1]:
        target = target.setdefault(key, {})
    target[keys[-1]] = value


def find_offline_run(path: str | os.PathLike[str]) -> Path:
    """The newest ``.wandb`` file under ``path`` (a run folder, its ``wandb/`` folder, an ``offline-run-*``
    folder or the file itself)."""
    path = Path(path)
    if path.is_file():
        return path
    files = sorted(path.glob("**/offline-run-*/run-*.wandb"), key=lambda p: p.parent.name)
    files = files or sorted(path.glob("run-*.wandb"))
    if not files:
        raise FileNotFoundError(f"{path}: no offline W&B run (wandb/offline-run-*/run-*.wandb) under it")
    return files[-1]


def read_offline_run(path: str | os.PathLike[str]) -> dict[str, Any]:
    """``{"file", "id", "name", "group", "tags", "config"}`` of an offline W&B run (see :func:`find_offline_run`
    for ``path``); ``config`` nested as logged."""
    from wandb.proto import wandb_internal_pb2 as pb

    file = find_offline_run(path)
    out: dict[str, Any] = {"file": str(file), "id": None, "name": None, "group": None, "tags": [], "config": {}}
    for raw in _records(file):
        record = pb.Record()
        record.ParseFromString(raw)
        kind = record.WhichOneof("record_type")
        if kind == "run":
            run = record.run
            out.update(id=run.run_id, name=run.display_name or None, group=run.run_group or None, tags=list(run.tags))
            for item in run.config.update:
                _set(out["config"], item)
        elif kind == "config":
            for item in record.config.update:
                _set(out["config"], item)
            for item in record.config.remove:
                out["config"].pop(item.key, None)
    out["config"].pop("_wandb", None)
    return out


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1 or args[0] in ("-h", "--help"):
        print("usage: python -m semcorr.wandb_run RUN_FOLDER|OFFLINE_RUN|FILE.wandb\n\n"
              "Print an offline W&B run's name, group, tags and config as JSON.")
        return 0 if args and args[0] in ("-h", "--help") else 2
    try:
        print(json.dumps(read_offline_run(args[0]), indent=2, default=str))
    except (FileNotFoundError, ValueError) as exc:
        print(f"semcorr.wandb_run: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
