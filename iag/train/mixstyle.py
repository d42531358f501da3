"""Feature-statistics mixing (MixStyle): a training-time augmentation against a change of image domain.

The per-channel mean and standard deviation of an early feature map carry much of an image's
style (colour cast, contrast, grain) and little of what it shows. :class:`MixStyle` replaces
them, image by image, with a random blend of its own and another image's of the same batch
(Zhou et al., "Domain Generalization with MixStyle", ICLR 2021). What comes after learns
features that do not hang on the look of the images it trains on, here renders, for the
photographs it meets later. :func:`attach_mix_style` hooks it onto an
:class:`~iag.network.image_encoder.ImageEncoder` after the first three stages of its trunk, applied in
training only; evaluation and inference never see it.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from iag.network.image_encoder import ImageEncoder

__all__ = ["MixStyle", "MIX_ALPHA", "MIX_STYLE_AFTER", "attach_mix_style"]

MIX_ALPHA = 0.1  # Beta(a, a) of the blend: most draws near 0 or 1, a mix more than a swap
_EPS = 1e-6
# Indices into ImageEncoder.trunk_stages() after which MixStyle mixes: the ends of the trunk's first three
# resolution stages (resnet18: layer1-3; mobilenet_v3_small: its 16-, 24- and 40-channel blocks;
# efficientnet_lite0: its 16-, 24- and 40-channel stages), where the statistics are still mostly style.
MIX_STYLE_AFTER = {"resnet18": (2, 4, 6), "mobilenet_v3_small": (1, 3, 6), "efficientnet_lite0": (1, 3, 5)}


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


def attach_mix_style(encoder: ImageEncoder, mix: MixStyle) -> list[RemovableHandle]:
    """Mix feature statistics with ``mix`` after each of ``encoder``'s trunk stages in :data:`MIX_STYLE_AFTER`,
    while the encoder trains (forward hooks: no weight, no state-dict key; the encoder then runs its stages one
    by one in training). Returns the hooks' handles (``handle.remove()`` takes one off)."""
    def mix_in_training(module: nn.Module, args: tuple, output: Tensor) -> Tensor | None:
        return mix(output) if encoder.training else None

    stages = encoder.trunk_stages()
    return [stages[index].register_forward_hook(mix_in_training) for index in MIX_STYLE_AFTER[encoder.backbone]]
