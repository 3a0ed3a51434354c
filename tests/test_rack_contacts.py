"""``benchmarks/rack_contacts.py``: where a mug placed at a pose touches the rack, in the mug's own frame."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scripts import benchmark_script

from semcorr.sim.assets import generate_mug, generate_rack
from semcorr.sim.oracle import hang_pose


def _script():
    return benchmark_script("rack_contacts")


def test_contacts_are_read_in_the_mug_frame_and_told_handle_from_body():
    """Points placed at known places of a turned and moved mug come back at them: distance from the axis,
    angle about it from +x, height; beyond the outer radius (and the margin) on the handle; deepest first."""
    script = _script()
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=3).as_matrix()
    T[:3, 3] = [0.3, -0.1, 0.2]
    local = np.array([[0.05, 0.0, 0.07], [0.0, -0.03, 0.02], [0.0405, 0.0, 0.05]])  # handle, body, within margin
    world = local @ T[:3, :3].T + T[:3, 3]
    rows = script.contacts_in_mug_frame(world, np.array([0.001, 0.004, 0.0]), T, outer_radius=0.04)
    assert [r["part"] for r in rows] == ["body", "handle", "body"]  # by depth: 4, 1, 0 mm
    body, handle, edge = rows
    assert body["r_mm"] == pytest.approx(30.0, abs=0.1) and body["angle_deg"] == pytest.approx(-90.0, abs=0.1)
    assert body["z_mm"] == pytest.approx(20.0, abs=0.1) and body["depth_mm"] == pytest.approx(4.0)
    assert handle["r_mm"] == pytest.approx(50.0, abs=0.1) and handle["angle_deg"] == pytest.approx(0.0, abs=0.1)
    assert edge["r_mm"] == pytest.approx(40.5, abs=0.1)
    assert script.contacts_in_mug_frame(np.zeros((0, 3)), np.zeros(0), T, 0.04) == []


@pytest.mark.slow
def test_a_mug_hung_by_the_oracle_does_not_penetrate_and_one_lowered_onto_the_peg_does_with_its_handle(tmp_path):
    """PyBullet: at the oracle's hanging pose nothing interpenetrates; 15 mm lower the peg is inside the
    handle's top, and every interpenetrating point lies on the handle, on its side of the axis; a mug moved onto
    the rack's post touches it deepest with its body."""
    script = _script()
    mug, rack = generate_mug("test", 0, 0, tmp_path), generate_rack(0, 0, tmp_path)
    T_r = np.eye(4)
    T = hang_pose(mug, rack, T_r, peg=0)
    assert all(c["depth_mm"] <= 0.5 for c in script.rack_contacts(mug, rack, T, T_r))
    lowered = T.copy()
    lowered[2, 3] -= 0.015
    inside = [c for c in script.rack_contacts(mug, rack, lowered, T_r) if c["depth_mm"] > 1.0]
    assert inside and all(c["part"] == "handle" for c in inside)
    assert all(abs(c["angle_deg"]) < 30.0 for c in inside)
    in_post = T.copy()
    in_post[:3, 3] = [0.0, 0.0, 0.1]  # the hanging mug moved onto the rack's post: its body through it
    assert script.rack_contacts(mug, rack, in_post, T_r)[0]["part"] == "body"


def test_the_collided_scenes_are_read_from_the_record_and_a_missing_run_is_refused(tmp_path, capsys):
    script = _script()
    record = {"details": [{"scene": "a", "collision": False}, {"scene": "c", "collision": True},
                          {"scene": "d", "collision": True}]}  # "b" failed to predict: no detail
    assert script.collided_scenes(record, {"a": 4, "b": 7, "c": 9, "d": 12}) == [9, 12]
    out = tmp_path / "o.json"
    assert script.main(["--run", str(tmp_path), "--seed", "2", "--out", str(out), "--", "mug-rack"]) == 2
    err = capsys.readouterr().err
    assert "no record of semcorr-rev-whole, 1 shot(s), seed 2" in err and "seed2.json is missing" in err
    assert not out.exists()
    folder = tmp_path / "runs" / "semcorr-rev-whole" / "shots1"
    (folder / "seed2").mkdir(parents=True)
    (folder / "seed2.json").write_text(json.dumps(record))
    assert script.main(["--run", str(tmp_path), "--seed", "2", "--out", str(out), "--", "mug-rack"]) == 2
    assert "no checkpoint of semcorr-rev-whole" in capsys.readouterr().err
