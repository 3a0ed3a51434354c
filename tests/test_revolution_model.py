"""``semcorr_rev``: the manipulator turned into its revolution frame before an inner cross-pose model."""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import semcorr_plugins.models.revolution as rev_module
from semcorr.contracts.model import CrossPoseOutput
from semcorr.geometry import geodesic_distance
from semcorr.registry import create_model, list_models
from semcorr_plugins.models.revolution import RevolutionFrameModel
from vessels import peeking_handle_view, vessel_view

SMALL = {"emb_dim": 32, "heads": 2, "ff_dim": 64}


def _pair(view=(0.5, 0.4, 0.7), seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A (a vessel's view, 300 points, its frame's cues in view) and B (a random cloud), float64, (1, N, 3)."""
    a = vessel_view(np.array(view), seed=seed)[:300] + np.array([0.2, 0.0, 0.1])
    b = np.random.default_rng(seed).normal(size=(120, 3)) * [0.03, 0.05, 0.02]
    return torch.as_tensor(a)[None], torch.as_tensor(b)[None]


#: the two ways of putting A in its frame; "frame" with an inner model that takes A's points as given
POSITIONS = {"keep": {}, "frame": {"position": "frame", "inner_kwargs": {**SMALL, "centre_a": False}}}


def _model(**kw) -> RevolutionFrameModel:
    torch.manual_seed(0)
    kw = {"inner_kwargs": SMALL, **kw}
    return create_model("semcorr_rev", feature_dim=0, **kw).double().eval()


def _move(points: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
    return points @ G[:3, :3].T + G[:3, 3]


def _rigid(seed: int) -> torch.Tensor:
    G = torch.eye(4, dtype=torch.float64)
    G[:3, :3] = torch.as_tensor(Rotation.random(random_state=seed).as_matrix())
    G[:3, 3] = torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64) * (seed % 3 + 1)
    return G


def _assert_pose_close(T: torch.Tensor, expected: torch.Tensor, atol: float = 1e-5) -> None:
    """(4, 4) ``T`` within 1e-4 (geodesic) and ``atol`` (translation) of ``expected``."""
    assert float(geodesic_distance(T[None, :3, :3], expected[None, :3, :3])) <= 1e-4
    assert float((T[:3, 3] - expected[:3, 3]).abs().max()) <= atol


def _assert_follows(model, pa, pb, part: str = "a", seeds=(1, 2, 3)) -> None:
    """``part="a"``, A moved by G: ``T(G·A, B) = T(A, B) G⁻¹``, where A goes (B's frame) stays, Ṽ^B moves with A;
    ``"b"``: ``T(A, G·B) = G T(A, B)``, where A goes moves with B, Ṽ^B (A's frame) stays; ``"scene"``, both:
    ``T(G·A, G·B) = G T(A, B) G⁻¹``."""
    f0 = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype)
    fb = torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    with torch.no_grad():
        out = model(pa, f0, pb, fb)
        for seed in seeds:
            G = _rigid(seed)
            moved = model(_move(pa, G) if part != "b" else pa, f0, _move(pb, G) if part != "a" else pb, fb)
            T = out.T_pred[0]
            expected = {"a": T @ torch.linalg.inv(G), "b": G @ T, "scene": G @ T @ torch.linalg.inv(G)}[part]
            _assert_pose_close(moved.T_pred[0], expected)
            if part != "scene":
                a_goes, b_seen = ((out.virtual_a, _move(out.virtual_b, G)) if part == "a"
                                  else (_move(out.virtual_a, G), out.virtual_b))
                torch.testing.assert_close(moved.virtual_a, a_goes, atol=1e-5, rtol=0)
                torch.testing.assert_close(moved.virtual_b, b_seen, atol=1e-5, rtol=0)


def _assert_follows_a(model, pa, pb, seeds=(1, 2, 3)):
    _assert_follows(model, pa, pb, "a", seeds)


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
    with pytest.raises(ValueError, match="position"):
        create_model("semcorr_rev", feature_dim=0, position="centroid")
    with pytest.raises(ValueError, match="train_search"):
        create_model("semcorr_rev", feature_dim=0, train_search="coarse")
    framed = _model(**POSITIONS["frame"])
    assert framed.config()["position"] == "frame" and "position" not in model.config()
    assert create_model("semcorr_rev", **framed.config()).config() == framed.config()


@pytest.mark.parametrize("position", POSITIONS)
def test_untrained_prediction_follows_any_motion_of_a(position):
    pa, pb = _pair()
    _assert_follows_a(_model(**POSITIONS[position]), pa, pb)


@pytest.mark.parametrize("position", POSITIONS)
def test_trained_prediction_follows_any_motion_of_a(position):
    """After 30 steps towards a goal on this pair (weights far from their start), the same exactness."""
    model = _model(**POSITIONS[position]).train()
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


@pytest.mark.parametrize("position", POSITIONS)
def test_the_exactness_test_fails_without_the_frame(monkeypatch, position):
    """With A's frame replaced by the identity (A given to the inner model as it is, or only shifted), the
    prediction no longer follows A's rotations: the check above can fail."""
    def no_frame(points, normals, **kw):
        eye = torch.eye(3, dtype=points.dtype).expand(points.shape[0], 3, 3)
        return eye, points.mean(1), {}

    monkeypatch.setattr(rev_module, "revolution_frame", no_frame)
    pa, pb = _pair()
    with pytest.raises(AssertionError):
        _assert_follows_a(_model(**POSITIONS[position]), pa, pb, seeds=(1,))


def test_the_frame_position_needs_its_origin_and_not_only_the_inner_centring(monkeypatch):
    """``position="frame"`` with an inner model that takes A as given: A's frame origin keeps the prediction
    following A's translations; with the origin replaced by a fixed point it no longer does."""
    def fixed_origin(points, normals, **kw):
        F, _, info = revolution_frame(points, normals, **kw)
        return F, torch.zeros_like(points[:, 0]), info

    revolution_frame = rev_module.revolution_frame
    pa, pb = _pair()
    model = _model(**POSITIONS["frame"])
    _assert_follows_a(model, pa, pb, seeds=(1,))
    monkeypatch.setattr(rev_module, "revolution_frame", fixed_origin)
    with pytest.raises(AssertionError):
        _assert_follows_a(model, pa, pb, seeds=(1,))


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


def test_in_the_frame_position_a_reaches_the_inner_model_at_the_same_place_whatever_its_pose():
    """``position="frame"``: A moved into its frame is the same cloud, not only up to a shift, for every pose
    of A, and its frame's origin is the input frame's origin."""
    model = _model(**POSITIONS["frame"])
    pa, _ = _pair()
    turned0 = _move(pa, model.turn_of_a(pa)[0])
    for seed in (4, 5):
        moved = _move(pa, _rigid(seed))
        torch.testing.assert_close(_move(moved, model.turn_of_a(moved)[0]), turned0, atol=1e-5, rtol=0)
    heights = turned0[0, :, 2]
    assert abs(float(heights.quantile(0.02) + heights.quantile(0.98))) < 0.002  # the origin halfway up


def test_the_fast_search_is_used_in_training_only():
    """``train_search="fast"``: in training A's frame comes from the coarse search (within 0.5° of the exact one
    here, but not identical); in prediction from the exact one, so the exactness above holds."""
    pa, _ = _pair()
    model = _model(train_search="fast")
    exact = model.turn_of_a(pa)[0]
    torch.testing.assert_close(exact, _model().turn_of_a(pa)[0])
    fast = model.train().turn_of_a(pa)[0]
    angle = float(geodesic_distance(fast[None, :3, :3], exact[None, :3, :3]))
    assert 0.0 < angle < np.radians(0.5)
    assert model.config()["train_search"] == "fast" and "train_search" not in _model().config()


TEMPLATE = {"a_input": "template", **POSITIONS["frame"]}


def test_the_template_stands_for_a_at_prediction_and_follows_its_frame():
    """``a_input="template"``: after the training pairs are observed, the prediction is the inner model's on the
    training pair's A in its frame, carried by the view's frame; exact under any motion of A; of two templates
    the one the view lies on is used; without templates, and in training, the view itself."""
    pa, pb = _pair()
    other = torch.as_tensor(vessel_view(np.array([-0.3, 0.8, 0.5]), seed=3)[:300])[None] * 1.6  # a larger vessel
    model = _model(**TEMPLATE)
    f0, fb = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype), torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    with torch.no_grad():
        by_view = model(pa, f0, pb, fb).T_pred
        torch.testing.assert_close(by_view, _model(**POSITIONS["frame"])(pa, f0, pb, fb).T_pred)  # no template yet
        seen = _move(pa, _rigid(8))  # the training pair's A: the same vessel, elsewhere and another view's rows
        model.observe_training_pairs([other[0], seen[0, ::2]], [torch.zeros(300, 0), torch.zeros(150, 0)])
        assert model.template_points_a.shape == (2, 256, 3)
        turned = _move(pa, model.turn_of_a(pa)[0])
        assert int(model.nearest_template(turned)) == 1
        out = model(pa, f0, pb, fb)
        template = model.template_points_a[1:2]
        expected = model.inner(template, torch.zeros(1, 256, 0, dtype=pa.dtype), pb, fb).T_pred @ model.turn_of_a(pa)
        torch.testing.assert_close(out.T_pred, expected)
        assert float((out.T_pred - by_view).abs().max()) > 1e-4
        torch.testing.assert_close(out.virtual_a, _move(pa, out.T_pred[0]))
    _assert_follows_a(model, pa, pb)
    model.train()
    with torch.no_grad():
        torch.testing.assert_close(model(pa, f0, pb, fb).T_pred, by_view, atol=1e-3, rtol=0)  # the fast search's view


def test_the_view_rules_frame_a_view_at_prediction_but_neither_the_templates_nor_training():
    """``view_handle_fraction`` / ``view_hidden_guess``: the frame of A's view at prediction follows them (a handle
    of five points, under two percent of the view, is found at one percent); the templates' frames and training's
    keep the frame's defaults, the frames the inner model is trained on; settable on a trained model, in its
    config, and checked."""
    pts, R = peeking_handle_view()
    pa = torch.as_tensor(pts)[None]
    default = _model(**TEMPLATE)
    ruled = _model(**TEMPLATE, view_handle_fraction=0.01, view_hidden_guess="near_wall")
    cos15 = np.cos(np.radians(15.0))
    assert (ruled.turn_of_a(pa)[0, 0, :3].numpy() @ R)[0] > cos15  # x towards the handle
    assert (default.turn_of_a(pa)[0, 0, :3].numpy() @ R)[0] < cos15
    torch.testing.assert_close(ruled.train().turn_of_a(pa), default.train().turn_of_a(pa))
    ruled.eval(), default.eval()
    for model in (ruled, default):
        model.observe_training_pairs([pa[0]], [torch.zeros(pa.shape[1], 0)])
    torch.testing.assert_close(ruled.template_points_a, default.template_points_a)
    assert not bool(ruled.template_handle[0])
    default.set_prediction_kwargs(view_handle_fraction=0.01, view_hidden_guess="near_wall")
    torch.testing.assert_close(default.turn_of_a(pa), ruled.turn_of_a(pa))
    assert default.config() == ruled.config()
    assert ruled.config()["view_handle_fraction"] == 0.01 and ruled.config()["view_hidden_guess"] == "near_wall"
    assert "view_handle_fraction" not in _model().config() and "view_hidden_guess" not in _model().config()
    assert create_model("semcorr_rev", **ruled.config()).config() == ruled.config()
    for bad in ({"view_handle_fraction": 1.0}, {"view_handle_fraction": -0.01}, {"view_handle_fraction": True}):
        with pytest.raises(ValueError, match="view_handle_fraction must be"):
            create_model("semcorr_rev", feature_dim=0, **bad)
    with pytest.raises(ValueError, match="view_hidden_guess must be"):
        ruled.set_prediction_kwargs(view_hidden_guess="behind")


def test_the_templates_travel_in_the_checkpoint_and_view_models_keep_none():
    pa, pb = _pair()
    model = _model(**TEMPLATE)
    model.observe_training_pairs([pa[0]], [torch.zeros(pa.shape[1], 0)])
    state = model.state_dict()
    assert state["template_points_a"].shape == (1, 256, 3)
    fresh = _model(**TEMPLATE)
    fresh.load_state_dict(state)
    torch.testing.assert_close(fresh.template_points_a, model.template_points_a)
    f0, fb = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype), torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    with torch.no_grad():
        torch.testing.assert_close(fresh(pa, f0, pb, fb).T_pred, model(pa, f0, pb, fb).T_pred)
    view = _model()
    assert not any(k.startswith("template") for k in view.state_dict())  # the first version's checkpoints load
    view.observe_training_pairs([pa[0]], [torch.zeros(pa.shape[1], 0)])
    assert len(view.template_points_a) == 0
    with pytest.raises(ValueError, match="a_input"):
        create_model("semcorr_rev", feature_dim=0, a_input="demo")


def test_a_fit_shows_the_model_its_training_pairs_in_its_input_frame(tmp_path):
    """CrossPoseModule.on_fit_start: the data module's pairs reach observe_training_pairs normalised (B's centroid
    at the origin, up onto +z, divided by the length scale), so the template is the pair's A in its frame."""
    import lightning as L

    from semcorr.model.data import CrossPoseDataModule, TrainingPair
    from semcorr.model.module import CrossPoseModule

    pa, pb = _pair()
    later = torch.as_tensor(vessel_view(np.array([-0.5, -0.4, 0.7]), seed=7)[:300]) + torch.tensor([0.2, 0.0, 0.1])
    pair = TrainingPair(points_a=pa[0].numpy().astype(np.float32), feats_a=np.zeros((300, 0), np.float32),
                        points_b=pb[0].numpy().astype(np.float32), feats_b=np.zeros((120, 0), np.float32),
                        T_goal_from_start=np.eye(4), up=np.array([0.0, 0.0, 1.0]),
                        later_a=later.numpy().astype(np.float32))
    dm = CrossPoseDataModule(num_points=64, batch_size=2, steps=1, val_transforms=1)
    dm.add_pairs([pair])
    torch.manual_seed(0)
    module = CrossPoseModule(model="semcorr_rev", model_kwargs={**TEMPLATE, "levels": 4, "train_search": "fast",
                                                                "template_frame": "views",
                                                                "inner_kwargs": {**SMALL, "centre_a": False}},
                             feature_dim=0, up_axis=[0.0, 0.0, 1.0])
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        accelerator="cpu", max_steps=1, limit_val_batches=0, num_sanity_val_steps=0,
                        default_root_dir=str(tmp_path))
    trainer.fit(module, dm)
    templates = module.model.template_points_a
    assert templates.shape == (1, 256, 3)
    normalised = (pa[0] - pb[0].mean(0)) / module.hparams.length_scale
    rows = torch.linspace(0, 299, 256).round().long()
    G = module.model.eval().turn_of_a(normalised[rows][None].float())[0]
    torch.testing.assert_close(templates, _move(normalised[rows][None].float(), G), atol=1e-4, rtol=0)
    # the later view reaches the model normalised as A is
    later_n = ((later - pb[0].mean(0)) / module.hparams.length_scale).float()
    expected, shown = module.model.views_correction(normalised[rows].float(), G, later_n[rows])
    torch.testing.assert_close(module.model.template_correction[0], expected, atol=1e-4, rtol=0)
    assert shown
    assert float((expected - torch.eye(4)).abs().max()) > 1e-3


