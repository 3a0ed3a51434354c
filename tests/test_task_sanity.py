"""benchmarks/task_sanity.py: a task's oracle and random poses on its test scenes, its table, JSON and pictures."""

from __future__ import annotations

import json

import cv2
from scripts import benchmark_script


def _load():
    return benchmark_script("task_sanity")


def test_task_sanity_measures_the_oracle_and_random_poses(tmp_path, capsys):
    out = tmp_path / "sanity.json"
    res = _load().main(["--task", "organiser", "--out", str(out), "--pairs", "2", "--random", "2",
                        "--pictures", str(tmp_path / "pictures")])
    assert json.loads(out.read_text()) == res
    for family in ("train", "test"):
        f = res["families"][family]
        assert f["pairs"] == 2 and f["oracle"] == 1.0 and f["random_poses"] == 4 and f["random"] <= 0.5
    assert "| test | 2 | 100 % | 4 |" in capsys.readouterr().out
    assert len(res["pictures"]) == 4
    for path in res["pictures"]:
        image = cv2.imread(path)
        assert image is not None and image.shape[2] == 3
    demo = cv2.imread(str(tmp_path / "pictures" / "organiser_train_demonstration.png"))
    oracle = cv2.imread(str(tmp_path / "pictures" / "organiser_train_oracle.png"))
    assert demo.shape[1] == 2 * oracle.shape[1]  # first and last frame side by side
