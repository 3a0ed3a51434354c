"""Oracle poses and the Mug-Pour / Mug-Rack evaluators (sanity figures of benchmarks/sim_sanity.py)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from semcorr.sim.assets import generate_mug, generate_rack, rack_params
from semcorr.sim.oracle import hang_pose, pour_pose
from semcorr.sim.pour import PourConfig, ball_grid, evaluate_pour, inside_mug
from semcorr.sim.rack import evaluate_rack
from semcorr.geometry import transform_points


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    cache = tmp_path_factory.mktemp("assets")
    train = [generate_mug("train", i, 0, cache) for i in range(2)]
    test = [generate_mug("test", i, 0, cache) for i in range(2)]
    racks = [generate_rack(i, 0, cache) for i in range(2)]
    return {"train": train, "test": test, "racks": racks}


def _T(t, rot=None):
    T = np.eye(4)
    if rot is not None:
        T[:3, :3] = rot
    T[:3, 3] = t
    return T


T_B = _T([0.05, 0.02, 0.0], Rotation.from_euler("z", 0.4).as_matrix())


def test_ball_grid_is_inside_the_cavity(assets):
    g = assets["test"][0].geometry
    pts = ball_grid(g, 100, 0.005)
    assert pts.shape == (100, 3) and inside_mug(g, pts).all()
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(100)
    assert d.min() >= 0.01  # no overlapping balls
    r = np.linalg.norm(pts[:, :2], axis=1)
    assert (r + 0.005 < g.inner_radius(pts[:, 2])).all() and (pts[:, 2] - 0.005 > g.floor_height).all()
    with pytest.raises(ValueError, match="holds only"):
        ball_grid(g, 10000, 0.005)
    assert not inside_mug(g, np.array([[0, 0, g.rim_height + 0.01], [g.inner_radius_top + 0.01, 0, 0.05]])).any()


def test_pour_pose_geometry(assets):
    a, b = assets["train"][0], assets["test"][1]
    T = pour_pose(a, b, T_B, tilt_deg=115, approach_yaw=1.0, clearance=0.008)
    z_a = T[:3, 2]
    assert np.degrees(np.arccos(z_a[2])) == pytest.approx(115)  # tilted beyond horizontal
    v = trimesh.load(a.mesh_path, force="mesh").vertices
    in_b = transform_points(np.linalg.inv(T_B) @ T, v)
    assert in_b[:, 2].min() > b.geometry.rim_height + 0.004  # all of A above B's rim: no collision
    mouth = transform_points(np.linalg.inv(T_B) @ T, np.array([[0, 0, a.geometry.rim_height]]))[0]
    assert np.linalg.norm(mouth[:2]) < 0.5 * b.geometry.inner_radius_top  # mouth over B's opening
    handle = transform_points(np.linalg.inv(T_B) @ T, np.array([a.geometry.handle_center]))[0]
    assert handle[2] > mouth[2]  # handle side up, lip down


def test_hang_pose_threads_the_handle_on_the_peg(assets):
    mug, rack = assets["test"][0], assets["racks"][0]
    T_r = _T([0.0, 0.1, 0.0], Rotation.from_euler("z", 0.3).as_matrix())
    peg = rack_params(rack).pegs[0]
    T = hang_pose(mug, rack, T_r, peg=0)
    start, d = peg.start_and_direction()
    start_w, d_w = T_r[:3, :3] @ start + T_r[:3, 3], T_r[:3, :3] @ d
    assert np.isclose(abs(T[:3, 1] @ d_w), 1)  # handle axis (y) along the peg
    hc = T[:3, :3] @ np.asarray(mug.geometry.handle_center) + T[:3, 3]
    off = hc - start_w
    dist_to_axis = np.linalg.norm(off - off.dot(d_w) * d_w)
    assert dist_to_axis < 0.5 * mug.geometry.handle_opening[0]  # peg passes through the opening
    com = T[:3, :3] @ np.asarray(mug.geometry.center_of_mass) + T[:3, 3]
    assert com[2] < hc[2]  # body hangs below the handle
    with pytest.raises(ValueError, match="out of range"):
        hang_pose(mug, rack, T_r, peg=7)


def test_pour_collision_scores_zero(assets):
    a, b = assets["train"]
    sunk = _T(T_B[:3, 3] + [0.0, 0.0, -0.02])  # A through the table, overlapping B
    r = evaluate_pour(a, b, sunk, T_B)
    assert r.collision and r.success == 0 and r.penetration > 0.003
    T_far = _T([0.4, 0.4, 0.0])  # standing on the table far away: touching, not penetrating
    assert not evaluate_pour(a, b, T_far, T_B, PourConfig(n_balls=10, pour_s=0.25)).collision


def test_pour_needs_geometry(assets, tmp_path):
    from semcorr.sim.assets import user_object

    user = user_object(assets["train"][0].mesh_path, decompose=False)
    with pytest.raises(ValueError, match="geometry"):
        evaluate_pour(user, assets["train"][1], np.eye(4), T_B)


def test_rack_collision_and_fall_score_zero(assets):
    mug, rack = assets["train"][0], assets["racks"][0]
    T_r = _T([0.0, 0.0, 0.0])
    inside_post = _T([0.0, 0.0, 0.1])
    r = evaluate_rack(mug, rack, inside_post, T_r)
    assert r.collision and r.success == 0
    beside = _T([0.3, 0.3, 0.05])  # released in the air away from the rack: falls onto the table
    r = evaluate_rack(mug, rack, beside, T_r)
    assert not r.collision and r.touches_table and not r.on_rack and r.success == 0
    on_base = _T([0.06, 0.0, rack_params(rack).base_thickness + 0.01])  # lands on the base plate: not hanging
    r = evaluate_rack(mug, rack, on_base, T_r)
    assert not r.collision and r.touches_table and r.at_rest and r.success == 0


def _pairs(assets):
    tr, te = assets["train"], assets["test"]
    return [(tr[0], tr[1]), (te[0], te[1]), (tr[1], te[0]), (te[1], tr[0])]


@pytest.mark.slow
def test_pour_oracle_scores_high(assets):
    scores = []
    for k, (a, b) in enumerate(_pairs(assets)):
        r = evaluate_pour(a, b, pour_pose(a, b, T_B, approach_yaw=0.5 + 1.3 * k), T_B)
        assert not r.collision
        assert r.n_inside + r.n_left_in_a + r.n_spilled == r.n_balls and r.n_left_in_a <= 0.1 * r.n_balls
        scores.append(r.success)
    assert np.mean(scores) >= 0.9, scores


@pytest.mark.slow
def test_pour_upright_and_random_poses_score_zero(assets):
    a, b = assets["train"][0], assets["test"][0]
    upright = _T(T_B[:3, 3] + [0, 0, b.geometry.rim_height + 0.01])
    r = evaluate_pour(a, b, upright, T_B)
    assert r.success <= 0.02 and r.n_left_in_a >= 0.95 * r.n_balls and r.n_spilled <= 0.05 * r.n_balls
    rng = np.random.default_rng(0)
    rand = []
    for k in range(3):
        T = _T(T_B[:3, 3] + [*rng.uniform(-0.25, 0.25, 2), rng.uniform(0.12, 0.3)],
               Rotation.random(random_state=k).as_matrix())
        rand.append(evaluate_pour(a, b, T, T_B).success)
    assert np.mean(rand) <= 0.05, rand


@pytest.mark.slow
def test_pour_camera_frame_input_matches_world(assets):
    a, b = assets["test"]
    T_wa = pour_pose(a, b, T_B)
    T_wc = _T([0.1, -0.7, 0.7], Rotation.from_euler("x", -135, degrees=True).as_matrix())
    T_cw = np.linalg.inv(T_wc)
    r_world = evaluate_pour(a, b, T_wa, T_B, PourConfig(n_balls=40))
    r_cam = evaluate_pour(a, b, T_cw @ T_wa, T_cw @ T_B, PourConfig(n_balls=40), T_world_from_camera=T_wc)
    assert r_world.success >= 0.9 and abs(r_world.success - r_cam.success) <= 0.05


@pytest.mark.slow
def test_rack_oracle_hangs_every_mug(assets):
    results = []
    for rack in assets["racks"]:
        T_r = _T([0.02, 0.05, 0.0], Rotation.from_euler("z", -0.7).as_matrix())
        for mug in assets["train"] + assets["test"]:
            for peg in range(len(rack_params(rack).pegs)):
                r = evaluate_rack(mug, rack, hang_pose(mug, rack, T_r, peg=peg), T_r)
                results.append(r.success)
    assert np.mean(results) >= 0.95, results
    # a random pose near the rack does not hang
    rng = np.random.default_rng(1)
    mug, rack = assets["test"][0], assets["racks"][0]
    rand = [evaluate_rack(mug, rack, _T([*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.1, 0.35)],
                                        Rotation.random(random_state=k).as_matrix()), np.eye(4)).success
            for k in range(5)]
    assert np.mean(rand) <= 0.2, rand


@pytest.mark.parametrize("approach", ["away_from_handle", "toward_manipulator"])
def test_pour_approach_side(assets, approach):
    """The demonstrated pour comes from the side of B opposite its handle (a semantic part), or, with
    ``toward_manipulator``, from the side facing A's initial position."""
    from semcorr.sim.demos import DemoConfig, _sample_layout

    a, b = assets["train"]
    cfg = DemoConfig(pour_approach=approach)
    for seed in range(4):
        layout = _sample_layout("pour", a, b, np.random.default_rng(seed), cfg)
        T_b_from_goal = np.linalg.inv(layout.T_b) @ layout.T_goal
        body = T_b_from_goal[:2, 3]  # A's origin (its base) at the goal, in B's frame
        if approach == "away_from_handle":
            want = -np.asarray(b.geometry.handle_center[:2])
        else:
            want = (np.linalg.inv(layout.T_b) @ np.r_[layout.T_a[:3, 3], 1.0])[:2]
        cos = body @ want / (np.linalg.norm(body) * np.linalg.norm(want))
        assert cos > np.cos(np.radians(5)), f"seed {seed}: A's body is {np.degrees(np.arccos(cos)):.1f}° off"
    with pytest.raises(ValueError, match="pour_approach"):
        _sample_layout("pour", a, b, np.random.default_rng(0), DemoConfig(pour_approach="sideways"))