def _azimuth(deg: float, up: float = 0.7) -> np.ndarray:
    return np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), up])


def test_a_later_view_gives_the_template_the_frame_its_view_hides():
    """``template_frame="views"``: a training view that shows no handle (seen 120° from it, the handle hidden)
    guesses the frame's x wrong (behind the wall in view: 60° off); the demonstration's later view (20°) fixes it,
    so a new view that shows the handle (60°) is sent where the training pair's A went, moved as that view's mug is
    from it, where the view's frame alone is off."""
    M0, M1 = _rigid(4), _rigid(6)
    hidden = _move(torch.as_tensor(vessel_view(_azimuth(120), handle=False, seed=1)[:300]), M0)
    later = _move(torch.as_tensor(vessel_view(_azimuth(20), seed=2)[:300]), M0)
    new = _move(torch.as_tensor(vessel_view(_azimuth(60), seed=5)[:300]), M1)[None]
    _, pb = _pair()
    f0, fb = torch.zeros(1, 300, 0, dtype=torch.float64), torch.zeros(1, pb.shape[1], 0, dtype=torch.float64)
    by_view, by_views = _model(**TEMPLATE), _model(**TEMPLATE, template_frame="views")
    with torch.no_grad():
        by_view.observe_training_pairs([hidden], [torch.zeros(300, 0)], later_a=[later])
        by_views.observe_training_pairs([hidden], [torch.zeros(300, 0)], later_a=[later])
        torch.testing.assert_close(by_view.template_correction, torch.eye(4, dtype=torch.float64)[None])  # "view"
        # whether the template's x is its handle's direction: not from the view alone, yes from both
        assert by_view.template_handle.tolist() == [False] and by_views.template_handle.tolist() == [True]
        G_view = by_views.turn_of_a(hidden[None])[0]
        G_views = torch.linalg.inv(by_views.template_correction[0]) @ G_view
        handle = M0[:3, :3] @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
        angle = lambda G: float(torch.rad2deg(torch.arccos((G[0, :3] @ handle).clamp(-1, 1))))
        assert angle(G_view) > 40 and angle(G_views) < 5  # x towards the handle: wrong from the view, right from both
        T_demo = by_view(hidden[None], f0, pb, fb).T_pred[0]  # the training pair's A: its template, its own frame
        expected = T_demo @ M0 @ torch.linalg.inv(M1)
        err = lambda T: float(torch.rad2deg(geodesic_distance(T[:, :3, :3], expected[None, :3, :3])))
        assert err(by_view(new, f0, pb, fb).T_pred) > 40  # the view's frame: its guess of the handle's direction
        assert err(by_views(new, f0, pb, fb).T_pred) < 10  # what is left: the frames' own errors (a few degrees)
    _assert_follows_a(by_views, new, pb)
    state = by_views.state_dict()
    assert state["template_correction"].shape == (1, 4, 4)
    fresh = _model(**TEMPLATE, template_frame="views")
    fresh.load_state_dict(state)
    with torch.no_grad():
        torch.testing.assert_close(fresh(new, f0, pb, fb).T_pred, by_views(new, f0, pb, fb).T_pred)
    old = {k: v for k, v in by_view.state_dict().items()  # before corrections (and the handle flag)
           if k not in ("template_correction", "template_handle")}
    loaded = _model(**TEMPLATE, template_frame="views")
    loaded.load_state_dict(old)
    torch.testing.assert_close(loaded.template_correction, torch.eye(4, dtype=torch.float64)[None])
    assert loaded.template_handle.tolist() == [True]  # before the flag: the handle-side rule as it was then
    shows = _model(**TEMPLATE)
    shows.observe_training_pairs([later, hidden], [torch.zeros(300, 0)] * 2)
    assert shows.template_handle.tolist() == [True, False]  # the view that shows its handle; the one that hides it
    # set on the trained model, as the bench does with a checkpoint trained with the view's frame
    by_view.set_prediction_kwargs(template_frame="views")
    assert by_view.config()["template_frame"] == "views"
    by_view.observe_training_pairs([hidden], [torch.zeros(300, 0)], later_a=[later])
    torch.testing.assert_close(by_view.template_correction, by_views.template_correction)
    with pytest.raises(ValueError, match="cannot be set on a trained model"):
        by_view.set_prediction_kwargs(position="keep")


