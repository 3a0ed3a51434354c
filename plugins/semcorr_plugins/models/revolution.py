"""A cross-pose model that sees the manipulator in its own frame: A's cloud is turned into the frame its shape
fixes (:func:`semcorr.perception.revolution.revolution_frame`: a vessel's axis of revolution, from its
bottom to its opening, and its handle's direction), then an inner cross-pose model (any registered one,
``semcorr`` by default) predicts from it, and its transform is turned back.

**Why.** One demonstration of A in one pose does not teach a network how A looks in every other pose; an
equivariant network (``semcorr_vn``) must find A's frame itself, and its frame turns with the view
(docs/equivariant-model.md). Here the frame comes from the geometry of the view, measured to follow the mug
across views (``benchmarks/frame_across_views.py``), so every pose of A reaches the inner model turned back
to about the same one.

**What is equivariant.** With ``F`` (3 × 3, rows the axes) A's frame and ``μ`` its centroid, the inner model
gets ``A' = (A − μ) Fᵀ + μ`` (A turned about its centroid into its frame) and B as given, and predicts
``T'``; the output is ``T = T' G`` with ``G`` that turn, and the inner model's ``Ṽ^B`` (where B's points are,
in A's turned frame) turned back by ``G⁻¹``. The frame follows rotations of A (``F(R·A) = F(A) Rᵀ``), so ``A'``
is the same for every pose of A and ``T(R·A, B) = T(A, B) R⁻¹``, for any weights of the inner model, to the
frame search's precision, wherever the view shows the frame's cues (the handle, and the far wall inside or
the bottom for the axis's sign; ``info`` of the frame). Moving B, or the whole scene, is the inner model's
business (the framework's up-frame and yaw augmentation, as for ``semcorr``), so the model does not claim
``se3_equivariant``. The frame is computed without gradient (a search, not a layer).

**Where A is put.** ``position="keep"``: A is turned about its centroid and stays where it is, as above.
``position="frame"``: A is moved into its frame entirely, its frame's origin (the axis's point halfway between
the view's ends along the axis) onto the origin of the model's input frame, ``A' = (A − o) Fᵀ``, so ``G`` also
carries ``−F o``; with an inner model that takes A's points as given (``semcorr`` with ``centre_a=False``) a
point of the mug then reaches it at the same place whichever side of the mug the view shows, where the
centroid of the points in view moves with the view. ``T(A + s, B) = T(A, B)`` moved by ``−s`` then holds by
construction too, for any inner model.

**What the inner model is given for A at prediction.** ``a_input="view"``: A's view, turned (and moved) into
its frame, as above. ``a_input="template"``: the training pair's own A in its frame (of several pairs, the one
whose frame's cloud lies nearest the view's), kept from training
(:meth:`~semcorr.contracts.model.CrossPoseModel.observe_training_pairs`) in the checkpoint. The inner model
then answers where the demonstration's mug goes relative to B (what it was trained on), and the new mug's
frame ``G`` carries that pose over: one demonstration teaches where B is and how its frame's mug sits there,
not how every other mug's points look. Training is the same for both (the view, augmented); before any
training pair is seen the template falls back to the view.
"""

from __future__ import annotations

from typing import Any, Literal

import torch

from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.geometry import local_normals
from semcorr.perception.revolution import revolution_frame
from semcorr.registry import create_model
from semcorr_plugins.models.semcorr import _check_inputs


#: the frame search of ``train_search="fast"`` (:func:`~semcorr.perception.revolution.revolution_frame`'s)
FAST_SEARCH = {"grid": 512, "grid_points": 64, "levels": 4}


