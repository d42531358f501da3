"""PointNet++ point operations, vectorised for CPU and CUDA.

Three small pure functions with the semantics of the published IAG network:

- :func:`farthest_point_sample` picks centres, starting from point index 0.
- :func:`ball_query` finds the *first K indices* within a radius (not the
  K nearest).
- :func:`three_nn_interpolate` spreads coarse features to fine points.

Squared distances are always ``dx*dx + dy*dy + dz*dz`` evaluated in the input
dtype, never through ``|a|^2 + |b|^2 - 2ab``: the latter's rounding can move a
point across a ball's boundary and change which neighbours are grouped.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.autograd.function import once_differentiable

__all__ = [
    "farthest_point_sample",
    "ball_query",
    "three_nn_interpolate",
    "three_nn",
    "k_nearest",
    "KNearest",
    "gather_points",
    "weighted_rows",
    "square_distance",
    "NearestNeighbours",
]


def _check_xyz(name: str, value: Tensor, batch: int | None = None) -> None:
    if not isinstance(value, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    if value.dim() != 3 or value.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape [B, N, 3], got {list(value.shape)}")
    if not value.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got {value.dtype}")
    if batch is not None and value.shape[0] != batch:
        raise ValueError(f"{name}: batch size {value.shape[0]} differs from {batch}")


def square_distance(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise squared distances ``[B, S, N]`` between ``a [B, S, 3]`` and ``b [B, N, 3]``.

    Computed coordinate by coordinate, so each entry is exactly
    ``dx*dx + dy*dy + dz*dz`` in the input dtype. Where no gradient is wanted the
    same operations run in place (two ``[B, S, N]`` tensors instead of six).
    """
    if torch.is_grad_enabled() and (a.requires_grad or b.requires_grad):
        d = a[:, :, None, 0] - b[:, None, :, 0]
        out = d * d
        d = a[:, :, None, 1] - b[:, None, :, 1]
        out += d * d
        d = a[:, :, None, 2] - b[:, None, :, 2]
        out += d * d
        return out
    out = a[:, :, None, 0] - b[:, None, :, 0]
    out.mul_(out)
    d = a[:, :, None, 1] - b[:, None, :, 1]
    out.add_(d.mul_(d))
    torch.sub(a[:, :, None, 2], b[:, None, :, 2], out=d)
    out.add_(d.mul_(d))
    return out


def farthest_point_sample(xyz: Tensor, n: int) -> Tensor:
    """Indices ``[B, n]`` (int64) of ``n`` centres chosen by farthest point sampling.

    Args:
        xyz: ``[B, N, 3]`` points.
        n: number of centres, ``1 <= n <= N``.

    The first centre is point 0. Each next centre is the point whose squared
    distance to the chosen set is largest, the lowest index on ties. Repeated
    points are never chosen twice while any point is farther than zero; once
    all remaining distances are zero the lowest such index repeats.
    """
    _check_xyz("xyz", xyz)
    batch, num, _ = xyz.shape
    if not isinstance(n, int) or n < 1 or n > num:
        raise ValueError(f"n: expected an int in [1, {num}], got {n!r}")
    if xyz.device.type == "cpu" and xyz.dtype in (torch.float32, torch.float64):
        # The loop is ~10 small ops per centre: numpy's per-op cost is a fraction of torch's.
        return torch.from_numpy(_farthest_point_sample_numpy(xyz.detach().numpy(), n))
    return _farthest_point_sample_torch(xyz, n)


def _farthest_point_sample_torch(xyz: Tensor, n: int) -> Tensor:
    """:func:`farthest_point_sample` in torch ops (CUDA and other dtypes)."""
    batch, num, _ = xyz.shape
    out = torch.zeros(batch, n, dtype=torch.long, device=xyz.device)
    rows = torch.arange(batch, device=xyz.device)
    x, y, z = xyz.unbind(-1)
    dist = torch.full((batch, num), float("inf"), dtype=xyz.dtype, device=xyz.device)
    current = torch.zeros(batch, dtype=torch.long, device=xyz.device)
    for i in range(n):
        out[:, i] = current
        if i == n - 1:
            break
        cx = x[rows, current, None]
        cy = y[rows, current, None]
        cz = z[rows, current, None]
        dx = x - cx
        d = dx * dx
        dy = y - cy
        d += dy * dy
        dz = z - cz
        d += dz * dz
        torch.minimum(dist, d, out=dist)
        # argmax returns the first maximal index: ties resolve to the lowest index.
        current = torch.argmax(dist, dim=1)
    return out


