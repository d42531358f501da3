"""Feature-statistics mixing (MixStyle): a training-time augmentation against a change of image domain.

The per-channel mean and standard deviation of an early feature map carry much of an image's
style (colour cast, contrast, grain) and little of what it shows. :class:`MixStyle` replaces
them, image by image, with a random blend of its own and another image's of the same batch
(Zhou et al., "Domain Generalization with MixStyle", ICLR 2021). What comes after learns
features that do not hang on the look of the images it trains on, here renders, for the
photographs it meets later. :class:`~iag.modules.ImageEncoder` applies it after the first three
stages of its trunk, in training only; evaluation and inference never see it.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["MixStyle", "MIX_ALPHA"]

MIX_ALPHA = 0.1  # Beta(a, a) of the blend: most draws near 0 or 1, a mix more than a swap
_EPS = 1e-6


class MixStyle(nn.Module):
    """With probability ``p`` per call, blend each image's feature statistics with another image's.

    ``x [B, C, H, W]`` -> the same shape: ``(x - mu) / sigma * sigma_mix + mu_mix``, where
    ``mu, sigma`` are each image's per-channel statistics over ``H, W`` and
    ``mu_mix = lam * mu + (1 - lam) * mu[perm]`` (likewise ``sigma_mix``), with ``perm`` a random
    permutation of the batch and ``lam ~ Beta(alpha, alpha)`` per image. The statistics are
    treated as constants: no gradient flows through them. A batch of one is returned as it is.
    It has no parameters, so a model carrying it saves the same state dict.
    """

    def __init__(self, p: float, alpha: float = MIX_ALPHA):
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"MixStyle: p {p!r}, expected a probability in [0, 1]")
        if not alpha > 0:
            raise ValueError(f"MixStyle: alpha {alpha!r}, expected a positive number")
        self.p = float(p)
        self.alpha = float(alpha)

    def forward(self, x: Tensor) -> Tensor:
        batch = x.shape[0]
        if batch < 2 or self.p == 0 or float(torch.rand(())) >= self.p:
            return x
        mu = x.mean(dim=(2, 3), keepdim=True).detach()
        sigma = (x.var(dim=(2, 3), keepdim=True, unbiased=False) + _EPS).sqrt().detach()
        lam = torch.distributions.Beta(self.alpha, self.alpha).sample((batch, 1, 1, 1)).to(device=x.device, dtype=x.dtype)
        perm = torch.randperm(batch, device=x.device)
        mu_mix = lam * mu + (1 - lam) * mu[perm]
        sigma_mix = lam * sigma + (1 - lam) * sigma[perm]
        return (x - mu) / sigma * sigma_mix + mu_mix

    def extra_repr(self) -> str:
        return f"p={self.p}, alpha={self.alpha}"
