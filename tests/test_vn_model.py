"""The Vector Neuron cross-pose model (``semcorr_vn``): contract suite, exact SE(3) equivariance of ``T_pred``
and of the virtual points (float64 and float32, untrained and briefly trained), a non-equivariant layer is
caught, gradients, degenerate clouds, batch independence and determinism."""

from __future__ import annotations

import copy

import pytest
import torch
from scipy.spatial.transform import Rotation

from semcorr.geometry import geodesic_distance, is_rigid, make_transform, transform_points
from semcorr.model.losses import cross_pose_losses
from semcorr.registry import MODELS, create_model
from semcorr.testing import check_plugin


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small tensors: one thread is fastest. Restored afterwards (this process runs the other tests too)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


C = 4  # feature width of the tests
SMALL = dict(emb_dim=32, vn_widths=[8, 16], edge_k=8, edge_pool=64, heads=2, ff_dim=64, residual_channels=4)
CONFIGS = {
    "small": SMALL,
    "normals": {**SMALL, "normals_k": 8, "normals_pool": 64},
    "pointwise_normals": {**SMALL, "edge_k": 0, "normals_k": 8, "normals_pool": 64},
    "two_embedders": {**SMALL, "shared_embedder": False, "vector_norm": False},
    "point_frames": {**SMALL, "invariant_frame": "point"},
    "default": {},
}
TOL64 = (1e-4, 1e-5)  # rad, m
TOL32 = (1e-3, 1e-3)  # float32: the object frame's Gram–Schmidt, trained, measured 1.5e-4 rad, 1.6e-4 m at 1.2 m


# ---------------------------------------------------------------- helpers
def clouds(dtype=torch.float64, batch=2, n=40, m=32, feature_dim=C, seed=1):
    """Anisotropic random clouds, A off the origin (so rotations about the origin also move it), B near it."""
    g = torch.Generator().manual_seed(seed)
    pa = torch.randn(batch, n, 3, generator=g, dtype=torch.float64) * torch.tensor([0.5, 0.3, 0.2], dtype=torch.float64)
    pa = pa + torch.tensor([1.0, -0.5, 0.3], dtype=torch.float64)
    pb = torch.randn(batch, m, 3, generator=g, dtype=torch.float64) * torch.tensor([0.2, 0.6, 0.3], dtype=torch.float64)
    fa = torch.randn(batch, n, feature_dim, generator=g, dtype=torch.float64)
    fb = torch.randn(batch, m, feature_dim, generator=g, dtype=torch.float64)
    return tuple(t.to(dtype) for t in (pa, fa, pb, fb))


def rotations(batch, seed, dtype=torch.float64):
    return torch.tensor(Rotation.random(batch, random_state=seed).as_matrix(), dtype=dtype)


def hat(R=None, t=None):
    """4 × 4 transforms (B, 4, 4) of rotations (B, 3, 3) and/or translations (B, 3)."""
    ref = R if R is not None else t
    batch, dtype = ref.shape[0], ref.dtype
    R = torch.eye(3, dtype=dtype).expand(batch, 3, 3) if R is None else R
    t = torch.zeros(batch, 3, dtype=dtype) if t is None else t
    return make_transform(R, t)


def errors(T, expected):
    """(max geodesic rotation error in rad, max translation error) between (B, 4, 4) transforms."""
    T, expected = T.double(), expected.double()
    rot = geodesic_distance(T[:, :3, :3], expected[:, :3, :3]).max().item()
    return rot, (T[:, :3, 3] - expected[:, :3, 3]).norm(dim=-1).max().item()


def motions(batch, dtype, seed=7):
    """Named (G_a, G_b) rigid motions (B, 4, 4) applied to A and to B (None = not moved)."""
    Ra, Rb = rotations(batch, seed, dtype), rotations(batch, seed + 1, dtype)
    g = torch.Generator().manual_seed(seed)
    ta, tb = (torch.randn(batch, 3, generator=g, dtype=torch.float64).to(dtype) for _ in range(2))
    return {
        "rotate A": (hat(Ra), None),
        "rotate B": (None, hat(Rb)),
        "rotate both": (hat(Ra), hat(Ra)),
        "translate A": (hat(t=ta), None),
        "translate B": (None, hat(t=tb)),
        "translate both": (hat(t=ta), hat(t=ta)),
        "move each rigidly": (hat(Ra, ta), hat(Rb, tb)),
    }


