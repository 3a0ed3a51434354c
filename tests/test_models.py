"""Cross-pose model plugins: contract suite, shapes, equivariance, feature handling."""

from __future__ import annotations

import pytest
import torch

from semcorr.contracts.model import CrossPoseOutput
from semcorr.geometry import random_se3, translation_transform
from semcorr.registry import create_model
from semcorr.testing import check_plugin, plugin_params
from semcorr.testing.models import check_model


@pytest.mark.parametrize("kind,name", plugin_params("models"))
def test_contract_suite(kind, name):
    check_plugin(kind, name)


@pytest.mark.parametrize("name", ["semcorr", "taxpose"])
@pytest.mark.parametrize("feature_dim", [0, 5])
def test_check_model_any_feature_dim(name, feature_dim):
    small = create_model(name, feature_dim=8).contract_test_kwargs()
    model = create_model(name, **{**small, "feature_dim": feature_dim})
    check_model(model)


def test_check_model_catches_broken_models():
    class Broken(torch.nn.Module):
        feature_dim = 0

        def __init__(self, bad: str):
            super().__init__()
            self.lin = torch.nn.Linear(3, 3)
            self.bad = bad

        def config(self):
            return {"feature_dim": 0}

        def forward(self, pa, fa, pb, fb):
            T = torch.eye(4).repeat(pa.shape[0], 1, 1)
            if self.bad == "scale":
                T[:, :3, :3] *= 2.0
            if self.bad == "reflect":
                T[:, 2, 2] = -1.0
            va = self.lin(pa)
            if self.bad == "nograd":
                va = va.detach()
            T = T + 0.0 * va.sum() if self.bad != "nograd" else T
            return CrossPoseOutput(T, va, pb.clone())

    for bad, msg in [("scale", "orthonormal"), ("reflect", "proper"), ("nograd", "gradient")]:
        with pytest.raises(AssertionError, match=msg):
            check_model(Broken(bad))


def test_semcorr_output_shapes_and_config_roundtrip():
    model = create_model("semcorr", feature_dim=6, emb_dim=32, ff_dim=64, heads=2)
    cfg = model.config()
    rebuilt = create_model("semcorr", **cfg)
    rebuilt.load_state_dict(model.state_dict())
    g = torch.Generator().manual_seed(0)
    pa, pb = torch.randn(3, 20, 3, generator=g) * 0.05, torch.randn(3, 15, 3, generator=g) * 0.05
    fa, fb = torch.randn(3, 20, 6, generator=g), torch.randn(3, 15, 6, generator=g)
    model.eval(), rebuilt.eval()
    out = model(pa, fa, pb, fb)
    assert out.T_pred.shape == (3, 4, 4) and out.virtual_a.shape == (3, 20, 3) and out.virtual_b.shape == (3, 15, 3)
    torch.testing.assert_close(rebuilt(pa, fa, pb, fb).T_pred, out.T_pred)


def test_semcorr_rejects_wrong_feature_width():
    model = create_model("semcorr", feature_dim=4, emb_dim=16, ff_dim=32)
    with pytest.raises(ValueError, match="feature_dim=4"):
        model(torch.zeros(1, 10, 3), torch.zeros(1, 10, 5), torch.zeros(1, 8, 3), torch.zeros(1, 8, 5))
    with pytest.raises(ValueError, match="points_a"):
        model(torch.zeros(1, 10, 2), torch.zeros(1, 10, 4), torch.zeros(1, 8, 3), torch.zeros(1, 8, 4))


def test_semcorr_uses_features():
    """With C > 0 the prediction depends on the features; with C = 0 (ablation) it still runs."""
    torch.manual_seed(0)
    model = create_model("semcorr", feature_dim=8, emb_dim=32, ff_dim=64).eval()
    for p in model.parameters():  # make the residual heads non-trivial
        torch.nn.init.normal_(p, std=0.2) if p.dim() > 1 else None
    g = torch.Generator().manual_seed(1)
    pa, pb = torch.randn(1, 30, 3, generator=g) * 0.05, torch.randn(1, 30, 3, generator=g) * 0.05
    fa, fb = torch.randn(1, 30, 8, generator=g), torch.randn(1, 30, 8, generator=g)
    t1 = model(pa, fa, pb, fb).T_pred
    t2 = model(pa, torch.randn(1, 30, 8, generator=g), pb, fb).T_pred
    assert (t1 - t2).abs().max() > 1e-4
    geo_only = create_model("semcorr", feature_dim=0, emb_dim=32, ff_dim=64)
    out = geo_only(pa, torch.zeros(1, 30, 0), pb, torch.zeros(1, 30, 0))
    assert torch.isfinite(out.T_pred).all()