def test_without_a_later_view_or_its_handle_the_template_keeps_its_view_frame():
    pa, pb = _pair()
    model = _model(**TEMPLATE, template_frame="views")
    plain = _model(**TEMPLATE)
    handleless = torch.as_tensor(vessel_view(np.array([0.5, 0.4, 0.7]), handle=False, seed=4)[:300]) + torch.tensor(
        [0.2, 0.0, 0.1], dtype=torch.float64)
    f0, fb = torch.zeros(1, 300, 0, dtype=torch.float64), torch.zeros(1, pb.shape[1], 0, dtype=torch.float64)
    for later in (None, pa[0, :100], handleless):  # none; too few points; no handle in either
        model.observe_training_pairs([handleless], [torch.zeros(300, 0)], later_a=[later])
        plain.observe_training_pairs([handleless], [torch.zeros(300, 0)])
        torch.testing.assert_close(model.template_correction, torch.eye(4, dtype=torch.float64)[None])
        assert model.template_handle.tolist() == [False]
        with torch.no_grad():
            torch.testing.assert_close(model(pa, f0, pb, fb).T_pred, plain(pa, f0, pb, fb).T_pred)
    with pytest.raises(ValueError, match="template_frame"):
        create_model("semcorr_rev", feature_dim=0, a_input="template", template_frame="all")
    with pytest.raises(ValueError, match="needs a_input='template'"):
        create_model("semcorr_rev", feature_dim=0, template_frame="views")


