"""``semcorr_rev``: the manipulator turned into its revolution frame before an inner cross-pose model."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import semcorr_plugins.models.revolution as rev_module
from semcorr.geometry import geodesic_distance
from semcorr.registry import create_model, list_models
from semcorr_plugins.models.revolution import RevolutionFrameModel
from vessels import vessel_view

SMALL = {"emb_dim": 32, "heads": 2, "ff_dim": 64}


def _pair(view=(0.5, 0.4, 0.7), seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A (a vessel's view, 300 points, its frame's cues in view) and B (a random cloud), float64, (1, N, 3)."""
    a = vessel_view(np.array(view), seed=seed)[:300] + np.array([0.2, 0.0, 0.1])
    b = np.random.default_rng(seed).normal(size=(120, 3)) * [0.03, 0.05, 0.02]
    return torch.as_tensor(a)[None], torch.as_tensor(b)[None]


def _model(**kw) -> RevolutionFrameModel:
    torch.manual_seed(0)
    return create_model("semcorr_rev", feature_dim=0, inner_kwargs=SMALL, **kw).double().eval()


def _move(points: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
    return points @ G[:3, :3].T + G[:3, 3]


def _rigid(seed: int) -> torch.Tensor:
    G = torch.eye(4, dtype=torch.float64)
    G[:3, :3] = torch.as_tensor(Rotation.random(random_state=seed).as_matrix())
    G[:3, 3] = torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64) * (seed % 3 + 1)
    return G


def _assert_follows_a(model, pa, pb, seeds=(1, 2, 3)):
    f0 = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype)
    fb = torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    with torch.no_grad():
        out = model(pa, f0, pb, fb)
        for seed in seeds:
            G = _rigid(seed)
            moved = model(_move(pa, G), f0, pb, fb)
            expected = out.T_pred[0] @ torch.linalg.inv(G)  # T(G·A, B) = T(A, B) G⁻¹
            assert float(geodesic_distance(moved.T_pred[:, :3, :3], expected[None, :3, :3])) <= 1e-4
            assert float((moved.T_pred[0, :3, 3] - expected[:3, 3]).abs().max()) <= 1e-5
            torch.testing.assert_close(moved.virtual_a, out.virtual_a, atol=1e-5, rtol=0)  # where A goes: B's frame
            torch.testing.assert_close(moved.virtual_b, _move(out.virtual_b, G), atol=1e-5, rtol=0)


def test_registered_under_both_names_and_rebuilt_from_its_config():
    assert "semcorr_rev.revolution_frame" in list_models()
    model = _model()
    assert type(create_model("semcorr_rev.revolution_frame", feature_dim=0)) is RevolutionFrameModel
    rebuilt = create_model("semcorr_rev", **model.config()).double().eval()
    rebuilt.load_state_dict(model.state_dict())
    pa, pb = _pair()
    f = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype), torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    torch.testing.assert_close(rebuilt(pa, f[0], pb, f[1]).T_pred, model(pa, f[0], pb, f[1]).T_pred)
    assert not RevolutionFrameModel.se3_equivariant
    with pytest.raises(ValueError, match="normals_k"):
        create_model("semcorr_rev", feature_dim=0, normals_k=2)
    with pytest.raises(ValueError, match="levels"):
        create_model("semcorr_rev", feature_dim=0, levels=0)


def test_untrained_prediction_follows_any_motion_of_a():
    pa, pb = _pair()
    _assert_follows_a(_model(), pa, pb)


def test_trained_prediction_follows_any_motion_of_a():
    """After 30 steps towards a goal on this pair (weights far from their start), the same exactness."""
    model = _model().train()
    pa, pb = _pair()
    goal = _rigid(7)
    f0, fb = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype), torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    first = None
    for _ in range(30):
        out = model(pa, f0, pb, fb)
        loss = (out.virtual_a - _move(pa, goal)).square().sum(-1).mean()
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.9 * first  # it trained
    _assert_follows_a(model.eval(), pa, pb)


def test_the_exactness_test_fails_without_the_frame(monkeypatch):
    """With A's frame replaced by the identity (A given to the inner model as it is), the prediction no
    longer follows A's rotations: the check above can fail."""
    def no_frame(points, normals, **kw):
        eye = torch.eye(3, dtype=points.dtype).expand(points.shape[0], 3, 3)
        return eye, points.mean(1), {}

    monkeypatch.setattr(rev_module, "revolution_frame", no_frame)
    pa, pb = _pair()
    with pytest.raises(AssertionError):
        _assert_follows_a(_model(), pa, pb, seeds=(1,))


def test_a_is_seen_in_the_same_pose_whatever_its_pose():
    """The inner model's input: A turned into its frame is the same cloud (up to a shift) for every pose."""
    model = _model()
    pa, _ = _pair()
    G0 = model.turn_of_a(pa)[0]
    for seed in (4, 5):
        G = _rigid(seed)
        moved = _move(pa, G)
        turned, turned0 = _move(moved, model.turn_of_a(moved)[0]), _move(pa, G0)
        shift = turned.mean(1, keepdim=True) - turned0.mean(1, keepdim=True)
        torch.testing.assert_close(turned - shift, turned0, atol=1e-5, rtol=0)
