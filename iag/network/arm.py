"""The Affordance Revealed Module (ARM): cross-attention of F_j with the subject and scene features."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from iag.network.layers import RowLinear, conv_bn_relu_last


class CrossAttention(nn.Module):
    """ARM's two cross-attentions: the joint feature queries the subject and the scene."""

    def __init__(self, dim: int = 512):
        super().__init__()
        self.proj_q = RowLinear(dim, dim)
        self.proj_sk = RowLinear(dim, dim)
        self.proj_sv = RowLinear(dim, dim)
        self.proj_ek = RowLinear(dim, dim)
        self.proj_ev = RowLinear(dim, dim)
        self.layernorm = nn.LayerNorm(dim)  # shared by Theta_1 and Theta_2
        self.scale = 1.0 / math.sqrt(dim)

    def forward(self, f_j: Tensor, f_s: Tensor, f_e: Tensor) -> tuple[Tensor, Tensor]:
        """``F_j [B, L, C]``, ``F_s``, ``F_e [B, 16, C]`` -> ``(Theta_1, Theta_2)``, each ``[B, L, C]``."""
        q = self.proj_q(f_j)
        attn_s = torch.softmax(q @ self.proj_sk(f_s).transpose(1, 2) * self.scale, dim=-1)
        attn_e = torch.softmax(q @ self.proj_ek(f_e).transpose(1, 2) * self.scale, dim=-1)
        theta_1 = self.layernorm(f_j + attn_s @ self.proj_sv(f_s))
        theta_2 = self.layernorm(f_j + attn_e @ self.proj_ev(f_e))
        return theta_1, theta_2


class AffordanceRevealedModule(nn.Module):
    """ARM: reveal the affordance F_alpha from F_j with the subject and scene contexts."""

    def __init__(self, dim: int = 512):
        super().__init__()
        self.cross_atten = CrossAttention(dim)
        self.fusion = nn.Sequential(nn.Conv1d(2 * dim, dim, 1), nn.BatchNorm1d(dim), nn.ReLU(inplace=True))

    def forward(self, f_j: Tensor, f_s: Tensor, f_e: Tensor) -> Tensor:
        """``F_j [B, L, C]``, ``F_s``, ``F_e [B, C, 16]`` -> ``F_alpha [B, L, C]``."""
        theta_1, theta_2 = self.cross_atten(f_j, f_s.transpose(1, 2), f_e.transpose(1, 2))
        joint = torch.cat([theta_1, theta_2], dim=2)
        if not self.training:
            return conv_bn_relu_last(self.fusion, joint)
        return self.fusion(joint.transpose(1, 2)).transpose(1, 2)
