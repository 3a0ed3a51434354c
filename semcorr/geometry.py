"""Batched rigid-body geometry in torch (``transform_points`` also takes numpy arrays).

Shapes carry a leading batch dimension ``B``; points are ``(B, N, 3)`` in metres in whatever frame the caller
uses (the camera frame throughout semcorr); transforms are ``(B, 4, 4)`` homogeneous matrices named
``T_x_from_y`` (see :mod:`semcorr.types`). Everything is differentiable and device/dtype-agnostic.

``roma`` (whose import pulls in ``torch._dynamo``: seconds on a small CPU) is imported only where a
gradient flows through a Procrustes solve or a random rotation is drawn (training); prediction uses the
closed forms here.
"""

from __future__ import annotations

import math

import torch

EPS = 1e-8


def make_transform(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) homogeneous transforms from rotations ``R`` (B, 3, 3) and translations ``t`` (B, 3)."""
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def rotvec_to_rotmat(rotvec: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(..., 3, 3) rotations of the rotation vectors ``rotvec`` (..., 3) (axis × angle, radians): Rodrigues'
    formula, and its first-order form ``I + [v]×`` below angle ``eps`` (finite gradients at 0)."""
    theta = rotvec.norm(dim=-1, keepdim=True)  # (..., 1)
    axis = rotvec / theta.clamp_min(eps)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(K)
    s, c = torch.sin(theta).unsqueeze(-1), (1 - torch.cos(theta)).unsqueeze(-1)
    rodrigues = eye + s * K + c * (K @ K)
    vx, vy, vz = rotvec.unbind(-1)
    first_order = eye + torch.stack([zero, -vz, vy, vz, zero, -vx, -vy, vx, zero], dim=-1).reshape_as(K)
    return torch.where((theta < eps).unsqueeze(-1), first_order, rodrigues)


def geodesic_distance(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """(...,) angle in radians between rotations (..., 3, 3): ``2 asin(|R1 - R2|_F / (2√2))`` (accurate for
    nearby rotations, unlike the trace formula)."""
    chord = torch.linalg.matrix_norm(R2 - R1) / (2.0 * math.sqrt(2.0))
    return 2.0 * torch.asin(chord.clamp_max(1.0))


def transform_points(T, points):
    """Apply ``T`` (..., 4, 4) to ``points`` (..., N, 3) → (..., N, 3): ``R p + t``.

    Works on torch tensors and numpy arrays alike (batched or a single (4, 4) with (N, 3))."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    return points @ R.swapaxes(-1, -2) + t[..., None, :]


def invert_transform(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid ``T`` (B, 4, 4): ``[R^T, -R^T t]`` (exact for rigid transforms, no matrix inverse)."""
    R_inv = T[..., :3, :3].transpose(-1, -2)
    t_inv = -(R_inv @ T[..., :3, 3].unsqueeze(-1)).squeeze(-1)
    return make_transform(R_inv, t_inv)


def translation_transform(t: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) pure translations by ``t`` (B, 3)."""
    eye = torch.eye(3, dtype=t.dtype, device=t.device).expand(*t.shape[:-1], 3, 3)
    return make_transform(eye, t)


def weighted_procrustes(
    src: torch.Tensor,
    tgt: torch.Tensor,
    weights: torch.Tensor | None = None,
    eps: float = EPS,
    gradient_eps: float = 1e-5,
) -> torch.Tensor:
    """Best rigid transform ``T`` (B, 4, 4) minimising ``Σ_i w_i |R src_i + t - tgt_i|²`` (weighted Kabsch).

    ``src``, ``tgt``: (B, N, 3) corresponding points (metres, one frame). ``weights``: (B, N) ≥ 0 or None
    (uniform); they are normalised per batch item, with ``eps`` guarding an all-zero row (→ uniform-ish).
    The rotation is proper (det = +1; reflections are fixed by flipping the smallest singular direction),
    computed with :func:`roma.special_procrustes` when a gradient will flow, whose backward pass is
    regularised by ``gradient_eps`` so gradients stay finite for planar, collinear or otherwise degenerate
    clouds; without gradients (prediction) by :func:`nearest_rotation` (the same optimum to float rounding,
    without importing roma). Computed in float32 (float64 for float64 input) outside autocast.
    """
    if src.shape != tgt.shape or src.shape[-1] != 3:
        raise ValueError(f"weighted_procrustes: src {tuple(src.shape)} and tgt {tuple(tgt.shape)} must both be (B, N, 3)")
    if weights is not None and weights.shape != src.shape[:-1]:
        raise ValueError(f"weighted_procrustes: weights {tuple(weights.shape)} must be (B, N) = {tuple(src.shape[:-1])}")
    # SVD needs float32/64: leave autocast (bf16/fp16 mixed precision) for this small computation
    dtype = torch.float64 if src.dtype == torch.float64 else torch.float32
    with torch.autocast(device_type=src.device.type, enabled=False):
        return _weighted_procrustes(src.to(dtype), tgt.to(dtype), None if weights is None else weights.to(dtype), eps, gradient_eps)


_ROMA_WARM: set[torch.device] = set()


def nearest_rotation(M: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) the proper rotation nearest (Frobenius) to each ``M`` (..., 3, 3): ``U diag(1, 1, ±1) Vᵀ``
    from the SVD ``M = U S Vᵀ``, the sign making det = +1 (the smallest singular direction is flipped for a
    reflection). Not for backpropagation through degenerate ``M`` (use :func:`weighted_procrustes`)."""
    U, _, Vt = torch.linalg.svd(M)
    sign = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vt))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    D = torch.ones(*M.shape[:-2], 3, dtype=M.dtype, device=M.device)
    D[..., 2] = sign
    return (U * D.unsqueeze(-2)) @ Vt


