"""The current cloud's orientation: its up axis and the turns a user gives it with the mouse.

A cloud comes in as its file has it (PIAD's y up). :class:`CloudOrientation`
keeps that cloud (the *source*) and an :class:`Orientation`: the source's up
axis (``"y"`` or ``"z"``, turned y-up as :func:`iag.data.orientation.to_y_up` does,
so the explorer grounds a z-up file as ``iag-infer --up z`` does) followed by
a free turn about the origin, the accumulated mouse drags. Each change makes
the oriented cloud and hands it to :meth:`ExplorerState.set_cloud`, which
encodes it (once per orientation, cached) and bumps the version, so the
session re-grounds at once. The source itself is never changed: a reset goes
back to it exactly, and a change that fails (a turn to non-finite points, an
encoding error) leaves the state's cloud and the orientation as they were.

A cloud that another panel sets (a dataset pick, an upload) is a new source
and starts upright again (``up="y"``, no turn). An oriented cloud is a
:class:`CloudData` like any other (its labels and name those of the source),
keyed ``("oriented", source key, up, turn)`` and with ``source="oriented"``,
so studies of "the current cloud" take it as shown.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Sequence

import numpy as np
import viser.transforms as vtf

from iag.errors import InputError
from iag.data.orientation import check_rotation, check_up, rotate_points, to_y_up, up_to_y_rotation

from explorer.inputs import ORIENTED, CloudData, source_key
from explorer.state import ExplorerState

__all__ = ["Orientation", "CloudOrientation", "source_key", "quaternion_to_matrix", "describe", "ORIENTED"]

_KEY_DIGITS = 9  # turns equal to this many decimals share an encoding
_NO_TURN = 1e-7  # a drag that turned less than this (radians) is no turn


@dataclasses.dataclass(frozen=True)
class Orientation:
    """The source's up axis, then ``turn`` (a ``[3, 3]`` rotation, row by row) in the y-up frame."""

    up: str = "y"
    turn: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    @property
    def turn_matrix(self) -> np.ndarray:
        return np.array(self.turn, dtype=np.float64)

    @property
    def matrix(self) -> np.ndarray:
        """``[3, 3]`` the whole rotation from the source's frame to the shown one: ``turn @ up_to_y``."""
        return self.turn_matrix @ up_to_y_rotation(self.up)

    @property
    def turned(self) -> bool:
        """True when the free turn is not the identity."""
        return _angle(self.turn_matrix) > _NO_TURN

    @property
    def is_default(self) -> bool:
        return self.up == "y" and not self.turned


def _as_turn(matrix: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple(tuple(float(v) for v in row) for row in matrix)


def _angle(rotation: np.ndarray) -> float:
    """The angle (radians) of a rotation matrix."""
    cosine = (float(np.trace(rotation)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cosine)))


def quaternion_to_matrix(wxyz: Sequence[float]) -> np.ndarray:
    """The ``[3, 3]`` rotation of a quaternion ``(w, x, y, z)`` (viser's order), normalised first.

    Raises:
        InputError: not 4 finite numbers, or of length zero.
    """
    try:
        q = np.asarray(wxyz, dtype=np.float64).reshape(4)
    except (TypeError, ValueError):
        raise InputError(f"rotation: expected a quaternion (w, x, y, z), got {wxyz!r}") from None
    norm = float(np.linalg.norm(q)) if np.isfinite(q).all() else math.nan
    if not (math.isfinite(norm) and norm > 1e-12):
        raise InputError(f"rotation: the quaternion {q.tolist()} is not a rotation (NaN, infinite or zero)")
    return vtf.SO3(q / norm).as_matrix()


def describe(orientation: Orientation) -> str:
    """One line for the panel: the up axis and the free turn as an angle about an axis."""
    text = f"up axis **{orientation.up}**" + (" (turned y-up: x, z, -y)" if orientation.up == "z" else "")
    if orientation.turned:
        rotation = orientation.turn_matrix
        angle = _angle(rotation)
        axis = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
        if np.linalg.norm(axis) < 1e-9:  # a half turn: the axis from the symmetric part
            axis = np.sqrt(np.clip((np.diag(rotation) + 1.0) / 2.0, 0.0, None))
        axis = axis / np.linalg.norm(axis)
        text += f", turned {math.degrees(angle):.0f}° about ({axis[0]:.2f}, {axis[1]:.2f}, {axis[2]:.2f})"
    else:
        text += ", not turned"
    return text


