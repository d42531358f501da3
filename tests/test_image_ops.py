"""iag.network.image_ops.roi_align against torchvision.ops.roi_align (the published network's op), values and gradients."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
import torchvision

from iag.network.image_ops import adaptive_grid, roi_align, roi_align_maps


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
    code = "import sys, iag.network.model; assert 'torchvision' not in sys.modules, sorted(m for m in sys.modules if 'vision' in m)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_regions_on_their_own_maps_with_their_own_sample_counts_equal_separate_calls():
    """roi_align_maps (object, subject and scene regions in one pass) against torchvision, region by region."""
    g = torch.Generator().manual_seed(7)
    maps = torch.randn(4, 8, 7, 7, generator=g, dtype=torch.float64)
    boxes = torch.tensor([[0.3, 1.0, 5.5, 6.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 6.0, 6.0], [0.0, 0.5, 10.0, 6.5]], dtype=torch.float64)
    adaptive_h, adaptive_w = adaptive_grid(boxes, (4, 4))
    assert adaptive_h[2:].tolist() == [2, 2] and adaptive_w[2:].tolist() == [2, 3]  # ceil(side / 4)
    grid_h = torch.cat([torch.tensor([4, 4]), adaptive_h[2:]])
    grid_w = torch.cat([torch.tensor([4, 4]), adaptive_w[2:]])
    got = roi_align_maps(maps, boxes, (4, 4), grid_h, grid_w)
    for k in range(4):
        rois = torch.cat([torch.zeros(1, 1, dtype=torch.float64), boxes[k : k + 1]], dim=1)
        ratio = 4 if k < 2 else -1
        expected = torchvision.ops.roi_align(maps[k : k + 1], rois, (4, 4), 1.0, ratio, False)
        torch.testing.assert_close(got[k], expected[0], rtol=1e-12, atol=1e-12)
