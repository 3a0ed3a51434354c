"""``benchmarks/prediction_kwargs.py``: the bench with a model's prediction-only arguments set otherwise."""

from __future__ import annotations

import json

import pytest
from scripts import benchmark_script


def _script():
    return benchmark_script("prediction_kwargs")


def test_only_declared_prediction_arguments_are_taken_and_values_are_yaml():
    script = _script()
    assert script.parse_settings("semcorr_rev", ["anchor=contact", "anchor_points=8"]) == {"anchor": "contact",
                                                                                          "anchor_points": 8}
    with pytest.raises(ValueError, match="'levels' is not a prediction-only argument of model 'semcorr_rev'"):
        script.parse_settings("semcorr_rev", ["levels=3"])
    with pytest.raises(ValueError, match="give KEY=VALUE"):
        script.parse_settings("semcorr_rev", ["anchor"])
    assert script.main(["semcorr_rev", "levels=3", "--", "mug-rack"]) == 2
    assert script.main(["semcorr_rev", "anchor=contact"]) == 2  # no bench arguments


@pytest.mark.slow
def test_the_run_is_evaluated_again_with_the_setting(tmp_path, monkeypatch):
    """A smoke run, then the script on it: the checkpoint is reused and the record names the new value."""
    from semcorr.bench.methods import PROFILES
    from semcorr.cli import main

    out = tmp_path / "rack"
    args = ["mug-rack", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--methods", "semcorr-rev-whole",
            "--out", str(out)]
    assert main(["bench", *args]) == 0
    record_path = out / "runs" / "semcorr-rev-whole" / "shots1" / "seed0.json"
    assert "anchor" not in json.loads(record_path.read_text())["config"]["prediction_kwargs"]
    before = dict(PROFILES["smoke"].model_kwargs["semcorr_rev"])
    try:
        assert _script().main(["semcorr_rev", "anchor=contact", "--", *args]) == 0
    finally:
        PROFILES["smoke"].model_kwargs["semcorr_rev"] = before
    record = json.loads(record_path.read_text())
    assert record["checkpoint_reused"] and record["config"]["prediction_kwargs"]["anchor"] == "contact"
