"""TAX-Pose baseline (Pan et al., CoRL 2022, "TAX-Pose: Task-specific cross-pose estimation").

Re-implemented from the published design (not the authors' code): per object a DGCNN embedder over the
object's **centred xyz only** (dynamic k-NN graph, k = 20, edge-conv widths 64, 64, 128, 256, their
concatenation projected to 512), a DCP-style pointer transformer per direction (4 heads), a residual flow
head that also predicts a per-point weight, and a weighted SVD over both directions stacked.

The paper initialised this baseline from the checkpoints released with TAX-Pose (mug tasks). Those
weights cannot be downloaded offline, so this model starts from random initialisation.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.geometry import weighted_procrustes
from semcorr_plugins.models.semcorr import PointerTransformer, _check_inputs


def _graph_feature(x: torch.Tensor, k: int) -> torch.Tensor:
    """DGCNN edge features of ``x`` (B, C, N) on its k-NN graph in feature space → (B, 2C, N, k):
    ``[x_j - x_i, x_i]`` for the k nearest ``j`` of every ``i`` (``i`` itself included)."""
    B, C, N = x.shape
    k = min(k, N)
    xt = x.transpose(1, 2)  # (B, N, C)
    with torch.no_grad():
        dist = torch.cdist(xt, xt)  # (B, N, N)
        idx = dist.topk(k, dim=-1, largest=False).indices  # (B, N, k)
    neighbours = torch.gather(xt, 1, idx.reshape(B, N * k, 1).expand(B, N * k, C)).view(B, N, k, C)
    centre = xt.unsqueeze(2).expand(B, N, k, C)
    return torch.cat([neighbours - centre, centre], dim=-1).permute(0, 3, 1, 2)


class DGCNN(nn.Module):
    """DGCNN point embedder as used by DCP/TAX-Pose: (B, 3, N) → (B, emb_dim, N)."""

    def __init__(self, emb_dim: int = 512, k: int = 20, widths: tuple[int, ...] = (64, 64, 128, 256)) -> None:
        super().__init__()
        self.k = k
        convs, c_in = [], 3
        for w in widths:
            convs.append(nn.Sequential(nn.Conv2d(2 * c_in, w, 1, bias=False), nn.BatchNorm2d(w), nn.LeakyReLU(0.2)))
            c_in = w
        self.convs = nn.ModuleList(convs)
        self.project = nn.Sequential(nn.Conv1d(sum(widths), emb_dim, 1, bias=False), nn.BatchNorm1d(emb_dim), nn.LeakyReLU(0.2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = []
        for conv in self.convs:
            x = conv(_graph_feature(x, self.k)).max(dim=-1).values
            outs.append(x)
        return self.project(torch.cat(outs, dim=1))


class TaxPoseModel(CrossPoseModel):
    """TAX-Pose cross-pose model (baseline). Ignores the per-point features (geometry only) but accepts
    ``feats`` of any width C so it drops into the same pipeline.

    ``emb_dim`` (512), ``k`` (20) and ``edge_widths`` define the DGCNN; ``heads`` (4), ``ff_dim`` and
    ``dropout`` the pointer transformers; ``head_hidden`` the residual flow head, whose last layer outputs
    3 flow components plus one weight logit per point. SVD weights are a softmax over both clouds' logits.
    Initialised randomly: the released TAX-Pose checkpoints used by the paper are not available offline.
    """

    def __init__(
        self,
        feature_dim: int,
        emb_dim: int = 512,
        k: int = 20,
        edge_widths: list[int] | None = None,
        heads: int = 4,
        ff_dim: int = 1024,
        head_hidden: list[int] | None = None,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        edge_widths = list(edge_widths) if edge_widths is not None else [64, 64, 128, 256]
        head_hidden = list(head_hidden) if head_hidden is not None else [emb_dim // 2, emb_dim // 4]
        self.feature_dim = int(feature_dim)
        self._config = dict(
            feature_dim=self.feature_dim,
            emb_dim=emb_dim,
            k=k,
            edge_widths=edge_widths,
            heads=heads,
            ff_dim=ff_dim,
            head_hidden=head_hidden,
            dropout=dropout,
        )
        self.embed_a = DGCNN(emb_dim, k, tuple(edge_widths))
        self.embed_b = DGCNN(emb_dim, k, tuple(edge_widths))
        self.pointer_ab = PointerTransformer(emb_dim, heads, ff_dim, dropout)
        self.pointer_ba = PointerTransformer(emb_dim, heads, ff_dim, dropout)

        def head() -> nn.Sequential:
            layers: list[nn.Module] = []
            for d_in, d_out in zip([emb_dim, *head_hidden[:-1]], head_hidden):
                layers += [nn.Linear(d_in, d_out), nn.ReLU()]
            layers.append(nn.Linear(head_hidden[-1] if head_hidden else emb_dim, 4))
            nn.init.zeros_(layers[-1].weight)
            nn.init.zeros_(layers[-1].bias)
            return nn.Sequential(*layers)

        self.flow_a, self.flow_b = head(), head()

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"feature_dim": 8, "emb_dim": 32, "k": 8, "edge_widths": [8, 8, 16, 16], "ff_dim": 64}

    def config(self) -> dict[str, Any]:
        return dict(self._config)

    def forward(self, points_a: torch.Tensor, feats_a: torch.Tensor, points_b: torch.Tensor, feats_b: torch.Tensor) -> CrossPoseOutput:
        """See :class:`~semcorr.contracts.model.CrossPoseModel`; ``feats_*`` are accepted and ignored."""
        _check_inputs("TaxPoseModel", self.feature_dim, points_a, feats_a, points_b, feats_b)
        centred_a = points_a - points_a.mean(dim=1, keepdim=True)
        centred_b = points_b - points_b.mean(dim=1, keepdim=True)
        emb_a = self.embed_a(centred_a.transpose(1, 2)).transpose(1, 2)  # (B, N, D)
        emb_b = self.embed_b(centred_b.transpose(1, 2)).transpose(1, 2)
        psi_a, w_ab = self.pointer_ab(emb_a, emb_b)
        psi_b, w_ba = self.pointer_ba(emb_b, emb_a)
        out_a, out_b = self.flow_a(psi_a), self.flow_b(psi_b)
        virtual_a = w_ab @ points_b + out_a[..., :3]  # P^A + flow, flow = soft corr - P^A + residual
        virtual_b = w_ba @ points_a + out_b[..., :3]
        logits = torch.cat([out_a[..., 3], out_b[..., 3]], dim=1)
        weights = torch.softmax(logits, dim=1)
        N = points_a.shape[1]
        T_pred = weighted_procrustes(torch.cat([points_a, virtual_b], 1), torch.cat([virtual_a, points_b], 1), weights)
        return CrossPoseOutput(T_pred, virtual_a, virtual_b, weights[:, :N], weights[:, N:])
