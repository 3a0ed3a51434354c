"""``benchmarks/frame_across_views.py``: an equivariant model's per-object frame, read in the object's body frame
across a bench run's views."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from scripts import benchmark_script

SMALL = {"emb_dim": 16, "vn_widths": [4, 8], "edge_k": 4, "edge_pool": 32, "heads": 2, "ff_dim": 16,
         "residual_channels": 4}


def _script():
    return benchmark_script("frame_across_views")


def _module(**kwargs):
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(0)
    return CrossPoseModule(model="semcorr_vn", model_kwargs={**SMALL, **kwargs}, feature_dim=0).eval()


def test_the_body_frame_ignores_where_the_camera_is():
    """The same object seen from a turned and moved camera: its points, the other object's and the up direction
    all turn, and so does the body's pose in the camera frame; the frame read in the body frame is the same
    (the model's equivariance, and the script's frame bookkeeping). A wrong bookkeeping (the camera-frame
    axes) would turn with the camera."""
    script, module = _script(), _module()
    g = np.random.default_rng(3)
    a = g.normal(size=(60, 3)) * [0.04, 0.03, 0.05] + [0.3, 0.1, 0.6]
    b = g.normal(size=(50, 3)) * [0.02, 0.1, 0.02] + [0.0, 0.0, 0.7]
    up = np.array([0.0, -1.0, 0.0])
    R_cb = Rotation.random(random_state=4).as_matrix()
    R = Rotation.random(random_state=5).as_matrix()
    t = np.array([0.2, -0.1, 0.3])
    z = script.body_frame(module, a, b, up, R_cb)
    z_moved = script.body_frame(module, a @ R.T + t, b @ R.T + t, R @ up, R @ R_cb)
    np.testing.assert_allclose(z_moved, z, atol=2e-4)
    np.testing.assert_allclose(z @ z.T, np.eye(3), atol=1e-4)
    assert script.angle_deg(z, z_moved) < 0.1
    camera_axes = z @ R_cb.T  # the same frame in the first camera's frame: turns with the camera
    assert script.angle_deg(camera_axes, (z_moved @ (R @ R_cb).T)) > 1.0


def test_angles_between_frames():
    script = _script()
    eye = np.eye(3)
    turned = Rotation.from_euler("z", 30, degrees=True).as_matrix().T  # rows: the turned axes
    assert script.angle_deg(eye, turned) == pytest.approx(30.0)
    assert script.median_pairwise_deg([eye]) is None
    assert script.median_pairwise_deg([eye, eye, turned]) == pytest.approx(30.0)
    random = Rotation.random(2001, random_state=0).as_matrix()
    angles = [script.angle_deg(random[i], random[i + 1]) for i in range(2000)]
    assert np.median(angles) == pytest.approx(script.RANDOM_MEDIAN_DEG, abs=3.0)


def test_the_reference_frames_follow_the_points():
    """The PCA frame is right-handed and turns with the points; the normals find a cylinder's axis."""
    script = _script()
    g = np.random.default_rng(0)
    x = g.normal(size=(300, 3)) * [0.05, 0.02, 0.01]
    x[:, 0] += 0.5 * x[:, 0] ** 2 / 0.05  # skewed along the first axis: its sign is fixed
    R = Rotation.random(random_state=2).as_matrix()
    z, z_turned = script.pca_frame(x), script.pca_frame(x @ R.T)
    assert np.linalg.det(z) == pytest.approx(1.0)
    np.testing.assert_allclose(z_turned, z @ R.T, atol=1e-6)
    t, h = g.uniform(0, np.pi, 400), g.uniform(0, 0.1, 400)  # half a cylinder's wall, axis along body z
    wall = np.stack([0.04 * np.cos(t), 0.04 * np.sin(t), h], axis=-1)
    assert script.normals_axis_error_deg(wall @ R.T, R) < 3.0  # seen from a camera turned by R
    assert script.normals_axis_error_deg(wall @ R.T, np.eye(3)) > 3.0  # the wrong body pose: not found


def test_the_revolution_frame_is_read_in_the_body_frame():
    """A vessel's view in a turned camera: the revolution frame read in the body frame is the body's own axes
    (the bookkeeping), and its errors say so; read with a wrong body pose they do not."""
    from vessels import in_camera, vessel_view

    script = _script()
    pts, R, _ = in_camera(vessel_view(np.array([0.5, 0.4, 0.7])), 5)
    errors = script.revolution_errors(pts, R)
    assert errors["axis_error_deg"] < 4.0 and errors["sign_right"] and abs(errors["handle_error_deg"]) < 12.0
    assert errors["handle_in_view"] and errors["far_side"]
    summary = script.revolution_summary([errors, script.revolution_errors(pts, np.eye(3))])
    assert summary["views"] == 2 and summary["frame_within_15"] == 1 and summary["sign_right"] >= 1