def equivariance_errors(model, data):
    """Per motion (G_a, G_b) of ``motions``: errors of ``T'`` against ``G_b T G_a⁻¹`` and of the virtual
    points against ``G_b Ṽ^A`` (Ṽ^A ignores A's pose) and ``G_a Ṽ^B``."""
    pa, fa, pb, fb = data
    eye = hat(t=torch.zeros(pa.shape[0], 3, dtype=pa.dtype))
    with torch.no_grad():
        out = model(pa, fa, pb, fb)
        result = {}
        for name, (Ga, Gb) in motions(pa.shape[0], pa.dtype).items():
            Ga, Gb = eye if Ga is None else Ga, eye if Gb is None else Gb
            moved = model(transform_points(Ga, pa), fa, transform_points(Gb, pb), fb)
            rot, trans = errors(moved.T_pred, Gb @ out.T_pred @ torch.linalg.inv(Ga))
            virt = max((moved.virtual_a - transform_points(Gb, out.virtual_a)).abs().max().item(),
                       (moved.virtual_b - transform_points(Ga, out.virtual_b)).abs().max().item())
            changed = (moved.T_pred - out.T_pred).abs().max().item()
            result[name] = {"rot": rot, "trans": trans, "virtual": virt, "changed": changed}
    return result


def assert_equivariant(model, data, tol):
    errs = equivariance_errors(model, data)
    for name, e in errs.items():
        assert e["rot"] <= tol[0] and e["trans"] <= tol[1] and e["virtual"] <= tol[1], (name, e)
        assert e["changed"] > 1e-2, (name, "the motion should change T_pred", e)  # not trivially invariant
    return errs


def build(feature_dim=C, seed=0, perturb_residual=True, **kwargs):
    """A fresh model; ``perturb_residual`` replaces the zero-initialised last layers of the residual
    coefficient heads by small random weights, so δ ≠ 0 and the residual path is tested too."""
    torch.manual_seed(seed)
    model = create_model("semcorr_vn", feature_dim=feature_dim, **kwargs)
    if perturb_residual:
        for head in (model.residual_a, model.residual_b):
            torch.nn.init.normal_(head[-1].weight, std=0.3)
            torch.nn.init.normal_(head[-1].bias, std=0.3)
    return model


@pytest.fixture(scope="module")
def trained():
    """SMALL model after 30 Adam steps (lr 1e-3, float32) on one fixed pair, with the training losses."""
    torch.manual_seed(0)
    model = create_model("semcorr_vn", feature_dim=C, **SMALL)
    pa, fa, pb, fb = clouds(torch.float32, seed=11)
    T_gt = hat(rotations(2, 12, torch.float32), torch.tensor([[0.2, 0.1, -0.3], [-0.1, 0.4, 0.0]]))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    history = []
    for _ in range(30):
        loss = cross_pose_losses(model(pa, fa, pb, fb), pa, pb, T_gt)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        history.append(loss.item())
    assert history[-1] < history[0], history  # it did train
    residual = model.residual_a[-1].weight.abs().max().item()
    assert residual > 1e-4  # the residual heads left zero: δ ≠ 0 is tested
    return model.eval()


# ---------------------------------------------------------------- contract and registry
def test_registered_under_both_names():
    assert MODELS.load("semcorr_vn") is MODELS.load("semcorr_vn.vector_neurons")
    assert "semcorr_vn.vector_neurons" in MODELS.list()


@pytest.mark.parametrize("kwargs", [{}, {"feature_dim": 0}, {"normals_k": 8}, {"edge_k": 0, "normals_k": 4},
                                    {"shared_embedder": False, "feature_gates": False, "vector_norm": False}])
def test_contract_suite(kwargs):
    torch.manual_seed(0)
    check_plugin("models", "semcorr_vn", **kwargs)


def test_config_round_trip_and_validation():
    model = build(**SMALL, normals_k=8).eval()
    rebuilt = create_model("semcorr_vn", **model.config()).eval()
    rebuilt.load_state_dict(model.state_dict())
    pa, fa, pb, fb = clouds(torch.float32)
    torch.testing.assert_close(rebuilt(pa, fa, pb, fb).T_pred, model(pa, fa, pb, fb).T_pred)
    for bad, match in [({"normals_k": 2}, "normals_k"), ({"edge_k": 1}, "edge_k"), ({"edge_k": 8, "edge_pool": 4}, "edge_pool"),
                       ({"emb_dim": 30, "heads": 4}, "heads"), ({"vn_widths": []}, "vn_widths"),
                       ({"negative_slope": 1.0}, "negative_slope"), ({"feature_dim": -1}, "feature_dim"),
                       ({"invariant_frame": "global"}, "invariant_frame")]:
        with pytest.raises(ValueError, match=match):
            create_model("semcorr_vn", **{"feature_dim": C, **bad})
    with pytest.raises(ValueError, match="feature_dim=4"):
        model(pa, fa[..., :2], pb, fb[..., :2])


