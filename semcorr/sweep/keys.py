"""The config keys a sweep can set: the settings that mean the same to ``semcorr fit`` and ``semcorr bench``.

A key is a ``semcorr fit`` config key written with dots (``data.roi_kwargs.d_thres`` is ``data: {roi_kwargs:
{d_thres: …}}`` in a fit config). Each one also names the bench setting it sets, so a YAML file of these keys
(the best parameters of a study, say) is accepted as it is by ``semcorr fit --config FILE`` and by ``semcorr
bench … --config FILE``. This module is light (no optuna, no torch): the bench imports it to read ``--config``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from semcorr.defaults import YAW_FRAMES
from semcorr.errors import InputError, where


#: ``CrossPoseModule``'s default weight of each loss (lambda_disp, lambda_corr, lambda_cons; eq 12)
DEFAULT_LOSS_WEIGHT = 1.0


@dataclass(frozen=True)
class ConfigKey:
    """One settable key: its value kind (``"float"``, ``"int"`` or ``"choice"``), the values it may take
    (``low``/``high`` inclusive bounds, ``low_open``: the low bound itself is excluded; or ``choices``), and
    the bench setting it sets (``bench``: a ``BenchConfig`` field, or ``profile.FIELD`` /
    ``profile.loss_weights.NAME`` of its ``Profile``)."""

    key: str
    kind: str
    bench: str
    help: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    choices: tuple[Any, ...] = field(default_factory=tuple)

    def domain(self) -> str:
        """The values allowed, in words (for messages)."""
        if self.kind == "choice":
            return "one of " + ", ".join(map(repr, self.choices))
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        return f"{'an integer' if self.kind == 'int' else 'a number'} in {'(' if self.low_open else '['}{lo}, {hi}]"

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is not a value of this key (None when it is)."""
        if self.kind == "choice":
            return None if value in self.choices else f"must be {self.domain()}, got {value!r}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be {self.domain()}, got {value!r}"
        if self.kind == "int" and int(value) != value:
            return f"must be an integer, got {value!r}"
        if not math.isfinite(value):
            return f"must be finite, got {value!r}"
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return f"must be {self.domain()}, got {value!r}"
        if self.high is not None and value > self.high:
            return f"must be {self.domain()}, got {value!r}"
        return None


def _keys(*keys: ConfigKey) -> dict[str, ConfigKey]:
    return {k.key: k for k in keys}


#: every key a sweep's space (and a best-parameters file) may hold
KEYS: dict[str, ConfigKey] = _keys(
    ConfigKey("data.roi_kwargs.d_thres", "float", "d_thres", "contact threshold of the regions of interaction "
              "(eq 3), metres", low=0.0, low_open=True),
    ConfigKey("model.lambda_disp", "float", "profile.loss_weights.lambda_disp", "weight of the displacement loss "
              "(eq 9, 12)", low=0.0),
    ConfigKey("model.lambda_corr", "float", "profile.loss_weights.lambda_corr", "weight of the correspondence loss "
              "(eq 10, 12)", low=0.0),
    ConfigKey("model.lambda_cons", "float", "profile.loss_weights.lambda_cons", "weight of the consistency loss "
              "(eq 11, 12)", low=0.0),
    ConfigKey("model.lr", "float", "profile.lr", "Adam learning rate", low=0.0, low_open=True),
    ConfigKey("model.yaw_frame", "choice", "profile.yaw_frame", "yaw of the model's normalised input frame",
              choices=tuple(YAW_FRAMES)),
    ConfigKey("data.view_augment", "float", "profile.view_augment", "probability of the view augmentation per "
              "object", low=0.0, high=1.0),
    ConfigKey("data.scale_augment", "float", "profile.scale_augment", "largest relative change of the scene's size "
              "in training (0 = off)", low=0.0, high=1.0),
    ConfigKey("data.steps", "int", "profile.steps", "training steps", low=1),
    ConfigKey("data.batch_size", "int", "profile.batch_size", "training batch size", low=1),
    ConfigKey("data.num_points", "int", "profile.num_points", "points per object in training", low=1),
)