def test_the_frame_origin_is_read_in_the_body_frame():
    """With the camera's pose of the body, the frame's origin and the centroid in the body frame (mm): the
    origin on the body's axis at mid-height; the centroid off the axis, towards the side in view."""
    from vessels import HEIGHT, in_camera, vessel_view

    script = _script()
    pts, R, t = in_camera(vessel_view(np.array([0.5, 0.4, 0.7])), 5)
    errors = script.revolution_errors(pts, R, t_camera_from_body=t)
    origin, centroid = errors["origin_in_body_mm"], errors["centroid_in_body_mm"]
    assert np.linalg.norm(origin[:2]) < 2.0 and abs(origin[2] - 500.0 * HEIGHT) < 4.0
    assert np.linalg.norm(centroid[:2]) > 5.0
    assert "origin_in_body_mm" not in script.revolution_errors(pts, R)
    assert 0.0 <= errors["fast_search_deg"] < 1.0 and 0.0 <= errors["fast_search_mm"] < 1.0
    assert script.median_pairwise_mm([origin]) is None
    assert script.median_pairwise_mm([origin, origin + [3.0, 4.0, 0.0], origin]) == pytest.approx(5.0)


def test_arguments_are_checked(tmp_path):
    script = _script()
    with pytest.raises(SystemExit) as err:
        script.main(["--ckpt", str(tmp_path / "x.ckpt")])  # no bench flags after --
    assert err.value.code == 2
    with pytest.raises(SystemExit) as err:
        script.main(["--ckpt", str(tmp_path / "x.ckpt"), "--draws", "1", "--", "mug-rack"])
    assert err.value.code == 2


@pytest.mark.slow
def test_runs_on_a_bench_scene_set_and_writes_json(tmp_path, capsys):
    """A saved semcorr_vn checkpoint on the smoke profile's Mug-Rack test scenes: one row per object, the
    redraw spreads, and the frames in JSON; a model without object frames is refused."""
    import lightning as L

    from semcorr.model.data import CrossPoseDataModule
    from semcorr.model.module import CrossPoseModule

    def save(model_kwargs, path):
        torch.manual_seed(0)
        dm = CrossPoseDataModule(synthetic_pairs=1, synthetic_feature_dim=0, num_points=32, batch_size=2, steps=1,
                                 val_transforms=1)
        module = CrossPoseModule(model="semcorr_vn", model_kwargs=model_kwargs, feature_dim=0)
        trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False,
                            enable_model_summary=False, accelerator="cpu", max_steps=1, limit_val_batches=0,
                            num_sanity_val_steps=0, default_root_dir=str(tmp_path))
        trainer.fit(module, dm)
        trainer.save_checkpoint(path)

    ckpt, out = tmp_path / "vn.ckpt", tmp_path / "frames.json"
    save(SMALL, ckpt)
    bench = ["--", "mug-rack", "--profile", "smoke", "--setting", "arbitrary", "--test-objects", "training",
             "--max-points", "48"]
    assert _script().main(["--ckpt", str(ckpt), "--draws", "3", "--redraw-views", "1", "--out", str(out), *bench]) == 0
    report = json.loads(out.read_text())
    assert sum(r["views"] for r in report["per_object"]) == len(report["views"]) == 2
    assert len(report["redraw"]) == 1 and 0.0 <= report["redraw"][0]["spread_deg"] <= 180.0
    z = np.array(report["views"][0]["frame_in_body"])
    np.testing.assert_allclose(z @ z.T, np.eye(3), atol=1e-3)
    assert all(0.0 <= v["normals_axis_error_deg"] <= 90.0 for v in report["views"])
    printed = " ".join(capsys.readouterr().out.split())
    assert "all objects" in printed and "the revolution frame: axis within 10° in" in printed
    rev = report["views"][0]["revolution"]
    np.testing.assert_allclose(np.array(rev["frame_in_body"]) @ np.array(rev["frame_in_body"]).T, np.eye(3), atol=1e-3)
    assert report["revolution"]["views"] == 2 and 0.0 <= report["revolution_all_objects_deg"] <= 180.0
    assert all(r["origin_spread_mm"] is None or r["origin_spread_mm"] >= 0.0 for r in report["per_object"])
    assert len(rev["origin_in_body_mm"]) == 3 and len(rev["centroid_in_body_mm"]) == 3
    # without a checkpoint: the frames from the points only
    no_model = tmp_path / "no-model.json"
    assert _script().main(["--out", str(no_model), *bench]) == 0
    report = json.loads(no_model.read_text())
    assert report["all_objects_deg"] is None and report["redraw"] == []
    assert "frame_in_body" not in report["views"][0] and report["revolution"]["views"] == 2
    point = tmp_path / "point.ckpt"
    save({**SMALL, "invariant_frame": "point"}, point)
    with pytest.raises(SystemExit) as err:
        _script().main(["--ckpt", str(point), *bench])
    assert err.value.code == 2