# ---------------------------------------------------------------- the VN layers
def test_vn_layers_are_equivariant_and_the_invariant_layer_invariant():
    from semcorr_plugins.models import vn_layers as L

    torch.manual_seed(0)
    g = torch.Generator().manual_seed(9)
    x = torch.randn(2, 20, 5, 3, generator=g, dtype=torch.float64)
    s = torch.randn(2, 20, 4, generator=g, dtype=torch.float64)
    pos = torch.randn(2, 20, 3, generator=g, dtype=torch.float64)
    R = rotations(1, 10)[0]
    rows, idx = L.knn_rows(pos, 6, pool=15)
    assert torch.equal(L.knn_rows(pos @ R.T, 6, pool=15)[1], idx)  # the graph does not rotate
    layers = {
        "linear": L.VNLinear(5, 7), "leaky_relu": L.VNLeakyReLU(5), "leaky_relu_shared": L.VNLeakyReLU(5, shared_direction=True),
        "linear_leaky_relu": L.VNLinearLeakyReLU(5, 6), "context": L.VNContextLinearLeakyReLU(5, 6), "norm": L.VNObjectNorm(5),
    }
    for name, layer in layers.items():
        layer.double()
        torch.testing.assert_close(layer(x @ R.T), layer(x) @ R.T, atol=1e-12, rtol=0, msg=name)
    gate = L.VNScalarGate(4, 5).double()
    torch.testing.assert_close(gate(x @ R.T, s), gate(x, s) @ R.T, atol=1e-12, rtol=0)
    edge = L.VNEdgeConv(5, 6).double()
    torch.testing.assert_close(edge(x @ R.T, rows, idx), edge(x, rows, idx) @ R.T, atol=1e-12, rtol=0)
    inv = L.VNInvariant(5).double()
    torch.testing.assert_close(inv(x @ R.T), inv(x), atol=1e-12, rtol=0)
    obj = L.VNObjectFrameInvariant(5).double()
    frame = obj.frame(x)
    torch.testing.assert_close(obj.frame(x @ R.T), frame @ R.T, atol=1e-12, rtol=0)  # the frame turns along
    torch.testing.assert_close(frame @ frame.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(2, 1, 3, 3),
                               atol=1e-8, rtol=0)  # orthonormal (up to the eps² inside the norms)
    assert torch.allclose(torch.linalg.det(frame), torch.ones(2, 1, dtype=torch.float64))  # right-handed
    torch.testing.assert_close(obj(x @ R.T, pos.unsqueeze(-2) @ R.T), obj(x, pos.unsqueeze(-2)), atol=1e-12, rtol=0)
    assert obj(x, pos.unsqueeze(-2)).shape == (2, 20, 3 * 6)
    zero = torch.zeros(1, 4, 5, 3, dtype=torch.float64, requires_grad=True)  # no features at all: finite
    (obj(zero).sum() + obj.frame(zero).sum()).backward()
    assert torch.isfinite(obj.frame(zero)).all() and torch.isfinite(zero.grad).all()
    # a proper rotation, not a reflection: a mirror image changes the invariants (the third axis flips)
    M = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))
    assert (obj(x @ M) - obj(x)).abs().max() > 1e-3
    # the edge convolution's factorised form is the direct VN-DGCNN form, and the leaky ReLU Deng et al.'s
    nb = x[:, rows][torch.arange(2)[:, None, None], idx]
    centre = x.unsqueeze(2).expand_as(nb)
    edges = torch.cat([nb - centre, centre], dim=-2)
    torch.testing.assert_close(edge(x, rows, idx), edge.conv(edges).mean(dim=2), atol=1e-12, rtol=0)
    q = edge.conv.linear(edges)
    k = edge.conv.act.direction(q)
    dot, k_sq = (q * k).sum(-1, keepdim=True), (k * k).sum(-1, keepdim=True)
    deng = 0.2 * q + 0.8 * torch.where(dot >= 0, q, q - dot / (k_sq + L.EPS) * k)
    torch.testing.assert_close(edge.conv(edges), deng, atol=1e-12, rtol=0)


# ---------------------------------------------------------------- exact equivariance
@pytest.mark.parametrize("config", list(CONFIGS))
def test_untrained_model_is_exactly_se3_equivariant_in_float64(config):
    model = build(**CONFIGS[config]).double().eval()
    assert_equivariant(model, clouds(torch.float64), TOL64)


def test_untrained_geometry_only_model_is_equivariant():
    model = build(feature_dim=0, **SMALL).double().eval()
    assert_equivariant(model, clouds(torch.float64, feature_dim=0), TOL64)


