"""Boxes: draw the subject and object boxes with the mouse on the image plane, or type them.

The image stands in the 3D scene as a plane. With ``Draw`` set to
``subject`` or ``object``, a left-drag on the plane draws that box from the
press point to the pointer (the camera does not orbit while it does; a
study's lead image takes drags the same way, see :mod:`explorer.drawing`); with
``Draw`` off, the plane is an ordinary scene object and a click on one of the
4x4 object regions picks that column of phi. The four numbers of each box
(image pixels) can be edited by hand; every box is clamped into the image.
"""

from __future__ import annotations

import logging

import numpy as np
import viser

from iag.errors import IagError

from explorer.drawing import box_drawing
from explorer.figures import object_regions, region_of_pixel
from explorer.panels import user_event
from explorer.scene import IMAGE_CENTRE
from explorer.session import ClientSession
from explorer.state import BOX_NAMES, DRAW_MODES

__all__ = ["build_boxes_panel"]

log = logging.getLogger(__name__)

_CORNERS = ("x1", "y1", "x2", "y2")


def build_boxes_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, view = session.state, session.view

    with gui.add_folder("Boxes"):
        gui.add_markdown(
            "Pick a box to draw, then drag on the image in the 3D view. "
            "With drawing off, click a cell of the object box to pick that column of phi."
        )
        mode = gui.add_dropdown("Draw", DRAW_MODES, initial_value=state.draw_mode, hint="the box a drag on the image draws")
        has_subject = gui.add_checkbox("Subject box", True, hint="the network takes zeros when there is no subject box")
        fields: dict[str, list[viser.GuiNumberHandle]] = {}
        for which, title in (("subject", "Subject (yellow)"), ("object", "Object (red)")):
            with gui.add_folder(title):
                fields[which] = [gui.add_number(f"{which} {corner}", 0.0, min=0.0, step=1.0) for corner in _CORNERS]
        reset = gui.add_button("Reset to the image's boxes", icon=viser.Icon.RESTORE)

    # -- drawing with the mouse --------------------------------------------

    drawing = box_drawing(session)
    drawing.attach(view.image, view.world_to_pixel, depth=float(IMAGE_CENTRE[2]))

    @view.image.on_click
    def _(event) -> None:
        if state.draw_mode != "off" or state.image is None or state.boxes["object"] is None:
            return
        hit = view.ray_to_pixel(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
        if hit is None:
            return
        column = region_of_pixel(object_regions(state.boxes["object"], state.image.size), *hit)
        if column is not None:
            state.select(row=state.selected_row, column=column)
            session.changed("selection")

    @mode.on_update
    def _(event) -> None:
        drawing.set_mode(mode.value)

    # -- typing the numbers ------------------------------------------------

    def typed(which: str) -> None:
        values = tuple(float(f.value) for f in fields[which])
        try:
            state.set_box(which, values)
        except IagError as exc:
            session.notify("Box not set", str(exc), error=True)
        session.changed("boxes")

    for which in BOX_NAMES:
        for handle in fields[which]:

            @handle.on_update
            def _(event, which=which) -> None:
                if user_event(event):
                    typed(which)

    @has_subject.on_update
    def _(event) -> None:
        if not user_event(event) or state.image is None:
            return
        if has_subject.value and state.boxes["subject"] is None:
            width, height = state.image.size
            state.set_box("subject", (0.05 * width, 0.05 * height, 0.35 * width, 0.6 * height))
        elif not has_subject.value:
            state.set_box("subject", None)
        session.changed("boxes")

    @reset.on_click
    def _(event) -> None:
        state.reset_boxes()
        session.changed("boxes")

    # -- redraw --------------------------------------------------------------

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        image = state.image
        if image is None:
            return
        if "image" in changes:
            view.show_image(image.image)
        if not changes & {"image", "boxes", "selection"}:
            return
        subject, obj = state.boxes["subject"], state.boxes["object"]
        for which, box in (("subject", subject), ("object", obj)):
            for handle in fields[which]:
                handle.disabled = box is None
            if box is not None:
                for handle, value in zip(fields[which], box):
                    handle.value = round(float(value), 1)
        has_subject.value = subject is not None
        regions = object_regions(obj, image.size) if obj is not None and state.show_regions else None
        view.show_boxes(subject, obj, regions, state.selected_column if regions is not None else None)
