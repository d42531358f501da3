"""One explorer tab without a browser, for tests and benchmarks.

:class:`HeadlessClient` stands in for a viser client: the GUI and scene are
the server's global ones (sent to any browser that connects), notifications
and downloads are recorded. :func:`headless_session` builds every tab of the
sidebar on it, as a connecting browser would get, and runs the start-up pass.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator

import viser

from explorer.context import ExplorerContext

__all__ = ["HeadlessClient", "headless_session"]


class HeadlessClient:
    """What :class:`explorer.session.ClientSession` uses of a viser client."""

    client_id = 0

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.gui = server.gui
        self.scene = server.scene
        self.notes: list[tuple[str, str]] = []  # (title, body) of every notification
        self.downloads: list[tuple[str, bytes]] = []  # (file name, content) of every download

    def atomic(self):
        return self.server.atomic()

    def add_notification(self, title: str, body: str, **kwargs) -> None:
        self.notes.append((title, body))

    def send_file_download(self, filename: str, content: bytes, **kwargs) -> None:
        self.downloads.append((filename, bytes(content)))


@contextlib.contextmanager
def headless_session(context: ExplorerContext, *, timeout: float = 120.0) -> Iterator:
    """A :class:`~explorer.session.ClientSession` with the whole sidebar built, on a loopback server of its own."""
    from explorer.app import build_client_gui
    from explorer.session import ClientSession

    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    session = ClientSession(HeadlessClient(server), context)
    try:
        build_client_gui(session)
        session.start()
        session.wait_idle(timeout)
        yield session
    finally:
        session.close()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