def test_fixed_rack_placement(assets):
    """``rack_placement="fixed"`` stands the rack at the same place in every scene, its first peg along
    ``rack_peg_azimuth_deg``; the mug's pose still varies and the oracle still hangs it on that peg."""
    from semcorr.sim.demos import DemoConfig, _sample_layout

    mug, rack = assets["test"][0], assets["racks"][1]
    cfg = DemoConfig(rack_placement="fixed", rack_xy=(0.02, 0.1), rack_peg_azimuth_deg=-40.0)
    layouts = [_sample_layout("rack", mug, rack, np.random.default_rng(seed), cfg) for seed in range(3)]
    peg = rack_params(rack).pegs[0]
    for lay in layouts:
        np.testing.assert_allclose(lay.T_b, layouts[0].T_b, atol=1e-12)
        np.testing.assert_allclose(lay.T_b[:2, 3], [0.02, 0.1])
        _, d = peg.start_and_direction()
        d_world = lay.T_b[:3, :3] @ d
        assert np.degrees(np.arctan2(d_world[1], d_world[0])) == pytest.approx(-40.0, abs=1e-6)
        assert np.linalg.norm(lay.T_a[:2, 3] - lay.T_b[:2, 3]) >= cfg.min_separation
    assert len({tuple(np.round(lay.T_a[:3, 3], 6)) for lay in layouts}) == 3  # the mug moves
    free = [_sample_layout("rack", mug, rack, np.random.default_rng(seed), DemoConfig()) for seed in range(2)]
    assert not np.allclose(free[0].T_b, free[1].T_b)  # the default places the rack at random
    with pytest.raises(ValueError, match="rack_placement"):
        _sample_layout("rack", mug, rack, np.random.default_rng(0), DemoConfig(rack_placement="left"))


