"""What a browser tab shows while ``iag-explore`` loads its models: the step under way and a progress bar.

The command serves the page first and loads torch, the checkpoints and the
dataset index after (see :mod:`explorer.launch`). A tab that connects in the
meantime gets this screen; the app's own GUI replaces it, in the same tab and
without a reload, once the models are ready. A loading error is shown here
too, before the command exits with it.

This module imports viser only: it is on the path to the first page.
"""

from __future__ import annotations

import logging
import threading

import viser

__all__ = ["LoadingScreen"]

log = logging.getLogger(__name__)


class LoadingScreen:
    """The loading state of every tab that connects before the app is ready.

    Args:
        server: the running viser server.
        title: what is being loaded, e.g. ``"loading model demo_model"``.

    :meth:`step` moves every tab's progress on; :meth:`fail` shows an error;
    :meth:`finish` stops showing the screen to new tabs, and :meth:`remove`
    takes it off one tab once that tab's real GUI is built.
    """

    def __init__(self, server: viser.ViserServer, title: str):
        self.title = title
        self._step = "starting"
        self._percent = 0.0
        self._error: str | None = None
        self._finished = False
        self._lock = threading.Lock()
        self._shown: dict[int, tuple[viser.GuiMarkdownHandle, viser.GuiProgressBarHandle]] = {}
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    @property
    def tabs(self) -> int:
        """Tabs showing the screen now."""
        with self._lock:
            return len(self._shown)

    def _text(self) -> str:
        if self._error is not None:
            return f"**iag-explore could not start**\n\n{self._error}\n\nThe command has stopped; fix the input and run it again."
        return f"**iag-explore**: {self.title} ...\n\n{self._step}"

    def _connect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            if self._finished or client.client_id in self._shown:
                return
            text = client.gui.add_markdown(self._text())
            # Not animated: the stripes make a browser without a GPU repaint all the time, slowing the loading it waits for.
            bar = client.gui.add_progress_bar(self._percent, animated=False, color="red" if self._error else None)
            self._shown[client.client_id] = (text, bar)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._shown.pop(client.client_id, None)

    def step(self, what: str, fraction: float) -> None:
        """Show ``what`` is being done, ``fraction`` (0..1) of the way, in every tab."""
        log.info("%s", what)
        with self._lock:
            self._step = what
            self._percent = float(min(max(fraction, 0.0), 1.0) * 100.0)
            for text, bar in self._shown.values():
                text.content = self._text()
                bar.value = self._percent

    def fail(self, message: str) -> None:
        """Show ``message`` as the reason the command stops, in every tab (and in tabs opened now)."""
        with self._lock:
            self._error = message
            self._percent = 100.0
            for text, bar in self._shown.values():
                text.content = self._text()
                bar.value = self._percent
                bar.color = "red"

    def finish(self) -> None:
        """Tabs that connect from now on get the app's GUI only."""
        with self._lock:
            self._finished = True

    def remove(self, client_id: int) -> None:
        """Take the screen off one tab (its GUI is built)."""
        with self._lock:
            shown = self._shown.pop(client_id, None)
        if shown is not None:
            for handle in shown:
                handle.remove()
