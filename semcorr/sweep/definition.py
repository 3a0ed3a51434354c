"""A sweep definition (``sweeps/*.yaml``): one Optuna study, read and checked before any trial starts.

Every mistake is an :class:`~semcorr.errors.InputError` naming the file and the key (``sweeps/x.yaml, field
"space.model.lr"``). The layout is documented in ``docs/sweeps.md``; :func:`load_sweep` reads a file.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from semcorr.errors import InputError, where
from semcorr.sweep.keys import KEYS, as_number, check_key, check_value, flatten, read_yaml
from semcorr.sweep.samplers import PRUNER_NAMES, SAMPLER_NAMES, check_components

#: the objective kinds: task success of the bench on validation pairs, a validation metric of `semcorr fit`, or
#: a Python function of the user's
OBJECTIVE_KINDS = ("success", "fit", "python")
DIRECTIONS = ("minimize", "maximize")
#: what ``CrossPoseModule`` logs at each validation (``semcorr.model.module``): the losses (eq 9–12) and the
#: pose errors of A's centroid
FIT_METRICS = ("val/trans_err_mm_median", "val/rot_err_deg_median", "val/trans_err_mm", "val/rot_err_deg",
               "val/loss", "val/disp", "val/corr", "val/cons")
#: bench flags a success objective may not give: the sweep owns them
BENCH_FLAGS_OWNED = {"--out": "the sweep's folder holds the bench's files", "--jobs": "use `semcorr sweep --jobs`",
                     "--test-objects": "the objective is measured on validation pairs of the training family",
                     "--quick": "the validation pairs are objective.validation_pairs",
                     "--config": "the trial's parameters are the config"}
TOP_LEVEL = ("study", "trials", "objective", "base", "space", "sampler", "pruner", "enqueue", "storage",
             "heartbeat_s", "wandb")
STUDY_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Param:
    """One dimension of the search space: a config key (:data:`semcorr.sweep.keys.KEYS`) and its range
    (``low``/``high``, ``log``, ``step``) or its ``choices``. Its Optuna parameter name is the key."""

    key: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: tuple[Any, ...] | None = None

    @property
    def kind(self) -> str:
        """``"categorical"``, ``"int"`` or ``"float"``."""
        return "categorical" if self.choices is not None else KEYS[self.key].kind

    def as_dict(self) -> dict[str, Any]:
        """What identifies the dimension (stored with the study, compared on resume)."""
        if self.choices is not None:
            return {"choices": list(self.choices)}
        out: dict[str, Any] = {"low": self.low, "high": self.high, "log": self.log}
        if self.step is not None:
            out["step"] = self.step
        return out

    def grid(self) -> list[Any] | None:
        """Every value of a finite dimension (choices, or a range with a step, or an integer range without log);
        None for a continuous one."""
        if self.choices is not None:
            return list(self.choices)
        if self.kind == "int" and not self.log:
            return list(range(int(self.low), int(self.high) + 1, int(self.step or 1)))
        if self.step is not None:
            n = int(math.floor((self.high - self.low) / self.step + 1e-9))
            return [round(self.low + i * self.step, 12) for i in range(n + 1)]
        return None

    def contains(self, value: Any) -> bool:
        if self.choices is not None:
            return value in self.choices
        return isinstance(value, (int, float)) and not isinstance(value, bool) and self.low <= value <= self.high


@dataclass(frozen=True)
class Objective:
    """What a trial measures. ``kind``: ``"success"`` (the mean success of ``methods[0]`` of the ``bench``
    arguments on ``validation_pairs`` training-family pairs that no seed trains on), ``"fit"`` (``metric`` at the
    end of a ``semcorr fit`` run), or ``"python"`` (``target``, ``module:function`` or ``file.py:function``)."""

    kind: str
    direction: str
    metric: str | None = None
    bench: tuple[str, ...] = ()
    validation_pairs: int = 8
    target: str | None = None

    @property
    def task(self) -> str | None:
        return self.bench[0] if self.bench else None

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "direction": self.direction}
        if self.kind == "fit":
            out["metric"] = self.metric
        elif self.kind == "success":
            out.update(bench=list(self.bench), validation_pairs=self.validation_pairs)
        else:
            out["target"] = self.target
        return out


@dataclass(frozen=True)
class Component:
    """A sampler or pruner by name with the keyword arguments of its Optuna class."""

    name: str
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass
class SweepDefinition:
    """A checked sweep file. ``base_configs``: config files every ``fit`` trial starts from (in order);
    ``base_settings``: fit config keys (nested, as in a fit config) over them, under the trial's parameters;
    ``trials``: the study's budget of finished (complete or pruned) trials; ``seed``: the sampler's seed."""

    path: Path
    study: str
    trials: int
    objective: Objective
    space: tuple[Param, ...]
    sampler: Component
    seed: int
    pruner: Component
    base_configs: tuple[Path, ...] = ()
    base_settings: dict[str, Any] = field(default_factory=dict)
    enqueue: tuple[dict[str, Any], ...] = ()
    storage: str | None = None
    heartbeat_s: int = 60
    wandb: bool = True

    def at(self, key: str) -> str:
        """``"FILE, field \"key\""`` for messages."""
        return where(self.path, key)

    def fingerprint(self) -> dict[str, Any]:
        """What makes trials of a study comparable: the space, the objective and the base (config contents,
        settings). Stored with the study; a study of the same name with another fingerprint is refused."""
        import yaml

        configs = [yaml.safe_load(p.read_text()) for p in self.base_configs]
        return {"space": {p.key: p.as_dict() for p in self.space}, "objective": self.objective.as_dict(),
                "base": {"configs": configs, "settings": self.base_settings}}


def load_sweep(path: str | Path) -> SweepDefinition:
    """Read and check the sweep file ``path``; :class:`InputError` naming the file and the key."""
    path = Path(path)
    data = read_yaml(path, "no such sweep file; give one of sweeps/*.yaml (see docs/sweeps.md)")
    if not isinstance(data, dict):
        raise InputError(f"{path}: a sweep file is a mapping with `objective`, `space` and `trials` (see "
                         "docs/sweeps.md)")
    at = lambda key: where(path, key)  # noqa: E731
    unknown = [k for k in data if k not in TOP_LEVEL]
    if unknown:
        raise InputError(f"{at(unknown[0])}: unknown key; a sweep file has {', '.join(TOP_LEVEL)}")
    for needed in ("objective", "space", "trials"):
        if needed not in data:
            raise InputError(f"{at(needed)}: missing; every sweep file needs objective, space and trials")

    study = data.get("study", path.stem)
    if not isinstance(study, str) or not STUDY_NAME.match(study):
        raise InputError(f"{at('study')}: must be a name of letters, digits, '_', '.' and '-' (it names the "
                         f"study and its folder), got {study!r}")
    trials = _int(data["trials"], at("trials"), low=1)
    objective = _objective(data["objective"], path)
    space = _space(data["space"], path)
    base_configs, base_settings = _base(data.get("base"), path, objective)
    sampler, seed = _component(data.get("sampler", "tpe"), path, "sampler", SAMPLER_NAMES, with_seed=True)
    pruner, _ = _component(data.get("pruner", "none"), path, "pruner", PRUNER_NAMES)
    definition = SweepDefinition(
        path=path, study=study, trials=trials, objective=objective, space=space, sampler=sampler, seed=seed,
        pruner=pruner, base_configs=base_configs, base_settings=base_settings,
        storage=_storage(data.get("storage"), at("storage")),
        heartbeat_s=_int(data.get("heartbeat_s", 60), at("heartbeat_s"), low=1),
        wandb=_bool(data.get("wandb", True), at("wandb")))
    definition.enqueue = _enqueue(data.get("enqueue", []), definition)
    check_components(definition)  # the sampler's and pruner's arguments, a grid's finite space
    return definition


# ---------------------------------------------------------------------------- parts
def _int(value: Any, place: str, low: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{place}: must be an integer, got {value!r}")
    if low is not None and value < low:
        raise InputError(f"{place}: must be >= {low}, got {value}")
    return value


def _bool(value: Any, place: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"{place}: must be true or false, got {value!r}")
    return value


def _mapping(value: Any, place: str, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise InputError(f"{place}: must be a mapping ({what}), got {type(value).__name__} {value!r}")
    return value


def _objective(value: Any, path: Path) -> Objective:
    at = lambda key: where(path, f"objective.{key}" if key else "objective")  # noqa: E731
    data = _mapping(value, at(""), "kind, direction and the kind's own keys")
    kind = data.get("kind")
    if kind not in OBJECTIVE_KINDS:
        raise InputError(f"{at('kind')}: must be one of {', '.join(OBJECTIVE_KINDS)} (success: task success on "
                         f"validation pairs; fit: a validation metric of `semcorr fit`; python: your function), "
                         f"got {kind!r}")
    allowed = {"success": ("bench", "validation_pairs"), "fit": ("metric",), "python": ("target",)}[kind]
    for key in data:
        if key not in ("kind", "direction", *allowed):
            raise InputError(f"{at(key)}: not a key of a {kind} objective; it has kind, direction, "
                             f"{', '.join(allowed)}")
    default_direction = {"success": "maximize", "fit": "minimize", "python": None}[kind]
    direction = data.get("direction", default_direction)
    if direction not in DIRECTIONS:
        raise InputError(f"{at('direction')}: must be minimize or maximize, got {direction!r}")
    if kind == "fit":
        metric = data.get("metric", FIT_METRICS[0])
        if metric not in FIT_METRICS:
            raise InputError(f"{at('metric')}: {metric!r} is not logged by `semcorr fit`; one of "
                             f"{', '.join(FIT_METRICS)}")
        return Objective(kind, direction, metric=metric)
    if kind == "success":
        import shlex

        bench = data.get("bench")
        if isinstance(bench, str):
            bench = shlex.split(bench)
        if not (isinstance(bench, list) and bench and all(isinstance(a, str) for a in bench)):
            raise InputError(f"{at('bench')}: the `semcorr bench` arguments, a task first (e.g. \"mug-pour --shots 1 "
                             f"--seeds 2 --methods semcorr\"), got {data.get('bench')!r}")
        from semcorr.registry import list_tasks

        if bench[0] not in list_tasks():
            raise InputError(f"{at('bench')}: starts with the task, one of {', '.join(list_tasks())} (the "
                             f"`semcorr.tasks` plugins), got {bench[0]!r}")
        for arg in bench[1:]:
            flag = arg.split("=", 1)[0]
            if flag in BENCH_FLAGS_OWNED:
                raise InputError(f"{at('bench')}: {flag} is set by the sweep ({BENCH_FLAGS_OWNED[flag]}); take it "
                                 "out")
        n_val = _int(data.get("validation_pairs", 8), at("validation_pairs"), low=1)
        return Objective(kind, direction, bench=tuple(bench), validation_pairs=n_val)
    target = data.get("target")
    if not isinstance(target, str) or ":" not in target:
        raise InputError(f"{at('target')}: the objective function as module:function or file.py:function, got "
                         f"{target!r}")
    if direction is None:
        raise InputError(f"{at('direction')}: a python objective needs its direction, minimize or maximize")
    module, _, _ = target.rpartition(":")
    if module.endswith(".py") and not Path(module).is_absolute():
        target = f"{(path.parent / module).resolve()}:{target.rpartition(':')[2]}"
    return Objective(kind, direction, target=target)


def _space(value: Any, path: Path) -> tuple[Param, ...]:
    data = _mapping(value, where(path, "space"), "config key → {low, high, log, step} or {choices}")
    if not data:
        raise InputError(f"{where(path, 'space')}: empty; give at least one config key to search over")
    return tuple(_param(str(key), spec, path) for key, spec in data.items())


def _param(key: str, spec: Any, path: Path) -> Param:
    at = lambda sub="": where(path, f"space.{key}{sub}")  # noqa: E731
    config_key = check_key(key, at())
    if isinstance(spec, list):
        spec = {"choices": spec}
    spec = _mapping(spec, at(), "{low, high} with optional log and step, or {choices}")
    unknown = [k for k in spec if k not in ("low", "high", "log", "step", "choices")]
    if unknown:
        raise InputError(f"{at('.' + str(unknown[0]))}: unknown; a dimension has low, high, log, step, or choices")
    if "choices" in spec:
        if set(spec) != {"choices"}:
            raise InputError(f"{at()}: give either choices or a range (low, high), not both")
        choices = spec["choices"]
        if not isinstance(choices, list) or not choices:
            raise InputError(f"{at('.choices')}: must be a non-empty list, got {choices!r}")
        values = tuple(check_value(key, as_number(c), at(".choices")) for c in choices)
        if len(set(map(repr, values))) < len(values):
            raise InputError(f"{at('.choices')}: repeats a value ({list(values)})")
        return Param(key, choices=values)
    if config_key.kind == "choice":
        raise InputError(f"{at()}: {key} takes {config_key.domain()}; give them as choices")
    for bound in ("low", "high"):
        if bound not in spec:
            raise InputError(f"{at('.' + bound)}: missing; a range needs low and high")
    low, high = (check_value(key, as_number(spec[b]), at("." + b)) for b in ("low", "high"))
    log = _bool(spec.get("log", False), at(".log"))
    if low == high:
        raise InputError(f"{at()}: empty range (low = high = {low!r}); widen it, or set the value in base.settings")
    if low > high:
        raise InputError(f"{at()}: inverted range (low {low!r} > high {high!r}); swap them")
    if log and low <= 0:
        raise InputError(f"{at()}: a log range must lie above 0, but low is {low!r}; raise low (e.g. to "
                         f"{high / 100:g}) or set log: false")
    step = spec.get("step")
    if step is not None:
        step = as_number(step)
        if isinstance(step, bool) or not isinstance(step, (int, float)) or not step > 0:
            raise InputError(f"{at('.step')}: must be a number > 0, got {spec['step']!r}")
        if config_key.kind == "int" and int(step) != step:
            raise InputError(f"{at('.step')}: {key} is an integer; the step must be too, got {step!r}")
        if log:
            raise InputError(f"{at('.step')}: a log range has no step (Optuna samples it continuously); drop one")
        if step > high - low:
            raise InputError(f"{at('.step')}: {step!r} is larger than the range {low!r}–{high!r}")
        step = int(step) if config_key.kind == "int" else float(step)
    return Param(key, low=low, high=high, log=log, step=step)


def _base(value: Any, path: Path, objective: Objective) -> tuple[tuple[Path, ...], dict[str, Any]]:
    if value is None:
        return (), {}
    data = _mapping(value, where(path, "base"), "configs and settings")
    for key in data:
        if key not in ("configs", "settings"):
            raise InputError(f"{where(path, f'base.{key}')}: unknown; base has configs and settings")
    configs = data.get("configs", [])
    if isinstance(configs, str):
        configs = [configs]
    if not isinstance(configs, list) or not all(isinstance(c, str) for c in configs):
        raise InputError(f"{where(path, 'base.configs')}: must be a list of config files, got {configs!r}")
    if configs and objective.kind != "fit":
        raise InputError(f"{where(path, 'base.configs')}: only a fit objective starts from config files; for a "
                         f"{objective.kind} objective give the settings in base.settings")
    files = []
    for name in configs:
        file = (path.parent / name).resolve() if not Path(name).is_absolute() else Path(name)
        if not file.is_file():
            raise InputError(f"{where(path, 'base.configs')}: {name} ({file}) does not exist; config files are "
                             "relative to the sweep file")
        files.append(file)
    settings = data.get("settings", {}) or {}
    settings = _mapping(settings, where(path, "base.settings"), "fit config keys, nested as in a fit config")
    if objective.kind == "success":  # the bench understands the sweep keys only
        for key, v in flatten(settings).items():
            check_value(key, as_number(v), where(path, f"base.settings.{key}"))
    return tuple(files), settings


def _storage(value: Any, place: str) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or "://" not in value:
        raise InputError(f"{place}: must be an Optuna storage URL (sqlite:///FILE.db, "
                         f"postgresql+psycopg://USER@HOST:PORT/DB), got {value!r}")
    return value


def _enqueue(value: Any, definition: SweepDefinition) -> tuple[dict[str, Any], ...]:
    at = definition.at
    if not isinstance(value, list):
        raise InputError(f"{at('enqueue')}: must be a list of parameter sets (space key → value) tried first")
    out = []
    space = {p.key: p for p in definition.space}
    for i, entry in enumerate(value):
        entry = _mapping(entry, at(f"enqueue[{i}]"), "space key → value")
        params = {}
        for key, v in entry.items():
            if key not in space:
                raise InputError(f"{at(f'enqueue[{i}].{key}')}: not a key of the space ({', '.join(space)})")
            v = check_value(key, as_number(v), at(f"enqueue[{i}].{key}"))
            if not space[key].contains(v):
                raise InputError(f"{at(f'enqueue[{i}].{key}')}: {v!r} lies outside the space's "
                                 f"{space[key].as_dict()}")
            params[key] = v
        out.append(params)
    return tuple(out)


def _component(value: Any, path: Path, kind: str, names: tuple[str, ...], with_seed: bool = False
               ) -> tuple[Component, int]:
    """A sampler or pruner: ``name`` (or just the name) and its Optuna class's arguments; the sampler's
    ``seed`` (default 0) is taken out."""
    place = where(path, kind)
    if isinstance(value, str):
        value = {"name": value}
    data = dict(_mapping(value, place, "name and the Optuna class's arguments"))
    name = data.pop("name", None)
    if name not in names:
        raise InputError(f"{place}: unknown {kind} {name!r}; one of {', '.join(names)}")
    seed = _int(data.pop("seed", 0), where(path, f"{kind}.seed"), low=0) if with_seed else 0
    return Component(name, data), seed
