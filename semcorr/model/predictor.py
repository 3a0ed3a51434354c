"""Cross-pose prediction from a trained model, without a trainer.

:class:`CrossPoseFrames` holds what training and prediction share: the normalised frame both clouds are
put in (B's centroid, world-up onto +z, ``length_scale``), the maps between metric and normalised
transforms, and :meth:`~CrossPoseFrames.predict_transform` with its test-time yaws.
:class:`~semcorr.model.module.CrossPoseModule` (the Lightning module that trains) and
:class:`CrossPosePredictor` (a plain ``torch.nn.Module`` with the same init arguments and weights, what
``semcorr predict`` loads through :func:`semcorr.model.checkpoint.load_predictor`) both build on it, so a
prediction needs neither Lightning nor its imports (seconds of start-up on a small machine).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from semcorr.defaults import check_objects, check_yaw_frame, check_yaws
from semcorr.errors import InputError
from semcorr.geometry import consensus_transform, rotation_to_z, yaw_to_x, yaw_transforms
from semcorr.registry import create_model
from semcorr.timing import stage

#: the most attention entries (copies × N × M) one batched forward pass of the test-time yaws holds; more
#: copies go through in chunks. Measured on 2 CPU cores: regions of a few hundred points (8 copies, ~1M
#: entries) gain from one batch; whole objects of ~3000 points (10M entries per copy) go one copy at a time,
#: as a bigger batch only adds memory traffic
YAW_BATCH_ELEMENTS = 1 << 22

#: the module's own buffers beside the model's weights (``model.*``): the descriptors' projection of
#: ``feature_pca`` > 0 (:meth:`CrossPoseFrames.fit_feature_projection`)
FEATURE_PROJECTION_BUFFERS = ("feature_mean_a", "feature_basis_a", "feature_mean_b", "feature_basis_b",
                              "feature_projection_fitted")


def check_module_arguments(length_scale: float, objects: str, yaw_frame: str, who: str, feature_dim: int = 0,
                           feature_pca: int = 0) -> None:
    """The init checks shared by :class:`CrossPosePredictor` and ``CrossPoseModule``."""
    if length_scale <= 0:
        raise InputError(f"{who}: length_scale must be > 0 metres, got {length_scale} (model.length_scale)")
    check_objects(objects, who)
    check_yaw_frame(yaw_frame, who)
    if isinstance(feature_pca, bool) or not isinstance(feature_pca, int) or feature_pca < 0:
        raise InputError(f"{who}: feature_pca must be an integer >= 0 (0 = the descriptors as they are), got "
                         f"{feature_pca!r} (model.feature_pca)")
    if feature_pca and not feature_dim:
        raise InputError(f"{who}: feature_pca={feature_pca} projects the descriptors, but the model has none "
                         "(feature_dim=0, geometry only); set feature_pca to 0 or train with a backbone's features")
    if feature_pca and objects == "cue":
        raise InputError(f"{who}: feature_pca projects the backbone's descriptors, and the \"cue\" objects carry the "
                         "region as one more channel among them; use objects \"region\" or \"whole\", or feature_pca 0")
    if feature_pca > feature_dim:
        raise InputError(f"{who}: feature_pca={feature_pca} is more directions than the descriptors have "
                         f"(feature_dim={feature_dim}); use at most {feature_dim}")


class HParams(dict):
    """The init arguments of a :class:`CrossPosePredictor`, readable as ``hp["x"]``, ``hp.get("x")`` and
    ``hp.x`` (as Lightning's ``hparams``)."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


class CrossPoseFrames:
    """Normalisation and prediction of a cross-pose model ``self.model``, configured by ``self.hparams``
    (``length_scale``, ``up_axis``, ``yaw_frame``) on ``self.device``: the part of
    :class:`~semcorr.model.module.CrossPoseModule` that prediction needs.

    Normalisation (training, validation and :meth:`predict_transform` alike): both clouds are shifted by
    B's centroid, turned so the world-up direction becomes +z, and divided by ``length_scale`` metres
    (see ``CrossPoseModule``)."""

    hparams: Any
    model: nn.Module

    # ------------------------------------------------------------------ feature projection
    def _init_feature_projection(self, feature_dim: int, feature_pca: int) -> int:
        """Registers the buffers of the descriptors' projection (``feature_pca`` > 0: per object, the mean (C,)
        and the top ``feature_pca`` principal directions (C, k) of its training descriptors, filled by
        :meth:`fit_feature_projection` and kept in the checkpoint) and returns the width the model is built
        for."""
        if not feature_pca:
            return feature_dim
        mean, basis = (feature_dim,), (feature_dim, feature_pca)
        for name, shape in zip(FEATURE_PROJECTION_BUFFERS, (mean, basis, mean, basis, ())):
            self.register_buffer(name, torch.zeros(shape, dtype=torch.bool if not shape else torch.float32))
        return feature_pca

    @property
    def _projects_features(self) -> bool:
        return bool(self.hparams.get("feature_pca", 0))

    def fit_feature_projection(self, pairs) -> None:
        """Fits the projection of ``feature_pca`` = k > 0 on the training pairs ``pairs``
        (:class:`~semcorr.model.data.TrainingPair`): for A and for B apart, the mean of all their points'
        descriptors and the k principal directions of the centred descriptors (an SVD, in float64; each
        direction's sign set so its largest entry is positive; zero directions past the descriptors' rank, at
        float32 precision)."""
        k, C = int(self.hparams.feature_pca), int(self.hparams.feature_dim)
        if not pairs:
            raise InputError("feature_pca: the projection is fitted on the training pairs' descriptors, and there are "
                             "none; give the fit its training pairs")
        for side in ("a", "b"):
            X = np.concatenate([np.asarray(getattr(p, f"feats_{side}"), np.float64) for p in pairs])  # (ΣN, C)
            if X.shape[1] != C:
                raise InputError(f"feature_pca: the training pairs' feats_{side} are {X.shape[1:]} wide, the model "
                                 f"was built for feature_dim={C}")
            mean = X.mean(axis=0)
            _, sv, Vt = np.linalg.svd(X - mean, full_matrices=False)
            basis = np.zeros((C, k))
            # the rank as numpy's matrix_rank counts it, at the float32 precision the descriptors come in
            rank = int((sv > sv[0] * max(X.shape) * np.finfo(np.float32).eps).sum()) if sv.size and sv[0] > 0 else 0
            basis[:, :min(k, rank)] = Vt[:min(k, rank)].T
            flip = np.sign(basis[np.abs(basis).argmax(axis=0), np.arange(k)])
            basis *= np.where(flip == 0, 1.0, flip)
            getattr(self, f"feature_mean_{side}").copy_(torch.from_numpy(mean))
            getattr(self, f"feature_basis_{side}").copy_(torch.from_numpy(basis))
        self.feature_projection_fitted.fill_(True)

    def _project_features(self, feats: torch.Tensor, side: str) -> torch.Tensor:
        """(…, C) descriptors of object ``side`` ("a" or "b") → (…, k) with ``feature_pca`` = k, else as given:
        ``(f - mean) @ basis``."""
        if not self._projects_features:
            return feats
        if not bool(self.feature_projection_fitted):
            raise InputError("feature_pca: the descriptors' projection was never fitted (fit_feature_projection on the "
                             "training pairs, which a fit does before its first step); train the model, or load a "
                             "checkpoint of a finished fit")
        mean, basis = getattr(self, f"feature_mean_{side}"), getattr(self, f"feature_basis_{side}")
        return (feats - mean.to(feats.dtype)) @ basis.to(feats.dtype)

    # ------------------------------------------------------------------ normalisation
    def _normalise(self, points_a: torch.Tensor, points_b: torch.Tensor, up: torch.Tensor):
        """(B, N, 3), (B, M, 3) metres and (B, 3) world-up directions in their frame → the clouds in the
        normalised frame ``p_n = R_up (p - c) / s`` and that frame ``(c, R_up)``: c (B, 1, 3) is B's
        centroid, R_up (B, 3, 3) turns ``up`` onto +z (and, with ``yaw_frame="layout"``, A's centroid onto
        the +x side of the x–z plane through c)."""
        centre = points_b.mean(dim=1, keepdim=True)
        R_up = rotation_to_z(up.to(points_a.dtype))
        if self.hparams.yaw_frame == "layout":
            a_from_b = ((points_a.mean(dim=1, keepdim=True) - centre) @ R_up.transpose(1, 2)).squeeze(1)
            R_up = yaw_to_x(a_from_b) @ R_up
        frame = (centre, R_up)
        return self._in_frame(points_a, frame), self._in_frame(points_b, frame), frame

    def _in_frame(self, points: torch.Tensor, frame) -> torch.Tensor:
        """(B, K, 3) metres → the normalised frame ``frame = (c, R_up)`` of :meth:`_normalise`:
        ``R_up (p - c) / s``."""
        centre, R_up = frame
        return (points - centre) @ R_up.transpose(1, 2) / self.hparams.length_scale

    def _up(self, up, batch: int) -> torch.Tensor:
        """(batch, 3) float32 up directions on the module's device from (3,) / (batch, 3) numpy or torch
        (``up_axis`` when None)."""
        if up is None:
            up = self.hparams.up_axis
        up = torch.as_tensor(np.asarray(up, np.float32) if not torch.is_tensor(up) else up)
        return up.to(self.device, torch.float32).reshape(-1, 3).expand(batch, 3)

    def _to_normalised_T(self, T: torch.Tensor, frame) -> torch.Tensor:
        """(B, 4, 4) metric transform → the same motion in the normalised frame:
        ``R_n = R_up R R_upᵀ``, ``t_n = R_up (t + R c - c) / s``."""
        centre, R_up = frame
        c = centre.squeeze(1).to(T.dtype)
        R_up = R_up.to(T.dtype)
        R = T[:, :3, :3]
        out = T.clone()
        out[:, :3, :3] = R_up @ R @ R_up.transpose(1, 2)
        t = T[:, :3, 3] + (R @ c.unsqueeze(-1)).squeeze(-1) - c
        out[:, :3, 3] = (R_up @ t.unsqueeze(-1)).squeeze(-1) / self.hparams.length_scale
        return out

    def _to_metric_T(self, T_n: torch.Tensor, frame) -> torch.Tensor:
        """Inverse of :meth:`_to_normalised_T`: ``R = R_upᵀ R_n R_up``, ``t = s R_upᵀ t_n + c - R c``."""
        centre, R_up = frame
        c = centre.squeeze(1).to(T_n.dtype)
        R_up = R_up.to(T_n.dtype)
        out = T_n.clone()
        R = R_up.transpose(1, 2) @ T_n[:, :3, :3] @ R_up
        out[:, :3, :3] = R
        t = self.hparams.length_scale * (R_up.transpose(1, 2) @ T_n[:, :3, 3].unsqueeze(-1)).squeeze(-1)
        out[:, :3, 3] = t + c - (R @ c.unsqueeze(-1)).squeeze(-1)
        return out

    # ------------------------------------------------------------------ inference
    def _yaw_consensus(self, pa_n, fa, pb_n, fb, yaws: int, batch_yaws: bool = True) -> torch.Tensor:
        """(B, 4, 4) float64 normalised-frame transform merged from predictions on the clouds (B, N, 3) /
        (B, M, 3) turned by each of :func:`~semcorr.geometry.yaw_transforms` ``(yaws)``. ``batch_yaws``: the
        turned copies go through the model as one batch (in chunks of at most :data:`YAW_BATCH_ELEMENTS`
        attention entries), else one forward pass each (memory of one prediction); both give the same
        answer to float rounding."""
        Y = yaw_transforms(yaws, torch.float64, pa_n.device)  # (K, 4, 4)
        R = Y[:, :3, :3].to(pa_n.dtype)  # (K, 3, 3)
        B, N, M = pa_n.shape[0], pa_n.shape[1], pb_n.shape[1]
        per_copy = max(1, B * N * M)
        chunk = max(1, YAW_BATCH_ELEMENTS // per_copy) if batch_yaws else 1
        T_rot = []
        for k0 in range(0, len(Y), chunk):
            Rk = R[k0:k0 + chunk]  # (k, 3, 3)
            k = Rk.shape[0]
            pa_k = (pa_n.unsqueeze(0) @ Rk.transpose(1, 2).unsqueeze(1)).reshape(k * B, N, 3)
            pb_k = (pb_n.unsqueeze(0) @ Rk.transpose(1, 2).unsqueeze(1)).reshape(k * B, M, 3)
            fa_k = fa.unsqueeze(0).expand(k, *fa.shape).reshape(k * B, *fa.shape[1:])
            fb_k = fb.unsqueeze(0).expand(k, *fb.shape).reshape(k * B, *fb.shape[1:])
            T_rot.append(self.model(pa_k, fa_k, pb_k, fb_k).T_pred.double().reshape(k, B, 4, 4))
        T_turned = torch.cat(T_rot)  # (K, B, 4, 4): the motion seen in each turned frame
        estimates = Y.transpose(1, 2).unsqueeze(1) @ T_turned @ Y.unsqueeze(1)  # unturned: Y⁻¹ T' Y
        return consensus_transform(pa_n.double(), estimates)

    @torch.no_grad()
    def predict_transform(self, points_a, feats_a, points_b, feats_b, up=None, yaws: int = 1,
                          batch_yaws: bool = True):
        """``T_goal_from_start`` for A relative to B: inputs (N, 3)/(N, C)/(M, 3)/(M, C) or batched
        (B, N, 3)/…, metres, numpy or torch → (4, 4) or (B, 4, 4) float64 (numpy if ``points_a`` was
        numpy, else a torch tensor on the module's device). ``up``: (3,) or (B, 3) world-up direction in the
        points' frame, as in training (the data module's ``up_axis`` when None). Uses eval mode, restoring
        the previous mode.

        ``yaws`` > 1 is test-time augmentation: both clouds are also turned about the up axis through B's
        centroid by 360°/``yaws`` steps (the training's scene-yaw augmentation makes every yaw a valid
        input), each prediction is turned back, and the ``yaws`` estimates are merged by
        :func:`~semcorr.geometry.consensus_transform` on A's points. The turned copies go through the model
        as one batch (``batch_yaws=False``: one forward pass each, the memory of one prediction). A module
        with ``yaw_frame="layout"`` makes one: its turned copies would all normalise to the same input; so does
        a model that is ``se3_equivariant``: every copy's prediction, turned back, is the same."""
        yaws = check_yaws(yaws, "predict_transform: yaws")
        if self.hparams.yaw_frame == "layout" or getattr(type(self.model), "se3_equivariant", False):
            yaws = 1  # every turned copy would normalise to the same input / give the same answer
        as_numpy = isinstance(points_a, np.ndarray)
        tensors = [torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x) for x in (points_a, feats_a, points_b, feats_b)]
        single = tensors[0].dim() == 2
        if single:
            tensors = [t.unsqueeze(0) for t in tensors]
        pa, fa, pb, fb = (t.to(self.device, torch.float32) for t in tensors)
        fa, fb = self._project_features(fa, "a"), self._project_features(fb, "b")
        was_training = self.training
        self.eval()
        try:
            with stage("model passes", each=True):
                pa_n, pb_n, frame = self._normalise(pa, pb, self._up(up, pa.shape[0]))
                if yaws == 1:
                    T_n = self.model(pa_n, fa, pb_n, fb).T_pred.double()
                else:
                    T_n = self._yaw_consensus(pa_n, fa, pb_n, fb, yaws, batch_yaws)
                T = self._to_metric_T(T_n, (frame[0].double(), frame[1].double()))
        finally:
            self.train(was_training)
        if single:
            T = T[0]
        return T.cpu().numpy() if as_numpy else T


class CrossPosePredictor(CrossPoseFrames, nn.Module):
    """A trained cross-pose model for prediction only: the init arguments (and ``state_dict`` keys,
    ``model.*``) of :class:`~semcorr.model.module.CrossPoseModule`, without Lightning. Built from a
    checkpoint by :func:`semcorr.model.checkpoint.load_predictor`."""

    def __init__(
        self,
        model: str = "semcorr",
        model_kwargs: dict[str, Any] | None = None,
        feature_dim: int = 0,
        lr: float = 1e-4,
        lambda_disp: float = 1.0,
        lambda_corr: float = 1.0,
        lambda_cons: float = 1.0,
        length_scale: float = 0.1,
        backbone: str | None = None,
        backbone_kwargs: dict[str, Any] | None = None,
        up_axis: list[float] = [0.0, -1.0, 0.0],  # noqa: B006 - the same signature as CrossPoseModule
        objects: Literal["region", "whole", "cue"] = "region",
        yaw_frame: Literal["none", "layout"] = "none",
        feature_pca: int = 0,
    ) -> None:
        super().__init__()
        check_module_arguments(length_scale, objects, yaw_frame, "CrossPosePredictor", feature_dim, feature_pca)
        self.hparams = HParams(model=model, model_kwargs=model_kwargs, feature_dim=feature_dim, lr=lr,
                               lambda_disp=lambda_disp, lambda_corr=lambda_corr, lambda_cons=lambda_cons,
                               length_scale=length_scale, backbone=backbone, backbone_kwargs=backbone_kwargs,
                               up_axis=list(up_axis), objects=objects, yaw_frame=yaw_frame, feature_pca=feature_pca)
        width = self._init_feature_projection(feature_dim, feature_pca)
        self.model = create_model(model, feature_dim=width, **(model_kwargs or {}))
        self.feature_dim = feature_dim

    @property
    def device(self) -> torch.device:
        """The device of the model's weights (CPU for a model without any)."""
        for p in self.parameters():
            return p.device
        return torch.device("cpu")


__all__ = ["FEATURE_PROJECTION_BUFFERS", "YAW_BATCH_ELEMENTS", "CrossPoseFrames", "CrossPosePredictor", "HParams", "check_module_arguments"]
