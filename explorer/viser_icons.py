"""viser's GUI icons read from their archive opened once, not once per icon.

viser 1.1.1 (pinned) opens ``tabler-icons.zip`` and parses its directory of
4,285 entries again for every icon it has not cached yet: about 60 ms an icon
on the 2-core development machine, so about 1 s for the fifteen icons of the
explorer's first tab, on the way to the first heatmap. :func:`install` points
viser's two GUI modules at an :class:`IconArchive` that keeps the archive open
and reads each icon once; the SVG text is the same (tests compare).
"""

from __future__ import annotations

import logging
import threading
import zipfile
from pathlib import Path

import viser
from viser import _gui_api, _gui_handles, _icons

__all__ = ["IconArchive", "install"]

log = logging.getLogger(__name__)

_PATCHED = (_gui_api, _gui_handles)  # the modules that call ``svg_from_icon`` (viser 1.1.1)


class IconArchive:
    """``archive(icon_name) -> str``: an icon's SVG, the archive opened at the first call and kept open."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._lock = threading.Lock()
        self._zip: zipfile.ZipFile | None = None
        self._svgs: dict[str, str] = {}

    def __call__(self, icon_name: str) -> str:
        assert isinstance(icon_name, str)
        with self._lock:
            svg = self._svgs.get(icon_name)
            if svg is None:
                if self._zip is None:
                    self._zip = zipfile.ZipFile(self.path)
                svg = self._svgs[icon_name] = self._zip.read(f"{icon_name}.svg").decode("utf-8")
            return svg


def install() -> None:
    """Make viser read icons through one :class:`IconArchive` (once per process; idempotent)."""
    if any(isinstance(getattr(module, "svg_from_icon", None), IconArchive) for module in _PATCHED):
        return
    path = _icons.ICONS_DIR / "tabler-icons.zip"
    if viser.__version__ != "1.1.1" or not path.is_file() or not all(hasattr(m, "svg_from_icon") for m in _PATCHED):
        log.debug("viser %s: icons left to viser's own reader", viser.__version__)
        return
    archive = IconArchive(path)
    for module in _PATCHED:
        module.svg_from_icon = archive