def test_pour_pose_error_and_handle_view(assets):
    """The mouth offset is zero at the oracle pose and equals a horizontal shift of it; tilting further adds
    to the tilt error; the handle-view angle is 0 facing the camera and 180 behind the body."""
    from semcorr.sim.oracle import handle_view_deg, pour_pose_error

    a, b = assets["train"]
    goal = pour_pose(a, b, T_B)
    zero = pour_pose_error(a, goal, goal)
    assert zero == {"mouth_offset_mm": 0.0, "mouth_height_mm": 0.0, "tilt_deg": pytest.approx(115.0, abs=0.1),
                    "tilt_err_deg": 0.0}
    moved = _T([0.012, -0.016, 0.003]) @ goal
    err = pour_pose_error(a, moved, goal)
    assert err["mouth_offset_mm"] == pytest.approx(20.0, abs=0.1) and err["mouth_height_mm"] == pytest.approx(3.0)
    mouth = goal @ np.array([0, 0, a.geometry.rim_height, 1.0])
    tilted = _T(mouth[:3]) @ _T([0, 0, 0], Rotation.from_euler("y", 0.2).as_matrix()) @ _T(-mouth[:3]) @ goal
    assert abs(pour_pose_error(a, tilted, goal)["tilt_err_deg"]) > 5  # turned about the mouth: tilt changes only
    assert pour_pose_error(a, tilted, goal)["mouth_offset_mm"] == pytest.approx(0.0, abs=0.1)
    hc = np.asarray(a.geometry.handle_center)
    yaw = np.arctan2(hc[1], hc[0])
    T_mug = _T([0.0, 0.0, 0.0], Rotation.from_euler("z", -yaw).as_matrix())  # handle towards +x
    assert handle_view_deg(a, T_mug, _T([1.0, 0.0, 0.8])) == pytest.approx(0.0, abs=0.1)
    assert handle_view_deg(a, T_mug, _T([-1.0, 0.0, 0.8])) == pytest.approx(180.0, abs=0.1)
    assert handle_view_deg(a, T_mug, _T([0.0, 1.0, 0.8])) == pytest.approx(90.0, abs=0.1)


