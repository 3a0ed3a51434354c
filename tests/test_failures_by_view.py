"""``benchmarks/failures_by_view.py``: a frame model's frame of A per test scene, against the mug's own axes,
beside each scene's outcome in every seed of a bench run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scripts import benchmark_script


def _script():
    return benchmark_script("failures_by_view")


def test_the_frame_is_read_in_the_body_frame():
    """A frame with the body's own axes, seen from a turned camera, has no error; turned about the axis by 20°
    its handle is 20° off; a half-turn about x (the handle kept, the axis reversed) has its sign wrong."""
    script = _script()
    R_cb = Rotation.random(random_state=1).as_matrix()  # the body's axes in the camera frame (columns)
    right = script.frame_errors(R_cb.T, R_cb)  # rows: the body's axes in the camera frame
    assert right["axis_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert right["sign_right"] and right["handle_error_deg"] == pytest.approx(0.0, abs=1e-6)
    about_axis = Rotation.from_euler("z", 20, degrees=True).as_matrix()
    turned = script.frame_errors(about_axis.T @ R_cb.T, R_cb)
    assert turned["handle_error_deg"] == pytest.approx(20.0, abs=1e-6) and turned["sign_right"]
    flipped = script.frame_errors(np.diag([1.0, -1.0, -1.0]) @ R_cb.T, R_cb)
    assert not flipped["sign_right"]
    assert flipped["axis_error_deg"] == pytest.approx(0.0, abs=1e-6)
    tilted = script.frame_errors(Rotation.from_euler("x", 30, degrees=True).as_matrix().T @ R_cb.T, R_cb)
    assert tilted["axis_error_deg"] == pytest.approx(30.0, abs=1e-6)


@pytest.mark.parametrize(("view", "group"), [
    ({"handle_in_view": True, "sign_right": True, "handle_error_deg": 5.0}, 0),
    ({"handle_in_view": True, "sign_right": True, "handle_error_deg": -45.0}, 1),
    ({"handle_in_view": True, "sign_right": False, "handle_error_deg": 5.0}, 2),
    ({"handle_in_view": False, "sign_right": True, "handle_error_deg": 1.0}, 3),
    ({"handle_in_view": False, "sign_right": False, "handle_error_deg": 90.0}, 3),
])
def test_scenes_are_grouped_by_what_the_view_gave(view, group):
    script = _script()
    assert script.group_of(view) == script.GROUPS[group]


def test_records_are_read_per_shots_and_seed_and_summarised(tmp_path):
    """The run's records of the method (other methods' and stray files left out), and each group's success
    over every seed of its scenes."""
    script = _script()
    for method, shots, seed, success in [("m", 1, 0, [1.0, 0.0]), ("m", 1, 1, [1.0, 1.0]), ("m", 5, 0, [0.0, 0.0]),
                                         ("other", 1, 0, [0.0, 0.0])]:
        folder = tmp_path / "runs" / method / f"shots{shots}"
        folder.mkdir(parents=True, exist_ok=True)
        details = [{"scene": f"s{k}", "success": x} for k, x in enumerate(success)]
        (folder / f"seed{seed}.json").write_text(json.dumps({"details": details}))
    (tmp_path / "runs" / "m" / "shots1" / "seedx.json").write_text("{}")
    records = script.read_records(tmp_path, "m", None)
    assert sorted(records) == [1, 5] and sorted(records[1]) == [0, 1]
    assert sorted(script.read_records(tmp_path, "m", 5)) == [5]
    outcomes = {}
    for seed in sorted(records[1]):
        for d in records[1][seed]["details"]:
            outcomes.setdefault(d["scene"], []).append(d["success"])
    views = [{"scene": "s0", "group": script.GROUPS[0]}, {"scene": "s1", "group": script.GROUPS[3]}]
    rows = {r["group"]: r for r in script.summarise(views, outcomes)}
    assert rows[script.GROUPS[0]] == {"group": script.GROUPS[0], "scenes": 1, "outcomes": 2, "success": 1.0}
    assert rows[script.GROUPS[3]]["success"] == pytest.approx(0.5)
    assert rows[script.GROUPS[1]]["success"] is None and rows[script.GROUPS[1]]["scenes"] == 0


def test_a_run_without_records_is_refused(tmp_path, capsys):
    script = _script()
    assert script.main(["--run", str(tmp_path), "--out", str(tmp_path / "o.json"), "--", "mug-rack"]) == 2
    assert "no records of semcorr-rev-whole" in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists()