def _roma_constants_outside_inference_mode(device: torch.device) -> None:
    """roma caches a constant per device the first time it is used. Built inside ``torch.inference_mode`` (a
    validation or prediction pass), it is an inference tensor, and every later training step of the process
    fails in backward ("Inference tensors cannot be saved for backward"): build it outside, once per device."""
    if device in _ROMA_WARM:
        return
    import roma

    build = getattr(getattr(roma, "mappings", None), "_cached_horn_map", None)  # absent in other roma versions
    if build is not None:
        with torch.inference_mode(False):
            build(device)
    _ROMA_WARM.add(device)


def _weighted_procrustes(src, tgt, weights, eps, gradient_eps):
    if weights is None:
        weights = torch.ones(src.shape[:-1], dtype=src.dtype, device=src.device)
    w = weights.clamp_min(0.0) + eps
    w = (w / w.sum(dim=-1, keepdim=True)).unsqueeze(-1)  # (B, N, 1)
    src_mean = (w * src).sum(dim=-2)  # (B, 3)
    tgt_mean = (w * tgt).sum(dim=-2)
    src_c = src - src_mean.unsqueeze(-2)
    tgt_c = tgt - tgt_mean.unsqueeze(-2)
    # M = Σ w (tgt_c)(src_c)^T; the rotation closest to M is the optimal R (Umeyama)
    M = (w * tgt_c).transpose(-1, -2) @ src_c
    if torch.is_grad_enabled() and M.requires_grad:
        import roma

        _roma_constants_outside_inference_mode(M.device)
        R = roma.special_procrustes(M, gradient_eps=gradient_eps)
    else:
        R = nearest_rotation(M)
    t = tgt_mean - (R @ src_mean.unsqueeze(-1)).squeeze(-1)
    return make_transform(R, t)


def random_rotation(batch: int, generator: torch.Generator | None = None, dtype=torch.float32, device=None) -> torch.Tensor:
    """(B, 3, 3) rotations uniformly distributed on SO(3)."""
    import roma

    return roma.random_rotmat(batch, dtype=dtype, device=device, generator=generator)


