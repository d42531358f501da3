"""Image-branch operations in plain torch: RoI-Align as the published network uses it.

:func:`roi_align` has the semantics of ``torchvision.ops.roi_align`` with
``spatial_scale=1`` and ``aligned=False`` (the published IAG's call), so the
network needs torchvision only for its torchvision trunks: importing
torchvision costs about a second (its ``ops`` load ``torch._dynamo``), which an
explorer starting on another trunk does not pay.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["roi_align"]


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
    batch_index = rois[:, 0].long()
    start_x, start_y = rois[:, 1], rois[:, 2]
    roi_w = torch.clamp(rois[:, 3] - start_x, min=1.0)
    roi_h = torch.clamp(rois[:, 4] - start_y, min=1.0)
    bin_w, bin_h = roi_w / pooled_w, roi_h / pooled_h
    if sampling_ratio > 0:
        grid_h = torch.full((count,), sampling_ratio, dtype=torch.long, device=rois.device)
        grid_w = grid_h
        most_h = most_w = int(sampling_ratio)
    else:
        grid_h = torch.ceil(roi_h / pooled_h).long().clamp(min=1)
        grid_w = torch.ceil(roi_w / pooled_w).long().clamp(min=1)
        most_h, most_w = int(grid_h.max()), int(grid_w.max())

    # Sample coordinates [K, pooled, most]: bin p, sample s of that bin (masked beyond the region's grid).
    def coordinates(start: Tensor, bin_size: Tensor, grid: Tensor, pooled: int, most: int) -> tuple[Tensor, Tensor]:
        p = torch.arange(pooled, device=rois.device, dtype=features.dtype)[None, :, None]
        s = torch.arange(most, device=rois.device, dtype=features.dtype)[None, None, :]
        g = grid.to(features.dtype)[:, None, None]
        values = start[:, None, None] + p * bin_size[:, None, None] + (s + 0.5) * bin_size[:, None, None] / g
        valid = torch.arange(most, device=rois.device)[None, None, :] < grid[:, None, None]
        return values, valid.expand(-1, pooled, -1)

    ys, valid_y = coordinates(start_y, bin_h, grid_h, pooled_h, most_h)  # [K, ph, sh]
    xs, valid_x = coordinates(start_x, bin_w, grid_w, pooled_w, most_w)  # [K, pw, sw]
    y_low, y_high, ly, inside_y = _bilinear_axis(ys, height)
    x_low, x_high, lx, inside_x = _bilinear_axis(xs, width)

    # Gather the four neighbours of every (y, x) sample: [K, C, ph, sh, pw, sw].
    maps = features[batch_index]  # [K, C, H, W]
    flat = maps.reshape(count, channels, height * width)

    def corner(rows: Tensor, cols: Tensor) -> Tensor:
        index = rows[:, :, :, None, None] * width + cols[:, None, None, :, :]  # [K, ph, sh, pw, sw]
        picked = torch.gather(flat, 2, index.reshape(count, 1, -1).expand(-1, channels, -1))
        return picked.reshape(count, channels, *index.shape[1:])

    hy, hx = 1.0 - ly, 1.0 - lx
    wy = lambda a: a[:, None, :, :, None, None]  # noqa: E731 - [K, ph, sh] -> broadcast over C, pw, sw
    wx = lambda a: a[:, None, None, None, :, :]  # noqa: E731
    value = (
        corner(y_low, x_low) * wy(hy) * wx(hx) + corner(y_low, x_high) * wy(hy) * wx(lx)
        + corner(y_high, x_low) * wy(ly) * wx(hx) + corner(y_high, x_high) * wy(ly) * wx(lx)
    )
    keep = (wy(inside_y & valid_y) & wx(inside_x & valid_x)).to(features.dtype)
    total = (value * keep).sum(dim=(3, 5))  # [K, C, ph, pw]
    samples = (grid_h * grid_w).clamp(min=1).to(features.dtype)[:, None, None, None]
    return total / samples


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