def test_trained_model_is_exactly_se3_equivariant_in_float64(trained):
    assert_equivariant(copy.deepcopy(trained).double(), clouds(torch.float64, seed=5), TOL64)


@pytest.mark.parametrize("which", ["untrained", "trained", "default"])
def test_float32_is_equivariant_to_float_precision(which, trained):
    model = {"untrained": lambda: build(**SMALL), "trained": lambda: trained, "default": lambda: build()}[which]()
    assert_equivariant(model.float().eval(), clouds(torch.float32, seed=5), TOL32)


def test_virtual_points_ignore_their_own_pose_and_follow_the_other_object(trained):
    """Ṽ^A (where A's points go, in B's frame) does not change when A is rotated and rotates with B; Ṽ^B
    likewise with the roles swapped."""
    model = copy.deepcopy(trained).double()
    pa, fa, pb, fb = clouds(torch.float64, seed=6)
    R = rotations(2, 21)
    with torch.no_grad():
        out = model(pa, fa, pb, fb)
        rot_a = model(pa @ R.transpose(1, 2), fa, pb, fb)
        rot_b = model(pa, fa, pb @ R.transpose(1, 2), fb)
    torch.testing.assert_close(rot_a.virtual_a, out.virtual_a, atol=1e-10, rtol=0)
    torch.testing.assert_close(rot_a.virtual_b, out.virtual_b @ R.transpose(1, 2), atol=1e-10, rtol=0)
    torch.testing.assert_close(rot_b.virtual_a, out.virtual_a @ R.transpose(1, 2), atol=1e-10, rtol=0)
    torch.testing.assert_close(rot_b.virtual_b, out.virtual_b, atol=1e-10, rtol=0)
    # the residual is active (Ṽ^A is not just the soft correspondences) and lives in B's frame
    emb_a, _ = model.embed(pa, fa, "a")
    emb_b, _ = model.embed(pb, fb, "b")
    _, w_ab = model.pointer_ab(emb_a.scalars, emb_b.scalars)
    assert (out.virtual_a - w_ab @ pb).abs().max() > 1e-4


class FlatLinear(torch.nn.Module):
    """A non-equivariant stand-in for a VNLinear: an ordinary linear map of the flattened C·3 coordinates."""

    def __init__(self, vn_linear):
        super().__init__()
        c_in, c_out = vn_linear.in_channels, vn_linear.out_channels
        g = torch.Generator().manual_seed(3)
        self.lin = torch.nn.Linear(3 * c_in, 3 * c_out, bias=False)
        with torch.no_grad():
            self.lin.weight.copy_(torch.randn(3 * c_out, 3 * c_in, generator=g) / (3 * c_in) ** 0.5)
        self.c_out = c_out

    def forward(self, x):
        return self.lin(x.flatten(-2)).unflatten(-1, (self.c_out, 3))


@pytest.mark.parametrize("where, frames", [("embed_a.layers.0.linear", "object"),
                                           ("embed_a.invariant.frame_context", "object"),
                                           ("embed_a.invariant.frame", "point"), ("residual_vectors_b", "object")])
def test_a_non_equivariant_layer_breaks_the_equivariance_tests(where, frames, monkeypatch):
    """The tests can fail: with one VN linear map replaced by a plain linear map of the xyz coordinates,
    the rotation errors exceed the tolerance by far (translations stay exact: everything is centred)."""
    model = build(**SMALL, invariant_frame=frames).double().eval()
    parent_name, _, attr = where.rpartition(".")
    parent = model.get_submodule(parent_name) if parent_name else model
    monkeypatch.setattr(parent, attr, FlatLinear(getattr(parent, attr)).double())
    errs = equivariance_errors(model, clouds(torch.float64))
    worst = max(errs[k]["rot"] for k in ("rotate A", "rotate B", "rotate both", "move each rigidly"))
    assert worst > 1e-2, errs
    assert errs["translate A"]["rot"] <= TOL64[0] and errs["translate B"]["trans"] <= TOL64[1]


