"""What the framework does for a model that declares ``se3_equivariant``: the contract suite holds it to the
promise, its training data are not rotated, its predictions skip test-time yaws, and the bench's methods of it
record both in their keys."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from semcorr.bench.oneshot import model_is_se3_equivariant, training_rotations
from semcorr.model.data import CrossPoseDataset
from semcorr.model.synthetic import make_synthetic_pair
from semcorr.registry import MODELS, create_model
from semcorr.testing.models import check_model


def test_a_model_that_breaks_the_promise_fails_the_contract():
    """semcorr's model is translation- but not rotation-equivariant: declaring the flag for it is caught."""
    base = MODELS.load("semcorr")

    class Liar(base):
        se3_equivariant = True

    small = create_model("semcorr", feature_dim=8).contract_test_kwargs()
    check_model(base(**small))  # without the claim: fine
    with pytest.raises(AssertionError, match=r"declares se3_equivariant but T\(G·A, B\) = T\(A, B\)·G⁻¹ is off"):
        check_model(Liar(**small))


def test_which_models_are_equivariant_and_how_they_are_trained():
    assert model_is_se3_equivariant("semcorr_vn") and not model_is_se3_equivariant("semcorr")
    assert not model_is_se3_equivariant("taxpose")
    assert training_rotations("semcorr", "arbitrary") == ("arbitrary", "upright")
    assert training_rotations("taxpose", "upright") == ("upright", "upright")
    assert training_rotations("semcorr_vn", "arbitrary") == ("none", "none")


def test_rotation_none_moves_the_manipulator_without_turning_it():
    """rotation="none", scene_rotation="none": each sample is the pair shifted (A by its own translation, then
    the scene by another): the interaction's rotation and the clouds' orientations are those of the pair."""
    pair = make_synthetic_pair(seed=3, feature_dim=0, n_points=64)
    ds = CrossPoseDataset([pair], length=4, num_points=64, rotation="none", seed=0, up_axis=np.array([0.0, 0, 1]),
                          scene_rotation="none")
    for i in range(4):
        s = ds[i]
        T = s["T_goal_from_start"].double().numpy()
        np.testing.assert_allclose(T[:3, :3], pair.T_goal_from_start[:3, :3], atol=1e-6)
        a = pair.points_a[s["index_a"].numpy()]
        shift = s["points_a"].double().numpy() - a
        np.testing.assert_allclose(shift, np.broadcast_to(shift[0], shift.shape), atol=1e-5)  # a pure translation
        goal = s["points_a"].double().numpy() @ T[:3, :3].T + T[:3, 3]
        # the goal is the pair's goal moved with the scene: A at its goal relative to B is unchanged
        b_shift = s["points_b"].double().numpy() - pair.points_b[s["index_b"].numpy()]
        want = (a @ pair.T_goal_from_start[:3, :3].T + pair.T_goal_from_start[:3, 3]) + b_shift[0]
        np.testing.assert_allclose(goal, want, atol=1e-5)
    turned = CrossPoseDataset([pair], length=1, num_points=64, rotation="upright", seed=0,
                              up_axis=np.array([0.0, 0, 1]), scene_rotation="none")[0]
    assert not np.allclose(turned["T_goal_from_start"][:3, :3].double().numpy(), pair.T_goal_from_start[:3, :3],
                           atol=1e-3)


def test_an_equivariant_model_predicts_once_whatever_the_yaws():
    """Test-time yaws would turn the input and turn each answer back: for an equivariant model every copy gives
    the same answer, so predict_transform runs the model once."""
    from semcorr.model.module import CrossPoseModule

    module = CrossPoseModule(model="semcorr_vn", feature_dim=0,
                             model_kwargs={"emb_dim": 16, "vn_widths": [4, 8], "edge_k": 8, "edge_pool": 32,
                                           "ff_dim": 32, "residual_channels": 4})
    calls = []
    module.model.register_forward_hook(lambda mod, args, out: calls.append(args[0].shape[0]))
    g = torch.Generator().manual_seed(0)
    pa, pb = torch.randn(40, 3, generator=g) * 0.05, torch.randn(30, 3, generator=g) * 0.05 + 0.1
    f0 = torch.zeros(40, 0), torch.zeros(30, 0)
    T8 = module.predict_transform(pa, f0[0], pb, f0[1], yaws=8)
    assert calls == [1]
    T1 = module.predict_transform(pa, f0[0], pb, f0[1], yaws=1)
    torch.testing.assert_close(T8, T1)
    semcorr = CrossPoseModule(model="semcorr", feature_dim=0, model_kwargs={"emb_dim": 16, "ff_dim": 32})
    calls.clear()
    semcorr.model.register_forward_hook(lambda mod, args, out: calls.append(args[0].shape[0]))
    semcorr.predict_transform(pa, f0[0], pb, f0[1], yaws=8)
    assert sum(calls) == 8  # the other models still get their yaws


def test_bench_methods_of_the_equivariant_model(tmp_path):
    """The bench's VN methods train without rotation augmentation (in their train key) and predict with one yaw
    (no yaws in their run key, whatever --yaws), and the report says so; the other methods' keys are as before."""
    from semcorr.bench.command import parse
    from semcorr.bench.methods import METHODS
    from semcorr.bench.report import _equivariant_text

    cfg, _ = parse("mug-rack", ["--profile", "smoke", "--out", str(tmp_path), "--yaws", "8",
                                 "--methods", "semcorr-vn-whole,taxpose"])
    assert {"semcorr-vn", "semcorr-vn-nosem", "semcorr-vn-whole"} <= set(METHODS)
    key = cfg.run_key("semcorr-vn-whole")
    assert key["rotation_augment"] == "none" and "yaws" not in key and key["model"] == "semcorr_vn"
    assert cfg.yaws_for("semcorr-vn-whole") == 1 and cfg.yaws_for("taxpose") == 8
    assert cfg.run_key("taxpose")["yaws"] == 8 and "rotation_augment" not in cfg.train_key("taxpose")
    assert "`semcorr-vn-whole`: equivariant by construction" in _equivariant_text(cfg)
    plain, _ = parse("mug-rack", ["--profile", "smoke", "--out", str(tmp_path), "--methods", "taxpose"])
    assert _equivariant_text(plain) == ""
