"""iag.image_ops.roi_align against torchvision.ops.roi_align (the published network's op), values and gradients."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
import torchvision

from iag.image_ops import roi_align


def _regions(generator: torch.Generator, count: int, batch: int, dtype=torch.float64) -> torch.Tensor:
    """Regions inside, across and outside a 7x7 map, tiny ones (below one cell) included."""
    x1 = torch.rand(count, generator=generator, dtype=dtype) * 9 - 1.5
    y1 = torch.rand(count, generator=generator, dtype=dtype) * 9 - 1.5
    x2 = x1 + torch.rand(count, generator=generator, dtype=dtype) * 6
    y2 = y1 + torch.rand(count, generator=generator, dtype=dtype) * 6
    index = torch.randint(0, batch, (count,), generator=generator).to(dtype)
    return torch.stack([index, x1, y1, x2, y2], dim=1)


@pytest.mark.parametrize("sampling_ratio", [4, 2, -1])
def test_values_and_gradients_equal_torchvision(sampling_ratio):
    generator = torch.Generator().manual_seed(sampling_ratio + 10)
    worst_value = worst_grad = 0.0
    for _ in range(60):
        features = torch.randn(3, 5, 7, 7, generator=generator, dtype=torch.float64, requires_grad=True)
        rois = _regions(generator, 8, 3)
        ours = roi_align(features, rois, (4, 4), sampling_ratio)
        theirs = torchvision.ops.roi_align(features, rois, output_size=(4, 4), sampling_ratio=sampling_ratio)
        worst_value = max(worst_value, float((ours - theirs).detach().abs().max()))
        weights = torch.randn(ours.shape, generator=generator, dtype=torch.float64)
        (g_ours,) = torch.autograd.grad((ours * weights).sum(), features)
        (g_theirs,) = torch.autograd.grad((theirs * weights).sum(), features)
        worst_grad = max(worst_grad, float((g_ours - g_theirs).abs().max()))
    assert worst_value < 1e-12 and worst_grad < 1e-12


def test_float32_the_networks_call_and_no_regions():
    generator = torch.Generator().manual_seed(0)
    features = torch.randn(2, 16, 7, 7, generator=generator)
    rois = _regions(generator, 5, 2, dtype=torch.float32)
    for ratio in (4, -1):
        torch.testing.assert_close(roi_align(features, rois, (4, 4), ratio),
                                   torchvision.ops.roi_align(features, rois, output_size=(4, 4), sampling_ratio=ratio),
                                   atol=1e-6, rtol=1e-5)
    assert roi_align(features, rois[:0], (4, 4)).shape == (0, 16, 4, 4)
    with pytest.raises(ValueError, match="rois"):
        roi_align(features, rois[:, :4], (4, 4))


def test_the_network_module_does_not_import_torchvision():
    code = "import sys, iag.model; assert 'torchvision' not in sys.modules, sorted(m for m in sys.modules if 'vision' in m)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
