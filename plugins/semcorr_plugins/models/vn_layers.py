"""Vector Neuron building blocks (Deng et al., ICCV 2021, "Vector Neurons: a general framework for
SO(3)-equivariant networks").

A vector-neuron feature is a list of 3-vectors per point: a tensor ``(B, N, C, 3)`` (batch, points, channels,
xyz). With ``R`` a rotation acting on the last axis (``x → x Rᵀ``), every layer here except
:class:`VNInvariant` is equivariant, ``f(x Rᵀ) = f(x) Rᵀ``, because it only

* mixes channels linearly with real weights and no bias (:class:`VNLinear`), which commutes with ``R``;
* combines equivariant vectors with rotation-invariant coefficients: functions of inner products and norms
  of vectors (:class:`VNLeakyReLU`, :class:`VNObjectNorm`) or scalars given from outside
  (:class:`VNScalarGate`);
* averages vectors over points (:class:`VNEdgeConv` over neighbours found by distances, which rotations
  keep; :class:`VNContextLinearLeakyReLU` over the whole object).

:class:`VNInvariant` turns vector features into rotation-invariant scalars (inner products with a frame of
vectors computed from the same features), :class:`VNObjectFrameInvariant` likewise with one orthonormal,
right-handed frame per object. Only the latter uses a cross product (for its third axis), so it is
SO(3)- but not reflection-invariant; every other layer is O(3)-equivariant (reflections included). Divisions and normalisations carry an ``eps`` guard, so all-zero
features (the centred positions of a single point) give zeros, never NaN, and finite gradients.
"""

from __future__ import annotations

import math

import torch
from torch import nn

EPS = 1e-6


