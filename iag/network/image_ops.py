"""Image-branch operations in plain torch: RoI-Align as the published network uses it.

:func:`roi_align` has the semantics of ``torchvision.ops.roi_align`` with
``spatial_scale=1`` and ``aligned=False`` (the published IAG's call), so the
network needs torchvision only for its mobilenet_v3_small trunk: importing
torchvision costs about a second (its ``ops`` load ``torch._dynamo``), which an
explorer starting on another trunk does not pay.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["adaptive_grid", "roi_align", "roi_align_maps"]


def roi_align(features: Tensor, rois: Tensor, output_size: tuple[int, int], sampling_ratio: int = -1) -> Tensor:
    """Average bilinear samples of ``features`` over each bin of each region.

    Args:
        features: ``[B, C, H, W]``.
        rois: ``[K, 5]`` rows ``(batch index, x1, y1, x2, y2)`` in feature-map
            cells (pixel ``(i, j)``'s value sits at ``x = j, y = i``; no half-cell
            shift, torchvision's ``aligned=False``).
        output_size: ``(rows, columns)`` of bins per region.
        sampling_ratio: samples per bin along each side; ``<= 0`` takes
            ``ceil(region side / bins)`` per region, as torchvision does.

    Returns:
        ``[K, C, rows, columns]``. A region's width and height are taken as at
        least one cell. A sample more than one cell outside the map counts as 0;
        one within a cell of it is read at the border, as torchvision does.
    """
    if features.dim() != 4:
        raise ValueError(f"features: expected [B, C, H, W], got {list(features.shape)}")
    if rois.dim() != 2 or rois.shape[1] != 5:
        raise ValueError(f"rois: expected [K, 5] (batch index, x1, y1, x2, y2), got {list(rois.shape)}")
    pooled_h, pooled_w = (int(v) for v in output_size)
    _, channels, height, width = features.shape
    count = rois.shape[0]
    if count == 0:
        return features.new_zeros(0, channels, pooled_h, pooled_w)
    rois = rois.to(features.dtype)
    boxes = rois[:, 1:]
    if sampling_ratio > 0:
        grid_h = grid_w = torch.full((count,), int(sampling_ratio), dtype=torch.long, device=rois.device)
    else:
        grid_h, grid_w = adaptive_grid(boxes, (pooled_h, pooled_w))
    return roi_align_maps(features[rois[:, 0].long()], boxes, (pooled_h, pooled_w), grid_h, grid_w)


def adaptive_grid(boxes: Tensor, output_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """Samples per bin ``(rows [K], columns [K])`` of ``boxes [K, 4]`` for ``sampling_ratio <= 0``:
    ``ceil(region side / bins)``, as torchvision takes them."""
    roi_w = torch.clamp(boxes[:, 2] - boxes[:, 0], min=1.0)
    roi_h = torch.clamp(boxes[:, 3] - boxes[:, 1], min=1.0)
    grid_h = torch.ceil(roi_h / output_size[0]).long().clamp(min=1)
    grid_w = torch.ceil(roi_w / output_size[1]).long().clamp(min=1)
    return grid_h, grid_w


def roi_align_maps(maps: Tensor, boxes: Tensor, output_size: tuple[int, int], grid_h: Tensor, grid_w: Tensor) -> Tensor:
    """:func:`roi_align` of region ``k`` ``boxes[k]`` (x1, y1, x2, y2) on its own map ``maps[k]`` ``[K, C, H, W]``,
    with ``grid_h[k] x grid_w[k]`` samples per bin: several kinds of region in one pass."""
    pooled_h, pooled_w = output_size
    height, width = maps.shape[-2:]
    start_x, start_y = boxes[:, 0], boxes[:, 1]
    roi_w = torch.clamp(boxes[:, 2] - start_x, min=1.0)
    roi_h = torch.clamp(boxes[:, 3] - start_y, min=1.0)
    bin_w, bin_h = roi_w / pooled_w, roi_h / pooled_h
    most_h, most_w = int(grid_h.max()), int(grid_w.max())

    # Sample coordinates [K, pooled, most]: bin p, sample s of that bin (masked beyond the region's grid).
    def coordinates(start: Tensor, bin_size: Tensor, grid: Tensor, pooled: int, most: int) -> tuple[Tensor, Tensor]:
        p = torch.arange(pooled, device=maps.device, dtype=maps.dtype)[None, :, None]
        s = torch.arange(most, device=maps.device, dtype=maps.dtype)[None, None, :]
        g = grid.to(maps.dtype)[:, None, None]
        values = start[:, None, None] + p * bin_size[:, None, None] + (s + 0.5) * bin_size[:, None, None] / g
        valid = torch.arange(most, device=maps.device)[None, None, :] < grid[:, None, None]
        return values, valid.expand(-1, pooled, -1)

    ys, valid_y = coordinates(start_y, bin_h, grid_h, pooled_h, most_h)  # [K, ph, sh]
    xs, valid_x = coordinates(start_x, bin_w, grid_w, pooled_w, most_w)  # [K, pw, sw]
    # Bilinear sampling is separable and a bin is a sum of samples, so a region is
    # A_y @ F @ A_x^T: A_y [K, ph, H] and A_x [K, pw, W] hold each bin's summed
    # interpolation weights per row and per column of the map.
    along_y = _axis_weights(ys, valid_y, height)
    along_x = _axis_weights(xs, valid_x, width)
    # As two batched products over whole maps ([C * H, W] and [ph, H] at a time), not K * C tiny ones.
    count, channels = maps.shape[:2]
    columns = torch.bmm(maps.reshape(count, channels * height, width), along_x.transpose(1, 2))  # [K, C * H, pw]
    columns = columns.view(count, channels, height, pooled_w).transpose(1, 2).reshape(count, height, channels * pooled_w)
    total = torch.bmm(along_y, columns).view(count, pooled_h, channels, pooled_w)  # [K, ph, C, pw]
    samples = (grid_h * grid_w).clamp(min=1).to(maps.dtype)[:, None, None, None]
    return (total / samples).transpose(1, 2).contiguous()  # [K, C, ph, pw]


def _axis_weights(coords: Tensor, valid: Tensor, size: int) -> Tensor:
    """``[K, P, size]``: for each bin, the bilinear weights of its samples on each cell of one axis, summed."""
    low, high, frac, inside = _bilinear_axis(coords, size)
    keep = (inside & valid).to(coords.dtype)
    weights = ((1.0 - frac) * keep)[..., None] * F.one_hot(low, size).to(coords.dtype)
    weights = weights + (frac * keep)[..., None] * F.one_hot(high, size).to(coords.dtype)
    return weights.sum(dim=2)


def _bilinear_axis(coords: Tensor, size: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Low and high cells, the fraction towards high, and whether a sample counts, along one axis."""
    inside = (coords >= -1.0) & (coords <= size)
    c = torch.clamp(coords, min=0.0)
    low = torch.floor(c).long()
    at_edge = low >= size - 1
    low = torch.where(at_edge, torch.full_like(low, size - 1), low)
    high = torch.where(at_edge, low, low + 1)
    c = torch.where(at_edge, low.to(c.dtype), c)
    return low, high, c - low.to(c.dtype), inside
