"""The seven corruptions of PointCloud-C / ModelNet-C at their five severity levels.

PIAD-C (GEAL, CVPR 2025) is PIAD's test clouds under these corruptions; its
robustness table averages AUC, aIOU, SIM and MAE over the five levels of each
corruption, then over the seven. The definitions and level parameters below
are those of ModelNet-C (Ren, Pan and Liu, "Benchmarking and Analyzing Point
Cloud Classification under Corruptions", arXiv 2202.03377) as implemented in
the public PointCloud-C repository (``ldkong1205/PointCloud-C``,
``build/corrupt_utils.py``); this is our own implementation, seeded by a
:class:`numpy.random.Generator`. Severity ``level`` is an integer 0..4 and
``l = level + 1``. Inputs are expected PIAD-normalised (mean zero, largest
norm one), the unit-sphere frame the parameters were chosen for.

- ``scale``: each axis multiplied by its own factor drawn uniformly from
  ``[1/s, s]`` with ``s = 1.6, 1.7, 1.8, 1.9, 2.0``; then the cloud is
  renormalised to the unit sphere (mean zero, largest norm one).
- ``jitter``: Gaussian noise of standard deviation ``sigma = 0.01 * l``
  (0.01 .. 0.05) added to every coordinate, not clipped.
- ``rotate``: Euler angles about x, y and z each uniform in ``[-a, a]`` with
  ``a = (pi / 6) * l / 5`` (6, 12, 18, 24, 30 degrees); the points (rows)
  are multiplied by ``R = Rz @ Ry @ Rx``.
- ``dropout_global``: a share ``0.25, 0.375, 0.5, 0.625, 0.75`` of the points
  removed uniformly at random; ``int(N * (1 - share))`` remain, in random
  order.
- ``dropout_local``: ``100 * l`` points removed in ``C`` local clusters,
  ``C`` uniform in 1..7; each of the ``100 * l`` removals is assigned to a
  cluster uniformly at random (so cluster sizes are multinomial). Per
  cluster, a centre is drawn uniformly among the remaining points and the
  cluster's count of remaining points nearest to it (the centre included) is
  removed. The remaining points end in order of decreasing distance from the
  last centre, as PointCloud-C leaves them.
- ``add_global``: ``10 * l`` points drawn uniformly inside the unit ball,
  appended.
- ``add_local``: ``100 * l`` points in ``C`` clusters (``C`` uniform in
  1..7, multinomial sizes as above) appended to the shuffled cloud; cluster
  ``i`` is centred on the ``i``-th point of the shuffle and is Gaussian with
  a standard deviation drawn uniformly from ``[0.075, 0.125]``. An added
  point ``p`` outside the unit sphere is moved to ``p / |p|^2`` (inside it,
  at radius ``1 / |p|``), as PointCloud-C does.

The counts are the absolute ones PointCloud-C defines (for ModelNet-C's
1024-point clouds); on PIAD's 2048 points they are the same numbers of
points. Point order is kept as PointCloud-C leaves it because it matters to
farthest point sampling, which starts at the first point.

Dropped points leave with their labels; added points are not the object, so
their ground truth is 0 and they are scored like every other point. The
returned ``index`` says which input point each output point is, ``-1`` for
an added point (:func:`iag.data.corrupt.labels_after` applies it to labels).
"""

from __future__ import annotations

import math

import numpy as np

from iag.errors import InputError

__all__ = [
    "POINTCLOUD_C",
    "LEVELS",
    "SCALE_LIMITS",
    "DROPOUT_GLOBAL_SHARES",
    "jitter_sigma",
    "rotate_max_angle",
    "dropout_local_count",
    "add_global_count",
    "add_local_count",
    "ADD_LOCAL_SIGMA_RANGE",
    "MAX_CLUSTERS",
    "removed_or_added",
    "corrupt_pointcloud_c",
]

POINTCLOUD_C: tuple[str, ...] = ("scale", "jitter", "rotate", "dropout_global", "dropout_local", "add_global", "add_local")
LEVELS: tuple[int, ...] = (0, 1, 2, 3, 4)

SCALE_LIMITS: tuple[float, ...] = (1.6, 1.7, 1.8, 1.9, 2.0)  # per-axis factor in [1/s, s]
DROPOUT_GLOBAL_SHARES: tuple[float, ...] = (0.25, 0.375, 0.5, 0.625, 0.75)
ADD_LOCAL_SIGMA_RANGE: tuple[float, float] = (0.075, 0.125)
MAX_CLUSTERS = 7  # dropout_local and add_local: 1..7 clusters


def jitter_sigma(level: int) -> float:
    """Noise standard deviation of ``jitter`` at ``level``: 0.01 .. 0.05."""
    return 0.01 * (level + 1)


def rotate_max_angle(level: int) -> float:
    """Largest Euler angle (radians, per axis) of ``rotate`` at ``level``: 6 .. 30 degrees."""
    return math.pi / 6 / 5 * (level + 1)


def dropout_local_count(level: int) -> int:
    return 100 * (level + 1)


def add_global_count(level: int) -> int:
    return 10 * (level + 1)


def add_local_count(level: int) -> int:
    return 100 * (level + 1)


def removed_or_added(kind: str, level: int, num_points: int) -> int:
    """How many points ``kind`` at ``level`` adds (positive) or removes (negative) from ``num_points``."""
    if kind == "dropout_global":
        return int(num_points * (1 - DROPOUT_GLOBAL_SHARES[level])) - num_points
    if kind == "dropout_local":
        return -dropout_local_count(level)
    if kind == "add_global":
        return add_global_count(level)
    if kind == "add_local":
        return add_local_count(level)
    return 0