class _Stay(torch.nn.Module):
    """An inner cross-pose model that leaves A where it is given (the identity)."""

    def forward(self, pa, fa, pb, fb):
        eye = torch.eye(4, dtype=pa.dtype).repeat(len(pa), 1, 1)
        return CrossPoseOutput(T_pred=eye, virtual_a=pa, virtual_b=pb, weights_a=None, weights_b=None)


def test_the_contact_anchor_puts_a_taller_mugs_matching_point_where_the_templates_contact_went():
    """``anchor="contact"``: a new mug 1.3× the template's height is placed so that its point at the template's
    contact (the mean of the template's points nearest B at its pose), at the same fraction of its height, lands
    where that contact went. With B just above the template's rim the contact is the rim, and the frame's origin,
    which carries the middle over instead, misses it by about half the difference in height. Exact under any motion
    of A; a prediction-only argument, set on a trained model."""
    M0, M1 = _rigid(4), _rigid(6)
    body = torch.as_tensor(vessel_view(_azimuth(30), seed=1)[:300])
    template = _move(body, M0)
    tall = torch.tensor([1.0, 1.0, 1.3], dtype=torch.float64)
    new = _move(body * tall, M1)[None]  # the same view of a mug 1.3× taller
    _, pb = _pair()
    f0, fb = torch.zeros(1, 300, 0, dtype=torch.float64), torch.zeros(1, pb.shape[1], 0, dtype=torch.float64)
    by_origin = _model(**TEMPLATE)
    by_contact = _model(**TEMPLATE, anchor="contact", anchor_points=8)
    with torch.no_grad():
        for model in (by_origin, by_contact):
            model.observe_training_pairs([template], [torch.zeros(300, 0)])
        # the inner model as built: wherever it puts the template, the matching point follows the contact
        T_demo = by_origin(template[None], f0, pb, fb).T_pred[0]  # the template's own pose (the inner model's)
        rows = torch.linspace(0, 299, 256).round().long()
        nearest = torch.cdist(_move(template[rows], T_demo), pb[0]).amin(-1).topk(8, largest=False).indices
        goal = _move(template[rows][nearest].mean(0), T_demo)
        match = _move(body[rows][nearest].mean(0) * tall, M1)  # the contact's point on the new mug
        assert float((_move(match, by_contact(new, f0, pb, fb).T_pred[0]) - goal).norm()) < 0.002
        # the template's own view: the shift vanishes
        torch.testing.assert_close(by_contact(template[None], f0, pb, fb).T_pred, T_demo[None], atol=1e-3, rtol=0)
    _assert_follows_a(by_contact, new, pb)
    turned = by_contact.template_points_a[0]
    above_rim = turned[turned[:, 2] > turned[:, 2].max() - 0.003] + torch.tensor([0.0, 0.0, 0.01], dtype=torch.float64)
    on_rim = body[:, 2] > body[:, 2].max() - 0.003
    rim_goal = _move(template[on_rim], by_origin.turn_of_a(template[None])[0]).mean(0)  # where the inner model left it
    stays = [copy.deepcopy(m) for m in (by_origin, by_contact)]
    for model in stays:
        model.inner = _Stay()
    with torch.no_grad():
        rim_miss = [float((_move(new[0, on_rim], m(new, f0, above_rim[None], fb[:, :len(above_rim)]).T_pred[0]).mean(0)
                           - rim_goal).norm()) for m in stays]
    assert rim_miss[1] < 0.002
    assert rim_miss[0] > 0.01  # half of 0.3 × 9 cm
    by_origin.set_prediction_kwargs(anchor="contact", anchor_points=8)
    assert by_origin.config()["anchor"] == "contact" and by_origin.config()["anchor_points"] == 8
    with torch.no_grad():
        torch.testing.assert_close(by_origin(new, f0, pb, fb).T_pred, by_contact(new, f0, pb, fb).T_pred)
    with pytest.raises(ValueError, match="anchor must be"):
        create_model("semcorr_rev", feature_dim=0, **TEMPLATE, anchor="rim")
    with pytest.raises(ValueError, match="needs a_input='template' and position='frame'"):
        create_model("semcorr_rev", feature_dim=0, anchor="contact")
    with pytest.raises(ValueError, match="anchor_points"):
        by_origin.set_prediction_kwargs(anchor_points=0)


