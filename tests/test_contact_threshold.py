"""``benchmarks/contact_threshold.py``: success against the contact threshold from `semcorr bench` runs."""

import json
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def script():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import contact_threshold
    finally:
        sys.path.pop(0)
    return contact_threshold


def _run(folder: Path, d_thres: float, per_seed: dict[str, list[float]], **changes) -> Path:
    """A bench output folder whose results.json has the fields the script reads (as `semcorr bench` writes them)."""
    methods = {m: {"shots": {"1": {"mean": sum(v) / len(v), "stderr": 0.05, "per_seed": v}}} for m, v in per_seed.items()}
    results = {"task": "mug-pour", "setting": "upright", "backbone": "dinov2_vits14", "profile": "cpu",
               "quick": False, "refine": True, "yaws": 8, "novel_roi": "matcher", "test_objects": "novel",
               "part_matcher": "affcorrs", "steps": 1000, "n_test_pairs": 25, "d_thres": d_thres,
               "yaw_frame": "none", "training": {"lr": 1e-4, "view_augment": 0.5, "model_kwargs": {}},
               "methods": methods, "train_pairs": {"1": [[13], [12]]}, **changes}
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(results))
    return folder


def test_runs_are_ordered_by_threshold_and_written(tmp_path, script, capsys):
    wide = _run(tmp_path / "d10", 0.10, {"semcorr": [0.7, 0.5], "semcorr-nosem": [0.4, 0.2], "taxpose": [0.8, 0.8]})
    narrow = _run(tmp_path / "d3", 0.03, {"semcorr": [0.3, 0.1], "semcorr-nosem": [0.5, 0.5]})
    out = tmp_path / "out"
    assert script.main([str(wide), str(narrow), "--out", str(out)]) == 0
    summary = json.loads((out / "contact_threshold.json").read_text())
    assert summary["runs"] == [str(narrow), str(wide)] and summary["shots"] == 1
    assert list(summary["methods"]) == ["semcorr", "semcorr-nosem"]  # taxpose: not in every run
    assert [p["d_thres"] for p in summary["methods"]["semcorr"]] == [0.03, 0.10]
    assert [p["mean"] for p in summary["methods"]["semcorr-nosem"]] == pytest.approx([0.5, 0.3])
    assert (out / "success_vs_threshold.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "| contact threshold | `semcorr` | `semcorr-nosem` |" in printed
    assert printed.index("| 3 cm | 20 ± 5 % (n=2) | 50 ± 5 % (n=2) |") < printed.index("| 10 cm | 60 ± 5 % (n=2)")
    assert script.main([str(wide), str(narrow), "--methods", "taxpose", "--out", str(out)]) == 2
    assert "no 1-shot result of 'taxpose'" in capsys.readouterr().err


@pytest.mark.parametrize("case, message", [
    ("other_steps", "steps is 3000"),
    ("other_view_augment", "training is {'lr': 0.0001, 'view_augment': 0.9"),
    ("same_threshold", "same contact threshold"),
    ("other_pairs", "other 1-shot training pairs"),
    ("old_results", "has no 'd_thres'"),
    ("no_training", "has no 'training'"),
    ("no_results", "no such file"),
])
def test_runs_that_differ_in_more_than_the_threshold_are_refused(tmp_path, script, capsys, case, message):
    a = _run(tmp_path / "a", 0.03, {"semcorr": [0.5]})
    second = {"other_steps": dict(d_thres=0.06, steps=3000), "same_threshold": dict(d_thres=0.03),
              "other_view_augment": dict(d_thres=0.06, training={"lr": 1e-4, "view_augment": 0.9, "model_kwargs": {}}),
              "other_pairs": dict(d_thres=0.06, train_pairs={"1": [[4], [9]]}),
              "old_results": dict(d_thres=0.06), "no_training": dict(d_thres=0.06),
              "no_results": dict(d_thres=0.06)}[case]
    b = _run(tmp_path / "b", per_seed={"semcorr": [0.6]}, **second)
    if case == "old_results":
        results = json.loads((b / "results.json").read_text())
        del results["d_thres"]
        (b / "results.json").write_text(json.dumps(results))
    if case == "no_training":
        results = json.loads((b / "results.json").read_text())
        del results["training"]
        (b / "results.json").write_text(json.dumps(results))
    if case == "no_results":
        (b / "results.json").unlink()
    assert script.main([str(a), str(b), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing half-written
