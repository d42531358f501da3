"""One client's studies: the one on show, running a request in the background, showing and hiding it.
"""

from __future__ import annotations

import logging
import math
import threading

import numpy as np

from iag.errors import IagError

from explorer.drawing import box_drawing
from explorer.session import INPUT_CHANGES, ClientSession
from explorer.studies.computing import cell_colours
from explorer.studies.layout import GridLayout
from explorer.studies.requests import Study, StudyRequest
from explorer.studies.computing import run_study
from explorer.studies.layout import camera_pose
from explorer.studies.scene import StudyScene, main_view_nodes

log = logging.getLogger(__name__)


class StudyState:
    """One tab's study: the request, the computed study, and its drawing.

    Panels call :meth:`ask` or :meth:`close`; the session's worker calls
    :meth:`compute` and :meth:`redraw` (registered when made by :func:`study_state`).
    """

    def __init__(self, session: ClientSession):
        self.session = session
        self.scene = StudyScene(session.client.scene, box_drawing(session))
        self.lock = threading.Lock()
        self.request: StudyRequest | None = None
        self.study: Study | None = None
        self.version = 0  # bumped for every new study (or its removal)
        self.problem: str | None = None
        self.columns: int | None = None
        self.follow = True  # re-run the shown study when an input changes
        self.runs = 0  # studies computed (tests wait on it)
        self._drawn = 0
        self._framed: tuple[float, float] | None = None
        self._saved_camera: tuple | None = None
        self._main_hidden = False

    # -- asked by panels ---------------------------------------------------

    def ask(self, request: StudyRequest) -> None:
        """Compute and show ``request`` (in the worker)."""
        with self.lock:
            self.request = request
        self.session.changed("study")

    def close(self) -> None:
        """Back to the main view."""
        with self.lock:
            self.request = None
        self.session.changed("study")

    def set_columns(self, columns: int | None) -> None:
        with self.lock:
            self.columns = columns or None
        self.session.changed("layout")

    # -- in the worker -----------------------------------------------------

    def compute(self, changes: frozenset[str]) -> None:
        with self.lock:
            request = self.request
            wanted = "study" in changes or (self.follow and request is not None and bool(changes & INPUT_CHANGES))
        if not wanted:
            return
        if request is None:
            with self.lock:
                if self.study is not None:
                    self.study, self.problem = None, None
                    self.version += 1
            return
        try:
            study = run_study(request, self.session.context, self.session.state)
        except IagError as exc:
            with self.lock:
                self.problem = str(exc)
            if "study" in changes:
                self.session.notify("Study not run", str(exc), error=True)
            return
        log.info("%s: %d copies in %.0f ms", study.kind, len(study.cells), 1000 * study.seconds)
        with self.lock:
            if self.request is request:  # else a newer request came in meanwhile; its pass follows
                self.study, self.problem = study, None
                self.version += 1
                self.runs += 1

    def redraw(self, changes: frozenset[str]) -> None:
        state = self.session.state
        with self.lock:
            study, version, columns = self.study, self.version, self.columns
        if study is None:
            if self._main_hidden:
                self.scene.clear()
                self._show_main()
            return
        if not self._main_hidden:
            self._saved_camera = self._camera_now()
        if version != self._drawn or changes & {"display", "compare", "layout"}:
            colours = [cell_colours(cell, state) for cell in study.cells]
            layout = self.scene.show(study, colours, state.point_size, columns=columns, new_images=version != self._drawn)
            self._drawn = version
            if self._framed != layout.size:
                self._frame(layout)
        self._hide_main()

    # -- main view and camera ---------------------------------------------

    def _hide_main(self) -> None:
        # The main panels' redraws ran first in this pass and may have shown their nodes again.
        for node in main_view_nodes(self.session):
            node.visible = False
        self._main_hidden = True

    def _show_main(self) -> None:
        view = self.session.view
        view.image.visible = True
        view.labels["image"].visible = True
        view.labels["prediction"].visible = True
        self._main_hidden = False
        self._framed = None
        if self._saved_camera is not None:
            self._move_camera(*self._saved_camera)
        # The other nodes' visibility is their panels' to decide.
        self.session.changed("grounding", "display", "compare", "selection")

    def _camera_now(self) -> tuple | None:
        try:
            camera = self.session.client.camera
            if camera.update_timestamp <= 0:
                return None
            return (np.asarray(camera.position), np.asarray(camera.look_at), np.asarray(camera.up_direction))
        except Exception:  # no camera reported yet (a tab that just opened)
            return None

    def _move_camera(self, position, look_at, up=None) -> None:
        try:
            camera = self.session.client.camera
            if up is not None:
                camera.up_direction = tuple(float(v) for v in up)
            camera.look_at = tuple(float(v) for v in look_at)
            camera.position = tuple(float(v) for v in position)
        except Exception:  # a closed tab
            log.debug("camera not moved", exc_info=True)

    def _frame(self, layout: GridLayout) -> None:
        fov, aspect = math.radians(50.0), 1.2
        try:
            camera = self.session.client.camera
            if camera.update_timestamp > 0:
                fov, aspect = float(camera.fov), camera.image_width / max(1, camera.image_height)
        except Exception:
            pass
        position, look_at = camera_pose(layout, fov, aspect)
        self._move_camera(position, look_at, (0.0, 1.0, 0.0))
        self._framed = layout.size


def study_state(session: ClientSession) -> StudyState:
    """The tab's :class:`StudyState`, made (and wired to the session's passes) on first use."""
    found, made = session.shared(StudyState, lambda: StudyState(session))
    if made:
        session.on_compute(found.compute)
        session.on_redraw(found.redraw)
    return found