class VNLinear(nn.Module):
    """Channel mixing ``y_o = Σ_c W[o, c] x_c`` (no bias: a bias vector would not rotate).

    ``forward(x (B, N, C_in, 3))`` → ``(B, N, C_out, 3)``; any number of leading dims is allowed.
    Initialised like :class:`torch.nn.Linear` (uniform in ±1/√C_in).
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.in_channels, self.out_channels = int(in_channels), int(out_channels)
        self.weight = nn.Parameter(torch.empty(self.out_channels, self.in_channels))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # one GEMM over (…·3, C_in) rows; the channel axis is moved last and back
        return nn.functional.linear(x.transpose(-1, -2), self.weight).transpose(-1, -2)

    def extra_repr(self) -> str:
        return f"{self.in_channels} -> {self.out_channels}"


class VNLeakyReLU(nn.Module):
    """VN-LeakyReLU: per channel a learned direction ``k_c = (U x)_c``; a vector ``x_c`` on the negative side
    of ``k_c`` (``<x_c, k_c> < 0``) loses its component along ``k_c``, blended with the identity by
    ``negative_slope``:
    ``y_c = s x_c + (1 - s) (x_c if <x_c, k_c> >= 0 else x_c - <x_c, k_c> / (|k_c|² + eps) k_c)``.

    ``forward(x (B, N, C, 3))`` → ``(B, N, C, 3)``. ``shared_direction``: one direction for all channels.
    """

    def __init__(self, channels: int, negative_slope: float = 0.2, shared_direction: bool = False, eps: float = EPS) -> None:
        super().__init__()
        self.direction = VNLinear(channels, 1 if shared_direction else channels)
        self.negative_slope, self.eps = float(negative_slope), float(eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.apply_with_direction(x, self.direction(x))

    def apply_with_direction(self, x: torch.Tensor, k: torch.Tensor, vector_dim: int = -1) -> torch.Tensor:
        """The non-linearity of ``x`` (…, C, 3) given its directions ``k`` (…, C or 1, 3) (``vector_dim=-2``:
        the layout (…, 3, C) instead). Written as the equivalent
        ``y = x - (1 - s) min(<x, k>, 0) / (|k|² + eps) k`` (one full-size product)."""
        dot = (x * k).sum(vector_dim, keepdim=True)  # (…, C, 1) invariant
        k_sq = (k * k).sum(vector_dim, keepdim=True)
        scale = (1.0 - self.negative_slope) * dot.clamp_max(0.0) / (k_sq + self.eps)
        return x - scale * k


class VNLinearLeakyReLU(nn.Module):
    """:class:`VNLinear` then :class:`VNLeakyReLU`: ``(B, N, C_in, 3)`` → ``(B, N, C_out, 3)``."""

    def __init__(self, in_channels: int, out_channels: int, negative_slope: float = 0.2, eps: float = EPS) -> None:
        super().__init__()
        self.linear = VNLinear(in_channels, out_channels)
        self.act = VNLeakyReLU(out_channels, negative_slope, eps=eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.linear(x))


class VNContextLinearLeakyReLU(nn.Module):
    """A VN layer with the object's mean feature as context: :class:`VNLinear` of ``[x_n, mean_n x]`` then
    :class:`VNLeakyReLU`, computed as ``W_point x_n + W_context mean_n x`` (the mean's product once per
    object instead of concatenating it to every point). ``(B, N, C_in, 3)`` → ``(B, N, C_out, 3)``."""

    def __init__(self, in_channels: int, out_channels: int, negative_slope: float = 0.2, eps: float = EPS) -> None:
        super().__init__()
        self.linear = VNLinear(in_channels, out_channels)  # the point's own features
        self.context = VNLinear(in_channels, out_channels)  # the object's mean feature
        self.act = VNLeakyReLU(out_channels, negative_slope, eps=eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.linear(x) + self.context(x.mean(dim=1, keepdim=True)))


class VNObjectNorm(nn.Module):
    """Normalisation on vector norms, per object: each channel is divided by the root mean square of its
    vectors' norms over the object's N points (per sample, so no batch statistics and the same in train
    and eval mode) and scaled by a learned gain ``γ_c``: ``y_{n,c} = γ_c x_{n,c} / sqrt(mean_n |x_{n,c}|² + eps)``.
    The norms are rotation-invariant, so this is equivariant; it also removes the object's overall scale.

    ``forward(x (B, N, C, 3))`` → ``(B, N, C, 3)``.
    """

    def __init__(self, channels: int, eps: float = EPS) -> None:
        super().__init__()
        self.gain = nn.Parameter(torch.ones(channels))
        self.eps = float(eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ms = (x * x).sum(-1).mean(dim=1, keepdim=True)  # (B, 1, C)
        return x * (self.gain * torch.rsqrt(ms + self.eps)).unsqueeze(-1)


class VNScalarGate(nn.Module):
    """Scales each vector channel by a gate in (0, 2) computed from rotation-invariant per-point scalars
    ``s`` (e.g. semantic descriptors): ``y_{n,c} = 2 σ((W s_n + b)_c) x_{n,c}``. Equivariant as long as ``s``
    does not change under the rotation.

    ``forward(x (B, N, C, 3), s (B, N, S))`` → ``(B, N, C, 3)``.
    """

    def __init__(self, scalar_dim: int, channels: int) -> None:
        super().__init__()
        self.proj = nn.Linear(scalar_dim, channels)

    def forward(self, x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        return x * (2.0 * torch.sigmoid(self.proj(s))).unsqueeze(-1)


def knn_rows(points: torch.Tensor, k: int, pool: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest neighbours of every point of ``points`` (B, N, 3) among ``pool`` evenly spaced rows
    of the cloud (all of them when ``N <= pool`` or ``pool`` is None; the point itself included when in the
    pool) → ``(rows (P,), idx (B, N, k'))`` with ``k' = min(k, P)``: ``idx`` indexes ``rows``. Distances are
    rotation- and translation-invariant, so the graph is too (up to float ties). Not differentiated."""
    with torch.no_grad():
        n = points.shape[1]
        if pool is not None and n > pool:
            rows = torch.linspace(0, n - 1, pool, device=points.device).round().long()
        else:
            rows = torch.arange(n, device=points.device)
        ref = points.detach()[:, rows]
        idx = torch.cdist(points.detach(), ref).topk(min(k, rows.numel()), dim=-1, largest=False).indices
    return rows, idx


