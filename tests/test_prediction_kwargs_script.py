"""``benchmarks/prediction_kwargs.py``: the bench with a model's prediction-only arguments set otherwise."""

from __future__ import annotations

import json
from dataclasses import replace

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
    for argv in (["semcorr_rev", "levels=3", "--", "mug-rack"],  # not a prediction-only argument
                 ["semcorr_rev", "anchor=contact"],  # no bench arguments
                 ["semcorr_rev", "--", "mug-rack"]):  # no KEY=VALUE
        with pytest.raises(SystemExit) as exit_:
            script.main(argv)
        assert exit_.value.code == 2


def test_the_setting_reaches_methods_that_set_the_argument_themselves_and_is_undone_after(monkeypatch):
    """A method's own model arguments go over its profile's: the script sets the value there too, and puts
    profiles and methods back as they were."""
    from semcorr.bench.command import parse
    from semcorr.bench.methods import METHODS, PROFILES

    own = replace(METHODS["semcorr-rev-whole"], model_kwargs={"anchor": "origin", "b_frame": "revolution"})
    monkeypatch.setitem(METHODS, "rev-own-anchor", own)

    def cfg():  # the bench's configuration as the script's bench command parses it
        return parse("mug-rack", ["--profile", "smoke", "--methods", "rev-own-anchor,semcorr-rev-whole",
                                  "--out", "unused"])[0]

    before = {name: dict(p.model_kwargs["semcorr_rev"]) for name, p in PROFILES.items()}
    assert cfg().model_kwargs("rev-own-anchor")[1]["anchor"] == "origin"
    with _script().overridden("semcorr_rev", {"anchor": "contact"}):
        for method in ("rev-own-anchor", "semcorr-rev-whole"):
            assert cfg().model_kwargs(method)[1]["anchor"] == "contact"
        assert METHODS["rev-own-anchor"].model_kwargs["b_frame"] == "revolution"
    assert METHODS["rev-own-anchor"] is own
    assert cfg().model_kwargs("rev-own-anchor")[1]["anchor"] == "origin"
    assert {name: p.model_kwargs["semcorr_rev"] for name, p in PROFILES.items()} == before


@pytest.mark.slow
def test_the_run_is_evaluated_again_with_the_setting(tmp_path):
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
    assert _script().main(["semcorr_rev", "anchor=contact", "--", *args]) == 0
    assert PROFILES["smoke"].model_kwargs["semcorr_rev"] == before
    record = json.loads(record_path.read_text())
    assert record["checkpoint_reused"] and record["config"]["prediction_kwargs"]["anchor"] == "contact"