def test_rack_pose_error_axes_name_the_mug_axis_a_pose_is_turned_about(assets):
    """The error rotation is read in the mug's own frame: a half-turn about the handle's direction, a turn
    about the mug's axis and a turn about the third axis are told apart wherever the oracle pose is."""
    from semcorr.sim.oracle import rack_pose_error_axes

    a, _ = assets["train"]
    hc = np.asarray(a.geometry.handle_center)
    handle = np.array([hc[0], hc[1], 0.0]) / np.linalg.norm(hc[:2])
    goal = _T([0.3, -0.1, 0.4], Rotation.from_euler("xyz", [40, -70, 15], degrees=True).as_matrix())
    assert rack_pose_error_axes(a, goal, goal) == {"rot_err_body_deg": 0.0, "err_axis_from_mug_axis_deg": 90.0,
                                                   "err_axis_from_handle_deg": 90.0}
    flip = goal @ _T([0, 0, 0], Rotation.from_rotvec(np.pi * handle).as_matrix())  # in the mug's frame
    err = rack_pose_error_axes(a, flip, goal)
    assert err["rot_err_body_deg"] == pytest.approx(180.0, abs=0.1)
    assert err["err_axis_from_handle_deg"] == pytest.approx(0.0, abs=0.1)
    assert err["err_axis_from_mug_axis_deg"] == pytest.approx(90.0, abs=0.1)
    spin = goal @ _T([0, 0, 0], Rotation.from_euler("z", 0.5).as_matrix())
    err = rack_pose_error_axes(a, spin, goal)
    assert err["rot_err_body_deg"] == pytest.approx(np.degrees(0.5), abs=0.1)
    assert err["err_axis_from_mug_axis_deg"] == pytest.approx(0.0, abs=0.1)
    third = np.cross([0.0, 0.0, 1.0], handle)
    world_turn = _T([0, 0, 0], Rotation.from_rotvec(2.0 * (goal[:3, :3] @ third)).as_matrix())  # the same, in world
    err = rack_pose_error_axes(a, world_turn @ goal, goal)
    assert err["rot_err_body_deg"] == pytest.approx(np.degrees(2.0), abs=0.1)
    assert err["err_axis_from_handle_deg"] == pytest.approx(90.0, abs=0.1)
    assert err["err_axis_from_mug_axis_deg"] == pytest.approx(90.0, abs=0.1)
