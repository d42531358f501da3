"""MixStyle: feature statistics blended between a batch's images, in training only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iag.errors import InputError
from iag.network.image_encoder import ImageEncoder
from iag.train.mixstyle import MIX_ALPHA, MIX_STYLE_AFTER, MixStyle, attach_mix_style
from iag.train import TrainConfig


def test_mixstyle_blends_each_images_statistics_with_anothers():
    """Against numpy: the same draws (the coin, Beta, the permutation) give each image the blended mean and
    standard deviation per channel, and the normalised content is kept."""
    x = torch.randn(5, 4, 6, 7, dtype=torch.float64) * torch.rand(5, 4, 1, 1, dtype=torch.float64) * 3 + 2
    torch.manual_seed(7)
    out = MixStyle(1.0)(x).numpy()
    torch.manual_seed(7)
    torch.rand(())
    lam = torch.distributions.Beta(MIX_ALPHA, MIX_ALPHA).sample((5, 1, 1, 1)).double().numpy()
    perm = torch.randperm(5).numpy()
    xs = x.numpy()
    mu = xs.mean(axis=(2, 3), keepdims=True)
    sd = np.sqrt(xs.var(axis=(2, 3), keepdims=True) + 1e-6)
    mu_mix, sd_mix = lam * mu + (1 - lam) * mu[perm], lam * sd + (1 - lam) * sd[perm]
    np.testing.assert_allclose(out.mean(axis=(2, 3), keepdims=True), mu_mix, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.sqrt(out.var(axis=(2, 3), keepdims=True)), sd_mix * np.sqrt(xs.var(axis=(2, 3), keepdims=True)) / sd, rtol=1e-6)
    np.testing.assert_allclose((out - mu_mix) / sd_mix, (xs - mu) / sd, rtol=1e-6, atol=1e-9)
    assert not np.allclose(out, xs)


def test_mixstyle_leaves_a_batch_alone_when_off_or_alone():
    x = torch.randn(3, 2, 4, 4)
    assert MixStyle(0.0)(x) is x
    one = x[:1]
    assert MixStyle(1.0)(one) is one
    torch.manual_seed(0)
    hits = sum(not torch.equal(MixStyle(0.3)(x), x) for _ in range(400))
    assert 80 < hits < 160  # about 0.3 of the calls mix
    with pytest.raises(ValueError, match="p 1.5"):
        MixStyle(1.5)


@pytest.mark.parametrize("backbone", ["efficientnet_lite0", "resnet18", "mobilenet_v3_small"])
def test_the_encoder_mixes_after_its_first_three_stages_in_training_only(backbone):
    torch.manual_seed(0)
    encoder = ImageEncoder(backbone, dim=64)
    encoder.freeze_trunk(True)
    img = torch.randn(4, 3, 224, 224)
    keys = set(encoder.state_dict())
    encoder.eval()
    with torch.no_grad():
        plain = encoder(img)
    handles = attach_mix_style(encoder, MixStyle(1.0))
    assert set(encoder.state_dict()) == keys  # no weight, no key
    with torch.no_grad():
        assert torch.equal(encoder(img), plain)  # evaluation never mixes
    # The stages named mix: the first three resolution stages of the trunk, by their channel counts.
    stages = encoder.trunk_stages()
    widths = []
    y = img
    with torch.no_grad():
        for index, stage in enumerate(stages):
            y = stage(y)
            if index in MIX_STYLE_AFTER[backbone]:
                widths.append(y.shape[1])
    assert widths == {"efficientnet_lite0": [16, 24, 40], "resnet18": [64, 128, 256], "mobilenet_v3_small": [16, 24, 40]}[backbone]
    encoder.train()
    calls = []

    class Recording(MixStyle):
        def forward(self, t):
            calls.append(t.shape[1])
            return super().forward(t)

    with torch.no_grad():
        for handle in handles:
            handle.remove()
        unmixed = encoder._trunk(img)
        handles = attach_mix_style(encoder, Recording(1.0))
        mixed = encoder._trunk(img)
    assert calls == widths
    assert (mixed - unmixed).abs().max() > 1e-2 * unmixed.abs().max()
    for handle in handles:
        handle.remove()
    with torch.no_grad():
        assert torch.equal(encoder._trunk(img), unmixed)  # taken off, the trunk is as before


def test_mixing_off_in_training_equals_the_trunk_as_before():
    """The stage-by-stage path with a mixer that never mixes gives the trunk's usual training output, gradients too."""
    torch.manual_seed(1)
    encoder = ImageEncoder("efficientnet_lite0", dim=32)
    encoder.freeze_trunk(False, trainable_stages=4)
    encoder.train()
    img = torch.randn(2, 3, 224, 224)
    reference = encoder(img)
    reference.square().sum().backward()
    grads = {n: p.grad.clone() for n, p in encoder.named_parameters() if p.grad is not None}
    encoder.zero_grad(set_to_none=True)
    never = MixStyle(1.0)
    never.p = 0.0  # the mixing path, never mixing
    attach_mix_style(encoder, never)
    out = encoder(img)
    out.square().sum().backward()
    assert torch.allclose(out, reference, atol=1e-5)
    assert grads.keys() == {n for n, p in encoder.named_parameters() if p.grad is not None}
    assert all(not n.startswith("model._blocks.0.") for n in grads)  # the frozen stages still get none
    for name, grad in grads.items():
        assert torch.allclose(dict(encoder.named_parameters())[name].grad, grad, rtol=1e-4, atol=1e-6), name


def test_mix_style_is_a_checked_training_setting():
    with pytest.raises(InputError, match="mix_style: 2.0, expected a probability"):
        TrainConfig(data="D", out="O", mix_style=2.0).validate()
    assert TrainConfig().mix_style == 0.0
