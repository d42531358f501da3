"""viser's GUI icons read from their archive opened once, not once per icon.

viser 1.1.1 (pinned) opens ``tabler-icons.zip`` and parses its directory of
4,285 entries again for every icon it has not cached yet: about 60 ms an icon
on the 2-core development machine, so about 1 s for the fifteen icons of the
explorer's first tab, on the way to the first heatmap. :func:`install` points
viser's two GUI modules at an :class:`IconArchive` that keeps the archive open
and reads each icon once; the SVG text is the same (tests compare). The swap
goes through :func:`explorer.viser_private.icon_readers`, the one module that
touches viser's private parts.
"""

from __future__ import annotations

import logging
import threading
import zipfile
from pathlib import Path

import viser

from explorer import viser_private

__all__ = ["IconArchive", "install"]

log = logging.getLogger(__name__)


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
    """Make viser read icons through one :class:`IconArchive` (once per process; idempotent).

    On a viser other than the tested one, or one lacking the parts swapped,
    icons are left to viser's own reader: slower, never wrong.
    """
    if viser.__version__ != viser_private.TESTED_VISER:
        log.debug("viser %s: icons left to viser's own reader", viser.__version__)
        return
    try:
        readers = viser_private.icon_readers()
    except RuntimeError as exc:
        log.debug("%s", exc)
        return
    if any(isinstance(reader, IconArchive) for reader in readers.current):
        return
    readers.replace(IconArchive(readers.archive))
