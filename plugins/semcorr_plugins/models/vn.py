"""A rotation-equivariant cross-pose model: the semantic cross-pose model's structure (eq 4–8, see
:mod:`semcorr_plugins.models.semcorr`) on Vector Neuron embeddings (Deng et al., ICCV 2021).

Per object, each point gets equivariant input vectors (its position minus the object's mean, and with
``normals_k`` its outward surface normal), which a small VN network turns into vector features
``(N, W, 3)`` (an edge convolution over the k nearest neighbours, then VN layers with the object's mean
feature as context; the point's invariant descriptor ``F`` gates the vector channels). A VN invariant layer
projects them on a frame computed from the same object's features, giving rotation-invariant scalars; with
``F`` concatenated they give the descriptor ``ψ`` of each point. Two pointer transformers (A→B, B→A; the
ones of the semcorr model) over these invariant descriptors give the soft correspondences
``V^A = W_ab P_B`` (eq 4–5), a residual built from the *other* object's vector features corrects them,
``δ^A_i = Σ_j W_ab[i, j] Σ_k α_k(ψ^A_i) v^B_{j,k}`` (eq 6; ``α`` zero-initialised, so δ = 0 at the
start) and symmetrically ``δ^B``; one uniform weighted Procrustes over ``src = [P_A, Ṽ^B]``,
``tgt = [Ṽ^A, P_B]`` gives ``T_pred`` (eq 7–8).

**What is equivariant, and why.** The VN layers see only clouds centred on their own mean, so every
per-object quantity is translation-invariant; the descriptors ``ψ^A``, ``ψ^B`` are rotation-invariant
*within each object* (rotating A does not change them, nor does rotating B). Hence the attention ``W_ab``,
``W_ba`` and the coefficients ``α`` are invariant to rotating or translating either object alone.
``V^A = W_ab P_B`` uses B's actual (uncentred) points and rows of ``W_ab`` sum to 1, and ``δ^A`` is a
combination of B's equivariant vectors, so ``Ṽ^A`` moves rigidly with B and ignores A's pose; likewise
``Ṽ^B`` moves with A. Procrustes is equivariant in both point sets, so, with ``R̂`` a rotation about the
origin and ``Ŝ`` a translation (4 × 4):
moving A alone by ``R̂`` gives ``T' = T R̂⁻¹``; moving B alone gives ``T' = R̂ T``; moving both gives
``T' = R̂ T R̂⁻¹`` (the same for ``Ŝ``). This holds for any weights (trained or not) up to float rounding.

**What it is not.** The per-point features ``F`` are assumed invariant (semantic descriptors of the
surface, not of the camera view): features that change with the viewpoint break the argument. The k-NN
graphs (edges, normals) are rotation-invariant only up to float ties between equidistant neighbours.
With ``invariant_frame="object"`` (the default) the invariant layer gives the coordinates of each point's
vector features and of its centred position in one orthonormal right-handed frame per object (Gram–Schmidt
of two combinations of the object's mean features, third axis their cross product): invariant to rotations
but not to reflections, so mirror-image points differ; it fits a pair whose points are drawn anew better
than ``"point"`` (docs/equivariant-model.md), though the frame itself still turns with the draw.
With ``"point"`` (a frame per point from its own features and the object's mean; no cross product) the
descriptors are invariant to reflections as well: mirror-image objects look alike to the attention.
The per-object vector normalisation (``vector_norm``, on by default) also makes the descriptors blind to
the objects' overall scale; the residual vectors keep the metric scale (they include the raw centred
positions and normals). Equivariance is exact only where Procrustes is well posed. When ``src`` or ``tgt``
collapses to one point (all of A's points coincide or A has a single point, without normals: its vector
features vanish, so δ^B = 0 and ``Ṽ^B`` is that point too; likewise for B), the rotation is whatever the
SVD returns; ``T_pred`` is still finite and rigid and maps the centroid of ``src`` onto that of ``tgt``
(with normals, a degenerate neighbourhood's normal is an arbitrary unit vector, not an equivariant one).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import nn

from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.geometry import local_normals, weighted_procrustes
from semcorr_plugins.models.semcorr import PointerTransformer, _check_inputs, mlp
from semcorr_plugins.models.vn_layers import (
    EPS,
    VNContextLinearLeakyReLU,
    VNEdgeConv,
    VNInvariant,
    VNLinear,
    VNLinearLeakyReLU,
    VNObjectFrameInvariant,
    VNObjectNorm,
    VNScalarGate,
    knn_rows,
)


class VNEmbedding(NamedTuple):
    """One object's embedding: ``scalars`` (B, N, D) rotation-invariant descriptors ψ (before the pointers);
    ``vectors`` (B, N, W, 3) equivariant VN features (in the input frame, translation-invariant)."""

    scalars: torch.Tensor
    vectors: torch.Tensor


class VNEmbedder(nn.Module):
    """Point embedder of one object: equivariant input vectors → VN features → invariant descriptors.

    ``forward(x (B, N, c0, 3), centred (B, N, 3), feats (B, N, C))`` → :class:`VNEmbedding`. ``x`` are the
    point's input vectors (centred position, optionally its normal), ``centred`` the centred positions the
    k-NN graph is built on, ``feats`` the invariant descriptors (C may be 0).

    Layers: the first maps ``c0`` channels to ``widths[0]``, by a VN edge convolution over the ``edge_k``
    nearest neighbours among ``edge_pool`` evenly spaced points (``edge_k = 0``: a point-wise VN
    linear + leaky ReLU, which on a single input vector is linear: give it normals then); each later
    layer maps ``[h, mean_n h]`` (the object's mean as context, :class:`VNContextLinearLeakyReLU`) to
    ``widths[i]``. After each layer the channels are gated by ``F`` (:class:`VNScalarGate`, when C > 0 and
    ``feature_gates``) and normalised per object (:class:`VNObjectNorm`, when ``vector_norm``). A VN invariant layer gives ``3 widths[-1]``
    scalars; with ``F`` they go through a 2-layer MLP to ``emb_dim``, standardised per channel over the
    object's points when ``normalize_embedding``.
    """

    def __init__(
        self,
        feature_dim: int,
        in_channels: int,
        emb_dim: int,
        widths: list[int],
        edge_k: int,
        edge_pool: int,
        negative_slope: float,
        feature_gates: bool,
        vector_norm: bool,
        normalize_embedding: bool,
        invariant_frame: str = "object",
        eps: float = EPS,
    ) -> None:
        super().__init__()
        self.edge_k, self.edge_pool, self.normalize_embedding = edge_k, edge_pool, normalize_embedding
        self.invariant_frame = invariant_frame
        self.first = (VNEdgeConv(in_channels, widths[0], negative_slope, eps) if edge_k
                      else VNLinearLeakyReLU(in_channels, widths[0], negative_slope, eps))
        self.layers = nn.ModuleList(VNContextLinearLeakyReLU(w_in, w_out, negative_slope, eps)
                                    for w_in, w_out in zip(widths[:-1], widths[1:]))
        gated = feature_gates and feature_dim > 0
        self.gates = nn.ModuleList(VNScalarGate(feature_dim, w) for w in widths) if gated else None
        self.norms = nn.ModuleList(VNObjectNorm(w, eps) for w in widths) if vector_norm else None
        if invariant_frame == "object":  # coordinates of [h, x] in one frame per object
            self.invariant = VNObjectFrameInvariant(widths[-1], eps)
            n_inv = 3 * (widths[-1] + in_channels)
        else:  # "point": inner products with a frame per point
            self.invariant = VNInvariant(widths[-1])
            n_inv = 3 * widths[-1]
        self.descriptor = mlp([n_inv + feature_dim, emb_dim, emb_dim])

    def _post(self, i: int, h: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        if self.gates is not None:
            h = self.gates[i](h, feats)
        if self.norms is not None:
            h = self.norms[i](h)
        return h

    def forward(self, x: torch.Tensor, centred: torch.Tensor, feats: torch.Tensor) -> VNEmbedding:
        if self.edge_k:
            rows, idx = knn_rows(centred, self.edge_k, self.edge_pool)
            h = self.first(x, rows, idx)
        else:
            h = self.first(x)
        h = self._post(0, h, feats)
        for i, layer in enumerate(self.layers, start=1):
            h = self._post(i, layer(h), feats)
        inv = self.invariant(h, x) if self.invariant_frame == "object" else self.invariant(h)
        psi = self.descriptor(torch.cat([inv, feats], dim=-1))
        if self.normalize_embedding:  # sqrt(var + ε²): finite gradient for a constant channel (N = 1)
            psi = psi - psi.mean(dim=1, keepdim=True)
            psi = psi * torch.rsqrt(psi.square().mean(dim=1, keepdim=True) + 1e-10)
        return VNEmbedding(psi, h)


class VNCrossPoseModel(CrossPoseModel):
    """Rotation-equivariant cross-pose model on Vector Neurons (see the module docstring for the argument).

    ``feature_dim``: C of the per-point (invariant) descriptors, 0 = geometry only. ``emb_dim``: width D of
    the invariant descriptors and of the pointers. ``vn_widths``: vector channels of the VN layers (the
    first is the edge convolution). ``edge_k``/``edge_pool``: neighbours of the first layer's edge
    convolution and the evenly spaced points they are looked up among (keep ``edge_pool`` at most the
    training ``num_points``, as ``normals_pool`` of the semcorr model); ``edge_k = 0``: point-wise.
    ``heads``/``ff_dim``/``dropout``: pointer transformer settings. ``head_hidden``: hidden widths of the
    MLP giving the residual coefficients ``α`` (``residual_channels`` of them) from ψ; the residual vectors
    are a VN linear map of the other object's ``[VN features, input vectors]`` to ``residual_channels``.
    ``negative_slope``: of the VN leaky ReLUs. ``feature_gates``: F gates the vector channels (besides
    entering the descriptors). ``vector_norm``: per-object normalisation of vector norms after each VN
    layer. ``normalize_embedding``: standardise each descriptor channel over the object's points.
    ``shared_embedder``: one embedder for both objects. ``normals_k``/``normals_pool``: as the semcorr model,
    each point's outward normal (:func:`~semcorr.geometry.local_normals`) as a second input vector.
    ``invariant_frame``: ``"object"`` (default) — descriptors are coordinates in one frame per object (the
    better fit when the points are drawn anew); ``"point"`` — inner products with a frame per point (the
    first version: docs/equivariant-model.md).

    The defaults are sized for CPU training at the semcorr CPU profile's cost (256 points per object,
    batch 8): 64-wide descriptors and pointers with 2 heads (the attention's per-head softmax is most of a
    pointer's CPU time), VN widths 8/32/64 with the 8 edge channels over 16 neighbours (the edge layer
    works per edge, so it is kept narrow); about 0.27 M parameters with C = 384 (the semcorr CPU profile,
    emb_dim 128 / ff_dim 256: 0.72 M). Without edges or normals (``edge_k = 0``, ``normals_k = 0``) each
    point starts from its position alone, every vector feature is then a multiple of it plus object-level
    means, and the geometry a descriptor sees is little more than the point's distance from the centroid:
    give it normals then.
    """

    se3_equivariant = True

    def __init__(
        self,
        feature_dim: int,
        emb_dim: int = 64,
        vn_widths: list[int] | None = None,
        edge_k: int = 16,
        edge_pool: int = 256,
        heads: int = 2,
        ff_dim: int = 128,
        head_hidden: list[int] | None = None,
        residual_channels: int = 16,
        dropout: float = 0.0,
        negative_slope: float = 0.2,
        feature_gates: bool = True,
        vector_norm: bool = True,
        normalize_embedding: bool = True,
        shared_embedder: bool = True,
        normals_k: int = 0,
        normals_pool: int = 256,
        invariant_frame: str = "object",
    ) -> None:
        super().__init__()
        name = "VNCrossPoseModel"
        vn_widths = list(vn_widths) if vn_widths is not None else [8, 32, 64]
        head_hidden = list(head_hidden) if head_hidden is not None else [emb_dim // 2, emb_dim // 4]
        if isinstance(feature_dim, bool) or int(feature_dim) != feature_dim or feature_dim < 0:
            raise ValueError(f"{name}: feature_dim must be an int >= 0, got {feature_dim!r}")
        for what, widths in (("vn_widths", vn_widths), ("head_hidden", head_hidden)):
            if not widths or any(isinstance(w, bool) or int(w) != w or w < 1 for w in widths):
                raise ValueError(f"{name}: {what} must list positive ints, got {widths!r}")
        if emb_dim < 1 or heads < 1 or emb_dim % heads:
            raise ValueError(f"{name}: emb_dim {emb_dim} must be a positive multiple of heads {heads}")
        if ff_dim < 1 or residual_channels < 1:
            raise ValueError(f"{name}: ff_dim ({ff_dim}) and residual_channels ({residual_channels}) must be >= 1")
        if edge_k != 0 and edge_k < 2:
            raise ValueError(f"{name}: edge_k must be 0 (point-wise) or >= 2 neighbours, got {edge_k}")
        if edge_k and edge_pool < edge_k:
            raise ValueError(f"{name}: edge_pool ({edge_pool}) must be >= edge_k ({edge_k})")
        if normals_k != 0 and normals_k < 3:
            raise ValueError(f"{name}: normals_k must be 0 (off) or >= 3 neighbours, got {normals_k}")
        if normals_k and normals_pool < normals_k:
            raise ValueError(f"{name}: normals_pool ({normals_pool}) must be >= normals_k ({normals_k})")
        if not 0.0 <= negative_slope < 1.0:
            raise ValueError(f"{name}: negative_slope must be in [0, 1), got {negative_slope}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"{name}: dropout must be in [0, 1), got {dropout}")
        if invariant_frame not in ("object", "point"):
            raise ValueError(f"{name}: invariant_frame must be 'object' or 'point', got {invariant_frame!r}")
        self.feature_dim = int(feature_dim)
        self._config = dict(
            feature_dim=self.feature_dim,
            emb_dim=int(emb_dim),
            vn_widths=[int(w) for w in vn_widths],
            edge_k=int(edge_k),
            edge_pool=int(edge_pool),
            heads=int(heads),
            ff_dim=int(ff_dim),
            head_hidden=[int(w) for w in head_hidden],
            residual_channels=int(residual_channels),
            dropout=float(dropout),
            negative_slope=float(negative_slope),
            feature_gates=bool(feature_gates),
            vector_norm=bool(vector_norm),
            normalize_embedding=bool(normalize_embedding),
            shared_embedder=bool(shared_embedder),
            normals_k=int(normals_k),
            normals_pool=int(normals_pool),
            invariant_frame=str(invariant_frame),
        )
        c0 = 2 if normals_k else 1  # input vectors per point: centred position (+ normal)

        def embedder() -> VNEmbedder:
            return VNEmbedder(self.feature_dim, c0, emb_dim, vn_widths, edge_k, edge_pool, negative_slope,
                              feature_gates, vector_norm, normalize_embedding, invariant_frame)

        self.embed_a = embedder()
        self.embed_b = self.embed_a if shared_embedder else embedder()
        self.pointer_ab = PointerTransformer(emb_dim, heads, ff_dim, dropout)
        self.pointer_ba = PointerTransformer(emb_dim, heads, ff_dim, dropout)
        # δ^A: coefficients from ψ^A, vectors from B's features (and symmetrically δ^B)
        self.residual_a = mlp([emb_dim, *head_hidden, residual_channels])
        self.residual_b = mlp([emb_dim, *head_hidden, residual_channels])
        self.residual_vectors_b = VNLinear(vn_widths[-1] + c0, residual_channels)
        self.residual_vectors_a = VNLinear(vn_widths[-1] + c0, residual_channels)
        for head in (self.residual_a, self.residual_b):  # start from the soft correspondences (δ = 0)
            nn.init.zeros_(head[-1].weight)
            nn.init.zeros_(head[-1].bias)

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"feature_dim": 8, "emb_dim": 32, "vn_widths": [8, 16], "edge_k": 8, "heads": 4, "ff_dim": 64,
                "residual_channels": 4}

    def config(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, list) else v for k, v in self._config.items()}

    def _vector_inputs(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(points (B, N, 3)) → (input vectors (B, N, c0, 3): [P - mean(P)(, normals)], centred (B, N, 3))."""
        centred = points - points.mean(dim=1, keepdim=True)
        parts = [centred]
        if self._config["normals_k"]:
            parts.append(local_normals(points, self._config["normals_k"], self._config["normals_pool"]))
        return torch.stack(parts, dim=-2), centred

    def embed(self, points: torch.Tensor, feats: torch.Tensor, which: str = "a") -> tuple[VNEmbedding, torch.Tensor]:
        """Embedding of one object (``which`` = "a" or "b" picks the embedder) → (:class:`VNEmbedding`,
        input vectors (B, N, c0, 3))."""
        x, centred = self._vector_inputs(points)
        net = self.embed_a if which == "a" else self.embed_b
        return net(x, centred, feats), x

    @staticmethod
    def _residual(coeffs: torch.Tensor, attn: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
        """δ_i = Σ_j attn[i, j] Σ_k coeffs[i, k] vectors[j, k]: coeffs (B, N, K), attn (B, N, M), vectors
        (B, M, K, 3) of the other object → (B, N, 3), in the other object's frame."""
        K = vectors.shape[-2]
        pooled = (attn @ vectors.flatten(-2)).unflatten(-1, (K, 3))  # (B, N, K, 3)
        return (coeffs.unsqueeze(-1) * pooled).sum(dim=-2)

    def forward(self, points_a: torch.Tensor, feats_a: torch.Tensor, points_b: torch.Tensor, feats_b: torch.Tensor) -> CrossPoseOutput:
        """See :class:`~semcorr.contracts.model.CrossPoseModel`: points (B, N, 3)/(B, M, 3) in one frame,
        features (B, N, C)/(B, M, C) → ``T_pred`` (B, 4, 4) moving A to its interaction pose relative to B,
        ``virtual_a`` (B, N, 3) in B's frame, ``virtual_b`` (B, M, 3) in A's."""
        _check_inputs("VNCrossPoseModel", self.feature_dim, points_a, feats_a, points_b, feats_b)
        if feats_a.shape[-1] != self.feature_dim or feats_b.shape[-1] != self.feature_dim:
            raise ValueError(
                f"VNCrossPoseModel: built for feature_dim={self.feature_dim} but got feats_a C={feats_a.shape[-1]}, "
                f"feats_b C={feats_b.shape[-1]}; rebuild the model with the feature_dim of your training pairs"
            )
        emb_a, x_a = self.embed(points_a, feats_a, "a")
        emb_b, x_b = self.embed(points_b, feats_b, "b")
        psi_a, w_ab = self.pointer_ab(emb_a.scalars, emb_b.scalars)  # (B, N, D), (B, N, M): invariant
        psi_b, w_ba = self.pointer_ba(emb_b.scalars, emb_a.scalars)  # (B, M, D), (B, M, N)
        vec_b = self.residual_vectors_b(torch.cat([emb_b.vectors, x_b], dim=-2))  # (B, M, K, 3), B's frame
        vec_a = self.residual_vectors_a(torch.cat([emb_a.vectors, x_a], dim=-2))  # (B, N, K, 3), A's frame
        virtual_a = w_ab @ points_b + self._residual(self.residual_a(psi_a), w_ab, vec_b)  # eq 6
        virtual_b = w_ba @ points_a + self._residual(self.residual_b(psi_b), w_ba, vec_a)
        src = torch.cat([points_a, virtual_b], dim=1)
        tgt = torch.cat([virtual_a, points_b], dim=1)
        T_pred = weighted_procrustes(src, tgt)  # eq 7–8 (uniform weights)
        return CrossPoseOutput(T_pred=T_pred, virtual_a=virtual_a, virtual_b=virtual_b)
