"""The one place that touches viser's private parts (checked against viser 1.1.1, the pinned version).

viser has no public hook in front of its upload handlers, so
:class:`explorer.upload_guard.UploadGuard` takes them from here. Everything
private is read in :func:`upload_handlers`, which names the missing piece
if a new viser renamed it; ``tests/test_viser_private.py`` checks it on the
installed viser, so an upgrade fails that test loudly instead of silently
unguarding uploads.

Nor has it a public way to choose how GUI icons are read:
:mod:`explorer.viser_icons` swaps the reader through :func:`icon_readers`,
checked by the same test file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import viser
from viser import _gui_api, _gui_handles, _icons, _messages

__all__ = [
    "UploadHandlers", "upload_handlers", "FileTransferStartUpload", "FileTransferPart",
    "IconReaders", "icon_readers", "TESTED_VISER",
]

TESTED_VISER = "1.1.1"
FileTransferStartUpload = _messages.FileTransferStartUpload
FileTransferPart = _messages.FileTransferPart


class UploadHandlers(NamedTuple):
    """viser's upload machinery of one server."""

    states: dict  # transfer id -> {"client_id", "filename", "total_bytes", "transferred_bytes", ...}
    start: Callable[[int, Any], None]  # viser's own handler of FileTransferStartUpload
    part: Callable[[int, Any], None]  # and of FileTransferPart
    replace: Callable[[Callable[[int, Any], None], Callable[[int, Any], None]], None]  # put (start, part) in their place


def upload_handlers(server: viser.ViserServer) -> UploadHandlers:
    """viser's upload handlers of ``server`` and a way to put others in front of them.

    Raises:
        RuntimeError: this viser lacks one of the private parts (named), e.g. after an upgrade.
    """
    gui = server.gui
    needed = ("_current_file_upload_states", "_handle_file_transfer_start", "_handle_file_transfer_part", "_websock_interface")
    missing = [name for name in needed if not hasattr(gui, name)]
    if missing:
        raise RuntimeError(
            f"viser {viser.__version__} has no GuiApi.{', GuiApi.'.join(missing)} "
            f"(explorer/viser_private.py was written for viser {TESTED_VISER}); the upload guard cannot be installed"
        )
    sockets = gui._websock_interface
    for method in ("register_handler", "unregister_handler"):
        if not callable(getattr(sockets, method, None)):
            raise RuntimeError(f"viser {viser.__version__}: the websocket interface has no {method}() (written for {TESTED_VISER})")
    start, part = gui._handle_file_transfer_start, gui._handle_file_transfer_part

    def replace(new_start: Callable[[int, Any], None], new_part: Callable[[int, Any], None]) -> None:
        sockets.unregister_handler(FileTransferStartUpload, start)
        sockets.unregister_handler(FileTransferPart, part)
        sockets.register_handler(FileTransferStartUpload, new_start)
        sockets.register_handler(FileTransferPart, new_part)

    return UploadHandlers(gui._current_file_upload_states, start, part, replace)


# The modules of viser 1.1.1 that call ``svg_from_icon`` when a GUI element has an icon.
_ICON_CALLERS = (_gui_api, _gui_handles)


class IconReaders(NamedTuple):
    """How viser reads its GUI icons: ``reader(icon_name) -> SVG text``."""

    archive: Path  # viser's tabler-icons.zip: one ``{icon_name}.svg`` entry per icon
    original: Callable[[str], str]  # viser's own reader (opens the archive at every uncached icon)
    current: tuple[Callable[[str], str], ...]  # the reader each calling module uses now
    replace: Callable[[Callable[[str], str]], None]  # make every calling module use another reader


def icon_readers() -> IconReaders:
    """viser's icon archive and readers, and a way to put another reader in their place.

    Raises:
        RuntimeError: this viser lacks one of the private parts (named), e.g. after an upgrade.
    """
    missing = [f"{module.__name__}.svg_from_icon" for module in (*_ICON_CALLERS, _icons) if not callable(getattr(module, "svg_from_icon", None))]
    archive = Path(getattr(_icons, "ICONS_DIR", Path("<no viser._icons.ICONS_DIR>"))) / "tabler-icons.zip"
    if not archive.is_file():
        missing.append(str(archive))
    if missing:
        raise RuntimeError(
            f"viser {viser.__version__} has no {', '.join(missing)} "
            f"(explorer/viser_private.py was written for viser {TESTED_VISER}); icons are left to viser's own reader"
        )

    def replace(reader: Callable[[str], str]) -> None:
        for module in _ICON_CALLERS:
            module.svg_from_icon = reader

    return IconReaders(archive, _icons.svg_from_icon, tuple(module.svg_from_icon for module in _ICON_CALLERS), replace)
