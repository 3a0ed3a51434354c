"""Optuna samplers and pruners by name, with the keyword arguments a sweep file gives them.

``sampler: {name: tpe, seed: 0, n_startup_trials: 8}`` → ``optuna.samplers.TPESampler(seed=…, n_startup_trials=8)``;
``pruner: {name: median, n_startup_trials: 4}`` → ``optuna.pruners.MedianPruner(n_startup_trials=4)``. Unknown names
and arguments are :class:`~semcorr.errors.InputError` naming the file and key, found before any trial.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Any

from semcorr.errors import InputError

if TYPE_CHECKING:
    from semcorr.sweep.definition import SweepDefinition

#: sampler name → the ``optuna.samplers`` class
SAMPLERS = {"tpe": "TPESampler", "random": "RandomSampler", "grid": "GridSampler", "qmc": "QMCSampler",
            "cmaes": "CmaEsSampler", "gp": "GPSampler"}
#: samplers that draw each trial's values with their own random state: they are seeded with the sweep's seed plus
#: the trial's number, so a resumed study draws what an uninterrupted one would, and workers sharing a study do
#: not draw the same values. The others (grid, qmc, cmaes) keep one seed: their sequence lives in the storage.
RESEEDED_PER_TRIAL = ("tpe", "random", "gp")
#: pruner name → the ``optuna.pruners`` class
PRUNERS = {"none": "NopPruner", "median": "MedianPruner", "percentile": "PercentilePruner",
           "successive_halving": "SuccessiveHalvingPruner", "hyperband": "HyperbandPruner",
           "threshold": "ThresholdPruner"}
SAMPLER_NAMES = tuple(SAMPLERS)
PRUNER_NAMES = tuple(PRUNERS)
#: arguments the sweep fills in itself
_OWN = {"seed", "search_space"}


def _check_kwargs(cls: type, kwargs: dict[str, Any], definition: SweepDefinition, kind: str) -> None:
    params = inspect.signature(cls.__init__).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    allowed = [n for n, p in params.items() if n != "self" and n not in _OWN
               and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]
    for key in kwargs:
        if key in _OWN or (key not in allowed and not takes_any):
            raise InputError(f"{definition.at(f'{kind}.{key}')}: not an argument of optuna's {cls.__name__}; it takes "
                             f"{', '.join(allowed) or 'none'}")


def make_sampler(definition: SweepDefinition, seed: int):
    """The definition's sampler, seeded with ``seed``."""
    import optuna

    cls = getattr(optuna.samplers, SAMPLERS[definition.sampler.name])
    kwargs = dict(definition.sampler.kwargs)
    if definition.sampler.name == "grid":
        kwargs["search_space"] = grid_space(definition)
    return cls(seed=seed, **kwargs)


def make_pruner(definition: SweepDefinition):
    import optuna

    return getattr(optuna.pruners, PRUNERS[definition.pruner.name])(**definition.pruner.kwargs)


def grid_space(definition: SweepDefinition) -> dict[str, list[Any]]:
    """Every value of every dimension, for the grid sampler; :class:`InputError` for a continuous one."""
    space = {}
    for p in definition.space:
        values = p.grid()
        if values is None:
            raise InputError(f"{definition.at('space.' + p.key)}: the grid sampler needs a finite set of values; "
                             "give choices, or a step")
        space[p.key] = values
    return space


def grid_size(definition: SweepDefinition) -> int | None:
    """The number of points of a grid sampler's space (None for the other samplers)."""
    if definition.sampler.name != "grid":
        return None
    n = 1
    for values in grid_space(definition).values():
        n *= len(values)
    return n


def check_components(definition: SweepDefinition) -> None:
    """Build the sampler and the pruner once, so a wrong argument is an error before any trial."""
    import warnings

    import optuna

    for kind, component, table, module in (("sampler", definition.sampler, SAMPLERS, optuna.samplers),
                                           ("pruner", definition.pruner, PRUNERS, optuna.pruners)):
        cls = getattr(module, table[component.name])
        _check_kwargs(cls, component.kwargs, definition, kind)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # experimental-feature warnings
                make_sampler(definition, definition.seed) if kind == "sampler" else make_pruner(definition)
        except InputError:
            raise
        except (TypeError, ValueError) as exc:
            raise InputError(f"{definition.at(kind)}: optuna's {cls.__name__} refuses {component.kwargs} "
                             f"({' '.join(str(exc).split())})") from None
