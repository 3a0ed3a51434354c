"""Insert into organiser: trays whose one snug compartment is the target (one too narrow, one too wide), the
oracle pose, the physical check's verdicts (the target, another compartment, the narrow one, a collision), and the
task on the bench."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from semcorr.sim.organiser import (BASE, ORGANISER_RANGES, WALL, evaluate_insert, generate_organiser, insert_pose,
                                   make_tray_mesh, organiser_params, sample_organiser_params, tray_radius)


@pytest.fixture(scope="module")
def organisers(tmp_path_factory):
    cache = tmp_path_factory.mktemp("assets")
    return {family: generate_organiser(family, 1, cache_dir=cache) for family in ("train", "test")}


@pytest.mark.parametrize("family,n", [("train", 3), ("test", 4)])
def test_one_compartment_fits_the_box_snugly_one_is_too_narrow_one_too_wide(family, n):
    r = ORGANISER_RANGES[family]
    targets = set()
    for i in range(12):
        p = sample_organiser_params(family, i)
        bx, by, _ = p.box
        assert len(p.compartments) == n and p == sample_organiser_params(family, i)
        target = p.compartments[p.target]
        assert r["gap"][0] - 1e-9 <= target.size_x - bx <= r["gap"][1] + 1e-9
        assert r["gap"][0] - 1e-9 <= target.size_y - by <= r["gap"][1] + 1e-9
        others = [c for k, c in enumerate(p.compartments) if k != p.target]
        assert any(c.size_x < bx for c in others)  # too narrow for the box
        assert any(c.size_x >= bx and c.size_y >= by and (c.size_x, c.size_y) != (target.size_x, target.size_y)
                   for c in others)  # it fits there too, in the wrong place
        targets.add(p.target)
        walls = make_tray_mesh(p).bounds
        assert walls[1][2] == pytest.approx(BASE + p.wall_height)
        assert tray_radius_of(p) > max(abs(c.x) + c.size_x / 2 for c in p.compartments)
    assert len(targets) > 1  # the target's place is drawn per organiser


def tray_radius_of(p) -> float:
    return max(np.hypot(abs(c.x) + 0.5 * c.size_x + WALL, abs(c.y) + 0.5 * c.size_y + WALL) for c in p.compartments)


def test_the_families_differ():
    assert ORGANISER_RANGES["train"]["box_z"][1] < ORGANISER_RANGES["test"]["box_z"][0]
    assert len(sample_organiser_params("train", 0).compartments) != len(sample_organiser_params("test", 0).compartments)


@pytest.mark.parametrize("family", ["train", "test"])
def test_the_check_passes_the_target_only(organisers, family):
    box, tray = organisers[family]
    q = organiser_params(tray)
    assert tray_radius(tray) == pytest.approx(tray_radius_of(q))
    T_t = np.eye(4)
    T_t[:3, :3] = Rotation.from_euler("z", -25, degrees=True).as_matrix()
    T_t[:2, 3] = [0.04, 0.02]
    T = insert_pose(box, tray, T_t)
    oracle = evaluate_insert(box, tray, T, T_t)
    assert oracle.success == 1.0 and oracle.in_target and not oracle.in_other
    json.dumps(oracle.outcome())
    lifted = T.copy()
    lifted[2, 3] += 0.02
    assert evaluate_insert(box, tray, lifted, T_t).success == 1.0
    for k, c in enumerate(q.compartments):
        if k == q.target:
            continue
        over = T_t @ np.array([[1.0, 0, 0, c.x], [0, 1, 0, c.y], [0, 0, 1, BASE + q.wall_height + 0.003], [0, 0, 0, 1]])
        r = evaluate_insert(box, tray, over, T_t)
        assert r.success == 0.0  # in another compartment, or resting on the walls of one too narrow
        assert r.in_other == (c.size_x > q.box[0] and c.size_y > q.box[1])
    sunk = T.copy()
    sunk[2, 3] -= 0.012
    assert evaluate_insert(box, tray, sunk, T_t).collision


def test_a_box_goes_only_into_its_own_tray(organisers):
    box, _ = organisers["train"]
    _, other = organisers["test"]
    with pytest.raises(ValueError, match="each tray is made for its box"):
        insert_pose(box, other, np.eye(4))


@pytest.mark.slow
def test_organiser_runs_on_the_bench(tmp_path):
    from semcorr.cli import main

    out = tmp_path / "organiser"
    assert main(["bench", "organiser", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--methods",
                 "semcorr-whole", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["task"] == "organiser" and results["oracle"]["mean"] == 1.0
    record = json.loads((out / "runs" / "semcorr-whole" / "shots1" / "seed0.json").read_text())
    assert all({"compartment", "chose_target", "yaw_err_deg", "in_target", "in_other"} <= set(d)
               for d in record["details"])
    md = (out / "results.md").read_text()
    assert "Where the boxes go" in md and "Per seed (% of boxes inserted;" in md