def _farthest_point_sample_numpy(xyz: np.ndarray, n: int) -> np.ndarray:
    """:func:`farthest_point_sample` on a numpy ``[B, N, 3]`` array, same arithmetic.

    Six array operations per centre: the coordinates as ``[B, 3, N]`` rows, so one
    subtraction and one square cover x, y and z, added as ``(dx*dx + dy*dy) + dz*dz``
    like the torch version.
    """
    batch, num, _ = xyz.shape
    if batch == 1:
        return _farthest_point_sample_one(xyz[0], n)[None]
    out = np.zeros((batch, n), dtype=np.int64)
    rows = np.arange(batch)
    coords = np.ascontiguousarray(xyz.transpose(0, 2, 1))  # [B, 3, N]
    dist = np.full((batch, num), np.inf, dtype=xyz.dtype)
    t = np.empty_like(coords)
    d = np.empty_like(dist)
    current = np.zeros(batch, dtype=np.int64)
    for i in range(n):
        out[:, i] = current
        if i == n - 1:
            break
        np.subtract(coords, coords[rows, :, current][:, :, None], out=t)
        np.multiply(t, t, out=t)
        np.add(t[:, 0], t[:, 1], out=d)
        np.add(d, t[:, 2], out=d)
        np.minimum(dist, d, out=dist)
        current = np.argmax(dist, axis=1)  # first maximal index on ties
    return out


def _farthest_point_sample_one(xyz: np.ndarray, n: int) -> np.ndarray:
    """:func:`_farthest_point_sample_numpy` of one cloud ``[N, 3]``: the same arithmetic with plain slices
    for the current centre, not an index array (a third faster: the loop is all per-call overhead)."""
    coords = np.ascontiguousarray(xyz.T)  # [3, N]
    dist = np.full(xyz.shape[0], np.inf, dtype=xyz.dtype)
    t = np.empty_like(coords)
    d = np.empty_like(dist)
    out = np.zeros(n, dtype=np.int64)
    current = 0
    for i in range(n):
        out[i] = current
        if i == n - 1:
            break
        np.subtract(coords, coords[:, current : current + 1], out=t)
        np.multiply(t, t, out=t)
        np.add(t[0], t[1], out=d)
        np.add(d, t[2], out=d)
        np.minimum(dist, d, out=dist)
        current = int(dist.argmax())  # first maximal index on ties
    return out


def ball_query(
    xyz: Tensor,
    centres: Tensor,
    radius: float,
    k: int,
    *,
    sq_dist: Tensor | None = None,
) -> Tensor:
    """Indices ``[B, S, k]`` (int64) of up to ``k`` points within ``radius`` of each centre.

    Args:
        xyz: ``[B, N, 3]`` points.
        centres: ``[B, S, 3]`` query centres.
        radius: ball radius, a point qualifies when its squared distance is
            ``<= radius * radius``.
        k: neighbours per centre.
        sq_dist: optional precomputed ``square_distance(centres, xyz)``
            ``[B, S, N]``, so several radii share one distance matrix.

    The neighbours are the *first k qualifying indices in ascending index
    order*, not the k nearest. When fewer than k qualify, the remaining slots
    repeat the first qualifying index; a centre with no point in its ball
    (only possible when centres are not points of ``xyz``) gets index 0.
    """
    _check_xyz("xyz", xyz)
    _check_xyz("centres", centres, xyz.shape[0])
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"k: expected a positive int, got {k!r}")
    if not radius >= 0:
        raise ValueError(f"radius: expected a non-negative number, got {radius!r}")
    if sq_dist is None:
        sq_dist = square_distance(centres, xyz)
    inside = sq_dist <= radius * radius
    # counts[..., n]: qualifying points among 0..n; non-decreasing along n. The j-th
    # qualifying index is the first n where the count reaches j: a binary search
    # per (centre, j) instead of a pass over all pairs per slot.
    # int16 where the counts fit: the running sum takes half the time of int32's.
    count_type = torch.int16 if max(xyz.shape[1], k) < 1 << 15 else torch.int32
    counts = torch.cumsum(inside, dim=-1, dtype=count_type)
    wanted = torch.arange(1, k + 1, dtype=count_type, device=xyz.device).expand(*counts.shape[:-1], k).contiguous()
    index = torch.searchsorted(counts, wanted)
    total = counts[..., -1:]
    first = torch.where(total > 0, index[..., :1], torch.zeros_like(index[..., :1]))
    return torch.where(wanted <= total, index, first)