@pytest.mark.parametrize("centre_a", [True, False])
def test_semcorr_translation_equivariance(centre_a):
    """Translating A by t_a and B by t_b gives T' = Tr(t_b) T Tr(-t_a) (paper: the model is
    translation-equivariant); with ``centre_a`` off (A's points as given) only B's translations are followed."""
    torch.manual_seed(0)
    model = create_model("semcorr", feature_dim=4, emb_dim=32, ff_dim=64, centre_a=centre_a).double().eval()
    for head in (model.residual_a, model.residual_b):  # non-zero residuals so they are tested too
        torch.nn.init.normal_(head[-1].weight, std=0.1)
    g = torch.Generator().manual_seed(2)
    pa = torch.randn(2, 25, 3, generator=g, dtype=torch.float64) * 0.05
    pb = torch.randn(2, 20, 3, generator=g, dtype=torch.float64) * 0.05
    fa = torch.randn(2, 25, 4, generator=g, dtype=torch.float64)
    fb = torch.randn(2, 20, 4, generator=g, dtype=torch.float64)
    t_a = torch.tensor([[0.3, -0.2, 0.5], [1.0, 0.0, -0.4]], dtype=torch.float64)
    t_b = torch.tensor([[-0.1, 0.7, 0.2], [0.0, 0.3, 0.3]], dtype=torch.float64)
    T = model(pa, fa, pb, fb).T_pred
    T_b_moved = model(pa, fa, pb + t_b[:, None], fb).T_pred
    torch.testing.assert_close(T_b_moved, translation_transform(t_b) @ T, atol=1e-9, rtol=0)
    T_moved = model(pa + t_a[:, None], fa, pb + t_b[:, None], fb).T_pred
    expected = translation_transform(t_b) @ T @ translation_transform(-t_a)
    if centre_a:
        torch.testing.assert_close(T_moved, expected, atol=1e-9, rtol=0)
        # and it is not trivially invariant: the prediction does change
        assert (T_moved - T).abs().max() > 0.1
    else:
        assert (T_moved - expected).abs().max() > 1e-4


def test_taxpose_ignores_features_of_any_width():
    torch.manual_seed(0)
    kwargs = create_model("taxpose", feature_dim=8).contract_test_kwargs()
    model = create_model("taxpose", **{**kwargs, "feature_dim": 384}).eval()
    g = torch.Generator().manual_seed(3)
    pa, pb = torch.randn(2, 30, 3, generator=g) * 0.05, torch.randn(2, 25, 3, generator=g) * 0.05
    out1 = model(pa, torch.randn(2, 30, 384, generator=g), pb, torch.randn(2, 25, 384, generator=g))
    out2 = model(pa, torch.zeros(2, 30, 7), pb, torch.zeros(2, 25, 7))
    torch.testing.assert_close(out1.T_pred, out2.T_pred)
    assert out1.weights_a.shape == (2, 30) and out1.weights_b.shape == (2, 25)
    total = out1.weights_a.sum(1) + out1.weights_b.sum(1)
    torch.testing.assert_close(total, torch.ones(2))


