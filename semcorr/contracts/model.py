"""Contract for ``semcorr.models``: cross-pose models."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from semcorr.contracts.base import Contract


@dataclass
class CrossPoseOutput:
    """What a cross-pose model predicts for a batch.

    ``T_pred``: (B, 4, 4) rigid transform, in the frame the input points are given in, that moves the
    manipulator A to its interaction pose relative to B (its inverse moves B relative to A).
    ``virtual_a``: (B, N, 3) corrected virtual correspondences Ṽ^A of A's points (eq 6), metres.
    ``virtual_b``: (B, M, 3) Ṽ^B of B's points. ``weights_a``/``weights_b``: optional (B, N)/(B, M)
    per-point SVD weights (None = uniform).
    """

    T_pred: torch.Tensor
    virtual_a: torch.Tensor
    virtual_b: torch.Tensor
    weights_a: torch.Tensor | None = None
    weights_b: torch.Tensor | None = None


class CrossPoseModel(Contract, nn.Module, ABC):
    """Predicts the interaction transform of A relative to B from two point sets with features.

    ``__init__(feature_dim: int, **hparams)``: ``feature_dim`` C ≥ 0 is the per-point descriptor length
    the model will be fed (0 = geometry only). Other hyper-parameters must be keyword arguments with
    JSON-serialisable values, returned by :meth:`config` so a checkpoint can rebuild the model.

    ``forward(points_a (B, N, 3), feats_a (B, N, C), points_b (B, M, 3), feats_b (B, M, C))`` →
    :class:`CrossPoseOutput`. Points are metres in one common frame (any frame: the output transform
    is expressed in it).

    ``se3_equivariant``: a class that sets it True promises that its prediction follows rigid motions of
    either input exactly, by construction (not by training): for rigid ``G``, ``T(G·A, B) = T(A, B)·G⁻¹`` and
    ``T(A, G·B) = G·T(A, B)``. The framework then skips what such a model does not need: the rotation
    augmentation of its training data and test-time yaws. The contract suite checks the promise.
    """

    kind: ClassVar[str] = "model"
    se3_equivariant: ClassVar[bool] = False
    #: keyword arguments that change only prediction (what the model keeps from its training pairs,
    #: :meth:`observe_training_pairs`, or how it predicts from them), never its training: a checkpoint trained with
    #: other values serves once they are set (:meth:`set_prediction_kwargs`) and its training pairs observed again
    #: (the bench does so)
    prediction_kwargs: ClassVar[tuple[str, ...]] = ()

    feature_dim: int

    def __init__(self) -> None:
        nn.Module.__init__(self)

    @abstractmethod
    def forward(
        self,
        points_a: torch.Tensor,
        feats_a: torch.Tensor,
        points_b: torch.Tensor,
        feats_b: torch.Tensor,
    ) -> CrossPoseOutput: ...

    def observe_training_pairs(self, points_a: list[torch.Tensor], feats_a: list[torch.Tensor],
                               later_a: list[torch.Tensor | None] | None = None) -> None:
        """Called once before training (``CrossPoseModule.on_fit_start``) with each training pair's manipulator
        as the model's ``forward`` gets it: points (N_i, 3) in the input frame and features (N_i, C); and
        ``later_a``, per pair, more points of it (K_i, 3) in the same frame and placement, seen in its
        demonstration's later frames (``TrainingPair.later_a``), or None. A model that predicts from what it saw
        in training keeps it here, in buffers, so its checkpoint carries it; the default keeps nothing."""
        return None

    def set_prediction_kwargs(self, **kwargs: Any) -> None:
        """Sets keyword arguments of :attr:`prediction_kwargs` on a built (or loaded) model, so its
        :meth:`config` names them; observe the training pairs again afterwards. ``ValueError`` for any other
        key; a class that declares :attr:`prediction_kwargs` overrides this."""
        unknown = sorted(set(kwargs) - set(self.prediction_kwargs))
        if unknown:
            raise ValueError(f"{type(self).__name__}: {', '.join(unknown)} cannot be set on a trained model (its "
                             f"prediction-only arguments: {', '.join(self.prediction_kwargs) or 'none'})")
        if kwargs:
            raise NotImplementedError(f"{type(self).__name__} declares prediction_kwargs but does not override "
                                      "set_prediction_kwargs")

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"feature_dim": 8}

    def check_instance(self) -> list[str]:
        fd = getattr(self, "feature_dim", None)
        if isinstance(fd, bool) or not isinstance(fd, int) or fd < 0:
            return [f"feature_dim must be an int >= 0, got {fd!r}"]
        return []
