"""Place-in-bowl: procedural fruits and bowls whose families differ, the oracle pose, the physical check's verdicts
(placed, dropped from too high, beside the bowl, in collision), and the task on the bench."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semcorr.sim.bowl import (BOWL_RANGES, FRUIT_RANGES, BowlParams, evaluate_place, generate_bowl, generate_fruit,
                              make_bowl_mesh, make_fruit_mesh, place_pose, sample_bowl_params, sample_fruit_params)


@pytest.fixture(scope="module")
def objects(tmp_path_factory):
    cache = tmp_path_factory.mktemp("assets")
    return {family: (generate_fruit(family, 0, cache_dir=cache), generate_bowl(family, 0, cache_dir=cache))
            for family in ("train", "test")}


def _bowl_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # a quarter turn: frames matter
    T[:2, 3] = [0.08, -0.05]
    return T


@pytest.mark.parametrize("family", ["train", "test"])
def test_meshes_are_watertight_and_repeatable(family):
    for i in range(3):
        f, b = sample_fruit_params(family, i), sample_bowl_params(family, i)
        assert f == sample_fruit_params(family, i) and b == sample_bowl_params(family, i)
        assert make_fruit_mesh(f).volume > 0 and make_bowl_mesh(b).is_watertight
        assert f.radius < float(b.inner_radius(b.floor + f.radius))  # every fruit fits every bowl of its family


def test_the_families_differ_in_shape():
    """Round fruits and wide, shallow bowls to train on; elongated fruits and deeper, narrower bowls to test on
    (the ranges do not overlap)."""
    assert FRUIT_RANGES["train"]["elongation"][1] < FRUIT_RANGES["test"]["elongation"][0]
    assert BOWL_RANGES["test"]["rim_radius"][1] < BOWL_RANGES["train"]["rim_radius"][0]
    assert BOWL_RANGES["train"]["height"][1] <= BOWL_RANGES["test"]["height"][0]
    assert sample_fruit_params("train", 0) != sample_fruit_params("test", 0)
    with pytest.raises(ValueError, match="family must be one of"):
        sample_bowl_params("validation", 0)


def test_fruit_and_bowl_have_their_own_textures(objects):
    import cv2

    fruit, bowl = objects["train"]
    assert not np.array_equal(cv2.imread(str(fruit.texture_path)), cv2.imread(str(bowl.texture_path)))
    assert fruit.parts_path is not None and bowl.parts_path is None  # the fruit is dynamic, the bowl static


@pytest.mark.parametrize("family", ["train", "test"])
def test_the_check_passes_the_oracle_and_fails_what_is_not_placed(objects, family):
    fruit, bowl = objects[family]
    T_b = _bowl_pose()
    T = place_pose(fruit, bowl, T_b)
    assert np.allclose(T[:3, :3], T_b[:3, :3]) and np.allclose(T[:2, 3], T_b[:2, 3])
    oracle = evaluate_place(fruit, bowl, T, T_b)
    assert oracle.success == 1.0 and oracle.inside and oracle.at_rest and not oracle.collision
    json.dumps(oracle.outcome())

    def moved(dx=0.0, dz=0.0):
        M = T.copy()
        M[0, 3] += dx
        M[2, 3] += dz
        return evaluate_place(fruit, bowl, M, T_b)

    assert moved(dz=0.02).success == 1.0  # released 2 cm higher: it still lands and rests inside
    high = moved(dz=0.08)  # thrown in from 8 cm: inside, but not placed
    assert high.success == 0.0 and high.inside and high.drop > 0.04
    beside = moved(dx=0.2, dz=-T[2, 3])  # on the table beside the bowl
    assert beside.success == 0.0 and not beside.inside and beside.touches_table
    sunk = moved(dz=-0.015)  # 1.5 cm into the bowl's floor
    assert sunk.success == 0.0 and sunk.collision


def test_the_oracle_refuses_a_fruit_wider_than_the_bowl(objects):
    fruit, bowl = objects["train"]
    from dataclasses import asdict, replace

    small = BowlParams(**{**bowl.params, "rim_radius": 0.03, "base_radius": 0.02})
    tiny = replace(bowl, params=asdict(small))
    with pytest.raises(ValueError, match="does not fit in bowl"):
        place_pose(fruit, tiny, np.eye(4))


def test_the_task_refuses_user_objects():
    from semcorr.registry import create_task

    with pytest.raises(ValueError, match="generated fruits and bowls only"):
        create_task("place-in-bowl").check_test_objects([], [])
    with pytest.raises(ValueError, match="not from a user objects file"):
        create_task("place-in-bowl").pairs("my_objects.json", 2, 4)


@pytest.mark.slow
def test_place_in_bowl_runs_on_the_bench(tmp_path):
    """The smoke-profile bench on the task: the first (fruit, bowl) pairs of 2 objects per family (one fruit, both
    bowls), the oracle places all of them, and the report has the task's failure table."""
    from semcorr.cli import main

    out = tmp_path / "bowl"
    assert main(["bench", "place-in-bowl", "--profile", "smoke", "--shots", "1", "--seeds", "1", "--methods",
                 "semcorr-whole,taxpose", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["task"] == "place-in-bowl" and results["oracle"]["mean"] == 1.0
    assert set(results["by_object"]["oracle"]["manipulandum"]) == {"bowl_test_s0_00", "bowl_test_s0_01"}
    record = json.loads((out / "runs" / "taxpose" / "shots1" / "seed0.json").read_text())
    assert record["train_pair_names"][0].startswith("bowl_fruit_train_s0_")
    assert all({"offset_mm", "height_err_mm", "tilt_deg", "inside", "drop_mm"} <= set(d) for d in record["details"])
    md = (out / "results.md").read_text()
    assert "Where the fruits go" in md and "Per seed (% of fruits placed;" in md
    assert results["diagnostics"]["taxpose"]["1"]["predictions"] == 2
