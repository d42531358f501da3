"""Soft per-point affordance maps of a generated object.

For each affordance its class affords, the map is 1 on the functional
region and decays as a Gaussian of the distance *along the surface* to that
region, to 0 beyond about three widths. Distances run over a k-nearest-
neighbour graph of the cloud whose edges never join points with opposite
normals, so the inside and the outside of a thin wall (a mug's) stay apart:
"contain" lights the inner wall, "wrapgrasp" the outer one.
"""

from __future__ import annotations

import numpy as np

from iag.constants import AFFORDANCE_INDEX, AFFORDANCES, OBJECT_AFFORDANCES
from iag.synth.objects import SynthObject

__all__ = ["affordance_labels", "surface_distances", "LABEL_WIDTH", "LABEL_FLOOR"]

LABEL_WIDTH = 0.08  # Gaussian sigma as a fraction of the object's radius
LABEL_FLOOR = 1e-3  # smaller values are written as exact zeros
_NEIGHBOURS = 10
_MIN_NORMAL_DOT = -0.3  # edges between points facing apart (two sides of a wall) are cut


def _knn_graph(points: np.ndarray, normals: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Symmetric edges of the surface graph, sorted by target: ``(target [E], source [E], length [E])``."""
    pts = points.astype(np.float32)
    sq = (pts * pts).sum(axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * pts @ pts.T, 0.0)
    np.fill_diagonal(d2, np.inf)
    nbr = np.argpartition(d2, k, axis=1)[:, :k]
    a = np.repeat(np.arange(len(points)), k)
    b = nbr.reshape(-1)
    # Exact lengths for the chosen edges: the float32 Gram-matrix distances above undershoot.
    length = np.linalg.norm(points[a] - points[b], axis=1)
    facing = (normals[a] * normals[b]).sum(axis=1) >= _MIN_NORMAL_DOT
    # Long edges would jump across gaps between parts that do not touch.
    keep = facing & (length <= 3.0 * np.median(length))
    a, b, length = a[keep], b[keep], length[keep]
    target, source, length = np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([length, length])
    order = np.argsort(target, kind="stable")
    return target[order], source[order], length[order]


def surface_distances(points: np.ndarray, normals: np.ndarray, sources: np.ndarray, *, k: int = _NEIGHBOURS,
                      cutoff: float = np.inf) -> np.ndarray:
    """Graph distance of every point to the nearest point of each source set.

    Args:
        points: ``[N, 3]``; normals: ``[N, 3]`` unit normals.
        sources: ``[N, M]`` bool, M source regions (or ``[N]`` for one).
        cutoff: distances beyond it are not needed and come back as ``inf``.

    Returns:
        ``[N, M]`` (or ``[N]``) distances: 0 on the sources, ``inf`` where
        unreachable or beyond ``cutoff``.
    """
    single = sources.ndim == 1
    src = sources[:, None] if single else sources
    target, source, length = _knn_graph(points, normals, k)
    dist = np.where(src, 0.0, np.inf)
    starts = np.flatnonzero(np.r_[True, target[1:] != target[:-1]])
    nodes = target[starts]
    # Bellman-Ford relaxation, vectorised; the cutoff keeps the number of rounds small.
    for _ in range(len(points)):
        best = np.minimum.reduceat(dist[source] + length[:, None], starts, axis=0)
        relaxed = dist.copy()
        relaxed[nodes] = np.minimum(relaxed[nodes], best)
        relaxed[relaxed > cutoff] = np.inf
        if np.array_equal(relaxed, dist):
            break
        dist = relaxed
    return dist[:, 0] if single else dist


def affordance_labels(obj: SynthObject, *, width: float = LABEL_WIDTH) -> np.ndarray:
    """Soft ground-truth maps of ``obj``: ``[N, 17]`` float32 in ``[0, 1]``.

    Column k belongs to :data:`iag.constants.AFFORDANCES`\\ [k]; columns of
    affordances the class does not afford are 0. An afforded column is
    exactly 1 on its functional region and ``exp(-d^2 / (2 sigma^2))`` at
    surface distance ``d`` from it, ``sigma = width * obj.radius``; values
    under :data:`LABEL_FLOOR` become 0.
    """
    affordances = OBJECT_AFFORDANCES[obj.class_name]
    masks = []
    for affordance in affordances:
        mask = obj.region_mask(affordance)
        if not mask.any():
            # A sub-region too small to catch a sample: use the samples nearest to where it lies.
            mask = _nearest_to_region(obj, affordance)
        masks.append(mask)
    masks = np.stack(masks, axis=1)
    sigma = width * obj.radius
    cutoff = sigma * np.sqrt(-2.0 * np.log(LABEL_FLOOR))
    dist = surface_distances(obj.points, obj.normals, masks, cutoff=cutoff)
    soft = np.exp(-0.5 * (dist / sigma) ** 2)
    soft[soft < LABEL_FLOOR] = 0.0
    soft[masks] = 1.0
    labels = np.zeros((len(obj.points), len(AFFORDANCES)), dtype=np.float32)
    for j, affordance in enumerate(affordances):
        labels[:, AFFORDANCE_INDEX[affordance]] = soft[:, j]
    return labels


def _nearest_to_region(obj: SynthObject, affordance: str, count: int = 8) -> np.ndarray:
    """``[N]`` bool: the ``count`` samples closest to a dense sample of the region."""
    rng = np.random.default_rng(0)
    centres = []
    for region in obj.functional[affordance]:
        for prim in obj.primitives:
            if prim.part != region.part:
                continue
            pts, _, local = prim.sample(2000, rng)
            sel = np.ones(len(pts), dtype=bool)
            for axis, lo, hi in region.bounds:
                sel &= (local[:, axis] >= lo) & (local[:, axis] <= hi)
            centres.append(pts[sel])
    target = np.concatenate(centres) if centres else obj.points[:1]
    if len(target) == 0:
        target = obj.points[:1]
    d = np.linalg.norm(obj.points[:, None, :] - target.mean(axis=0)[None, None, :], axis=2)[:, 0]
    mask = np.zeros(len(obj.points), dtype=bool)
    mask[np.argsort(d)[:count]] = True
    return mask