def known_keys() -> str:
    return ", ".join(KEYS)


def check_key(key: str, place: str) -> ConfigKey:
    """The :class:`ConfigKey` of ``key``; :class:`InputError` naming ``place`` (file and field) when it is none."""
    if key not in KEYS:
        import difflib

        close = difflib.get_close_matches(key, KEYS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise InputError(f"{place}: {key!r} is not a key a sweep can set{hint}; the keys: {known_keys()}")
    return KEYS[key]


def check_value(key: str, value: Any, place: str) -> Any:
    """``value`` as the key's type (an int key keeps ints, a float key takes ints and numeric strings such as
    YAML's ``1e-3``); :class:`InputError` naming ``place`` when it is out of the key's domain."""
    spec = check_key(key, place)
    if spec.kind != "choice":
        value = as_number(value)
        if spec.kind == "float" and isinstance(value, int):
            value = float(value)
    problem = spec.problem(value)
    if problem:
        raise InputError(f"{place}: {key} {problem}")
    return int(value) if spec.kind == "int" else value


def as_number(value: Any) -> Any:
    """Numbers stay; strings that read as numbers (YAML 1.1 reads ``1e-3`` as a string) become floats;
    anything else is returned as it is (for the caller's check to refuse)."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"data.roi_kwargs.d_thres": 0.05}`` → ``{"data": {"roi_kwargs": {"d_thres": 0.05}}}``."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def flatten(nested: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Inverse of :func:`nest`: the leaves of a nested mapping under their dotted keys."""
    out: dict[str, Any] = {}
    for key, value in nested.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, mapping by mapping (``over`` wins on leaves)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def read_yaml(path: Path, missing: str) -> Any:
    """The parsed YAML file ``path``; :class:`InputError` naming it when it does not exist (``missing``: what to
    say then) or is not valid YAML."""
    import yaml

    if not path.is_file():
        raise InputError(f"{path}: {missing}")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None


def read_config(path: str | Path) -> dict[str, Any]:
    """The settings of a YAML file of sweep keys (fit config layout), flat and checked: ``{key: value}``.
    :class:`InputError` naming the file (and the key) when it cannot be read, is not a mapping, or holds a key
    or value a sweep cannot set."""
    path = Path(path)
    data = read_yaml(path, "no such file; give a YAML file of config keys (e.g. the best.yaml of `semcorr sweep`)")
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InputError(f"{path}: must be a mapping of config keys (e.g. `model: {{lr: 0.001}}`), got "
                         f"{type(data).__name__}")
    return {key: check_value(key, value, where(path, key)) for key, value in flatten(data).items()}


@dataclass
class BenchSettings:
    """Sweep keys turned into ``semcorr bench`` settings: ``d_thres`` (None = not set) and ``apply(profile)``
    for the rest. Flags given on the bench's command line as well override them."""

    settings: dict[str, Any]

    @property
    def d_thres(self) -> float | None:
        return self.settings.get("data.roi_kwargs.d_thres")

    def apply(self, profile: Any) -> Any:
        """Set the profile fields of the settings on ``profile`` (a ``semcorr.bench.methods.Profile``), in place;
        the loss weights go into a new ``loss_weights`` mapping (the profile's default is never changed)."""
        for key, value in self.settings.items():
            target = KEYS[key].bench
            if not target.startswith("profile."):
                continue
            name = target.removeprefix("profile.")
            if name.startswith("loss_weights."):
                weights = {**profile.loss_weights, name.removeprefix("loss_weights."): value}
                # a default weight is left out, so the bench's training key stays that of a default run
                profile.loss_weights = {k: v for k, v in weights.items() if v != DEFAULT_LOSS_WEIGHT}
            else:
                setattr(profile, name, value)
        return profile


def bench_settings(path: str | Path) -> BenchSettings:
    """:class:`BenchSettings` of the YAML file ``path`` (:func:`read_config`)."""
    return BenchSettings(read_config(path))