def test_the_contacts_match_scales_with_the_body_near_it_and_keeps_its_distance_beyond_it():
    """``contact_shift`` on two upright cylinders in their frames (radii 4 and 3 cm, heights 10 and 20 cm): a contact
    at 2 cm from the axis (within the body, even on the handle's side, +x) is matched at 1.5 cm, one at 4.8 cm (a
    rim, within 1.3 radii, off the handle's side) at 3.6 cm, one at 6 cm (a handle) at 6 cm, and one at 4.8 cm on
    the handle's side (30° from +x: the inner side of a handle's loop) at 4.8 cm while one opposite it (-x, where a
    mug tilted to pour meets B) scales to 3.6 cm, each at the same fraction of the height; B is one point beside the
    contact. A template whose frame did not find its handle (its x a guess) scales the one on the handle's side
    too, and still keeps the one at 6 cm."""
    g = torch.Generator().manual_seed(0)

    def cylinder(radius, height, n=2000):
        t, z = torch.rand(n, generator=g, dtype=torch.float64) * 6.283, torch.rand(n, generator=g, dtype=torch.float64)
        return torch.stack([radius * t.cos(), radius * t.sin(), (z - 0.5) * height], -1)

    model = _model(**TEMPLATE, anchor="contact", anchor_points=1)
    eye = torch.eye(4, dtype=torch.float64)[None]
    new = cylinder(0.03, 0.2)[None]
    # (contact, its match's distance from the axis where the template shows its handle, where it does not)
    cases = ((torch.tensor([0.02, 0.0, 0.025]), 0.015, 0.015), (torch.tensor([0.0, 0.048, 0.04]), 0.036, 0.036),
             (torch.tensor([0.0, 0.06, 0.025]), 0.06, 0.06),
             (torch.tensor([0.048 * 0.866, 0.048 * 0.5, 0.01]), 0.048, 0.036),
             (torch.tensor([-0.048, 0.0, 0.04]), 0.036, 0.036))
    for (contact, rho_shown, rho_unshown), shown in itertools.product(cases, (None, True, False)):
        expected_rho = rho_unshown if shown is False else rho_shown
        contact = contact.double()
        template = torch.cat([cylinder(0.04, 0.1), contact[None]])[None]
        b = (contact * 1.001)[None, None]  # nearest to the contact
        s = model.contact_shift(template, eye, eye, new, b, None if shown is None else torch.tensor([shown]))[0]
        match = contact - s
        lo, hi = torch.quantile(template[0, :, 2], torch.tensor([0.02, 0.98], dtype=torch.float64))
        fraction = (contact[2] - lo) / (hi - lo)
        lo_n, hi_n = torch.quantile(new[0, :, 2], torch.tensor([0.02, 0.98], dtype=torch.float64))
        assert abs(float(match[:2].norm()) - expected_rho) < 5e-4
        assert abs(float(torch.nn.functional.cosine_similarity(match[:2], contact[:2], dim=0)) - 1) < 1e-9
        torch.testing.assert_close(match[2], lo_n + fraction * (hi_n - lo_n))