def _unit_sphere(points: np.ndarray) -> np.ndarray:
    """PIAD normalisation in float64 (:func:`iag.data.io.normalize_cloud` returns float32 and refuses a zero extent)."""
    centred = points - points.mean(axis=0)
    radius = float(np.sqrt((centred * centred).sum(axis=1)).max())
    return centred / radius if radius > 0 else centred


def _euler_rotation(angles: np.ndarray) -> np.ndarray:
    """``Rz @ Ry @ Rx`` for angles ``(x, y, z)`` in radians."""
    cx, cy, cz = np.cos(angles)
    sx, sy, sz = np.sin(angles)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


def _cluster_sizes(rng: np.random.Generator, total: int) -> np.ndarray:
    """1..7 clusters; each of ``total`` points joins one uniformly at random."""
    clusters = int(rng.integers(1, MAX_CLUSTERS + 1))
    return np.bincount(rng.integers(clusters, size=total), minlength=clusters)


def _in_unit_ball(rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` points uniform inside the unit ball: uniform direction, radius ``u^(1/3)``."""
    directions = rng.standard_normal((count, 3))
    norms = np.linalg.norm(directions, axis=1, keepdims=True)
    directions = directions / np.where(norms > 0, norms, 1.0)
    return directions * rng.random((count, 1)) ** (1.0 / 3.0)


def _dropout_local(points: np.ndarray, level: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    keep = np.ones(len(points), dtype=bool)
    centre = None
    for size in _cluster_sizes(rng, dropout_local_count(level)):
        candidates = np.flatnonzero(keep)  # the remaining points, in input order
        centre = points[candidates[rng.integers(len(candidates))]]
        distance = ((points[candidates] - centre) ** 2).sum(axis=1)
        keep[candidates[np.argsort(distance, kind="stable")[: int(size)]]] = False  # the centre among them
    remaining = np.flatnonzero(keep).astype(np.int64)
    # PointCloud-C leaves them sorted away from the last centre.
    distance = ((points[remaining] - centre) ** 2).sum(axis=1)
    remaining = remaining[np.argsort(-distance, kind="stable")]
    return points[remaining], remaining


def _add_local(points: np.ndarray, level: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    shuffle = rng.permutation(len(points)).astype(np.int64)
    shuffled = points[shuffle]
    low, high = ADD_LOCAL_SIGMA_RANGE
    clusters = []
    for i, size in enumerate(_cluster_sizes(rng, add_local_count(level))):
        sigma = rng.uniform(low, high)
        clusters.append(shuffled[i] + sigma * rng.standard_normal((int(size), 3)))
    added = np.concatenate(clusters)
    squared = (added * added).sum(axis=1, keepdims=True)
    added = np.where(squared > 1.0, added / np.where(squared > 1.0, squared, 1.0), added)
    index = np.concatenate([shuffle, np.full(len(added), -1, dtype=np.int64)])
    return np.concatenate([shuffled, added]), index


def _check(kind: str, level: int, n: int) -> None:
    change = removed_or_added(kind, level, n)
    if n + change < 3:
        raise InputError(f"corrupt {kind}:{level}: removes {-change} of {n} points, leaving fewer than 3")
    if kind == "add_local" and n < MAX_CLUSTERS:
        raise InputError(f"corrupt {kind}:{level}: needs at least {MAX_CLUSTERS} points (cluster centres), got {n}")


def corrupt_pointcloud_c(points: np.ndarray, kind: str, level: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One PointCloud-C corruption of one cloud (see the module docstring).

    Args:
        points: ``[N, 3]`` float64, PIAD-normalised.
        kind: one of :data:`POINTCLOUD_C`.
        level: severity, an int in 0..4 (checked by the caller,
            :func:`iag.data.corrupt.corrupt`).
        rng: the generator every random draw comes from.

    Returns:
        ``(points [M, 3] float64, index [M] int64)``: ``M = N`` for scale,
        jitter and rotate (``index`` the identity), ``N`` plus or minus
        :func:`removed_or_added` otherwise; ``index[i]`` is the input point of
        output point ``i``, ``-1`` for an added point.
    """
    n = len(points)
    _check(kind, level, n)
    identity = np.arange(n, dtype=np.int64)
    if kind == "scale":
        limit = SCALE_LIMITS[level]
        factors = rng.uniform(1.0 / limit, limit, size=3)
        return _unit_sphere(points * factors), identity
    if kind == "jitter":
        return points + jitter_sigma(level) * rng.standard_normal(points.shape), identity
    if kind == "rotate":
        limit = rotate_max_angle(level)
        return points @ _euler_rotation(rng.uniform(-limit, limit, size=3)), identity
    if kind == "dropout_global":
        kept = rng.permutation(n)[: n + removed_or_added(kind, level, n)].astype(np.int64)
        return points[kept], kept
    if kind == "dropout_local":
        return _dropout_local(points, level, rng)
    if kind == "add_global":
        added = _in_unit_ball(rng, add_global_count(level))
        return np.concatenate([points, added]), np.concatenate([identity, np.full(len(added), -1, dtype=np.int64)])
    if kind == "add_local":
        return _add_local(points, level, rng)
    raise InputError(f"corrupt: unknown PointCloud-C kind {kind!r}; expected one of {', '.join(POINTCLOUD_C)}")
