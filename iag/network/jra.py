"""Joint Region Alignment (JRA): self-attention over the point and image region tokens together."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from iag.network.layers import RowLinear, conv_bn_relu_last


class SelfAttention(nn.Module):
    """Multi-head self-attention as published: scores over sqrt(dim), no output projection, post-LN."""

    def __init__(self, dim: int, heads: int = 4):
        super().__init__()
        self.heads = heads
        self.query = RowLinear(dim, dim)
        self.key = RowLinear(dim, dim)
        self.value = RowLinear(dim, dim)
        self.ln = nn.LayerNorm(dim)
        self.scale = 1.0 / math.sqrt(dim)  # the full width, not the head width

    def forward(self, x: Tensor) -> Tensor:
        """``x [B, L, C]`` -> ``[B, L, C]``."""
        batch, length, dim = x.shape

        def split(t: Tensor) -> Tensor:
            return t.view(batch, length, self.heads, dim // self.heads).transpose(1, 2)

        q, k, v = split(self.query(x)), split(self.key(x)), split(self.value(x))
        attn = torch.softmax(q @ k.transpose(-1, -2) * self.scale, dim=-1)
        out = (attn @ v).transpose(1, 2).reshape(batch, length, dim)
        return self.ln(out + x)


class JointRegionAlignment(nn.Module):
    """JRA: align point and image regions through their cross-similarity phi."""

    def __init__(self, dim: int = 512, heads: int = 4):
        super().__init__()
        self.to_common = nn.Sequential(
            nn.Conv1d(dim, 2 * dim, 1), nn.BatchNorm1d(2 * dim), nn.ReLU(inplace=True),
            nn.Conv1d(2 * dim, dim, 1), nn.BatchNorm1d(dim), nn.ReLU(inplace=True),
        )
        self.i_atten = SelfAttention(dim, heads)
        self.p_atten = SelfAttention(dim, heads)
        self.joint_atten = SelfAttention(dim, heads)
        self.scale = 1.0 / math.sqrt(dim)

    def common_points(self, f_p: Tensor) -> Tensor:
        """Eval mode: ``to_common(F_p)`` channels last ``[B, 64, C]``, to pass to :meth:`forward` as ``p_common``."""
        return conv_bn_relu_last(self.to_common, f_p.transpose(1, 2))

    def forward(self, f_p: Tensor, f_i: Tensor, p_common: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``F_p [B, C, 64]``, ``F_i [B, C, 16]`` -> ``(F_j [B, 80, C], phi [B, 64, 16])``.

        ``p_common``: :meth:`common_points` of ``f_p`` made beforehand (eval mode only), not recomputed.
        """
        if self.training:
            p = self.to_common(f_p)  # two calls: each has its own batch statistics
            i = self.to_common(f_i)
        elif p_common is not None:
            p = p_common.transpose(1, 2)
            i = conv_bn_relu_last(self.to_common, f_i.transpose(1, 2)).transpose(1, 2)
        elif f_p.shape[0] == f_i.shape[0]:
            both = conv_bn_relu_last(self.to_common, torch.cat([f_p, f_i], dim=2).transpose(1, 2)).transpose(1, 2)
            p, i = both[:, :, : f_p.shape[2]], both[:, :, f_p.shape[2]:]
        else:  # one side is a batch of 1 broadcast against the other: each once
            p = conv_bn_relu_last(self.to_common, f_p.transpose(1, 2)).transpose(1, 2)
            i = conv_bn_relu_last(self.to_common, f_i.transpose(1, 2)).transpose(1, 2)
        phi = p.transpose(1, 2) @ i * self.scale  # [B, 64, 16]
        phi_p = torch.softmax(phi, dim=1)  # over the point regions
        phi_i = torch.softmax(phi, dim=2)  # over the image regions
        i_enh = p @ phi_p  # [B, C, 16]
        p_enh = i @ phi_i.transpose(1, 2)  # [B, C, 64]
        i_ = self.i_atten(i_enh.transpose(1, 2))
        p_ = self.p_atten(p_enh.transpose(1, 2))
        return self.joint_atten(torch.cat([p_, i_], dim=1)), phi