class NearestNeighbours(NamedTuple):
    """The 3 nearest coarse points of each fine point."""

    index: Tensor  # [B, N, 3] int64, ascending distance, lower index first on ties
    weight: Tensor  # [B, N, 3] inverse squared distance weights, summing to 1


class KNearest(NamedTuple):
    """The result of :func:`k_nearest`: which points, and how far (squared)."""

    index: Tensor  # [B, M, k] int64 into the searched points, nearest first
    square_distance: Tensor  # [B, M, k] dx*dx + dy*dy + dz*dz in the input dtype


def k_nearest(query: Tensor, points: Tensor, k: int, *, chunk: int | None = None) -> KNearest:
    """The ``k`` nearest of ``points [B, S, 3]`` to each of ``query [B, M, 3]``: the one neighbour search.

    Exact squared distances (see :func:`square_distance`), nearest first; ties
    in distance are broken by the lower index. When ``S < k`` all ``S``
    points are returned. ``chunk`` bounds how many query points are compared
    at once (memory ``chunk * S`` distances); it never changes the result.
    The network's feature propagation (:func:`three_nn`), the spreading of a
    heatmap to a file's points and the renders' normals all search through here.
    """
    _check_xyz("query", query)
    _check_xyz("points", points, query.shape[0])
    if k < 1:
        raise ValueError(f"k: expected a positive int, got {k}")
    if chunk is not None and chunk < 1:
        raise ValueError(f"chunk: expected a positive int or None, got {chunk}")
    if chunk is not None and query.shape[1] > chunk:
        parts = [k_nearest(query[:, start : start + chunk], points, k) for start in range(0, query.shape[1], chunk)]
        return KNearest(torch.cat([p.index for p in parts], dim=1), torch.cat([p.square_distance for p in parts], dim=1))
    if query.shape[0] > 1 and query.shape[1] * points.shape[1] > 1 << 18:
        # One sample at a time keeps the [M, S] temporaries small and in cache.
        parts = [k_nearest(query[b : b + 1], points[b : b + 1], k) for b in range(query.shape[0])]
        return KNearest(torch.cat([p.index for p in parts]), torch.cat([p.square_distance for p in parts]))
    d2 = square_distance(query, points)
    k = min(k, points.shape[1])
    if d2.dtype == torch.float32:
        # Non-negative floats order like their bit patterns, so (bits << 32 | index)
        # is one int64 key per pair that orders by distance, then by index.
        key = d2.view(torch.int32).to(torch.int64)
        key.bitwise_left_shift_(32).bitwise_or_(torch.arange(d2.shape[-1], device=d2.device))
        nn_index = torch.topk(key, k, dim=-1, largest=False, sorted=True).values & 0xFFFFFFFF
    else:
        nn_index = torch.sort(d2, dim=-1, stable=True).indices[..., :k]
    return KNearest(nn_index, torch.gather(d2, -1, nn_index))


def three_nn(xyz_fine: Tensor, xyz_coarse: Tensor) -> NearestNeighbours:
    """The 3 nearest points of ``xyz_coarse [B, S, 3]`` for each of ``xyz_fine [B, N, 3]``.

    Weights are ``1 / (d2 + 1e-8)`` normalised to sum 1. Ties in distance are
    broken by the lower coarse index. When ``S < 3`` all S points are used.
    """
    _check_xyz("xyz_fine", xyz_fine)
    _check_xyz("xyz_coarse", xyz_coarse, xyz_fine.shape[0])
    nn_index, nn_d2 = k_nearest(xyz_fine, xyz_coarse, 3)
    weight = 1.0 / (nn_d2 + 1e-8)
    weight = weight / weight.sum(dim=-1, keepdim=True)
    return NearestNeighbours(nn_index, weight)