def test_a_template_that_does_not_come_near_b_is_carried_over_at_the_origin():
    """``contact_within``: where the template's ``anchor_points`` points nearest B lie farther from it on average
    than ``contact_within`` × the template's body radius (a handle hidden behind the body, so the nearest points
    are a wall centimetres off the peg), ``contact_shift`` is zero, the pose carried over at the frame's origin;
    within it, the shift of the contact's match. The cylinders of the test above: radius 4 cm, B 2.5 cm beyond a
    rim point at 4.8 cm (farther than the default 0.5 × 4 cm, within 1.0 × 4 cm); per batch element."""
    g = torch.Generator().manual_seed(1)
    t, z = torch.rand(2, 2000, generator=g, dtype=torch.float64)
    template = torch.stack([0.04 * (6.283 * t).cos(), 0.04 * (6.283 * t).sin(), (z - 0.5) * 0.1], -1)
    contact = torch.tensor([0.0, 0.048, 0.04], dtype=torch.float64)
    template = torch.cat([template, contact[None]])[None].repeat(2, 1, 1)
    new = template[:1, :-1] * torch.tensor([0.75, 0.75, 2.0], dtype=torch.float64)
    new = new.repeat(2, 1, 1)
    eye = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    b = torch.stack([contact * torch.tensor([1.0, 1.0 + 0.025 / 0.048, 1.0], dtype=torch.float64),  # 2.5 cm off
                     contact * 1.001])[:, None]  # touching
    model = _model(**TEMPLATE, anchor="contact", anchor_points=1)
    s = model.contact_shift(template, eye, eye, new, b)
    assert float(s[0].norm()) == 0.0
    assert float(s[1].norm()) > 0.01  # the rim's match on the narrower, taller mug: about 1 cm in, 3 cm up
    model.set_prediction_kwargs(contact_within=1.0)
    assert model.config()["contact_within"] == 1.0
    s_within = model.contact_shift(template, eye, eye, new, b)
    torch.testing.assert_close(s_within[0], s[1])
    for bad in (0, -1.0, float("inf"), float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="contact_within must be a positive number"):
            model.set_prediction_kwargs(contact_within=bad)


