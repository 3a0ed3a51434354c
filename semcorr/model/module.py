"""Lightning module training any ``semcorr.models`` plugin with the paper's losses (eq 9–12)."""

from __future__ import annotations

from typing import Any, Literal

import lightning as L
import torch

from semcorr.contracts.model import CrossPoseModel
from semcorr.errors import InputError
from semcorr.geometry import rotation_error_deg, transform_points
from semcorr.model.losses import cross_pose_losses
from semcorr.model.predictor import CrossPoseFrames, check_module_arguments
from semcorr.registry import create_model


class CrossPoseModule(CrossPoseFrames, L.LightningModule):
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
    objects; ``"cue"``: the whole objects with the region as one more feature channel), so prediction feeds it
    the same kind. ``feature_pca`` = k > 0: the model sees each object's descriptors projected onto the k
    principal directions of that object's training descriptors (fitted once, when the fit starts, and kept in
    the checkpoint: :meth:`~semcorr.model.predictor.CrossPoseFrames.fit_feature_projection`), not all C of them.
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
        objects: Literal["region", "whole", "cue"] = "region",
        yaw_frame: Literal["none", "layout"] = "none",
        feature_pca: int = 0,
    ) -> None:
        super().__init__()
        check_module_arguments(length_scale, objects, yaw_frame, "CrossPoseModule", feature_dim, feature_pca)
        self.save_hyperparameters()
        width = self._init_feature_projection(feature_dim, feature_pca)
        self.model = create_model(model, feature_dim=width, **(model_kwargs or {}))
        self.feature_dim = feature_dim
        self._val_errors: list[torch.Tensor] = []

    def on_fit_start(self) -> None:
        """Fits the descriptors' projection (``feature_pca`` > 0, once: a fit resumed from its checkpoint keeps
        it) and shows the model its training pairs (:meth:`observe_pairs`), when the fit has a data module with
        pairs; nothing for a model that keeps nothing."""
        all_pairs = getattr(getattr(self.trainer, "datamodule", None), "all_pairs", None)
        if self._projects_features and not bool(self.feature_projection_fitted):
            if all_pairs is None:
                raise InputError("model.feature_pca: the projection is fitted on the training pairs, and this fit's "
                                 "data module gives none (no all_pairs()); use a semcorr data module or feature_pca 0")
            self.fit_feature_projection(all_pairs())
        if all_pairs is None or type(self.model).observe_training_pairs is CrossPoseModel.observe_training_pairs:
            return
        self.observe_pairs(all_pairs())

    def observe_pairs(self, pairs) -> None:
        """Shows the model the manipulators of the training pairs ``pairs`` in its input frame, with the more of
        them their demonstrations' later frames saw (``TrainingPair.later_a``), normalised as A is
        (:meth:`~semcorr.contracts.model.CrossPoseModel.observe_training_pairs`)."""
        points, feats, later = [], [], []
        for pair in pairs:
            pa = torch.as_tensor(pair.points_a, dtype=torch.float32, device=self.device)[None]
            pb = torch.as_tensor(pair.points_b, dtype=torch.float32, device=self.device)[None]
            pa_n, _, frame = self._normalise(pa, pb, self._up(pair.up, 1))
            points.append(pa_n[0])
            feats.append(self._project_features(torch.as_tensor(pair.feats_a, dtype=torch.float32, device=self.device),
                                                "a"))
            later.append(None if pair.later_a is None else self._in_frame(  # normalised as A's points are
                torch.as_tensor(pair.later_a, dtype=torch.float32, device=self.device)[None], frame)[0])
        self.model.observe_training_pairs(points, feats, later_a=later)

    # ------------------------------------------------------------------ steps
    def _step(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        up = self._up(batch.get("up"), batch["points_a"].shape[0])
        pa, pb, frame = self._normalise(batch["points_a"], batch["points_b"], up)
        T_gt = batch["T_goal_from_start"].float()
        out = self.model(pa, self._project_features(batch["feats_a"], "a"), pb,
                         self._project_features(batch["feats_b"], "b"))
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