class RevolutionFrameModel(CrossPoseModel):
    """A in its revolution frame, then the ``inner`` cross-pose model (see the module's docstring).

    ``inner`` / ``inner_kwargs``: the registered model and its keyword arguments (``feature_dim`` is this
    model's). ``normals_k`` / ``normals_pool``: the neighbourhoods of A's surface normals for the frame
    (:func:`~semcorr.geometry.local_normals`). ``levels``: the frame search's refinement levels
    (:func:`~semcorr.perception.revolution.axis_of_revolution`; 10 reach about 0.0001°). ``position``: where A
    is put, ``"keep"`` (turned about its centroid) or ``"frame"`` (its frame's origin onto the input frame's
    origin; see the module's docstring). ``train_search``: the frame search while training, ``"exact"`` (the one
    of prediction) or ``"fast"`` (:data:`FAST_SEARCH`: a coarser grid on fewer points and 4 levels, about 0.1°
    and 0.2 mm from the exact one on the Mug-Rack bench's views, at about a quarter of its time); prediction
    (``eval()``) always searches with ``levels``. ``a_input``: what the inner model gets for A at prediction,
    ``"view"`` or ``"template"`` (``template_points`` points of each training pair's A, evenly spaced rows;
    see the module's docstring)."""

    def __init__(self, feature_dim: int, inner: str = "semcorr", inner_kwargs: dict[str, Any] | None = None,
                 normals_k: int = 16, normals_pool: int = 256, levels: int = 10,
                 position: Literal["keep", "frame"] = "keep", train_search: Literal["exact", "fast"] = "exact",
                 a_input: Literal["view", "template"] = "view", template_points: int = 256) -> None:
        super().__init__()
        if normals_k < 3 or normals_pool < normals_k:
            raise ValueError(f"RevolutionFrameModel: normals_k must be >= 3 and normals_pool >= normals_k, got "
                             f"{normals_k} and {normals_pool}")
        if levels < 1:
            raise ValueError(f"RevolutionFrameModel: levels must be >= 1, got {levels}")
        if position not in ("keep", "frame"):
            raise ValueError(f"RevolutionFrameModel: position must be 'keep' or 'frame', got {position!r}")
        if train_search not in ("exact", "fast"):
            raise ValueError(f"RevolutionFrameModel: train_search must be 'exact' or 'fast', got {train_search!r}")
        if a_input not in ("view", "template"):
            raise ValueError(f"RevolutionFrameModel: a_input must be 'view' or 'template', got {a_input!r}")
        if template_points < 6:
            raise ValueError(f"RevolutionFrameModel: template_points must be >= 6, got {template_points}")
        self.feature_dim = int(feature_dim)
        inner_kwargs = dict(inner_kwargs or {})
        self.inner = create_model(inner, feature_dim=self.feature_dim, **inner_kwargs)
        self._config = dict(feature_dim=self.feature_dim, inner=inner, inner_kwargs=inner_kwargs,
                            normals_k=int(normals_k), normals_pool=int(normals_pool), levels=int(levels))
        self.position, self.train_search, self.a_input = position, train_search, a_input
        # the options' keys only where they differ from the first version (whose checkpoints have none of them)
        self._config.update({k: v for k, v, first in (("position", position, "keep"),
                                                      ("train_search", train_search, "exact"),
                                                      ("a_input", a_input, "view"),
                                                      ("template_points", int(template_points), 256)) if v != first})
        # the training pairs' A in their frames (K, template_points, 3) and their features (K, template_points, C);
        # in the checkpoint only where they are used
        keep = a_input == "template"
        self.register_buffer("template_points_a", torch.zeros(0, int(template_points), 3), persistent=keep)
        self.register_buffer("template_feats_a", torch.zeros(0, int(template_points), self.feature_dim),
                             persistent=keep)

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"feature_dim": 8, "inner_kwargs": {"emb_dim": 32, "heads": 4, "ff_dim": 64}, "levels": 3}

    def config(self) -> dict[str, Any]:
        return {**self._config, "inner_kwargs": dict(self._config["inner_kwargs"])}

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # a checkpoint's templates have its own count of training pairs: take their shape before loading
        for name in ("template_points_a", "template_feats_a"):
            if prefix + name in state_dict:
                setattr(self, name, torch.empty_like(state_dict[prefix + name]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def observe_training_pairs(self, points_a: list[torch.Tensor], feats_a: list[torch.Tensor]) -> None:
        """Keeps each training pair's A (``template_points`` evenly spaced rows), turned into its frame, as the
        templates of ``a_input="template"`` (nothing for ``"view"``)."""
        if self.a_input != "template" or not points_a:
            return
        n = self.template_points_a.shape[1]
        ref = self.template_points_a
        rows = [torch.linspace(0, len(p) - 1, n, device=p.device).round().long() for p in points_a]
        p = torch.stack([pa[r] for pa, r in zip(points_a, rows)]).to(ref.device, ref.dtype)
        f = torch.stack([fa[r] for fa, r in zip(feats_a, rows)]).to(ref.device, ref.dtype)
        with torch.no_grad():
            G = self._frame_turn(p, fast=False)
        self.template_points_a = p @ G[:, :3, :3].transpose(1, 2) + G[:, :3, 3][:, None]
        self.template_feats_a = f

    def _frame_turn(self, points_a: torch.Tensor, fast: bool) -> torch.Tensor:
        with torch.no_grad():
            p = points_a.detach()
            normals = local_normals(p, self._config["normals_k"], self._config["normals_pool"])
            F, origin, _ = revolution_frame(p, normals, **(FAST_SEARCH if fast else {"levels": self._config["levels"]}))
            G = torch.eye(4, dtype=p.dtype, device=p.device).repeat(p.shape[0], 1, 1)
            G[:, :3, :3] = F
            if self.position == "frame":
                G[:, :3, 3] = -(F @ origin[..., None])[..., 0]
            else:
                mu = p.mean(dim=1)
                G[:, :3, 3] = mu - (F @ mu[..., None])[..., 0]
        return G

    def turn_of_a(self, points_a: torch.Tensor) -> torch.Tensor:
        """(B, 4, 4) ``G``: A's points (B, N, 3) turned about their centroid into A's revolution frame
        (``position="frame"``: moved into it, its origin onto the origin)."""
        return self._frame_turn(points_a, fast=self.training and self.train_search == "fast")

    def nearest_template(self, turned_a: torch.Tensor) -> torch.Tensor:
        """(B,) index of the template nearest each view already in its frame (B, N, 3): the mean distance from
        the view's points to the template's nearest point."""
        d = torch.cdist(turned_a.to(self.template_points_a.dtype)[:, None], self.template_points_a[None])
        return d.amin(-1).mean(-1).argmin(-1)  # (B, K, N, T) → (B,)

    def forward(self, points_a: torch.Tensor, feats_a: torch.Tensor, points_b: torch.Tensor,
                feats_b: torch.Tensor) -> CrossPoseOutput:
        """See :class:`~semcorr.contracts.model.CrossPoseModel`."""
        _check_inputs("RevolutionFrameModel", self.feature_dim, points_a, feats_a, points_b, feats_b)
        G = self.turn_of_a(points_a).to(points_a.dtype)
        R, t = G[:, :3, :3], G[:, :3, 3]
        turned_a = points_a @ R.transpose(1, 2) + t[:, None]
        if not self.training and self.a_input == "template" and len(self.template_points_a):
            k = self.nearest_template(turned_a)
            ta, tf = self.template_points_a[k].to(points_a.dtype), self.template_feats_a[k].to(feats_a.dtype)
            out = self.inner(ta, tf, points_b, feats_b)
            T_pred = out.T_pred @ G
            # where A's own points go is where the template's pose carries them
            virtual_a = points_a @ T_pred[:, :3, :3].transpose(1, 2) + T_pred[:, :3, 3][:, None]
            return CrossPoseOutput(T_pred=T_pred, virtual_a=virtual_a, virtual_b=(out.virtual_b - t[:, None]) @ R,
                                   weights_a=None, weights_b=out.weights_b)
        out = self.inner(turned_a, feats_a, points_b, feats_b)
        virtual_b = (out.virtual_b - t[:, None]) @ R  # G⁻¹: back into A's given frame
        return CrossPoseOutput(T_pred=out.T_pred @ G, virtual_a=out.virtual_a, virtual_b=virtual_b,
                               weights_a=out.weights_a, weights_b=out.weights_b)

