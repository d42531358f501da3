"""Seeded point-cloud corruptions for robustness tests on PIAD.

Two families. The seven of PointCloud-C / ModelNet-C, the corruptions of
PIAD-C (GEAL, CVPR 2025) at integer severities 0..4: ``scale``, ``jitter``,
``rotate``, ``dropout_global``, ``dropout_local``, ``add_global``,
``add_local``; their definitions, level parameters and source are in
:mod:`iag.data.corrupt_pointcloud_c`. They change the number of points: dropped
points leave with their labels, added points get ground truth 0.

And four of our own with a free level, after the paper's supplement C.8
(partial and rotated clouds, as 3D-AffordanceNet):

- ``rotate_so3``: a random rotation of SO(3); ``level`` is the largest
  rotation angle as a fraction of pi. At level 1 the rotation is uniformly
  (Haar) distributed; below 1 it is the uniform distribution restricted to
  angles ``<= level * pi``.
- ``partial``: a random plane (its normal uniform on the sphere) cuts the
  cloud; the ``round(level * N)`` points furthest along the normal are
  removed, as if that side were hidden from a view.
- ``jitter_relative``: Gaussian noise of standard deviation ``level`` times
  the cloud's PIAD scale (its largest distance from the mean point), clipped
  at five standard deviations.
- ``dropout``: ``round(level * N)`` points removed uniformly at random.

(``rotate_so3`` and ``jitter_relative`` were called ``rotate`` and
``jitter`` before those names went to PointCloud-C's.) The four of our own
replace removed points by repeats of kept ones so the network still gets
``N`` points. Every kind returns an ``index`` saying which original point
each output point is (``-1`` for an added one), so labels follow with
:func:`labels_after`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from iag.data.corrupt_pointcloud_c import LEVELS as POINTCLOUD_C_LEVELS
from iag.data.corrupt_pointcloud_c import POINTCLOUD_C, corrupt_pointcloud_c
from iag.errors import InputError

OWN_CORRUPTIONS: tuple[str, ...] = ("rotate_so3", "partial", "jitter_relative", "dropout")
CORRUPTIONS: tuple[str, ...] = OWN_CORRUPTIONS + POINTCLOUD_C
DEFAULT_LEVELS: dict[str, float] = {
    "rotate_so3": 1.0, "partial": 0.5, "jitter_relative": 0.01, "dropout": 0.3,
    **{kind: 2 for kind in POINTCLOUD_C},  # the middle severity
}
# The names our own kinds had before PointCloud-C's took them.
_RENAMED = {"rotate": "rotate_so3", "jitter": "jitter_relative"}
JITTER_CLIP_SIGMAS = 5.0  # clip noise at this many standard deviations


class Corrupted(NamedTuple):
    """A corrupted cloud; unpacks as ``(points, index)``.

    ``points`` ``[M, 3]`` float64; ``index`` ``[M]`` int64 into the original
    points, ``-1`` for a point PointCloud-C's add kinds appended. For our own
    four kinds ``M = N`` and the first ``len(np.unique(index))`` entries are
    the distinct kept points in their original order, the rest repeat some
    of them.
    """

    points: np.ndarray
    index: np.ndarray


def labels_after(labels, index: np.ndarray) -> np.ndarray:
    """Labels of a corrupted cloud: ``labels[index]``, and 0 for added points (``index == -1``).

    Args:
        labels: ``[N]`` or ``[N, C]`` labels of the original points.
        index: ``[M]`` int, as :class:`Corrupted` gives it.

    Returns:
        ``[M]`` or ``[M, C]``, the dtype of ``labels``.
    """
    labels = np.asarray(labels)
    index = np.asarray(index, dtype=np.int64)
    added = index < 0
    out = labels[np.where(added, 0, index)]
    if added.any():
        out = out.copy()
        out[added] = 0
    return out


def _level_range(kind: str) -> tuple[float, float, bool]:
    """(low, high, high inclusive) of the valid levels of ``kind``."""
    if kind in POINTCLOUD_C:
        return float(POINTCLOUD_C_LEVELS[0]), float(POINTCLOUD_C_LEVELS[-1]), True
    if kind == "rotate_so3":
        return 0.0, 1.0, True
    if kind == "jitter_relative":
        return 0.0, math.inf, False
    return 0.0, 1.0, False  # partial, dropout: at least one point must remain


def _check_level(kind: str, level, source: str) -> float | int:
    """The checked level: an int 0..4 for a PointCloud-C kind, else a float."""
    try:
        value = float(level)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{source}: level {level!r} is not a number") from exc
    if kind in POINTCLOUD_C:
        if not (math.isfinite(value) and value == int(value) and int(value) in POINTCLOUD_C_LEVELS):
            levels = ", ".join(str(v) for v in POINTCLOUD_C_LEVELS)
            hint = ""
            if kind in _RENAMED:
                hint = f"; the free-level corruption once called {kind} is now {_RENAMED[kind]}"
            raise InputError(f"{source}: level {level!r}: {kind} (PointCloud-C) expects an integer severity {levels}{hint}")
        return int(value)
    low, high, inclusive = _level_range(kind)
    ok = math.isfinite(value) and value >= low and (value <= high if inclusive else value < high)
    if not ok:
        bound = f"[{low:g}, {high:g}]" if inclusive else f"[{low:g}, {high:g})"
        raise InputError(f"{source}: level {value!r} out of range; {kind} expects a level in {bound}")
    return value


def parse_corruption(text: str) -> tuple[str, float | int]:
    """Parse ``KIND[:LEVEL]`` (e.g. ``"partial:0.3"``, ``"add_local:4"``, ``"rotate_so3"``).

    Returns:
        ``(kind, level)``; a missing level takes the kind's default
        (:data:`DEFAULT_LEVELS`); PointCloud-C kinds have int levels.

    Raises:
        InputError: unknown kind, a level that is not a number or is out of
            the kind's range.
    """
    source = f"corruption {text!r}"
    kind, sep, level_text = str(text).strip().partition(":")
    kind = kind.strip().lower()
    if kind not in CORRUPTIONS:
        raise InputError(f"{source}: unknown kind {kind!r}; expected one of {', '.join(CORRUPTIONS)} with an optional :LEVEL"
                         " (PointCloud-C kinds: an integer level 0-4)")
    if not sep:
        return kind, DEFAULT_LEVELS[kind]
    if not level_text.strip():
        raise InputError(f"{source}: empty level after ':'; expected e.g. {kind}:{DEFAULT_LEVELS[kind]:g}")
    return kind, _check_level(kind, level_text.strip(), source)


def corruption_rng(seed: int, sample_index: int) -> np.random.Generator:
    """The generator for one sample: independent of batch order and workers."""
    return np.random.default_rng([int(seed), int(sample_index)])


def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    while True:  # a zero-length draw has probability 0; loop for safety
        v = rng.standard_normal(3)
        norm = np.linalg.norm(v)
        if norm > 1e-12:
            return v / norm


def _rotation_angle(rng: np.random.Generator, max_angle: float) -> float:
    """An angle with the Haar density ``(1 - cos a)`` restricted to ``[0, max_angle]``."""
    u = rng.random()
    if max_angle <= 0:
        return 0.0
    if max_angle < 1e-3:  # a - sin a ~ a^3 / 6 here; invert that directly
        return max_angle * u ** (1.0 / 3.0)
    target = u * (max_angle - math.sin(max_angle))
    lo, hi = 0.0, max_angle
    for _ in range(60):  # bisection on the increasing CDF a - sin a
        mid = 0.5 * (lo + hi)
        if mid - math.sin(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def random_rotation(rng: np.random.Generator, level: float = 1.0) -> np.ndarray:
    """A random rotation matrix ``[3, 3]`` (orthonormal, det 1).

    Axis uniform on the sphere, angle with the Haar density restricted to
    ``[0, level * pi]``: uniform over SO(3) at ``level = 1``.
    """
    level = _check_level("rotate_so3", level, "rotation")
    axis = _unit_vector(rng)
    angle = _rotation_angle(rng, level * math.pi)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)  # Rodrigues


def _refill(kept: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices ``[n]``: ``kept`` then repeats of it, each kept point used equally often (+-1)."""
    missing = n - len(kept)
    full, rest = divmod(missing, len(kept))
    extra = np.concatenate([np.tile(kept, full), rng.choice(kept, size=rest, replace=False)])
    return np.concatenate([kept, extra]).astype(np.int64)