def test_the_consensus_template_is_the_pose_nearest_the_others():
    """``consensus_template``: of K poses (where each puts A's points), the one with the least summed mean point
    distance to the others, per batch element: two poses that agree beat one that does not, and of the two the
    one nearer the third."""
    a = torch.zeros(2, 4, 3, dtype=torch.float64)
    virtual = torch.stack([a, a + 0.01, a + 1.0], 1)  # (B, K=3, N, 3): two agree, one is off
    virtual[1] = virtual[1, [2, 0, 1]]  # the second batch element in another order: the poses at k = 1, 2, 0
    assert RevolutionFrameModel.consensus_template(virtual).tolist() == [1, 2]


def test_the_consensus_choice_carries_over_every_template_and_keeps_the_one_the_others_agree_with():
    """``template_choice="consensus"``: the prediction is the one template's (its inner pass and the carrying-over)
    whose pose the others' lie nearest; with one template it is the nearest choice's; exact under any motion of
    A; a prediction-only option named in the config; a value other than the two refused."""
    pa, pb = _pair()
    f0, fb = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype), torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    views = [torch.as_tensor(vessel_view(np.array([-0.3, 0.8, 0.5]), seed=3)[:300]) * 1.6,
             _move(pa, _rigid(8))[0, ::2],
             torch.as_tensor(vessel_view(np.array([0.6, -0.2, 0.6]), seed=5)[:300]) * 1.2]
    model = _model(**TEMPLATE, template_choice="consensus")
    assert model.config()["template_choice"] == "consensus"
    model.observe_training_pairs(views, [torch.zeros(len(v), 0) for v in views])
    with torch.no_grad():
        out = model(pa, f0, pb, fb)
        G = model.turn_of_a(pa)
        each = [model._from_template(torch.tensor([k]), G, _move(pa, G[0]), pa, pb, fb) for k in range(3)]
        pick = int(model.consensus_template(torch.stack([o.virtual_a for o in each], 1)))
        assert pick != 0  # not merely the first template
        torch.testing.assert_close(out.T_pred, each[pick].T_pred)
        torch.testing.assert_close(out.virtual_b, each[pick].virtual_b)
        assert max(float((o.T_pred - each[0].T_pred).abs().max()) for o in each) > 1e-4  # the templates differ
        model.set_prediction_kwargs(template_choice="nearest")
        nearest = model(pa, f0, pb, fb).T_pred
        torch.testing.assert_close(nearest, each[int(model.nearest_template(_move(pa, G[0])))].T_pred)
    model.set_prediction_kwargs(template_choice="consensus")
    _assert_follows_a(model, pa, pb)
    with torch.no_grad():  # the B·K passes in one batch: each view's row as it is alone
        other = _move(pa, _rigid(5))[:, torch.randperm(pa.shape[1], generator=torch.Generator().manual_seed(0))]
        both = model(torch.cat([pa, other]), f0.repeat(2, 1, 1), pb.repeat(2, 1, 1), fb.repeat(2, 1, 1))
        torch.testing.assert_close(both.T_pred[:1], out.T_pred)
        torch.testing.assert_close(both.T_pred[1:], model(other, f0, pb, fb).T_pred)
        torch.testing.assert_close(both.virtual_b[1:], model(other, f0, pb, fb).virtual_b)
    one = _model(**TEMPLATE, template_choice="consensus")
    one.observe_training_pairs(views[:1], [torch.zeros(len(views[0]), 0)])
    with torch.no_grad():
        torch.testing.assert_close(one(pa, f0, pb, fb).T_pred, each[0].T_pred)
    with pytest.raises(ValueError, match="template_choice must be 'nearest' or 'consensus'"):
        model.set_prediction_kwargs(template_choice="mean")
    with pytest.raises(ValueError, match="needs a_input='template'"):
        create_model("semcorr_rev", feature_dim=0, template_choice="consensus")


