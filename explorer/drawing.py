"""Drawing the subject and object boxes with the mouse, on any image plane of the scene.

The main view's interaction image is one such plane; a study's lead image
(the one image a grid of clouds is grounded through) is another, so boxes can
be drawn while the grid replaces the main view. Each plane faces +z at some
depth and maps a world point on it to image pixels. While ``Draw`` is
``subject`` or ``object`` every attached plane takes left-drags (the camera
does not orbit during one); with ``Draw`` off none does.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import viser

from iag.errors import IagError

from explorer.session import ClientSession
from explorer.state import BOX_NAMES

__all__ = ["BoxDrawing", "box_drawing", "plane_pixel_mapping"]

log = logging.getLogger(__name__)

ToPixel = Callable[[np.ndarray], tuple[float, float]]


def plane_pixel_mapping(centre, render_size: tuple[float, float], image_size: tuple[int, int]) -> ToPixel:
    """World point -> pixel for an image plane centred at ``centre``, ``render_size`` (w, h) in world
    units, facing +z with image x to world +x and image y to world -y."""
    cx, cy = float(centre[0]), float(centre[1])
    (rw, rh), (width, height) = render_size, image_size

    def to_pixel(point: np.ndarray) -> tuple[float, float]:
        return ((point[0] - cx) / rw + 0.5) * width, (-(point[1] - cy) / rh + 0.5) * height

    return to_pixel


class _Plane:
    def __init__(self, handle: viser.ImageHandle, to_pixel: ToPixel, depth: float):
        self.handle, self.to_pixel, self.depth = handle, to_pixel, depth
        self.dragging = False


class BoxDrawing:
    """A tab's drawable planes; :meth:`set_mode` follows the ``Draw`` dropdown."""

    def __init__(self, session: ClientSession):
        self.session = session
        self._planes: dict[int, _Plane] = {}

    def attach(self, handle: viser.ImageHandle, to_pixel: ToPixel, depth: float = 0.0) -> None:
        """Make ``handle`` drawable (again, with a new mapping if it moved)."""
        plane = self._planes.get(id(handle))
        if plane is not None:
            plane.to_pixel, plane.depth = to_pixel, depth
            return
        plane = self._planes[id(handle)] = _Plane(handle, to_pixel, depth)
        self._follow(plane)

    def detach(self, handle: viser.ImageHandle) -> None:
        self._planes.pop(id(handle), None)

    def set_mode(self, mode: str) -> None:
        self.session.state.set_draw_mode(mode)
        for plane in list(self._planes.values()):
            self._follow(plane)

    def _follow(self, plane: _Plane) -> None:
        drawing = self.session.state.draw_mode != "off"
        try:
            if drawing and not plane.dragging:
                plane.handle.on_drag(self._drag_handler(plane))
                plane.dragging = True
            elif not drawing and plane.dragging:
                plane.handle.remove_drag_callback("all")
                plane.dragging = False
        except Exception:  # a node removed meanwhile (a study closed)
            log.debug("drag callback change on a removed node", exc_info=True)

    def _drag_handler(self, plane: _Plane):
        session, state = self.session, self.session.state

        def pointer_pixel(event) -> tuple[float, float]:
            """The pixel under the pointer: the ray from the camera through the drag point, met with the plane."""
            end = np.asarray(event.end_position, dtype=np.float64)
            try:
                camera = np.asarray(event.client.camera.position, dtype=np.float64)
                direction = end - camera
                t = (plane.depth - camera[2]) / direction[2] if abs(direction[2]) > 1e-9 else -1.0
                if t > 0:
                    return plane.to_pixel(camera + t * direction)
            except Exception:  # no camera state yet: the drag point itself
                pass
            return plane.to_pixel(end)

        async def on_drag(event) -> None:
            # Async: drag phases then arrive in order on the event loop; the work here is small.
            which = state.draw_mode
            if which not in BOX_NAMES or state.image is None:
                return
            x0, y0 = plane.to_pixel(np.asarray(event.start_position, dtype=np.float64))
            x1, y1 = pointer_pixel(event)
            try:
                state.set_box(which, (x0, y0, x1, y1))
            except IagError as exc:
                session.notify("Box not set", str(exc), error=True)
                return
            session.changed("boxes")

        return on_drag


def box_drawing(session: ClientSession) -> BoxDrawing:
    """The tab's :class:`BoxDrawing`, made on first use."""
    return session.shared(BoxDrawing, lambda: BoxDrawing(session))[0]
