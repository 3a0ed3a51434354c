"""Bottle-pour: procedural bottles whose families differ, their geometry (the bore that the balls fill), the oracle
pouring pose, the pour check's verdicts (poured, not tilted enough, beside the mug, in collision), and the task on
the bench."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semcorr.sim.bottle import (BOTTLE_POUR, BOTTLE_RANGES, BOTTLE_TILT_DEG, bottle_convex_parts, bottle_geometry,
                                bottle_pour_pose, evaluate_bottle_pour, generate_bottle, make_bottle_mesh,
                                sample_bottle_params)
from semcorr.sim.pour import ball_grid


@pytest.fixture(scope="module")
def objects(tmp_path_factory):
    from semcorr.sim import generate_mug

    cache = tmp_path_factory.mktemp("assets")
    return {family: (generate_bottle(family, 0, cache_dir=cache), generate_mug(family, 1, cache_dir=cache))
            for family in ("train", "test")}


def _mug_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # a quarter turn: frames matter
    T[:2, 3] = [0.08, -0.05]
    return T


def _shell_volume(p, n: int = 20001) -> float:
    z = np.linspace(0.0, p.height, n)
    inner = np.where(z >= p.floor, p.inner_radius(z), 0.0)
    return float(np.trapezoid(np.pi * (p.outer_radius(z) ** 2 - inner ** 2), z))


@pytest.mark.parametrize("family", ["train", "test"])
def test_meshes_are_watertight_and_hold_the_balls(family):
    pour = BOTTLE_POUR
    for i in range(5):
        p = sample_bottle_params(family, i)
        assert p == sample_bottle_params(family, i)
        mesh = make_bottle_mesh(p)
        assert mesh.is_watertight and mesh.volume == pytest.approx(_shell_volume(p), rel=0.01)
        g = bottle_geometry(p, mesh)
        # the bore, not a straight cone: wide in the body, the neck's radius at the mouth
        assert g.inner_radius(p.floor + 0.01) == pytest.approx(p.inner_radius(p.floor + 0.01))
        assert g.inner_radius(g.rim_height) == pytest.approx(p.neck_radius - p.wall)
        balls = ball_grid(g, None, pour.ball_radius)  # every place the cavity has, up to the mouth
        assert len(balls) >= pour.n_balls
        r = np.linalg.norm(balls[:, :2], axis=1)
        for dz in (-pour.ball_radius, 0.0, pour.ball_radius):  # every ball clears the wall over its height
            assert np.all(r + pour.ball_radius < p.inner_radius(balls[:, 2] + dz))
        # the shoulder narrows at most shoulder_slope per metre, < 1: the oracle's tilt empties it
        z = np.linspace(p.body_height, p.body_height + p.shoulder_height, 200)
        assert np.max(-np.diff(p.wall_radius(z)) / np.diff(z)) <= p.shoulder_slope * 1.02 < 1.0


def test_convex_parts_cover_the_wall_and_leave_the_bore_free():
    from scipy.spatial import Delaunay

    p = sample_bottle_params("test", 0)
    hulls = [Delaunay(pts) for pts in bottle_convex_parts(p)]

    def covered(x):
        return np.array([any(h.find_simplex(q) >= 0 for h in hulls) for q in x])

    z = np.linspace(p.floor + 0.002, p.height - 0.001, 25)
    mid_wall = np.stack([p.wall_radius(z) - 0.5 * p.wall, np.zeros_like(z), z], axis=1)
    bore = np.stack([p.inner_radius(z) - 0.002, np.zeros_like(z), z], axis=1)
    outside = np.stack([p.outer_radius(z) + 0.002, np.zeros_like(z), z], axis=1)
    assert covered(mid_wall).all() and not covered(bore).any() and not covered(outside).any()


def test_the_families_differ_in_shape():
    """Squat, wide bottles with domed shoulders and short necks to train on; slimmer, taller, tapered ones with
    conical shoulders and long necks to test on (the ranges do not overlap)."""
    tr, te = BOTTLE_RANGES["train"], BOTTLE_RANGES["test"]
    assert tr["body_height"][1] < te["body_height"][0] and tr["neck_height"][1] < te["neck_height"][0]
    assert tr["shoulder_round"][0] > te["shoulder_round"][1] and tr["taper"][1] < te["taper"][0]
    assert max(sample_bottle_params("train", i).height for i in range(5)) < \
        min(sample_bottle_params("test", i).height for i in range(5))
    with pytest.raises(ValueError, match="family must be one of"):
        sample_bottle_params("validation", 0)


def test_the_asset_records_its_geometry_and_is_regenerated(objects, tmp_path):
    from semcorr.sim import ObjectAsset, asset_from_meta

    bottle, mug = objects["train"]
    assert bottle.kind == "bottle" and bottle.parts_path is not None and bottle.geometry.cavity_profile
    back = ObjectAsset.from_json(json.loads(json.dumps(bottle.to_json())))
    assert back.geometry == bottle.geometry
    assert "cavity_profile" not in mug.to_json()["geometry"]  # the mugs' records are as they were
    gone = {**bottle.to_json(), "mesh_path": str(tmp_path / "gone" / "mesh.obj")}
    again = asset_from_meta(gone, cache_dir=tmp_path / "cache")
    assert again.geometry == bottle.geometry and again.mesh_path.exists()


@pytest.mark.parametrize("family", ["train", "test"])
def test_the_check_passes_the_oracle_and_fails_what_does_not_pour(objects, family):
    bottle, mug = objects[family]
    T_b = _mug_pose()
    g = mug.geometry
    yaw = float(np.arctan2(-g.handle_center[1], -g.handle_center[0]))
    T = bottle_pour_pose(bottle, mug, T_b, approach_yaw=yaw)
    tilt = np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))
    assert tilt == pytest.approx(BOTTLE_TILT_DEG)
    oracle = evaluate_bottle_pour(bottle, mug, T, T_b)
    assert oracle.success >= 0.95 and not oracle.collision
    json.dumps(oracle.outcome())
    # tilted little more than a mug is (110°, the oracle 135°): the shoulder keeps balls in
    mug_like = evaluate_bottle_pour(bottle, mug, bottle_pour_pose(bottle, mug, T_b, approach_yaw=yaw, tilt_deg=110.0),
                                    T_b)
    assert mug_like.success < oracle.success - 0.1 and mug_like.n_left_in_a > 0
    beside = T.copy()
    beside[:2, 3] += 0.15
    missed = evaluate_bottle_pour(bottle, mug, beside, T_b)
    assert missed.success == 0.0 and missed.n_spilled > 50
    sunk = T.copy()
    sunk[2, 3] -= 0.03  # the mouth 3 cm into the mug's rim
    hit = evaluate_bottle_pour(bottle, mug, sunk, T_b)
    assert hit.success == 0.0 and hit.collision


def test_the_task_refuses_user_objects():
    from semcorr.registry import create_task

    task = create_task("bottle-pour")
    with pytest.raises(ValueError, match="generated bottles and mugs only"):
        task.check_test_objects([], [])
    with pytest.raises(ValueError, match="not from a user objects file"):
        task.pairs("my_objects.json", 2, 4)


@pytest.mark.slow
def test_bottle_pour_runs_on_the_bench(tmp_path):
    """The smoke-profile bench on the task: the first (bottle, mug) pairs of 2 objects per family, the oracle pours
    them, and the report has Mug-Pour's failure table."""
    from semcorr.cli import main

    out = tmp_path / "bottle"
    assert main(["bench", "bottle-pour", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--methods",
                 "semcorr-whole,taxpose", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["task"] == "bottle-pour" and results["oracle"]["mean"] >= 0.95
    assert set(results["by_object"]["oracle"]["manipulandum"]) == {"mug_test_s0_00", "mug_test_s0_01"}
    record = json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())
    assert record["train_pair_names"][0].startswith("bottle_bottle_train_s0_")
    assert all({"mouth_offset_mm", "tilt_err_deg", "left_in_a", "spilled"} <= set(d) for d in record["details"])
    md = (out / "results.md").read_text()
    assert "Where the balls go" in md and "Per seed (% of balls poured;" in md
    assert results["diagnostics"]["taxpose"]["1"]["predictions"] == 2
