"""The command line of ``semcorr fit|validate|test`` before LightningCLI parses it (no heavy imports).

semcorr's own options are taken out wherever they stand, so they always win over a ``--config`` file:
``--plugin NAME`` (the feature backbone; given to LightningCLI as ``--data.backbone=NAME`` after every other
option) and ``--run_dir DIR``. ``--trainer.max_steps N``, Lightning's spelling of the step count, becomes
``--data.steps N`` (the data module's epoch is that many batches and sets ``trainer.max_steps``), on the
command line and in ``--config`` files. Parser
errors become one line (:func:`one_line_error`).
"""

from __future__ import annotations

import re
from pathlib import Path

from semcorr.errors import InputError

#: Lightning's spelling → ours (same value)
LIGHTNING_SPELLINGS = {"--trainer.max_steps": "--data.steps"}


def pop_option(args: list[str], name: str, example: str) -> tuple[str | None, list[str]]:
    """Take every ``--name VALUE`` / ``--name=VALUE`` out of ``args``; returns the last value (None when absent)
    and the other arguments. A ``--name`` without a value is an :class:`~semcorr.errors.InputError`."""
    value: str | None = None
    rest: list[str] = []
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == name:
            if i + 1 >= len(args) or args[i + 1].startswith("--"):
                raise InputError(f"{name} needs a value, e.g. {name} {example}")
            value, i = args[i + 1], i + 2
            continue
        if arg.startswith(name + "="):
            value = arg.split("=", 1)[1]
            if not value:
                raise InputError(f"{name} needs a value, e.g. {name}={example}")
        else:
            rest.append(arg)
        i += 1
    return value, rest


def _config_max_steps(source: str) -> object | None:
    """``trainer.max_steps`` of a ``--config`` value (a YAML file or inline YAML), None when it sets none."""
    import yaml

    try:
        text = Path(source).read_text() if Path(source).is_file() else source
        data = yaml.safe_load(text)
    except (OSError, ValueError, yaml.YAMLError):
        return None  # the parser reports a bad config file
    trainer = data.get("trainer") if isinstance(data, dict) else None
    if not isinstance(trainer, dict) or trainer.get("max_steps") is None:
        return None
    steps = (data.get("data") or {}).get("steps") if isinstance(data.get("data"), dict) else None
    if steps is not None and steps != trainer["max_steps"]:
        raise InputError(f"{source}: trainer.max_steps ({trainer['max_steps']}) and data.steps ({steps}) disagree; "
                         "the step count is data.steps (trainer.max_steps follows it): keep one")
    return trainer["max_steps"]


def map_lightning_spellings(args: list[str]) -> list[str]:
    """``--trainer.max_steps N`` (or ``=N``) → ``--data.steps=N``, in place (ordinary options keep their order);
    a ``--config`` file that sets ``trainer.max_steps`` gets ``--data.steps=N`` right after it."""
    out: list[str] = []
    i = 0
    while i < len(args):
        arg = args[i]
        key, eq, value = arg.partition("=")
        if key in LIGHTNING_SPELLINGS:
            if not eq:
                if i + 1 >= len(args):
                    raise InputError(f"{key} needs a value, e.g. {key} 1000")
                value, i = args[i + 1], i + 1
            out.append(f"{LIGHTNING_SPELLINGS[key]}={value}")
        elif key in ("--config", "-c"):
            if not eq:
                if i + 1 >= len(args):
                    out.append(arg)
                    break
                value, i = args[i + 1], i + 1
                out.extend([arg, value])
            else:
                out.append(arg)
            steps = _config_max_steps(value)
            if steps is not None:
                out.append(f"--data.steps={steps}")
        else:
            out.append(arg)
        i += 1
    return out


_LINKED = re.compile(r'Linked "(?P<target>[^"]+)" must be given via "(?P<source>[^"]+)"')
_KEY = re.compile(r'^Parser key "(?P<key>[^"]+)":\s*')


def one_line_error(message: str, command: str) -> str:
    """A jsonargparse/LightningCLI parser error as one line that names the option and how to fix it."""
    text = str(message).strip()
    linked = _LINKED.search(text)
    if linked:
        target, source = linked["target"], linked["source"]
        if target == "trainer.max_steps":
            return ("trainer.max_steps is the number of training steps and comes from data.steps: give --data.steps N "
                    "(--trainer.max_steps N on the command line is the same), or `data: {steps: N}` in a config file")
        return f"{target} is set from {source}: give --{source} (or {source} in a config file) instead"
    key = _KEY.match(text)
    prefix = ""
    if key:
        prefix, text = f"--{key['key']}: ", text[key.end():]
    lines = [ln.strip(" -") for ln in text.splitlines() if ln.strip(" -")]
    noise = ("Subtypes:", "Errors:", "Given value type:", "Does not validate against any of the Union subtypes")
    kept = [ln for ln in lines if not ln.startswith(noise)]
    body = "; ".join(dict.fromkeys(kept or lines))
    body = re.sub(r"<class '([\w.]+)'>", r"\1", body)
    body = re.sub(r"\bExpected a (.+?)\. Got value: ", r"expected \1, got ", body)
    if len(body) > 400:
        body = body[:400].rstrip() + " …"
    hint = f" (`semcorr {command} --help` lists the options; --debug shows the full message)"
    if text.startswith("unrecognized arguments"):
        return f"{body}{hint}"
    return f"{prefix}{body}{hint}"
