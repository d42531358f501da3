"""Which way is up: turning clouds from other tools into PIAD's y-up frame, and turning them by hand.

PIAD and SynthPIAD clouds stand with +y up; meshes from robotics and CAD
tools (pybullet, MuJoCo, ROS, Blender) usually stand with +z up, and the
network, which only saw upright objects, grounds a lying object badly.

- :func:`check_up`: ``"y"`` or ``"z"``, anything else an :class:`InputError`.
- :func:`up_to_y_rotation`: the ``[3, 3]`` rotation that brings a cloud
  whose up is ``up`` to y-up. For z-up it is Blender's glTF export:
  ``(x, y, z) -> (x, z, -y)``, a quarter turn about x (+z goes to +y, +y to -z).
- :func:`to_y_up` / :func:`from_y_up`: that rotation and its inverse on points.
- :func:`rotate_points`: any rotation on points, refused (the points left
  as they were) when the result would not be finite in float32.

A pure axis swap with a sign change is exact in floating point, so a z-up
file read with ``up="z"`` gives bit for bit the points of the same file
turned y-up by hand.
"""

from __future__ import annotations

import numpy as np

from iag.errors import InputError

__all__ = ["UP_AXES", "check_up", "up_to_y_rotation", "to_y_up", "from_y_up", "check_rotation", "rotate_points"]

UP_AXES: tuple[str, ...] = ("y", "z")
# Rows give the new (x, y, z) from the old: (x, y, z) -> (x, z, -y).
_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_FLOAT32_MAX = float(np.finfo(np.float32).max)
_ROTATION_TOLERANCE = 1e-6  # |R^T R - I| and |det R - 1| accepted as rounding


def check_up(up: object, name: str = "up") -> str:
    """``up`` when it is ``"y"`` or ``"z"``.

    Raises:
        InputError: any other value (``"x"``, ``"Z"``, ``"-z"``, None, ...),
            naming ``name`` (e.g. ``"--up"``).
    """
    if isinstance(up, str) and up in UP_AXES:
        return up
    raise InputError(f"{name}: {up!r} is not an up axis, expected one of {', '.join(repr(a) for a in UP_AXES)}")


def up_to_y_rotation(up: str) -> np.ndarray:
    """The ``[3, 3]`` float64 rotation ``R`` with ``R @ p`` y-up for a point ``p`` of a cloud whose up is ``up``.

    The identity for ``"y"``; for ``"z"`` the quarter turn about x taking
    ``(x, y, z)`` to ``(x, z, -y)``. A new array each call.
    """
    if check_up(up) == "y":
        return np.eye(3)
    return _Z_UP_TO_Y_UP.copy()


def _as_points(points, name: str) -> np.ndarray:
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"{name}: expected an array of shape [N, 3], got {list(array.shape)}")
    if array.dtype.kind not in "iuf":
        raise InputError(f"{name}: expected numbers, got {array.dtype}")
    return array


def to_y_up(points: np.ndarray, up: str) -> np.ndarray:
    """Points ``[N, 3]`` of a cloud whose up is ``up``, turned y-up (a new array of the input's float dtype).

    For ``"z"``: ``(x, y, z) -> (x, z, -y)``, done as a column swap and a
    sign change, so exact. For ``"y"``: a copy.
    """
    array = _as_points(points, "points")
    if check_up(up) == "y":
        return array.copy()
    return np.stack([array[:, 0], array[:, 2], -array[:, 1]], axis=1)


def from_y_up(points: np.ndarray, up: str) -> np.ndarray:
    """The inverse of :func:`to_y_up`: y-up points back to a cloud whose up is ``up``.

    For ``"z"``: ``(x, y, z) -> (x, -z, y)``.
    """
    array = _as_points(points, "points")
    if check_up(up) == "y":
        return array.copy()
    return np.stack([array[:, 0], -array[:, 2], array[:, 1]], axis=1)


def check_rotation(rotation, name: str = "rotation") -> np.ndarray:
    """``rotation`` as a ``[3, 3]`` float64 rotation matrix (orthonormal, determinant +1, to 1e-6).

    Raises:
        InputError: another shape, a NaN or infinite entry, or a matrix that
            is not a rotation (a reflection, a scaling, a shear).
    """
    matrix = np.asarray(rotation, dtype=np.float64)
    if matrix.shape != (3, 3):
        raise InputError(f"{name}: expected a [3, 3] rotation matrix, got shape {list(matrix.shape)}")
    if not np.isfinite(matrix).all():
        raise InputError(f"{name}: has a NaN or infinite entry")
    orthogonal = np.abs(matrix.T @ matrix - np.eye(3)).max() <= _ROTATION_TOLERANCE
    if not orthogonal or abs(np.linalg.det(matrix) - 1.0) > _ROTATION_TOLERANCE:
        raise InputError(f"{name}: is not a rotation (expected an orthonormal matrix of determinant +1)")
    return matrix


def rotate_points(points: np.ndarray, rotation: np.ndarray, name: str = "points") -> np.ndarray:
    """``points [N, 3]`` turned by ``rotation [3, 3]`` about the origin: ``p -> R @ p``, as float32.

    Computed in float64. The input is never changed, so a refused rotation
    loses nothing.

    Raises:
        InputError: ``rotation`` is not a rotation (see :func:`check_rotation`),
            or a turned point would be NaN, infinite or beyond float32's range
            (a point near 3.4e38 turned off its axis), naming ``name``.
    """
    matrix = check_rotation(rotation)
    array = _as_points(points, name).astype(np.float64)
    with np.errstate(all="ignore"):
        turned = array @ matrix.T
    bad = ~(np.abs(turned) <= _FLOAT32_MAX).all(axis=1)  # NaN fails the comparison too
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{name}: turning point {i} gives ({', '.join(f'{v:.3g}' for v in turned[i])}), "
            "not a finite float32 point; the rotation is refused"
        )
    return turned.astype(np.float32)
