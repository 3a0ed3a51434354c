"""The semantic cross-pose model of the paper (section IV-B, IV-D).

Per object, point-feature vectors ``X = [F, P - mean(P)]`` go through a point-wise embedder ``g_ε`` (no
neighbourhood information, as in the paper; ``normals_k`` adds each point's surface normal); two symmetric
streams (A→B and B→A) each run a "pointer" transformer (one encoder and one decoder layer) whose last
cross-attention softmax ``W`` gives soft correspondences ``V^A = W P^B`` (eq 4–5), corrected by a residual
head ``δ^A = g_R(ψ^A)`` (eq 6); one weighted SVD over both directions stacked gives the transform (eq 7–8).
The model is translation-equivariant.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.geometry import local_normals, weighted_procrustes


def mlp(dims: list[int], final_activation: bool = False) -> nn.Sequential:
    """Point-wise MLP ``dims[0] → … → dims[-1]`` with ReLU between layers (on (…, D) tensors)."""
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(d_in, d_out))
        if i < len(dims) - 2 or final_activation:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class _FeedForward(nn.Module):
    def __init__(self, dim: int, ff_dim: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, ff_dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(ff_dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def _module_self_attention(mha: nn.MultiheadAttention, x: torch.Tensor) -> torch.Tensor:
    """``mha(x, x, x)``'s output, (B, N, D) → (B, N, D), as the module computes it (what training uses)."""
    return mha(x, x, x, need_weights=False)[0]


