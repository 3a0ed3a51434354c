"""Stack: cups that nest in the bowls of their family off the floor, the oracle pose, the physical check's verdicts
(nested, dropped from too high, beside the bowl, tilted, in collision), and the task on the bench."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from semcorr.sim.bowl import BOWL_RANGES, generate_bowl, sample_bowl_params
from semcorr.sim.stack import (CUP_RANGES, evaluate_stack, generate_cup, nest_height, sample_cup_params,
                               shell_convex_parts, stack_pose)


@pytest.fixture(scope="module")
def objects(tmp_path_factory):
    cache = tmp_path_factory.mktemp("assets")
    return {family: (generate_cup(family, 0, cache_dir=cache), generate_bowl(family, 0, cache_dir=cache))
            for family in ("train", "test")}


def _bowl_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    T[:2, 3] = [-0.06, 0.04]
    return T


@pytest.mark.parametrize("family", ["train", "test"])
def test_every_cup_nests_off_the_floor_below_the_rim(family):
    """Each of the 25 (cup, bowl) pairs of a family nests: on the bowl's wall, above its floor, below its rim."""
    for i in range(5):
        for j in range(5):
            cup, bowl = sample_cup_params(family, i), sample_bowl_params(family, j)
            h = nest_height(cup, bowl)
            assert bowl.floor + 0.003 < h < bowl.height


def test_the_families_differ_and_a_cup_too_wide_does_not_nest():
    assert CUP_RANGES["test"]["rim_radius"][1] < CUP_RANGES["train"]["rim_radius"][0]
    assert CUP_RANGES["train"]["curve"][1] < CUP_RANGES["test"]["curve"][0]
    assert CUP_RANGES["train"]["rim_radius"][1] < BOWL_RANGES["train"]["rim_radius"][0]
    from dataclasses import replace

    bowl = sample_bowl_params("test", 0)
    with pytest.raises(ValueError, match="does not nest"):
        nest_height(replace(sample_cup_params("test", 0), base_radius=0.08, rim_radius=0.09), bowl)


def test_the_convex_parts_leave_the_cavity_free():
    """No part of a cup reaches into its cavity more than a chord's error: every part point lies within the wall
    (between the inner and outer surfaces) or in the floor disc."""
    p = sample_cup_params("train", 1)
    for part in shell_convex_parts(p):
        r, z = np.hypot(part[:, 0], part[:, 1]), part[:, 2]
        assert np.all(r <= p.outer_radius(z) + 1e-9)
        assert np.all((r >= p.outer_radius(z) - p.wall - 1e-9) | (z <= p.floor + 1e-9))


@pytest.mark.parametrize("family", ["train", "test"])
def test_the_check_passes_the_oracle_and_fails_what_is_not_nested(objects, family):
    cup, bowl = objects[family]
    T_b = _bowl_pose()
    T = stack_pose(cup, bowl, T_b)
    oracle = evaluate_stack(cup, bowl, T, T_b)
    assert oracle.success == 1.0 and oracle.nested and oracle.at_rest and not oracle.collision
    json.dumps(oracle.outcome())

    def moved(dx=0.0, dz=0.0, R=None):
        M = T.copy()
        M[0, 3] += dx
        M[2, 3] += dz
        if R is not None:
            M[:3, :3] = M[:3, :3] @ R
        return evaluate_stack(cup, bowl, M, T_b)

    assert moved(dz=0.02).success == 1.0  # released 2 cm higher: it still settles in
    high = moved(dz=0.08)
    assert high.success == 0.0 and high.drop > 0.04
    beside = moved(dx=0.25, dz=0.002 - T[2, 3])
    assert beside.success == 0.0 and beside.touches_table and not beside.nested
    flipped = moved(dz=0.06, R=Rotation.from_euler("x", 180, degrees=True).as_matrix())
    assert flipped.success == 0.0 and not flipped.nested
    sunk = moved(dz=-0.015)
    assert sunk.success == 0.0 and sunk.collision


@pytest.mark.slow
def test_stack_runs_on_the_bench(tmp_path):
    from semcorr.cli import main

    out = tmp_path / "stack"
    assert main(["bench", "stack", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--methods", "semcorr-whole",
                 "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["task"] == "stack" and results["oracle"]["mean"] == 1.0
    record = json.loads((out / "runs" / "semcorr-whole" / "shots1" / "seed0.json").read_text())
    assert all({"offset_mm", "tilt_deg", "nested", "final_tilt_deg"} <= set(d) for d in record["details"])
    md = (out / "results.md").read_text()
    assert "Where the cups go" in md and "| nested |" in md and "Per seed (% of cups stacked;" in md