class VNEdgeConv(nn.Module):
    """VN-DGCNN edge convolution: for each point ``i`` and its k nearest neighbours ``j`` (by position), the
    edge vectors ``[x_j - x_i, x_i]`` go through :class:`VNLinearLeakyReLU` and are averaged over ``j``.

    ``forward(x (B, N, C_in, 3), rows (P,), idx (B, N, k))`` → ``(B, N, C_out, 3)``, with ``rows``/``idx``
    from :func:`knn_rows` (the neighbours' features are ``x[:, rows][idx]``). Equivariant because the graph
    is rotation-invariant and the edge features are differences of equivariant vectors.

    Computed without a per-edge matrix product: ``W [x_j - x_i, x_i] = W_1 x_j + (W_2 - W_1) x_i`` and the
    leaky ReLU's direction ``U W [·]`` split alike, so both linear maps run per point and only the
    non-linearity runs per edge (the same function as the direct form).
    """

    def __init__(self, in_channels: int, out_channels: int, negative_slope: float = 0.2, eps: float = EPS) -> None:
        super().__init__()
        self.in_channels = int(in_channels)
        self.conv = VNLinearLeakyReLU(2 * in_channels, out_channels, negative_slope, eps)

    def forward(self, x: torch.Tensor, rows: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        B, N, k = idx.shape
        W = self.conv.linear.weight  # (C_out, 2 C_in)
        U = self.conv.act.direction.weight  # (C_out or 1, C_out)
        w_nb, w_centre = W[:, : self.in_channels], W[:, self.in_channels:] - W[:, : self.in_channels]
        xt = x.transpose(-1, -2)  # internally (…, 3, C): channels last keeps the per-edge work contiguous
        # neighbour j of point i as a row of (B·N, 3, ·): index_select (its backward is index_add_)
        flat = (rows[idx] + N * torch.arange(B, device=x.device)[:, None, None]).reshape(-1)  # (B·N·k,)

        def per_edge(w_n: torch.Tensor, w_c: torch.Tensor) -> torch.Tensor:  # (B, N, k, 3, ·): w_n x_j + w_c x_i
            nb = nn.functional.linear(xt, w_n).reshape(B * N, 3, -1).index_select(0, flat)
            return nb.view(B, N, k, 3, -1) + nn.functional.linear(xt, w_c).unsqueeze(2)

        q = per_edge(w_nb, w_centre)  # the edge features W [x_j - x_i, x_i]
        d = per_edge(U @ w_nb, U @ w_centre)  # their directions U W [x_j - x_i, x_i]
        return self.conv.act.apply_with_direction(q, d, vector_dim=-2).mean(dim=2).transpose(-1, -2)


class VNInvariant(nn.Module):
    """VN invariant layer: a per-point frame of 3 vectors ``z = VNLinear([x_n, mean_n x])`` (B, N, 3, 3), from
    the same object's features, and the inner products of every channel with it, ``<x_c, z_k>``: rotating
    ``x`` rotates ``z`` alike, so the products are rotation-invariant. (The frame is not orthonormalised:
    inner products are invariant for any equivariant ``z``, so no division is needed.)

    ``forward(x (B, N, C, 3))`` → ``(B, N, 3 C)`` invariant scalars (homogeneous of degree 2 in ``x``).
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.frame = VNLinear(channels, 3)  # W_point of the frame
        self.frame_context = VNLinear(channels, 3)  # W_context: [x, mean x] → 3 split in two products

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.frame(x) + self.frame_context(x.mean(dim=1, keepdim=True))  # (B, N, 3, 3)
        # <x_c, z_k> = Σ_i x_{c,i} z_{k,i}: three broadcast products (faster on CPU than many 3 × 3 bmm's)
        inv = sum(x[..., i : i + 1] * z[..., i].unsqueeze(-2) for i in range(3))  # (B, N, C, 3)
        return inv.flatten(-2)  # (B, N, 3C)


def orthonormal_frame(v: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """Gram–Schmidt on two vectors, third axis their cross product: ``v`` (…, 2, 3) → a right-handed frame
    (…, 3, 3) whose rows are the axes. Equivariant under rotations (``v Rᵀ → frame Rᵀ``), not under
    reflections (the cross product flips). Norms are ``sqrt(|·|² + eps²)``: a vanishing or parallel input
    gives short (not NaN) axes and finite gradients."""
    a, b = v[..., 0, :], v[..., 1, :]
    e1 = a * torch.rsqrt(a.square().sum(-1, keepdim=True) + eps * eps)
    u = b - (b * e1).sum(-1, keepdim=True) * e1
    e2 = u * torch.rsqrt(u.square().sum(-1, keepdim=True) + eps * eps)
    return torch.stack([e1, e2, torch.cross(e1, e2, dim=-1)], dim=-2)


class VNObjectFrameInvariant(nn.Module):
    """Invariant layer with one frame per object: two vectors ``VNLinear(mean_n x)`` made an orthonormal
    right-handed frame ``z`` (:func:`orthonormal_frame`, (B, 1, 3, 3)), and the coordinates of every channel
    of every point in it, ``<x_c, z_k>`` (with ``extra``, e.g. the exact centred positions, appended as
    channels). The frame comes from an average over all the object's points, not from each point's own
    features (:class:`VNInvariant`); on a nearly symmetric object that average is small, and its direction
    can still change with which points were drawn (docs/equivariant-model.md).

    ``forward(x (B, N, C, 3), extra (B, N, E, 3) | None)`` → ``(B, N, 3 (C + E))`` rotation-invariant scalars
    (homogeneous of degree 1 in ``x`` and ``extra``).
    """

    def __init__(self, channels: int, eps: float = EPS) -> None:
        super().__init__()
        self.frame_context = VNLinear(channels, 2)
        self.eps = eps

    def frame(self, x: torch.Tensor) -> torch.Tensor:
        """The object's frame (B, 1, 3, 3) from its features ``x`` (B, N, C, 3)."""
        return orthonormal_frame(self.frame_context(x.mean(dim=1, keepdim=True)), self.eps)

    def forward(self, x: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        z = self.frame(x)
        v = x if extra is None else torch.cat([x, extra], dim=-2)
        inv = sum(v[..., i : i + 1] * z[..., i].unsqueeze(-2) for i in range(3))  # (B, N, C + E, 3)
        return inv.flatten(-2)
