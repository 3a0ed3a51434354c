"""The search space → a trial's config: its parameters drawn from Optuna, then the settings it runs with.

A trial's parameters are ``{config key: value}`` (the Optuna parameter names are the keys themselves); its
settings are the definition's ``base.settings`` with the parameters nested over them, written as a config file
(``overrides.yaml``) in the layout ``semcorr fit --config`` and ``semcorr bench --config`` read.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from semcorr.paths import atomic_write_text
from semcorr.sweep.keys import deep_merge, nest

if TYPE_CHECKING:
    from semcorr.sweep.definition import Param, SweepDefinition


def suggest(trial, space: tuple[Param, ...]) -> dict[str, Any]:
    """Draw every dimension of ``space`` for an Optuna ``trial``: ``{key: value}``."""
    params: dict[str, Any] = {}
    for p in space:
        if p.choices is not None:
            params[p.key] = trial.suggest_categorical(p.key, list(p.choices))
        elif p.kind == "int":
            params[p.key] = trial.suggest_int(p.key, int(p.low), int(p.high), step=int(p.step or 1), log=p.log)
        else:
            params[p.key] = trial.suggest_float(p.key, float(p.low), float(p.high), step=p.step, log=p.log)
    return params


def sample_params(space: tuple[Param, ...]) -> dict[str, Any]:
    """One point of ``space`` without a study (its low ends and first choices): what the checks before the
    first trial build a config from."""
    return {p.key: p.choices[0] if p.choices is not None else p.low for p in space}


def trial_settings(definition: SweepDefinition, params: dict[str, Any]) -> dict[str, Any]:
    """The trial's settings as a nested config: ``base.settings`` with the parameters over them."""
    return deep_merge(definition.base_settings, nest(params))


def to_yaml(settings: dict[str, Any], header: str = "") -> str:
    """A nested config as YAML (keys in the order given), after ``header`` (comment lines)."""
    import yaml

    body = yaml.safe_dump(settings, sort_keys=False, default_flow_style=False)
    return header + body


def write_settings(path: Path, settings: dict[str, Any], header: str = "") -> Path:
    """Write a nested config to ``path`` atomically."""
    return atomic_write_text(path, to_yaml(settings, header))
