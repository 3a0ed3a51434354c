"""`semcorr bench` with a model's prediction-only arguments set otherwise than the profile sets them.

A model's ``prediction_kwargs`` (``semcorr.contracts.model.CrossPoseModel``) change how it predicts, never its
training, so a bench run's checkpoints serve for other values: the bench evaluates them again (it observes
their training pairs again) instead of training. Copy a finished run first, so both sets of records stay:

    cp -r RUN RUN-origin
    python benchmarks/prediction_kwargs.py semcorr_rev anchor=origin -- mug-pour --shots 1 --seeds 5 \\
        --methods semcorr-rev-whole,semcorr-whole,taxpose --max-points 256 --jobs 2 --out RUN-origin

The records of the other methods are kept as they are (their keys do not change). Values are YAML
(``anchor_points=8`` is a number). Only the model's declared prediction-only arguments are accepted.
"""

from __future__ import annotations

import sys
from typing import Any

import yaml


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


def override(model: str, settings: dict[str, Any]) -> None:
    """Sets ``settings`` on ``model``'s arguments in every bench profile (in this process)."""
    from semcorr.bench.methods import PROFILES

    for profile in PROFILES.values():
        if model in profile.model_kwargs:
            profile.model_kwargs[model] = {**profile.model_kwargs[model], **settings}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv or argv.index("--") < 2:
        print("usage: prediction_kwargs.py MODEL KEY=VALUE [KEY=VALUE ...] -- TASK [bench flags]", file=sys.stderr)
        return 2
    split = argv.index("--")
    model, items, bench = argv[0], argv[1:split], argv[split + 1:]
    try:
        settings = parse_settings(model, items)
    except (ValueError, yaml.YAMLError) as exc:
        print(f"prediction_kwargs.py: {exc}", file=sys.stderr)
        return 2
    override(model, settings)
    from semcorr.cli import main as semcorr_main

    return int(semcorr_main(["bench", *bench]) or 0)


if __name__ == "__main__":
    sys.exit(main())
