"""The decoder: feature propagation back to the raw points, the heatmap head and the affordance head."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from iag.network.layers import RowLinear, affine, layer_weights
from iag.network.point_branch import FeaturePropagation
from iag.network.ops import NearestNeighbours


class _SwapLastAxes(nn.Module):
    """``[B, N, C]`` <-> ``[B, C, N]``, so BatchNorm1d sees channels second."""

    def forward(self, x: Tensor) -> Tensor:
        return x.transpose(1, 2)


class Decoder(nn.Module):
    """Feature propagation back to the raw points, the heatmap head and the affordance head."""

    def __init__(self, dim: int, sa_channels: Sequence[int], width: float = 1.0, num_affordances: int = 17):
        super().__init__()

        def w(c: int) -> int:
            return max(4, int(round(c * width)))

        sa1_channels, sa2_channels = sa_channels[0], sa_channels[1]
        self.fp3 = FeaturePropagation(sa2_channels, dim, [w(768), dim])
        self.fp2 = FeaturePropagation(sa1_channels, dim, [w(768), dim])
        self.fp1 = FeaturePropagation(6, dim, [w(512), dim])
        self.out_head = nn.Sequential(
            RowLinear(dim, 64), _SwapLastAxes(), nn.BatchNorm1d(64), _SwapLastAxes(), nn.ReLU(inplace=True),
            RowLinear(64, 1),
        )
        self.cls_head = nn.Sequential(
            RowLinear(2 * dim, 256), nn.BatchNorm1d(256), nn.ReLU(inplace=True),
            RowLinear(256, num_affordances), nn.BatchNorm1d(num_affordances),
        )

    def forward(
        self,
        p_align: Tensor,
        f_pa: Tensor,
        levels: Sequence[tuple[Tensor, Tensor]],
        neighbours: Sequence[NearestNeighbours],
        skips: Sequence[Tensor],
        g_i: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Decode heatmap ``[B, N]`` and logits ``[B, 17]``.

        Args:
            p_align: ``[B, 64, C]`` point part of F_j, carried up by fp3.
            f_pa: ``[B, 64, C]`` point part of F_alpha.
            levels: the point encoder's three ``(xyz, features)`` levels.
            neighbours: 3-NN of sa2 <- sa3, sa1 <- sa2, raw <- sa1.
            skips: first-layer skip projections of fp3, fp2, fp1.
            g_i: ``[B, C]`` mean of the image part of F_alpha.
        """
        up = self.fp3(p_align, neighbours[0], skips[0])
        up = self.fp2(up, neighbours[1], skips[1])
        up = self.fp1(up, neighbours[2], skips[2])  # [B, N, C]
        g_p = f_pa.mean(dim=1)
        logits = self.cls_head(torch.cat([g_p, g_i], dim=1))
        return self._heatmap(up, g_p), logits

    def _heatmap(self, up: Tensor, g_p: Tensor) -> Tensor:
        """``sigmoid(out_head(up * g_p))`` ``[B, N]``; at inference, g_p and the BatchNorm go into the first weight.

        ``W (u * g) = (W diag(g)) u``: one pass over ``up [B, N, C]`` fewer, the same arithmetic reassociated.
        """
        if self.training or torch.is_grad_enabled():
            return torch.sigmoid(self.out_head(up * g_p[:, None, :])).squeeze(-1)
        first, bn, last = self.out_head[0], self.out_head[2], self.out_head[5]
        weight, bias = layer_weights(first, bn, True)
        hidden = torch.stack([affine(u, weight * g, bias) for u, g in zip(up, g_p)])
        return torch.sigmoid(F.linear(F.relu_(hidden), last.weight, last.bias)).squeeze(-1)