def three_nn_interpolate(
    xyz_fine: Tensor,
    xyz_coarse: Tensor,
    features: Tensor,
    *,
    neighbours: NearestNeighbours | None = None,
) -> Tensor:
    """Interpolate ``features [B, C, S]`` at ``xyz_coarse`` onto ``xyz_fine``: ``[B, C, N]``.

    Inverse-squared-distance weighting over the 3 nearest coarse points (see
    :func:`three_nn`). ``neighbours`` may be passed when already computed.
    """
    if neighbours is None:
        neighbours = three_nn(xyz_fine, xyz_coarse)
    if features.dim() != 3 or features.shape[0] != xyz_coarse.shape[0] or features.shape[2] != xyz_coarse.shape[1]:
        raise ValueError(
            f"features: expected shape [B, C, {xyz_coarse.shape[1]}] with B={xyz_coarse.shape[0]}, "
            f"got {list(features.shape)}"
        )
    return weighted_rows(features.transpose(1, 2), neighbours.index, neighbours.weight).transpose(1, 2)


def weighted_rows(values: Tensor, index: Tensor, weight: Tensor) -> Tensor:
    """``out[b, n] = sum_j weight[b, n, j] * values[b, index[b, n, j]]``: ``[B, N, C]``.

    ``values [B, S, C]``, ``index`` and ``weight [B, N, J]``. One fused
    weighted-bag sum (``embedding_bag``): no ``[B, N, J, C]`` tensor is built,
    in the forward pass or the backward.
    """
    batch, num, channels = values.shape
    offset = (torch.arange(batch, device=values.device) * num).view(batch, 1, 1)
    rows = (index + offset).reshape(-1, index.shape[-1])
    flat = values.reshape(batch * num, channels)
    weight = weight.reshape(rows.shape).to(values.dtype)
    if torch.is_grad_enabled() and values.requires_grad and not weight.requires_grad:
        out = _WeightedRows.apply(flat, rows, weight)
    else:
        out = F.embedding_bag(rows, flat, mode="sum", per_sample_weights=weight)
    return out.view(*index.shape[:-1], channels)


class _WeightedRows(torch.autograd.Function):
    """:func:`weighted_rows` over flat rows, whose gradient is a weighted-bag sum too.

    ``embedding_bag``'s own backward for per-sample weights accumulates row by row
    after a sort (the decoder's largest, 8192 -> 32 768 rows of 512 channels: 10.1 ms
    in a training step); the gradient of ``values`` is the same sum with the roles
    swapped, each value row a bag of the output rows that read it (4.3 ms).
    """

    @staticmethod
    def forward(ctx, values, rows, weight):  # noqa: D102
        ctx.save_for_backward(rows, weight)
        ctx.num_values = values.shape[0]
        return F.embedding_bag(rows, values, mode="sum", per_sample_weights=weight)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):  # noqa: D102
        rows, weight = ctx.saved_tensors
        read = rows.reshape(-1)
        order = torch.argsort(read, stable=True)  # the reads grouped by value row
        counts = torch.bincount(read, minlength=ctx.num_values)
        starts = torch.cumsum(counts, 0).sub_(counts)
        readers = torch.div(order, rows.shape[1], rounding_mode="floor")
        grad_values = F.embedding_bag(readers, grad.contiguous(), starts, mode="sum",
                                      per_sample_weights=weight.reshape(-1)[order])
        return grad_values, None, None


def gather_points(values: Tensor, index: Tensor) -> Tensor:
    """Rows of ``values [B, N, C]`` at ``index [B, ...]``: ``[B, ..., C]`` (channels last)."""
    batch, num, channels = values.shape
    offset = (torch.arange(batch, device=values.device) * num).view(batch, *([1] * (index.dim() - 1)))
    flat = values.reshape(batch * num, channels)
    return flat.index_select(0, (index + offset).reshape(-1)).reshape(*index.shape, channels)
