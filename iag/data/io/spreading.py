"""Carrying a heatmap from the network's 2048 points back to every point of the file
(3-NN inverse-distance weights, the network's own feature-propagation rule).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from iag.errors import InputError
from iag.network.ops import k_nearest


# Fine points per chunk when spreading a heatmap, bounds the distance matrix.
SPREAD_CHUNK = 256


class SpreadWeights(NamedTuple):
    """How each original point reads its value off the sampled points (see :func:`spread_weights`)."""

    index: np.ndarray  # [N, 3] int64, indices into the sampled points
    weight: np.ndarray  # [N, 3] float32, summing to 1 per point


def spread_weights(sampled: np.ndarray, points: np.ndarray) -> SpreadWeights:
    """The 3-NN inverse-distance weights that :func:`spread_to_points` applies.

    Args:
        sampled: ``[n, 3]`` the sampled points (from :func:`resample_cloud`).
        points: ``[N, 3]`` the original points, in the same coordinates.

    Each point gets its 3 nearest sampled points with weights
    ``1 / (d^2 + 1e-8)`` normalised to sum 1 (the network's own feature
    propagation rule). A point that coincides with a sampled point gets that
    point alone (weights ``1, 0, 0``; the lowest sampled index when several
    coincide). Computed once per cloud, the weights re-spread any heatmap by
    a gather.
    """
    sampled_np = np.asarray(sampled, dtype=np.float32)
    points_np = np.asarray(points, dtype=np.float32)
    if sampled_np.ndim != 2 or sampled_np.shape[1] != 3 or sampled_np.shape[0] < 1:
        raise InputError(f"sampled: expected an array of shape [n, 3], got {list(sampled_np.shape)}")
    if points_np.ndim != 2 or points_np.shape[1] != 3:
        raise InputError(f"points: expected an array of shape [N, 3], got {list(points_np.shape)}")
    count = sampled_np.shape[0]
    k = min(3, count)
    near = k_nearest(torch.from_numpy(points_np)[None], torch.from_numpy(sampled_np)[None], k, chunk=SPREAD_CHUNK)
    index, d2 = near.index[0], near.square_distance[0]  # [N, k] nearest first, the lower index on ties
    weight = 1.0 / (d2 + 1e-8)
    weight = weight / weight.sum(dim=1, keepdim=True)
    # A point on a sampled point takes it alone; ties put the lowest such index first.
    exact = d2[:, 0] == 0
    one_hot = torch.zeros_like(weight)
    one_hot[:, 0] = 1.0
    weight = torch.where(exact[:, None], one_hot, weight)
    index_out = np.zeros((points_np.shape[0], 3), dtype=np.int64)
    weight_out = np.zeros((points_np.shape[0], 3), dtype=np.float32)
    index_out[:, :k] = index.numpy()
    weight_out[:, :k] = weight.numpy()
    return SpreadWeights(index_out, weight_out)


def spread_to_points(
    values: np.ndarray,
    sampled: np.ndarray,
    points: np.ndarray,
    *,
    weights: SpreadWeights | None = None,
) -> np.ndarray:
    """Carry per-point values from the sampled cloud back to every original point.

    Args:
        values: ``[n]`` values on the sampled points (e.g. the heatmap).
        sampled: ``[n, 3]`` the sampled points (from :func:`resample_cloud`).
        points: ``[N, 3]`` the original points, in the same coordinates.
        weights: :func:`spread_weights` of ``sampled`` and ``points``, when
            already computed (they depend on the cloud only, not the values).

    Returns:
        ``[N]`` float32: for each point, the inverse-squared-distance weighted
        mean over its 3 nearest sampled points, weights ``1 / (d^2 + 1e-8)``
        normalised to sum 1 (the network's own feature propagation rule). A
        point that coincides with a sampled point takes that point's value
        exactly, so values on the sampled points come back unchanged, and a
        constant heatmap stays constant (to float32 rounding).
    """
    values_np = np.asarray(values, dtype=np.float32)
    count = np.asarray(sampled).shape[0]
    if values_np.shape != (count,):
        raise InputError(f"values: expected shape [{count}] (one per sampled point), got {list(values_np.shape)}")
    if weights is None:
        weights = spread_weights(sampled, points)
    elif weights.index.shape[0] != np.asarray(points).shape[0]:
        raise InputError(f"weights: made for {weights.index.shape[0]} points, not {np.asarray(points).shape[0]}")
    return (values_np[weights.index] * weights.weight).sum(axis=1, dtype=np.float32)
