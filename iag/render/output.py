"""Figures out: PNG, PDF or SVG files written atomically, their bytes, or an RGB array.

PDFs embed their fonts as TrueType (Type 42), not matplotlib's default
Type 3, which publishers' PDF checks reject; SVG text is drawn as paths, so
it looks the same without the font installed.
"""

from __future__ import annotations

import contextlib
import io
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from iag.atomic import atomic_path
from iag.errors import InputError, OutputError


FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
FIGURE_FORMATS: tuple[str, ...] = tuple(suffix[1:] for suffix in FIGURE_SUFFIXES)

_SAVING = threading.Lock()  # serialises saving_fonts (matplotlib's settings are process-wide)


@contextlib.contextmanager
def saving_fonts() -> Iterator[None]:
    """A context in which ``savefig`` embeds fonts as this module says (TrueType in PDFs, paths in SVGs).

    matplotlib reads these from its global settings while saving, so the
    settings are changed (and restored) by one thread at a time.
    """
    from matplotlib import rc_context

    with _SAVING, rc_context({"pdf.fonttype": 42, "svg.fonttype": "path"}):
        yield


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
    with atomic_path(path) as tmp, saving_fonts():
        figure.savefig(tmp, format=suffix[1:], dpi=figure.dpi, facecolor=figure.get_facecolor())
    return path


def figure_bytes(figure, fmt: str) -> bytes:
    """``figure`` as ``"png"``, ``"pdf"`` or ``"svg"`` bytes at its own dpi (PNG: its exact pixel size)."""
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FIGURE_FORMATS:
        raise InputError(f"format: {fmt!r}, expected one of {', '.join(FIGURE_FORMATS)}")
    buffer = io.BytesIO()
    with saving_fonts():
        figure.savefig(buffer, format=fmt, dpi=figure.dpi, facecolor=figure.get_facecolor())
    return buffer.getvalue()


def figure_to_image(figure) -> np.ndarray:
    """The figure drawn as an RGB array ``[H, W, 3]`` uint8."""
    canvas = figure.canvas
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