def random_yaw(
    batch: int,
    axis: torch.Tensor | tuple[float, float, float] = (0.0, -1.0, 0.0),
    generator: torch.Generator | None = None,
    dtype=torch.float32,
    device=None,
) -> torch.Tensor:
    """(B, 3, 3) rotations about ``axis`` (the world "up" in the points' frame; default camera -y) by a
    uniform angle in [-π, π)."""
    axis_t = torch.as_tensor(axis, dtype=dtype, device=device)
    axis_t = axis_t / axis_t.norm().clamp_min(EPS)
    angle = (torch.rand(batch, generator=generator, dtype=dtype, device=device) * 2 - 1) * math.pi
    return rotvec_to_rotmat(angle.unsqueeze(-1) * axis_t)


def random_se3(
    batch: int,
    translation_std: float = 0.1,
    generator: torch.Generator | None = None,
    dtype=torch.float32,
    device=None,
) -> torch.Tensor:
    """(B, 4, 4) random rigid transforms: uniform rotation, Gaussian translation (std in metres)."""
    R = random_rotation(batch, generator=generator, dtype=dtype, device=device)
    t = torch.randn(batch, 3, generator=generator, dtype=dtype, device=device) * translation_std
    return make_transform(R, t)


def rotation_error_deg(R_pred: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between rotations (B, 3, 3) (or the rotation blocks of (B, 4, 4)) → (B,) degrees."""
    R_pred, R_gt = R_pred[..., :3, :3], R_gt[..., :3, :3]
    return torch.rad2deg(geodesic_distance(R_pred, R_gt))


def translation_error(T_pred: torch.Tensor, T_gt: torch.Tensor) -> torch.Tensor:
    """Distance between the translations of (B, 4, 4) transforms → (B,), metres."""
    return (T_pred[..., :3, 3] - T_gt[..., :3, 3]).norm(dim=-1)


def is_rigid(T: torch.Tensor, atol: float = 1e-4) -> torch.Tensor:
    """(B,) bool: ``T`` (B, 4, 4) has an orthonormal rotation block with det +1 and last row [0, 0, 0, 1]."""
    R = T[..., :3, :3]
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    ortho = ((R.transpose(-1, -2) @ R - eye).abs() <= atol).flatten(-2).all(-1)
    proper = (torch.linalg.det(R) - 1).abs() <= atol
    last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
    bottom = ((T[..., 3, :] - last).abs() <= atol).all(-1)
    return ortho & proper & bottom


def rotation_to_z(up: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(B, 3, 3) the smallest rotation ``R`` with ``R @ up = (0, 0, 1)`` for (B, 3) directions ``up`` (any
    length > 0). ``up`` opposite to z gets the half turn about x. Used to express clouds in an upright frame
    (z against gravity) whose yaw is that of the input frame."""
    u = up / up.norm(dim=-1, keepdim=True).clamp_min(eps)
    z = torch.zeros_like(u)
    z[..., 2] = 1.0
    axis = torch.cross(u, z, dim=-1)
    sin = axis.norm(dim=-1, keepdim=True)
    cos = (u * z).sum(dim=-1, keepdim=True)
    angle = torch.atan2(sin, cos)
    x = torch.zeros_like(u)
    x[..., 0] = 1.0
    axis = torch.where(sin > eps, axis / sin.clamp_min(eps), x)
    return rotvec_to_rotmat(axis * angle)


def yaw_to_x(direction: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(B, 3, 3) the rotation about +z that turns the horizontal part (x, y) of each (B, 3) ``direction`` onto
    +x. A direction with no horizontal part (shorter than ``eps``) gets the identity. Used to fix the yaw of
    an upright frame by the scene's layout."""
    d = direction[..., :2]
    n = d.norm(dim=-1)
    ok = n > eps
    c = torch.where(ok, d[..., 0] / n.clamp_min(eps), torch.ones_like(n))
    s = torch.where(ok, d[..., 1] / n.clamp_min(eps), torch.zeros_like(n))
    R = torch.zeros(*direction.shape[:-1], 3, 3, dtype=direction.dtype, device=direction.device)
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, s, -s, c, 1.0
    return R


def yaw_transforms(k: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """(k, 4, 4) rotations about +z through the origin by ``360° · i / k``, i = 0..k-1 (the first is the
    identity). ``k`` ≥ 1."""
    if k < 1:
        raise ValueError(f"yaw_transforms: k must be >= 1, got {k}")
    angle = torch.arange(k, dtype=torch.float64) * (2 * math.pi / k)
    c, s = torch.cos(angle), torch.sin(angle)
    T = torch.zeros(k, 4, 4, dtype=torch.float64)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    return T.to(dtype=dtype, device=device)


def consensus_transform(points: torch.Tensor, T: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """The rigid transform (B, 4, 4) that best agrees with ``K`` estimates ``T`` (K, B, 4, 4) of one motion of
    ``points`` (B, N, 3): Procrustes from the points to the mean of their ``K`` moved copies. It minimises
    ``Σ_k Σ_i |T p_i - T_k p_i|²``, so it averages where the estimates put the object rather than their
    matrices; ``K = 1`` returns that estimate (up to rounding)."""
    moved = transform_points(T, points.unsqueeze(0).expand(T.shape[0], *points.shape)).mean(dim=0)
    return weighted_procrustes(points, moved, eps=eps)


def local_normals(points: torch.Tensor, k: int, pool: int | None = None, eps: float = 1e-12) -> torch.Tensor:
    """(B, N, 3) unit surface normals of the clouds ``points`` (B, N, 3): per point, the direction of least
    spread of its ``k`` nearest neighbours (``min(k, pool size)``), turned to point away from the cloud's
    centroid (``n · (p - mean(P)) >= 0``), so the sign depends on the shape alone, not on a camera.

    ``pool``: the neighbours are looked up among ``pool`` points of the cloud, evenly spaced in row order
    (all of them when ``N <= pool`` or ``pool`` is None). The neighbourhood then spans the same area of the
    object whether the cloud is a training sample of a few hundred points or a full camera cloud of
    thousands. Rotation-equivariant and translation-invariant. A degenerate neighbourhood (all points equal)
    gives an arbitrary unit vector, never NaN. Not differentiated: the result is detached."""
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"local_normals: points must be (B, N, 3), got {tuple(points.shape)}")
    if k < 3:
        raise ValueError(f"local_normals: k must be >= 3 neighbours to span a plane, got {k}")
    if pool is not None and pool < k:
        raise ValueError(f"local_normals: pool must hold at least the k = {k} neighbours, got {pool}")
    with torch.no_grad():
        p = points.detach()
        ref = p
        if pool is not None and p.shape[1] > pool:
            rows = torch.linspace(0, p.shape[1] - 1, pool, device=p.device).round().long()
            ref = p[:, rows]
        k = min(k, ref.shape[1])
        idx = torch.cdist(p, ref).topk(k, dim=-1, largest=False).indices  # (B, N, k) rows of ref
        nb = ref[torch.arange(p.shape[0], device=p.device)[:, None, None], idx]  # (B, N, k, 3)
        d = nb - nb.mean(dim=2, keepdim=True)
        cov = d.transpose(-1, -2) @ d / k + eps * torch.eye(3, dtype=p.dtype, device=p.device)
        n = torch.linalg.eigh(cov.double())[1][..., 0].to(p.dtype)  # unit eigenvector of the least spread
        outward = ((p - p.mean(dim=1, keepdim=True)) * n).sum(-1, keepdim=True) >= 0
        return torch.where(outward, n, -n)
