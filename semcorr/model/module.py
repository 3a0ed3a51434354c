"""Lightning module training any ``semcorr.models`` plugin with the paper's losses (eq 9–12)."""

from __future__ import annotations

from typing import Any, Literal

import lightning as L
import numpy as np
import torch

from semcorr.defaults import check_objects, check_yaw_frame, check_yaws
from semcorr.errors import InputError
from semcorr.geometry import (consensus_transform, rotation_error_deg, rotation_to_z, transform_points, yaw_to_x,
                              yaw_transforms)
from semcorr.model.losses import cross_pose_losses
from semcorr.registry import create_model


class CrossPoseModule(L.LightningModule):
    """Trains the cross-pose model ``model`` (registry name) built with ``feature_dim`` and
    ``model_kwargs``; Adam with learning rate ``lr``; losses weighted by the λ's (eq 12).

    Normalisation (training, validation and :meth:`predict_transform` alike): both clouds are shifted by
    B's centroid, turned so the world-up direction (the batch's ``up``, e.g. the demo's table normal in its
    camera frame; ``up_axis`` when a batch has none) becomes +z, and divided by ``length_scale`` metres. The
    network thus sees upright, object-sized coordinates of order 1 whatever the camera's tilt; predicted
    transforms are mapped back to the input frame in metres. Losses are in units of ``length_scale``.
    ``yaw_frame="layout"`` also turns that frame about +z so the horizontal direction from B's centroid to
    A's centroid is +x: the network's input no longer depends on the scene's yaw about the up direction (nor
    on the camera's azimuth), so it need not learn to turn its answer with the scene, and test-time yaws
    (``predict_transform(yaws=K)``) would all see the same input and are skipped. ``"none"`` (default)
    keeps the input frame's yaw, as the paper does.
    Validation logs the losses, the rotation error (deg) and the translation error (mm) of A's centroid
    at the goal (means per batch, medians per epoch: ``val/rot_err_deg_median``, ``val/trans_err_mm_median``);
    testing logs the same under ``test/`` (``semcorr test``, on the data module's test transforms).
    Everything hangs off ``save_hyperparameters``, so ``load_from_checkpoint(path)`` rebuilds the model.
    ``backbone``/``backbone_kwargs`` record which feature backbone made the training features (None:
    geometry only), so prediction can compute the novel scene's features the same way; ``objects`` records
    which clouds the model was trained on (``"region"``: the regions of interaction; ``"whole"``: the whole
    objects), so prediction feeds it the same kind.
    """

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
        up_axis: list[float] = [0.0, -1.0, 0.0],  # noqa: B006 - jsonargparse needs a plain default
        objects: Literal["region", "whole"] = "region",
        yaw_frame: Literal["none", "layout"] = "none",
    ) -> None:
        super().__init__()
        if length_scale <= 0:
            raise InputError(f"CrossPoseModule: length_scale must be > 0 metres, got {length_scale} "
                             "(model.length_scale)")
        check_objects(objects, "CrossPoseModule")
        check_yaw_frame(yaw_frame, "CrossPoseModule")
        self.save_hyperparameters()
        self.model = create_model(model, feature_dim=feature_dim, **(model_kwargs or {}))
        self.feature_dim = feature_dim
        self._val_errors: list[torch.Tensor] = []

    # ------------------------------------------------------------------ normalisation
    def _normalise(self, points_a: torch.Tensor, points_b: torch.Tensor, up: torch.Tensor):
        """(B, N, 3), (B, M, 3) metres and (B, 3) world-up directions in their frame → the clouds in the
        normalised frame ``p_n = R_up (p - c) / s`` and that frame ``(c, R_up)``: c (B, 1, 3) is B's
        centroid, R_up (B, 3, 3) turns ``up`` onto +z (and, with ``yaw_frame="layout"``, A's centroid onto
        the +x side of the x–z plane through c)."""
        centre = points_b.mean(dim=1, keepdim=True)
        s = self.hparams.length_scale
        R_up = rotation_to_z(up.to(points_a.dtype))
        if self.hparams.yaw_frame == "layout":
            a_from_b = ((points_a.mean(dim=1, keepdim=True) - centre) @ R_up.transpose(1, 2)).squeeze(1)
            R_up = yaw_to_x(a_from_b) @ R_up
        return ((points_a - centre) @ R_up.transpose(1, 2) / s, (points_b - centre) @ R_up.transpose(1, 2) / s,
                (centre, R_up))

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

    # ------------------------------------------------------------------ steps
    def _step(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        up = self._up(batch.get("up"), batch["points_a"].shape[0])
        pa, pb, frame = self._normalise(batch["points_a"], batch["points_b"], up)
        T_gt = batch["T_goal_from_start"].float()
        out = self.model(pa, batch["feats_a"], pb, batch["feats_b"])
        losses = cross_pose_losses(
            out, pa, pb, self._to_normalised_T(T_gt, frame),
            self.hparams.lambda_disp, self.hparams.lambda_corr, self.hparams.lambda_cons,
        )
        return losses, self._to_metric_T(out.T_pred.float(), frame), T_gt

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        losses, _, _ = self._step(batch)
        bs = batch["points_a"].shape[0]
        self.log_dict({f"train/{k}": v for k, v in losses.items()}, prog_bar=False, batch_size=bs)
        return losses["loss"]

    def _eval_step(self, batch: dict[str, torch.Tensor], prefix: str) -> None:
        losses, T_pred, T_gt = self._step(batch)
        bs = batch["points_a"].shape[0]
        rot, trans_mm = self.pose_errors(T_pred, T_gt, batch["points_a"])
        self._val_errors.append(torch.stack([rot, trans_mm], dim=1).detach())
        self.log_dict({f"{prefix}/{k}": v for k, v in losses.items()}, batch_size=bs)
        self.log_dict({f"{prefix}/rot_err_deg": rot.mean(), f"{prefix}/trans_err_mm": trans_mm.mean()}, batch_size=bs)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._eval_step(batch, "val")

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._eval_step(batch, "test")

    @staticmethod
    def pose_errors(T_pred: torch.Tensor, T_gt: torch.Tensor, points_a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) rotation error in degrees and (B,) translation error in mm, the latter measured where it
        matters and independently of the frame's origin: the distance between A's centroid moved by
        ``T_pred`` and by ``T_gt`` (inputs (B, 4, 4), (B, 4, 4), (B, N, 3) metres)."""
        centroid = points_a.mean(dim=1, keepdim=True).to(T_pred.dtype)
        moved = transform_points(T_pred, centroid) - transform_points(T_gt.to(T_pred.dtype), centroid)
        return rotation_error_deg(T_pred, T_gt.to(T_pred.dtype)), moved.norm(dim=-1).squeeze(1) * 1000.0

    def _eval_epoch_end(self, prefix: str) -> None:
        if self._val_errors:
            errors = torch.cat(self._val_errors).float()
            self.log_dict({f"{prefix}/rot_err_deg_median": errors[:, 0].median(),
                           f"{prefix}/trans_err_mm_median": errors[:, 1].median()})
        self._val_errors.clear()

    def on_validation_epoch_end(self) -> None:
        self._eval_epoch_end("val")

    def on_test_epoch_end(self) -> None:
        self._eval_epoch_end("test")

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.model.parameters(), lr=self.hparams.lr)

    # ------------------------------------------------------------------ inference
    def _yaw_consensus(self, pa_n, fa, pb_n, fb, yaws: int) -> torch.Tensor:
        """(B, 4, 4) float64 normalised-frame transform merged from predictions on the clouds (B, N, 3) /
        (B, M, 3) turned by each of :func:`~semcorr.geometry.yaw_transforms` ``(yaws)`` (one forward pass
        each, so memory stays that of one prediction)."""
        Y = yaw_transforms(yaws, torch.float64, pa_n.device)
        estimates = []
        for Y_k in Y:
            R_k = Y_k[:3, :3].to(pa_n.dtype)
            T_rot = self.model(pa_n @ R_k.T, fa, pb_n @ R_k.T, fb).T_pred.double()
            estimates.append(Y_k.T @ T_rot @ Y_k)  # the motion in the unturned frame: Y⁻¹ T' Y
        return consensus_transform(pa_n.double(), torch.stack(estimates))

    @torch.no_grad()
    def predict_transform(self, points_a, feats_a, points_b, feats_b, up=None, yaws: int = 1):
        """``T_goal_from_start`` for A relative to B: inputs (N, 3)/(N, C)/(M, 3)/(M, C) or batched
        (B, N, 3)/…, metres, numpy or torch → (4, 4) or (B, 4, 4) float64 (numpy if ``points_a`` was
        numpy, else a torch tensor on the module's device). ``up``: (3,) or (B, 3) world-up direction in the
        points' frame, as in training (the data module's ``up_axis`` when None). Uses eval mode, restoring
        the previous mode.

        ``yaws`` > 1 is test-time augmentation: both clouds are also turned about the up axis through B's
        centroid by 360°/``yaws`` steps (the training's scene-yaw augmentation makes every yaw a valid
        input), each prediction is turned back, and the ``yaws`` estimates are merged by
        :func:`~semcorr.geometry.consensus_transform` on A's points. It costs ``yaws`` forward passes. A module
        with ``yaw_frame="layout"`` makes one: its turned copies would all normalise to the same input."""
        yaws = check_yaws(yaws, "predict_transform: yaws")
        if self.hparams.yaw_frame == "layout":
            yaws = 1  # every turned copy would normalise to the same input
        as_numpy = isinstance(points_a, np.ndarray)
        tensors = [torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x) for x in (points_a, feats_a, points_b, feats_b)]
        single = tensors[0].dim() == 2
        if single:
            tensors = [t.unsqueeze(0) for t in tensors]
        pa, fa, pb, fb = (t.to(self.device, torch.float32) for t in tensors)
        was_training = self.training
        self.eval()
        try:
            pa_n, pb_n, frame = self._normalise(pa, pb, self._up(up, pa.shape[0]))
            if yaws == 1:
                T_n = self.model(pa_n, fa, pb_n, fb).T_pred.double()
            else:
                T_n = self._yaw_consensus(pa_n, fa, pb_n, fb, yaws)
            T = self._to_metric_T(T_n, (frame[0].double(), frame[1].double()))
        finally:
            self.train(was_training)
        if single:
            T = T[0]
        return T.cpu().numpy() if as_numpy else T
