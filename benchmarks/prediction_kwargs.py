"""`semcorr bench` with a model's prediction-only arguments set otherwise than the profile sets them.

A model's ``prediction_kwargs`` (``semcorr.contracts.model.CrossPoseModel``) change how it predicts, never its
training, so a bench run's checkpoints serve for other values: the bench evaluates them again (it observes
their training pairs again) instead of training. Copy a finished run first, so both sets of records stay:

    cp -r RUN RUN-origin
    python benchmarks/prediction_kwargs.py semcorr_rev anchor=origin -- mug-pour --shots 1 --seeds 5 \\
        --methods semcorr-rev-whole,semcorr-whole,taxpose --max-points 256 --jobs 2 --out RUN-origin

The records of the other methods are kept as they are (their keys do not change). Values are YAML
(``anchor_points=8`` is a number). Only the model's declared prediction-only arguments are accepted. The values
go over every profile's arguments for the model and over those a method of it sets itself.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import yaml

from semcorr.bench.script_args import parse_script_args


def parse_settings(model: str, items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` items (values YAML) as a dict; ``ValueError`` for an item without ``=`` or a key that is not
    a prediction-only argument of the registered model ``model``."""
    from semcorr.bench.oneshot import model_prediction_kwargs

    allowed = model_prediction_kwargs(model)
    settings: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"{item!r}: give KEY=VALUE")
        if key not in allowed:
            raise ValueError(f"{key!r} is not a prediction-only argument of model {model!r} (its: "
                             f"{', '.join(allowed) or 'none'})")
        settings[key] = yaml.safe_load(value)
    return settings


@contextlib.contextmanager
def overridden(model: str, settings: dict[str, Any]) -> Iterator[None]:
    """Within the block, ``settings`` over ``model``'s arguments in every bench profile and in every method of
    that model that sets one of them itself (a method's own arguments go over its profile's, so setting the
    profile's alone would not reach it); both as they were afterwards (in this process)."""
    from semcorr.bench.methods import METHODS, PROFILES

    profiles = {name: dict(p.model_kwargs[model]) for name, p in PROFILES.items() if model in p.model_kwargs}
    methods = {name: m for name, m in METHODS.items() if m.model == model and set(m.model_kwargs) & set(settings)}
    try:
        for name in profiles:
            PROFILES[name].model_kwargs[model] = {**profiles[name], **settings}
        for name, m in methods.items():
            METHODS[name] = replace(m, model_kwargs={**m.model_kwargs, **settings})
        yield
    finally:
        for name, kwargs in profiles.items():
            PROFILES[name].model_kwargs[model] = kwargs
        METHODS.update(methods)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="the registered model whose prediction-only arguments to set (semcorr_rev)")
    parser.add_argument("settings", nargs="+", metavar="KEY=VALUE", help="its arguments, values YAML")
    args, bench = parse_script_args(parser, argv, example="mug-pour --shots 1 --out RUN-COPY")
    try:
        settings = parse_settings(args.model, args.settings)
    except (ValueError, yaml.YAMLError) as exc:
        parser.error(str(exc))
    from semcorr.cli import main as semcorr_main

    with overridden(args.model, settings):
        return int(semcorr_main(["bench", *bench]) or 0)


if __name__ == "__main__":
    sys.exit(main())