def corrupt(points, kind: str, level: float | None = None, rng: np.random.Generator | int | None = None) -> Corrupted:
    """Corrupt one cloud.

    Args:
        points: ``[N, 3]`` coordinates. PointCloud-C kinds expect them
            PIAD-normalised (their parameters are absolute, for the unit
            sphere). For our own kinds raw or normalised give the same cloud
            after PIAD normalisation (rotation is about the origin and the
            other kinds are scale-free).
        kind: one of :data:`CORRUPTIONS`.
        level: the kind's level (see the module docstring); ``None`` = default.
        rng: a numpy Generator or an int seed (``None`` = seed 0), so results
            are always reproducible.

    Returns:
        :class:`Corrupted` ``(points [M, 3], index [M])`` with
        ``points[i]`` derived from ``original[index[i]]`` (``-1``: an added
        point); ``M = N`` except for PointCloud-C's dropout and add kinds.
    """
    array = np.asarray(points.detach().cpu().numpy() if hasattr(points, "detach") else points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] == 0:
        raise InputError(f"corrupt: points must be [N, 3] with N >= 1, got {list(array.shape)}")
    if kind not in CORRUPTIONS:
        raise InputError(f"corrupt: unknown kind {kind!r}; expected one of {', '.join(CORRUPTIONS)}")
    level = DEFAULT_LEVELS[kind] if level is None else _check_level(kind, level, f"corrupt {kind}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else int(rng))
    if kind in POINTCLOUD_C:
        return Corrupted(*corrupt_pointcloud_c(array, kind, int(level), rng))
    n = array.shape[0]
    identity = np.arange(n, dtype=np.int64)

    if kind == "rotate_so3":
        rotation = random_rotation(rng, level)
        return Corrupted(array @ rotation.T, identity)
    if kind == "jitter_relative":
        scale = float(np.max(np.linalg.norm(array - array.mean(0), axis=1)))
        sigma = level * (scale if scale > 0 else 1.0)
        noise = np.clip(rng.standard_normal(array.shape) * sigma, -JITTER_CLIP_SIGMAS * sigma, JITTER_CLIP_SIGMAS * sigma)
        return Corrupted(array + noise, identity)

    n_remove = min(int(round(level * n)), n - 1)
    if kind == "partial":
        normal = _unit_vector(rng)
        depth = (array - array.mean(0)) @ normal
        # Remove the points furthest along the normal: one side of a plane.
        order = np.argsort(depth, kind="stable")
        kept = np.sort(order[: n - n_remove])
    else:  # dropout
        kept = np.sort(rng.choice(n, size=n - n_remove, replace=False))
    index = _refill(kept, n, rng)
    return Corrupted(array[index], index)