def fused_self_attention(mha: nn.MultiheadAttention, x: torch.Tensor) -> torch.Tensor:
    """``mha(x, x, x)``'s output without dropout, (B, N, D) → (B, N, D), from ``mha``'s own parameters through
    :func:`torch.nn.functional.scaled_dot_product_attention`: a fused kernel that never holds the (B, heads,
    N, N) weights, about twice as fast on a CPU as the module's own path for a few hundred points. Equal to
    the module's output to float rounding (``mha`` must be ``batch_first`` with one input projection)."""
    B, N, D = x.shape
    h = mha.num_heads
    q, k, v = nn.functional.linear(x, mha.in_proj_weight, mha.in_proj_bias).chunk(3, dim=-1)
    q, k, v = (t.reshape(B, N, h, D // h).transpose(1, 2) for t in (q, k, v))  # (B, heads, N, D/heads)
    out = nn.functional.scaled_dot_product_attention(q, k, v)
    return mha.out_proj(out.transpose(1, 2).reshape(B, N, D))


class PointerTransformer(nn.Module):
    """DCP/TAX-Pose style "pointer": one pre-norm encoder layer over the other object's embedding (the
    memory) and one decoder layer (self-attention, cross-attention to the memory, feed-forward) over this
    object's embedding.

    ``forward(query (B, N, D), memory (B, M, D))`` → ``(psi (B, N, D), attn (B, N, M))`` where ``psi`` is
    ``query`` plus the decoder output (residual, as in DCP) and ``attn`` is the head-averaged softmax of the
    decoder's cross-attention: each row sums to 1 over the M memory points. Without gradients and out of
    training (prediction) the two self-attentions run fused (:func:`fused_self_attention`): the same result to
    float rounding in about half the time; training runs the modules as they are.
    """

    def __init__(self, dim: int, heads: int, ff_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"PointerTransformer: emb_dim {dim} must be divisible by heads {heads}")
        mha = dict(embed_dim=dim, num_heads=heads, dropout=dropout, batch_first=True)
        self.enc_norm1, self.enc_norm2, self.enc_out = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.enc_attn = nn.MultiheadAttention(**mha)
        self.enc_ff = _FeedForward(dim, ff_dim, dropout)
        self.dec_norm1, self.dec_norm2, self.dec_norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.dec_out = nn.LayerNorm(dim)
        self.dec_self = nn.MultiheadAttention(**mha)
        self.dec_cross = nn.MultiheadAttention(**mha)
        self.dec_ff = _FeedForward(dim, ff_dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, query: torch.Tensor, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fast = not (self.training or torch.is_grad_enabled())  # prediction: fused attention, same parameters
        self_attention = fused_self_attention if fast else _module_self_attention
        m = self.enc_norm1(memory)
        m = memory + self.drop(self_attention(self.enc_attn, m))
        m = m + self.drop(self.enc_ff(self.enc_norm2(m)))
        m = self.enc_out(m)
        x = self.dec_norm1(query)
        x = query + self.drop(self_attention(self.dec_self, x))
        cross, attn = self.dec_cross(self.dec_norm2(x), m, m, need_weights=True, average_attn_weights=True)
        x = x + self.drop(cross)
        x = x + self.drop(self.dec_ff(self.dec_norm3(x)))
        return query + self.dec_out(x), attn


def _check_inputs(name: str, feature_dim: int, pa: torch.Tensor, fa: torch.Tensor, pb: torch.Tensor, fb: torch.Tensor) -> None:
    for what, p, f in (("a", pa, fa), ("b", pb, fb)):
        if p.dim() != 3 or p.shape[-1] != 3:
            raise ValueError(f"{name}: points_{what} must be (B, N, 3), got {tuple(p.shape)}")
        if f.dim() != 3 or f.shape[:2] != p.shape[:2]:
            raise ValueError(f"{name}: feats_{what} must be (B, N, C) aligned with points_{what}, got {tuple(f.shape)}")
    if pa.shape[0] != pb.shape[0]:
        raise ValueError(f"{name}: batch sizes differ: points_a {pa.shape[0]} vs points_b {pb.shape[0]}")


class SemCorrModel(CrossPoseModel):
    """Semantic cross-pose model (paper eq 4–8).

    ``feature_dim``: C of the per-point descriptors (0 = geometry only, the no-semantic ablation).
    ``emb_dim``: output width of the point-wise embedder ``g_ε`` and width of the pointers (paper: 512).
    ``embed_hidden``: hidden widths of ``g_ε`` (3 hidden layers → 4 linear layers with ReLU).
    ``heads``/``ff_dim``/``dropout``: pointer transformer settings. ``head_hidden``: the 3 hidden widths of
    the residual head ``g_R`` (followed by a linear layer to 3). ``shared_embedder``: one ``g_ε`` for both
    objects (as the paper's notation) or one per object. ``normalize_embedding``: standardise each
    embedding channel over the object's points (per sample). Point-wise embeddings of one object region
    share a large common component (nearby points, similar descriptors), which leaves the pointers'
    attention uniform at initialisation and training stuck with all virtual points at the centroid; the
    paper does not say how it avoided this (DCP/TAX-Pose embedders use BatchNorm). ``normals_k``: when > 0,
    each point's input also gets its unit surface normal from its ``normals_k`` nearest neighbours
    (:func:`~semcorr.geometry.local_normals`, pointing away from the object's centroid), so the point-wise
    embedder sees the local shape; 0 (the default) is the paper's ``[F, P - mean(P)]``. ``normals_pool``: the
    neighbours come from that many evenly spaced points of the cloud, so training samples (``num_points``) and
    full test clouds get normals over the same area of the object (keep it at most the training
    ``num_points``). ``centre_a``: A's points enter ``g_ε`` as ``P - mean(P)`` (the default, the paper's); off,
    as given: for a caller that puts A in a frame of its own, whose origin stays on the same place of the
    object from view to view where the centroid of the points in view does not (``semcorr_rev`` with
    ``position="frame"``). Off, the model alone no longer follows translations of A.
    """

    def __init__(
        self,
        feature_dim: int,
        emb_dim: int = 512,
        embed_hidden: list[int] | None = None,
        heads: int = 4,
        ff_dim: int = 1024,
        head_hidden: list[int] | None = None,
        dropout: float = 0.0,
        shared_embedder: bool = True,
        normalize_embedding: bool = True,
        normals_k: int = 0,
        normals_pool: int = 256,
        centre_a: bool = True,
    ) -> None:
        super().__init__()
        embed_hidden = list(embed_hidden) if embed_hidden is not None else [emb_dim // 4, emb_dim // 2, emb_dim]
        head_hidden = list(head_hidden) if head_hidden is not None else [emb_dim // 2, emb_dim // 4, emb_dim // 8]
        if len(embed_hidden) != 3 or len(head_hidden) != 3:
            raise ValueError("SemCorrModel: embed_hidden and head_hidden must list 3 widths each (paper IV-D)")
        if normals_k != 0 and normals_k < 3:
            raise ValueError(f"SemCorrModel: normals_k must be 0 (off) or >= 3 neighbours, got {normals_k}")
        if normals_k and normals_pool < normals_k:
            raise ValueError(f"SemCorrModel: normals_pool ({normals_pool}) must be >= normals_k ({normals_k})")
        self.feature_dim = int(feature_dim)
        self._config = dict(
            feature_dim=self.feature_dim,
            emb_dim=emb_dim,
            embed_hidden=embed_hidden,
            heads=heads,
            ff_dim=ff_dim,
            head_hidden=head_hidden,
            dropout=dropout,
            shared_embedder=shared_embedder,
            normalize_embedding=normalize_embedding,
            normals_k=int(normals_k),
            normals_pool=int(normals_pool),
            centre_a=bool(centre_a),
        )
        dims = [self.feature_dim + (6 if normals_k else 3), *embed_hidden, emb_dim]
        self.embed_a = mlp(dims)
        self.embed_b = self.embed_a if shared_embedder else mlp(dims)
        self.pointer_ab = PointerTransformer(emb_dim, heads, ff_dim, dropout)
        self.pointer_ba = PointerTransformer(emb_dim, heads, ff_dim, dropout)
        self.residual_a = mlp([emb_dim, *head_hidden, 3])
        self.residual_b = mlp([emb_dim, *head_hidden, 3])
        for head in (self.residual_a, self.residual_b):  # start from the soft correspondences (δ = 0)
            nn.init.zeros_(head[-1].weight)
            nn.init.zeros_(head[-1].bias)

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"feature_dim": 8, "emb_dim": 32, "heads": 4, "ff_dim": 64}

    def config(self) -> dict[str, Any]:
        return dict(self._config)

    def _embed(self, net: nn.Module, points: torch.Tensor, feats: torch.Tensor, centre: bool = True) -> torch.Tensor:
        """g_ε([F, P - mean(P)]) (with ``normals_k``: g_ε([F, P - mean(P), normals(P)]); ``centre`` off: P as
        given): (B, N, 3), (B, N, C) → (B, N, emb_dim)."""
        parts = [feats, points - points.mean(dim=1, keepdim=True) if centre else points]
        if self._config["normals_k"]:
            parts.append(local_normals(points, self._config["normals_k"], self._config["normals_pool"]))
        emb = net(torch.cat(parts, dim=-1))
        if self._config["normalize_embedding"]:
            emb = (emb - emb.mean(dim=1, keepdim=True)) / (emb.std(dim=1, keepdim=True, unbiased=False) + 1e-5)
        return emb

    def forward(self, points_a: torch.Tensor, feats_a: torch.Tensor, points_b: torch.Tensor, feats_b: torch.Tensor) -> CrossPoseOutput:
        """See :class:`~semcorr.contracts.model.CrossPoseModel`: points (B, N, 3)/(B, M, 3) metres, features
        (B, N, C)/(B, M, C) → ``T_pred`` (B, 4, 4) moving A to its interaction pose relative to B."""
        _check_inputs("SemCorrModel", self.feature_dim, points_a, feats_a, points_b, feats_b)
        if feats_a.shape[-1] != self.feature_dim or feats_b.shape[-1] != self.feature_dim:
            raise ValueError(
                f"SemCorrModel: built for feature_dim={self.feature_dim} but got feats_a C={feats_a.shape[-1]}, "
                f"feats_b C={feats_b.shape[-1]}; rebuild the model with the feature_dim of your training pairs"
            )
        emb_a = self._embed(self.embed_a, points_a, feats_a, self._config["centre_a"])
        emb_b = self._embed(self.embed_b, points_b, feats_b)
        psi_a, w_ab = self.pointer_ab(emb_a, emb_b)  # (B, N, D), (B, N, M)
        psi_b, w_ba = self.pointer_ba(emb_b, emb_a)  # (B, M, D), (B, M, N)
        virtual_a = w_ab @ points_b + self.residual_a(psi_a)  # eq 6: where A's points go (B's frame)
        virtual_b = w_ba @ points_a + self.residual_b(psi_b)  # where B's points are under T_pred^-1
        src = torch.cat([points_a, virtual_b], dim=1)
        tgt = torch.cat([virtual_a, points_b], dim=1)
        T_pred = weighted_procrustes(src, tgt)  # eq 7–8 (uniform weights)
        return CrossPoseOutput(T_pred=T_pred, virtual_a=virtual_a, virtual_b=virtual_b)