# ---------------------------------------------------------------- gradients and degenerate input
def test_gradients_reach_every_parameter():
    pa, fa, pb, fb = clouds(torch.float32)
    T_gt = hat(rotations(2, 4, torch.float32), torch.zeros(2, 3))
    model = build(**SMALL, perturb_residual=False).train()  # as initialised: δ = 0
    out = model(pa, fa, pb, fb)
    cross_pose_losses(out, pa, pb, T_gt)["loss"].backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    model = build(**SMALL).train()  # with δ ≠ 0 every parameter matters
    cross_pose_losses(model(pa, fa, pb, fb), pa, pb, T_gt)["loss"].backward()
    zero = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not zero, zero
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_residual_starts_at_zero():
    model = build(**SMALL, perturb_residual=False).eval()
    pa, fa, pb, fb = clouds(torch.float64)
    model.double()
    with torch.no_grad():
        out = model(pa, fa, pb, fb)
        emb_a, _ = model.embed(pa, fa, "a")
        emb_b, _ = model.embed(pb, fb, "b")
        _, w_ab = model.pointer_ab(emb_a.scalars, emb_b.scalars)
    torch.testing.assert_close(out.virtual_a, w_ab @ pb, atol=1e-12, rtol=0)


@pytest.mark.parametrize("normals_k", [0, 8])
@pytest.mark.parametrize("case", ["coincident A", "single point A", "single point B"])
def test_degenerate_clouds_give_finite_embeddings_and_a_defined_transform(case, normals_k):
    """All of A's points equal, or one point in a cloud: the centred positions are zero (up to the rounding
    of the mean for coincident points, which the per-object normalisation may amplify by at most
    1/sqrt(eps) per layer), the VN features and descriptors finite (eps guards: no NaN), and exactly zero
    for a single point without normals (with normals the degenerate normal is an arbitrary unit vector,
    see ``local_normals``); Procrustes is then degenerate (every source point, or every target, is
    the same point), and the documented behaviour is: ``T_pred`` is finite and rigid (its rotation is
    whatever the SVD returns) and maps the centroid of ``[P_A, Ṽ^B]`` onto that of ``[Ṽ^A, P_B]``;
    the training losses back-propagate finite gradients."""
    pa, fa, pb, fb = clouds(torch.float32)
    if case == "coincident A":
        pa = pa[:, :1].expand_as(pa).clone()
    elif case == "single point A":
        pa, fa = pa[:, :1], fa[:, :1]
    else:
        pb, fb = pb[:, :1], fb[:, :1]
    model = build(**SMALL, normals_k=normals_k, normals_pool=64).train()
    degenerate = (pa, fa, "a") if case.endswith("A") else (pb, fb, "b")
    emb, _ = model.embed(*degenerate)
    assert torch.isfinite(emb.scalars).all() and torch.isfinite(emb.vectors).all()
    if not normals_k and case.startswith("single"):
        assert emb.vectors.abs().max() == 0
    out = model(pa, fa, pb, fb)
    for value in (out.T_pred, out.virtual_a, out.virtual_b):
        assert torch.isfinite(value).all()
    assert is_rigid(out.T_pred.detach()).all()
    src = torch.cat([pa, out.virtual_b], dim=1).detach()
    tgt = torch.cat([out.virtual_a, pb], dim=1).detach()
    moved = transform_points(out.T_pred.detach(), src.mean(dim=1, keepdim=True))
    torch.testing.assert_close(moved, tgt.mean(dim=1, keepdim=True), atol=1e-5, rtol=0)
    T_gt = hat(rotations(2, 4, torch.float32), torch.zeros(2, 3))
    cross_pose_losses(out, pa, pb, T_gt)["loss"].backward()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())


# ---------------------------------------------------------------- batches, determinism, features
def test_batch_items_are_independent_and_eval_is_deterministic(trained):
    model = copy.deepcopy(trained).double()
    pa, fa, pb, fb = clouds(torch.float64, batch=3, seed=8)
    with torch.no_grad():
        together = model(pa, fa, pb, fb)
        again = model(pa, fa, pb, fb)
        for i in range(3):
            alone = model(pa[i : i + 1], fa[i : i + 1], pb[i : i + 1], fb[i : i + 1])
            torch.testing.assert_close(alone.T_pred[0], together.T_pred[i], atol=1e-10, rtol=0)
            torch.testing.assert_close(alone.virtual_a[0], together.virtual_a[i], atol=1e-10, rtol=0)
    assert torch.equal(together.T_pred, again.T_pred) and torch.equal(together.virtual_b, again.virtual_b)
    twin = build(**SMALL).double().eval()
    other = build(**SMALL).double().eval()
    with torch.no_grad():
        assert torch.equal(twin(pa, fa, pb, fb).T_pred, other(pa, fa, pb, fb).T_pred)


def test_features_reach_the_prediction():
    model = build(**SMALL).double().eval()
    pa, fa, pb, fb = clouds(torch.float64)
    with torch.no_grad():
        T = model(pa, fa, pb, fb).T_pred
        T_other = model(pa, fa.flip(1), pb, fb).T_pred
    assert (T - T_other).abs().max() > 1e-3
