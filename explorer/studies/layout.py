"""Where a study's copies stand: the grid in world units and a camera that frames it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from iag.errors import InputError


# Grid geometry in world units: a normalised cloud fits a sphere of radius 1.
MAX_CELLS = 24  # most copies of a study in the scene
_CELL_WIDTH = 2.5


_CELL_HEIGHT = 2.9  # room for a label above and below


_THUMB_WIDTH = 1.6  # extra width of a cell that shows its image beside the cloud


_THUMB_HEIGHT = 1.8


LEAD_HEIGHT = 2.0


LEAD_MAX_WIDTH = 2.4


@dataclass(frozen=True)
class GridLayout:
    """Where a study's copies go: row-major from the top left, centred on the origin."""

    positions: np.ndarray  # [C, 3] the copies' centres
    lead: np.ndarray | None  # [3] the centre of the lead image, left of the first column
    thumb_offset: np.ndarray  # [3] a thumbnail's centre relative to its copy
    thumb_size: tuple[float, float]  # its largest width and height
    size: tuple[float, float]  # width and height of everything, world units
    columns: int


def grid_layout(count: int, *, columns: int | None = None, thumbnails: bool = False, lead: bool = False) -> GridLayout:
    """Positions of ``count`` copies in a grid.

    Args:
        count: copies, 1..:data:`MAX_CELLS`.
        columns: copies per row; None: one row up to 4, else about 4:3.
        thumbnails: each copy has its image on its left (wider cells).
        lead: room for one image left of the grid.

    Raises:
        InputError: a count or column number out of range.
    """
    if not 1 <= count <= MAX_CELLS:
        raise InputError(f"study: {count} copies, expected 1..{MAX_CELLS}")
    if columns is None or columns == 0:
        columns = count if count <= 4 else math.ceil(math.sqrt(count * 4.0 / 3.0))
    if not 1 <= columns <= MAX_CELLS:
        raise InputError(f"columns: {columns}, expected 1..{MAX_CELLS} (0: automatic)")
    columns = min(columns, count)
    rows = math.ceil(count / columns)
    width = _CELL_WIDTH + (_THUMB_WIDTH if thumbnails else 0.0)
    index = np.arange(count)
    # The cloud sits right of its thumbnail, so a cell's centre is shifted by half the thumbnail.
    shift = _THUMB_WIDTH / 2.0 if thumbnails else 0.0
    x = (index % columns) * width + shift
    y = -(index // columns) * _CELL_HEIGHT
    total_w = columns * width
    total_h = rows * _CELL_HEIGHT
    left = -width / 2.0
    lead_width = LEAD_MAX_WIDTH + 0.3 if lead else 0.0
    # Centre everything (lead included) on the origin.
    x0 = (left - lead_width + left + total_w) / 2.0
    y0 = -(rows - 1) * _CELL_HEIGHT / 2.0
    positions = np.stack([x - x0, y - y0, np.zeros(count)], axis=1)
    lead_position = np.array([left - lead_width / 2.0 - x0, 0.0, 0.0]) if lead else None
    thumb = np.array([-(_CELL_WIDTH + _THUMB_WIDTH) / 2.0 + 0.1, 0.0, 0.0])
    return GridLayout(positions, lead_position, thumb, (_THUMB_WIDTH - 0.15, _THUMB_HEIGHT),
                      (total_w + lead_width, total_h), columns)


def camera_pose(layout: GridLayout, fov: float, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """``(position, look_at)`` of a camera on +z that sees the whole grid (vertical ``fov`` in radians)."""
    width, height = layout.size
    half = math.tan(fov / 2.0)
    distance = max(height / 2.0 / half, width / 2.0 / (half * max(aspect, 0.1))) * 1.05 + 1.0
    look_at = np.zeros(3)
    return np.array([0.0, 0.04 * distance, distance]), look_at
