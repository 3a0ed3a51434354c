"""Training losses of the cross-pose model (paper eq 9–12, after TAX-Pose).

All distances are Euclidean per point (``|·|`` of the paper), averaged over points and batch, in the units
of the points given (the training module feeds normalised points, see
:class:`semcorr.model.module.CrossPoseModule`).
"""

from __future__ import annotations

import torch

from semcorr.contracts.model import CrossPoseOutput
from semcorr.geometry import invert_transform, transform_points


def point_distance(x: torch.Tensor, y: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Mean Euclidean distance between corresponding points of (B, N, 3) tensors → scalar.
    ``eps`` keeps the gradient of the norm finite at zero distance."""
    return torch.sqrt((x - y).square().sum(-1) + eps).mean()


def cross_pose_losses(
    out: CrossPoseOutput,
    points_a: torch.Tensor,
    points_b: torch.Tensor,
    T_gt: torch.Tensor,
    lambda_disp: float = 1.0,
    lambda_corr: float = 1.0,
    lambda_cons: float = 1.0,
) -> dict[str, torch.Tensor]:
    """Losses for one batch: ``points_a`` (B, N, 3), ``points_b`` (B, M, 3), ground truth ``T_gt``
    (B, 4, 4) moving A to its interaction pose. Returns ``disp`` (eq 9), ``corr`` (eq 10), ``cons``
    (eq 11) and ``loss`` = λ-weighted sum (eq 12)."""
    T_pred = out.T_pred
    T_pred_inv, T_gt_inv = invert_transform(T_pred), invert_transform(T_gt.to(T_pred.dtype))
    T_gt = T_gt.to(T_pred.dtype)
    pred_a, gt_a = transform_points(T_pred, points_a), transform_points(T_gt, points_a)
    pred_b, gt_b = transform_points(T_pred_inv, points_b), transform_points(T_gt_inv, points_b)
    disp = point_distance(pred_a, gt_a) + point_distance(pred_b, gt_b)
    corr = point_distance(out.virtual_a, gt_a) + point_distance(out.virtual_b, gt_b)
    cons = point_distance(pred_a, out.virtual_a) + point_distance(pred_b, out.virtual_b)
    loss = lambda_disp * disp + lambda_corr * corr + lambda_cons * cons
    return {"loss": loss, "disp": disp, "corr": corr, "cons": cons}
