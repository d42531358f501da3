"""Figures out: PNG, PDF or SVG files written atomically, or an RGB array.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from iag.atomic import atomic_path
from iag.errors import InputError, OutputError


FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def save_figure(figure, path: str | Path) -> Path:
    """Write ``figure`` to ``path`` (``.png``, ``.pdf`` or ``.svg``) atomically; returns the path.

    The PNG has the figure's exact pixel size (no tight cropping), so panel
    geometry is as :func:`render_grid` laid it out.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FIGURE_SUFFIXES:
        raise InputError(f"{path}: expected a {', '.join(FIGURE_SUFFIXES)} file, got {suffix or 'no suffix'!r}")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, expected a file name")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format=suffix[1:], dpi=figure.dpi, facecolor=figure.get_facecolor())
    return path


def figure_to_image(figure) -> np.ndarray:
    """The figure drawn as an RGB array ``[H, W, 3]`` uint8."""
    canvas = figure.canvas
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
