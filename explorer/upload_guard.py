"""Bounds on what an upload can cost the server, enforced as viser receives it.

viser buffers every part of an upload in memory and hands the panel the
whole file only at the end, so a size check in the panel comes after the
memory is spent. :class:`UploadGuard` sits in front of viser's two upload
message handlers (viser 1.1.1, pinned; taken from :mod:`explorer.viser_private`): it refuses a transfer whose declared
size is over the cap when it starts, drops a transfer whose parts add up to
more than it declared, and lets each client have only a few transfers in
flight. A refused transfer is never buffered; its later parts are ignored.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import viser

from explorer.viser_private import FileTransferPart, FileTransferStartUpload, upload_handlers

__all__ = ["UploadGuard", "MAX_TRANSFERS_PER_CLIENT"]

log = logging.getLogger(__name__)

MAX_TRANSFERS_PER_CLIENT = 2

Refused = Callable[[int, str, str], None]  # (client id, file name as sent, why)


class UploadGuard:
    """Install the bounds on ``server``; ``on_refused(client_id, filename, why)`` tells the user."""

    def __init__(self, server: viser.ViserServer, max_bytes: int, on_refused: Refused) -> None:
        self.max_bytes = int(max_bytes)
        self.refused = 0
        self._on_refused = on_refused
        self._lock = threading.Lock()
        handlers = upload_handlers(server)  # viser's private parts, read in one place
        self._states: dict = handlers.states
        self._start = handlers.start
        self._part = handlers.part
        handlers.replace(self._on_start, self._on_part)

    def in_flight(self, client_id: int | None = None) -> int:
        """Transfers being received (by one client, or by all)."""
        return sum(1 for state in list(self._states.values()) if client_id is None or state["client_id"] == client_id)

    def _refuse(self, client_id: int, filename: str, why: str) -> None:
        self.refused += 1
        log.warning("upload refused: %s", why)
        try:
            self._on_refused(client_id, filename, why)
        except Exception:  # telling the user must never break the message loop
            log.exception("reporting a refused upload failed")

    def _on_start(self, client_id: int, message: FileTransferStartUpload) -> None:
        size, parts = message.size_bytes, message.part_count
        with self._lock:
            if not isinstance(size, int) or not isinstance(parts, int) or size < 0 or parts < 0 or parts > max(size, 1):
                why = "the upload's size and part count do not add up"
            elif size > self.max_bytes:
                cap = f"{self.max_bytes / 1e6:g} MB" if self.max_bytes >= 1_000_000 else f"{self.max_bytes:,} bytes"
                why = f"{size:,} bytes, more than the {cap} accepted"
            elif self.in_flight(client_id) >= MAX_TRANSFERS_PER_CLIENT:
                why = f"at most {MAX_TRANSFERS_PER_CLIENT} uploads at once; wait for the others to finish"
            else:
                self._start(client_id, message)
                return
        self._refuse(client_id, message.filename, why)

    def _on_part(self, client_id: int, message: FileTransferPart) -> None:
        state = self._states.get(message.transfer_uuid)
        if state is None:
            return  # refused, dropped or unknown: nothing is buffered
        if state["client_id"] != client_id:
            return  # another client's transfer
        content = message.content if isinstance(message.content, (bytes, bytearray)) else b""
        if state["transferred_bytes"] + len(content) > state["total_bytes"]:
            self._states.pop(message.transfer_uuid, None)
            self._refuse(client_id, state["filename"], "the upload sent more bytes than it declared")
            return
        self._part(client_id, message)
