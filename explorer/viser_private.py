"""The one place that touches viser's private parts (checked against viser 1.1.1, the pinned version).

viser has no public hook in front of its upload handlers, so
:class:`explorer.upload_guard.UploadGuard` takes them from here. Everything
private is read in :func:`upload_handlers`, which names the missing piece
if a new viser renamed it; ``tests/test_viser_private.py`` checks it on the
installed viser, so an upgrade fails that test loudly instead of silently
unguarding uploads.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import viser
from viser import _messages

__all__ = ["UploadHandlers", "upload_handlers", "FileTransferStartUpload", "FileTransferPart", "TESTED_VISER"]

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