class CloudOrientation:
    """One client's orientation of its current cloud (see the module docstring).

    Args:
        state: the client's state; its current cloud is the first source.

    Every method is safe to call from several threads; changes are applied
    one at a time.
    """

    def __init__(self, state: ExplorerState):
        self.state = state
        self._lock = threading.Lock()
        self._source: CloudData | None = None
        self._shown: CloudData | None = None  # the cloud this object last gave the state
        self._orientation = Orientation()
        with self._lock:
            self._adopt()

    # -- reading -----------------------------------------------------------

    def _adopt(self) -> None:
        """Take the state's cloud as a new, upright source when another panel has set it."""
        with self.state.lock:
            cloud = self.state.cloud
        if cloud is not self._shown:
            self._source, self._shown, self._orientation = cloud, cloud, Orientation()

    @property
    def orientation(self) -> Orientation:
        """The current cloud's orientation (upright for a cloud another panel just set)."""
        with self._lock:
            self._adopt()
            return self._orientation

    @property
    def source(self) -> CloudData | None:
        """The current cloud as read, before any orientation."""
        with self._lock:
            self._adopt()
            return self._source

    # -- changing ----------------------------------------------------------

    def set_up(self, up: str) -> bool:
        """Say which axis of the source is up (``"y"`` or ``"z"``), keeping the free turn; True if it changed.

        Raises:
            InputError: ``up`` is not ``"y"`` or ``"z"``, or there is no cloud.
        """
        up = check_up(up, "up axis")
        return self._change(lambda now: dataclasses.replace(now, up=up))

    def turn(self, rotation: np.ndarray) -> bool:
        """Turn the shown cloud by ``rotation [3, 3]`` about its centre, after its current turn; True if it changed.

        Raises:
            InputError: not a rotation, no cloud, or points that would not be
                finite (then nothing changes).
        """
        matrix = check_rotation(rotation)
        if _angle(matrix) <= _NO_TURN:
            return False
        return self._change(lambda now: dataclasses.replace(now, turn=_as_turn(matrix @ now.turn_matrix)))

    def turn_quaternion(self, wxyz: Sequence[float]) -> bool:
        """:meth:`turn` by the rotation of a quaternion ``(w, x, y, z)``, as viser's transform controls report it."""
        return self.turn(quaternion_to_matrix(wxyz))

    def reset(self) -> bool:
        """Back to the source as read (up ``"y"``, no turn); True if it changed."""
        return self._change(lambda now: Orientation())

    def restore(self, source: CloudData, orientation: Orientation) -> None:
        """Show ``source`` under ``orientation`` again (a cloud and orientation this object had before).

        Raises:
            IagError: the oriented cloud cannot be encoded (then nothing changes).
        """
        with self._lock:
            cloud = self._oriented(source, orientation)
            self.state.set_cloud(cloud)
            self._source, self._shown, self._orientation = source, cloud, orientation

    def _change(self, update) -> bool:
        with self._lock:
            self._adopt()
            if self._source is None:
                raise InputError("orientation: no point cloud yet; choose or upload one first")
            wanted = update(self._orientation)
            if wanted == self._orientation:
                return False
            cloud = self._oriented(self._source, wanted)
            self.state.set_cloud(cloud)  # raises before changing the state when the cloud cannot be encoded
            self._orientation, self._shown = wanted, cloud
            return True

    @staticmethod
    def _oriented(source: CloudData, orientation: Orientation) -> CloudData:
        """``source`` under ``orientation``: the source itself when upright, else a new cloud with its own key."""
        if orientation.is_default:
            return source
        points = to_y_up(source.points, orientation.up)  # exact, as iag.data.io.read_cloud(up=...) does
        if orientation.turned:
            points = rotate_points(points, orientation.turn_matrix, name=f"{source.name} turned")
        turn_key = tuple(round(v, _KEY_DIGITS) + 0.0 for row in orientation.turn for v in row)  # + 0.0: no -0.0
        key = (ORIENTED, source.key, orientation.up, turn_key)
        # Its own source tag: panels that look a dataset cloud up again by its key would find the unturned file.
        return dataclasses.replace(source, key=key, points=np.ascontiguousarray(points, dtype=np.float32), source=ORIENTED)
