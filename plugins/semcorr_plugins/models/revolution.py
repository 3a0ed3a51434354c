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
"""

from __future__ import annotations

from typing import Any

import torch

from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.geometry import local_normals
from semcorr.perception.revolution import revolution_frame
from semcorr.registry import create_model
from semcorr_plugins.models.semcorr import _check_inputs


class RevolutionFrameModel(CrossPoseModel):
    """A in its revolution frame, then the ``inner`` cross-pose model (see the module's docstring).

    ``inner`` / ``inner_kwargs``: the registered model and its keyword arguments (``feature_dim`` is this
    model's). ``normals_k`` / ``normals_pool``: the neighbourhoods of A's surface normals for the frame
    (:func:`~semcorr.geometry.local_normals`). ``levels``: the frame search's refinement levels
    (:func:`~semcorr.perception.revolution.axis_of_revolution`; 10 reach about 0.0001°)."""

    def __init__(self, feature_dim: int, inner: str = "semcorr", inner_kwargs: dict[str, Any] | None = None,
                 normals_k: int = 16, normals_pool: int = 256, levels: int = 10) -> None:
        super().__init__()
        if normals_k < 3 or normals_pool < normals_k:
            raise ValueError(f"RevolutionFrameModel: normals_k must be >= 3 and normals_pool >= normals_k, got "
                             f"{normals_k} and {normals_pool}")
        if levels < 1:
            raise ValueError(f"RevolutionFrameModel: levels must be >= 1, got {levels}")
        self.feature_dim = int(feature_dim)
        inner_kwargs = dict(inner_kwargs or {})
        self.inner = create_model(inner, feature_dim=self.feature_dim, **inner_kwargs)
        self._config = dict(feature_dim=self.feature_dim, inner=inner, inner_kwargs=inner_kwargs,
                            normals_k=int(normals_k), normals_pool=int(normals_pool), levels=int(levels))

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"feature_dim": 8, "inner_kwargs": {"emb_dim": 32, "heads": 4, "ff_dim": 64}, "levels": 3}

    def config(self) -> dict[str, Any]:
        return {**self._config, "inner_kwargs": dict(self._config["inner_kwargs"])}

    def turn_of_a(self, points_a: torch.Tensor) -> torch.Tensor:
        """(B, 4, 4) ``G``: A's points (B, N, 3) turned about their centroid into A's revolution frame."""
        with torch.no_grad():
            p = points_a.detach()
            normals = local_normals(p, self._config["normals_k"], self._config["normals_pool"])
            F, _, _ = revolution_frame(p, normals, levels=self._config["levels"])
            mu = p.mean(dim=1)
            G = torch.eye(4, dtype=p.dtype, device=p.device).repeat(p.shape[0], 1, 1)
            G[:, :3, :3] = F
            G[:, :3, 3] = mu - (F @ mu[..., None])[..., 0]
        return G

    def forward(self, points_a: torch.Tensor, feats_a: torch.Tensor, points_b: torch.Tensor,
                feats_b: torch.Tensor) -> CrossPoseOutput:
        """See :class:`~semcorr.contracts.model.CrossPoseModel`."""
        _check_inputs("RevolutionFrameModel", self.feature_dim, points_a, feats_a, points_b, feats_b)
        G = self.turn_of_a(points_a).to(points_a.dtype)
        R, t = G[:, :3, :3], G[:, :3, 3]
        turned_a = points_a @ R.transpose(1, 2) + t[:, None]
        out = self.inner(turned_a, feats_a, points_b, feats_b)
        virtual_b = (out.virtual_b - t[:, None]) @ R  # G⁻¹: back into A's given frame
        return CrossPoseOutput(T_pred=out.T_pred @ G, virtual_a=out.virtual_a, virtual_b=virtual_b,
                               weights_a=out.weights_a, weights_b=out.weights_b)