def _vessel_b(seed: int = 4) -> torch.Tensor:
    """B, a second vessel's view (its frame's cues in view), float64, (1, 300, 3)."""
    b = vessel_view(np.array([-0.4, 0.3, 0.8]), seed=seed)[:300] * 1.3 + np.array([-0.1, 0.05, 0.0])
    return torch.as_tensor(b)[None]


def _assert_follows_b(model, pa, pb, seeds=(1, 2, 3)):
    _assert_follows(model, pa, pb, "b", seeds)
    _assert_follows(model, pa, pb, "scene", seeds)


@pytest.mark.parametrize("kind", ["view", "template"])
def test_with_b_in_its_frame_the_prediction_follows_any_motion_of_b_and_of_the_whole_scene(kind):
    """``b_frame="revolution"`` (B a vessel too): B is turned into its own frame before the inner model and the
    answer turned back, so the prediction follows rigid motions of B, and of A and B together, for any weights,
    as it follows A's (untrained, and after 20 steps towards a goal); with B as given (``"world"``) it does
    not: the check can fail."""
    pa, _ = _pair()
    pb = _vessel_b()
    kw = {**(TEMPLATE if kind == "template" else POSITIONS["frame"]), "b_frame": "revolution"}
    model = _model(**kw)
    assert model.config()["b_frame"] == "revolution" and "b_frame" not in _model(**POSITIONS["frame"]).config()
    assert create_model("semcorr_rev", **model.config()).b_frame == "revolution"
    f0, fb = torch.zeros(1, pa.shape[1], 0, dtype=pa.dtype), torch.zeros(1, pb.shape[1], 0, dtype=pb.dtype)
    if kind == "template":  # its templates from other views of vessels, then exact in A as well
        views = [_move(pa, _rigid(8))[0, ::2], torch.as_tensor(vessel_view(np.array([0.6, -0.2, 0.6]), seed=5)[:300])]
        model.observe_training_pairs(views, [torch.zeros(len(v), 0) for v in views])
    _assert_follows_b(model, pa, pb)
    _assert_follows_a(model, pa, pb)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    goal = _rigid(7)
    for _ in range(20):
        loss = (model(pa, f0, pb, fb).virtual_a - _move(pa, goal)).square().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    _assert_follows_b(model.eval(), pa, pb)
    world = _model(**{k: v for k, v in kw.items() if k != "b_frame"})
    if kind == "template":
        world.observe_training_pairs(views, [torch.zeros(len(v), 0) for v in views])
    with pytest.raises(AssertionError):
        _assert_follows_b(world, pa, pb, seeds=(1,))
    with pytest.raises(ValueError, match="b_frame must be 'world' or 'revolution'"):
        create_model("semcorr_rev", feature_dim=0, b_frame="rack")