def test_taxpose_translation_equivariance():
    torch.manual_seed(0)
    kwargs = create_model("taxpose", feature_dim=8).contract_test_kwargs()
    model = create_model("taxpose", **{**kwargs, "feature_dim": 0}).double().eval()
    g = torch.Generator().manual_seed(4)
    pa = torch.randn(1, 30, 3, generator=g, dtype=torch.float64) * 0.05
    pb = torch.randn(1, 30, 3, generator=g, dtype=torch.float64) * 0.05
    f = torch.zeros(1, 30, 0, dtype=torch.float64)
    T = model(pa, f, pb, f).T_pred
    shift = random_se3(1, generator=g, dtype=torch.float64)[:, :3, 3]
    T2 = model(pa + shift[:, None], f, pb + shift[:, None], f).T_pred
    torch.testing.assert_close(T2, translation_transform(shift) @ T @ translation_transform(-shift), atol=1e-9, rtol=0)


def test_semcorr_local_normals_option():
    """``normals_k`` widens the embedder's input by the 3 normal components, survives the config round trip,
    keeps translation equivariance, and changes the prediction (the normals reach the network)."""
    torch.manual_seed(0)
    model = create_model("semcorr", feature_dim=4, emb_dim=32, ff_dim=64, normals_k=8).double().eval()
    assert model.embed_a[0].in_features == 4 + 6 and model.config()["normals_k"] == 8
    rebuilt = create_model("semcorr", **model.config()).double().eval()
    rebuilt.load_state_dict(model.state_dict())
    g = torch.Generator().manual_seed(2)
    pa = torch.randn(2, 25, 3, generator=g, dtype=torch.float64) * 0.05
    pb = torch.randn(2, 20, 3, generator=g, dtype=torch.float64) * 0.05
    fa = torch.randn(2, 25, 4, generator=g, dtype=torch.float64)
    fb = torch.randn(2, 20, 4, generator=g, dtype=torch.float64)
    T = model(pa, fa, pb, fb).T_pred
    torch.testing.assert_close(rebuilt(pa, fa, pb, fb).T_pred, T)
    t_a, t_b = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64), torch.tensor([-0.1, 0.7, 0.2], dtype=torch.float64)
    T_moved = model(pa + t_a, fa, pb + t_b, fb).T_pred
    torch.testing.assert_close(T_moved, translation_transform(t_b.expand(2, 3)) @ T @ translation_transform(-t_a.expand(2, 3)),
                               atol=1e-9, rtol=0)
    # the same weights with the normal inputs' columns zeroed predict differently
    off = create_model("semcorr", **model.config()).double().eval()
    off.load_state_dict(model.state_dict())
    with torch.no_grad():
        off.embed_a[0].weight[:, -3:] = 0.0
    assert (off(pa, fa, pb, fb).T_pred - T).abs().max() > 1e-4
    with pytest.raises(ValueError, match="normals_k"):
        create_model("semcorr", feature_dim=0, emb_dim=32, ff_dim=64, normals_k=2)


@pytest.mark.parametrize("heads,n", [(1, 7), (4, 33)])
def test_fused_self_attention_equals_the_module(heads, n):
    from semcorr_plugins.models.semcorr import fused_self_attention

    torch.manual_seed(0)
    mha = torch.nn.MultiheadAttention(16, heads, batch_first=True).eval()
    x = torch.randn(3, n, 16)
    with torch.no_grad():
        expected = mha(x, x, x, need_weights=False)[0]
        got = fused_self_attention(mha, x)
    assert got.shape == (3, n, 16)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind,name", plugin_params("models"))
def test_prediction_without_gradients_equals_the_training_path(kind, name):
    """Out of training and without gradients the models' attention runs fused: the same transform and virtual
    points as with gradients (the modules' own path), to float rounding."""
    torch.manual_seed(0)
    small = create_model(name, feature_dim=8).contract_test_kwargs()
    model = create_model(name, **small).eval()
    c = model.feature_dim
    pa, pb = torch.randn(2, 40, 3) * 0.05, torch.randn(2, 50, 3) * 0.05 + 0.1
    fa, fb = torch.randn(2, 40, c), torch.randn(2, 50, c)
    with torch.enable_grad():
        slow = model(pa, fa, pb, fb)
    with torch.no_grad():
        fast = model(pa, fa, pb, fb)
    torch.testing.assert_close(fast.T_pred, slow.T_pred.detach(), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(fast.virtual_a, slow.virtual_a.detach(), rtol=1e-4, atol=1e-5)
