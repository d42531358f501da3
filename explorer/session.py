"""One connected browser tab: its state, its scene, and the loop that keeps them in step.

Panels change the :class:`~explorer.state.ExplorerState` and call
:meth:`ClientSession.changed` with what changed. A single worker thread per
client then grounds (when an input of the network changed) and calls every
panel's redraw function, in one ``client.atomic()`` block. Requests that
arrive while it works are merged, so a fast drag on the image re-grounds as
often as the CPU allows and always ends on the latest box.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TypeVar
from concurrent.futures import ThreadPoolExecutor

import viser

from explorer.changes import INPUT_CHANGES, Change, check_changes
from explorer.scene import SceneView
from explorer.context import ExplorerContext
from explorer.state import ExplorerState

__all__ = ["ClientSession", "Change", "INPUT_CHANGES", "Redraw"]

log = logging.getLogger(__name__)

Redraw = Callable[[frozenset[Change]], None]
T = TypeVar("T")


class ClientSession:
    """The explorer of one client: per-client state, scene handles and GUI redraws.

    Args:
        client: the viser client (its ``gui`` and ``scene`` are this tab's own).
        context: what all clients share.
    """

    def __init__(self, client: viser.ClientHandle, context: ExplorerContext):
        self.client = client
        self.context = context
        self.state = ExplorerState(context)
        self.view = SceneView(client.scene)
        self._redraws: list[Redraw] = []
        self._computes: list[Redraw] = []
        self._starters: list[Callable[[], None]] = []
        self._lock = threading.Lock()
        self._pending: set[str] = set()
        self._scheduled = False
        self._idle = threading.Event()
        self._idle.set()
        self._closed = False
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"explorer-client-{client.client_id}")
        self.updates = 0  # completed update passes (tests wait on it)
        self.last_pass_seconds = 0.0  # server time of the last pass: grounding and every redraw
        # Objects several panels of this tab share, one per type (e.g. the studies); see shared().
        self.panel_data: dict[object, object] = {}
        self._notice = None  # the notification on show: a new one replaces it, so they never pile up
        self._later: dict[Change, threading.Timer] = {}  # passes asked for after a pause (see later())

    # -- wiring ------------------------------------------------------------

    def on_redraw(self, redraw: Redraw) -> Redraw:
        """Register ``redraw(changes)``, called after every update pass (usable as a decorator)."""
        self._redraws.append(redraw)
        return redraw

    def on_compute(self, compute: Redraw) -> Redraw:
        """Register ``compute(changes)``, run in every pass after the grounding and before the redraws.

        Slow work of a panel (a study) goes here: it runs outside the atomic
        block, so the tab's other messages are not held back while it works.
        """
        self._computes.append(compute)
        return compute

    def shared(self, kind: type[T], make: Callable[[], T]) -> tuple[T, bool]:
        """The tab's one object of type ``kind``, made by ``make()`` on first use; and whether it was just made.

        Keyed by the type, not by a string, so a panel cannot mistype another's key.
        """
        with self._lock:
            found = self.panel_data.get(kind)
            if found is not None:
                return found, False  # type: ignore[return-value]
        made = make()
        if not isinstance(made, kind):
            raise TypeError(f"shared({kind.__name__}): make() gave a {type(made).__name__}")
        with self._lock:
            found = self.panel_data.setdefault(kind, made)
        return found, found is made  # type: ignore[return-value]

    def on_start(self, start: Callable[[], None]) -> Callable[[], None]:
        """Register ``start()``, called once when every panel is built (e.g. to pick a first sample)."""
        self._starters.append(start)
        return start

    def start(self) -> None:
        """Run the registered start functions, then one full redraw."""
        for start in self._starters:
            start()
        self.changed(Change.IMAGE, Change.BOXES, Change.CLOUD, Change.DISPLAY, Change.COMPARE, Change.SELECTION)

    def notify(self, title: str, body: str, *, error: bool = False) -> None:
        """Show a notification in this tab only, in place of the one on show (they replace, never pile up); a server
        folder in ``body`` (an error naming a file) shows as its last part only."""
        body = self.context.page_text(body)
        with self._lock:
            before, self._notice = self._notice, None
        try:
            if before is not None:
                before.remove()
            notice = self.client.add_notification(title, body, color="red" if error else "blue",
                                                  auto_close_seconds=None if error else 6.0)
        except Exception:  # a tab that just closed; nothing to tell
            log.debug("notification to a closed client dropped", exc_info=True)
            return
        with self._lock:
            self._notice = notice

    def later(self, seconds: float, change: Change) -> None:
        """Schedule a pass for ``change`` once ``seconds`` have passed without another call for it.

        Work a fast drag would only repeat (the grounding with the photo hidden) waits for the drag to pause.
        The tab counts as busy (:meth:`wait_idle`) until that pass has run.
        """
        change = next(iter(check_changes([change])))
        with self._lock:
            if self._closed:
                return
            waiting = self._later.pop(change, None)
            timer = threading.Timer(seconds, self._run_later, args=(change,))
            timer.daemon = True
            self._later[change] = timer
            self._idle.clear()
        if waiting is not None:
            waiting.cancel()
        timer.start()

    def _run_later(self, change: Change) -> None:
        with self._lock:
            if self._later.get(change) is not threading.current_thread():
                return  # a later call replaced this one
            self._later.pop(change)
        self.changed(change)

    # -- the update loop ---------------------------------------------------

    def changed(self, *changes: Change | str) -> None:
        """Schedule an update pass for ``changes`` (returns at once).

        Raises:
            ValueError: a topic that is not a :class:`~explorer.changes.Change`.
        """
        changes = check_changes(changes)
        with self._lock:
            if self._closed:
                return
            self._pending.update(changes)
            self._idle.clear()
            if self._scheduled:
                return
            self._scheduled = True
        self._worker.submit(self._run)

    def update_now(self, *changes: Change | str) -> None:
        """Run an update pass for ``changes`` in this thread (start-up and tests)."""
        changes = check_changes(changes)
        with self._lock:
            self._pending.update(changes)
        self._pass()

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until no update is pending or running; False on timeout."""
        return self._idle.wait(timeout)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._pending.clear()
            timers, self._later = list(self._later.values()), {}
        for timer in timers:
            timer.cancel()
        self._worker.shutdown(wait=False, cancel_futures=True)
        self._idle.set()

    def _run(self) -> None:
        with self._lock:
            self._scheduled = False
        try:
            self._pass()
        finally:
            with self._lock:
                if not self._pending and not self._scheduled and not self._later:
                    self._idle.set()

    def _pass(self) -> None:
        with self._lock:
            changes = frozenset(self._pending)
            self._pending.clear()
        if not changes:
            return
        started = time.perf_counter()
        if changes & INPUT_CHANGES:
            self.state.ground()
            changes = changes | {Change.GROUNDING}
        for compute in self._computes:
            try:
                compute(changes)
            except Exception as exc:  # as for redraws: the tab stays up
                log.exception("compute failed")
                self.notify("Error", f"{type(exc).__name__}: {exc}", error=True)
        try:
            with self.client.atomic():
                for redraw in self._redraws:
                    redraw(changes)
        except Exception as exc:  # a redraw bug must not take the tab down
            log.exception("redraw failed")
            self.notify("Display error", f"{type(exc).__name__}: {exc}", error=True)
        self.last_pass_seconds = time.perf_counter() - started
        if self.updates == 0:
            log.info("tab %d: first update pass in %.2f s", self.client.client_id, self.last_pass_seconds)
        self.updates += 1
