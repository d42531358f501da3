"""Boxes: draw the subject and object boxes with the mouse on the image plane, or type them.

The image stands in the 3D scene as a plane. With ``Draw`` set to
``subject`` or ``object``, a left-drag on the plane draws that box from the
press point to the pointer (the camera does not orbit while it does; a
study's lead image takes drags the same way, see :mod:`explorer.drawing`); with
``Draw`` off, the plane is an ordinary scene object and a click on one of the
4x4 object regions picks that column of phi. The four numbers of each box
(image pixels) can be edited by hand; every box is clamped into the image.
An uploaded photo starts with both boxes on the whole photo; its LabelMe box
file can be uploaded too (read and checked as a dataset's box files are).
"Reset" goes back to the image's own boxes and can be undone.
"""

from __future__ import annotations

import numpy as np
import viser

from iag.data.io import BoxPair
from iag.errors import IagError

from explorer.drawing import box_drawing
from explorer.figures import object_regions, region_of_pixel
from explorer.glossary import hint
from explorer.panels import user_event
from explorer.panels.uploads import read_or_notify
from explorer.scene import IMAGE_CENTRE
from explorer.session import ClientSession
from explorer.state import BOX_NAMES, DRAW_MODES, ExplorerState, whole_image_box
from explorer.uploads import read_boxes_upload, safe_name

__all__ = ["build_boxes_panel", "BOXES_EXPLAINED", "boxes_note", "drawing_label", "IMAGE_LABEL"]

BOXES_EXPLAINED = "**Subject** (yellow): the person or hand acting. **Object** (red): the thing acted on."
IMAGE_LABEL = "interaction image"  # the image plane's label when nothing is being drawn


_CORNERS = ("x1", "y1", "x2", "y2")


def boxes_note(state: ExplorerState) -> str:
    """Where the current boxes come from."""
    image = state.image
    if image is None:
        return ""
    if image.boxes is not None:
        return f"Starting boxes: {'the dataset' if image.source == 'dataset' else 'the uploaded box file'}'s."
    return ("Both boxes start on the whole photo (nothing else is known about it): draw them tighter, type them, "
            "or upload the photo's LabelMe boxes.")


def drawing_label(mode: str) -> str:
    """The image plane's label: which box a drag draws, while drawing."""
    if mode == "subject":  # short: the label sits between the image and the prediction
        return "drag to draw the SUBJECT box (yellow)"
    if mode == "object":
        return "drag to draw the OBJECT box (red)"
    return IMAGE_LABEL


def build_boxes_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, view = session.state, session.view

    with gui.add_folder("Boxes"):
        gui.add_markdown(BOXES_EXPLAINED)
        note = gui.add_markdown("")
        gui.add_markdown(
            "Pick a box to draw, then drag on the image in the 3D view. With drawing off, click a cell of the white "
            "4x4 grid on the object box (phi's object regions; it runs past the box on the right by half a feature "
            "cell, as the network reads it) to pick that column of phi."
        )
        mode = gui.add_dropdown("Draw", DRAW_MODES, initial_value=state.draw_mode, hint="the box a drag on the image draws")
        has_subject = gui.add_checkbox("Subject box", True, hint=hint("subject") + "; without one the network takes zeros")
        fields: dict[str, list[viser.GuiNumberHandle]] = {}
        for which, title in (("subject", "Subject (yellow)"), ("object", "Object (red)")):
            with gui.add_folder(title):
                fields[which] = [gui.add_number(f"{which} {corner}", 0.0, min=0.0, step=1.0, hint=hint(which))
                                 for corner in _CORNERS]
        upload = gui.add_upload_button("Upload boxes (.json)", icon=viser.Icon.UPLOAD, mime_type="application/json",
                                       hint="the photo's LabelMe file (object and subject rectangles), at most 20 MB")
        reset = gui.add_button("Reset to the image's boxes", icon=viser.Icon.RESTORE)
        undo = gui.add_button("Undo reset", icon=viser.Icon.ARROW_BACK_UP, visible=False)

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
        view.labels["image"].text = drawing_label(state.draw_mode)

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
            own = state.image_boxes(state.image)["subject"]
            state.set_box("subject", own or whole_image_box(state.image.size))
        elif not has_subject.value:
            state.set_box("subject", None)
        session.changed("boxes")

    @reset.on_click
    def _(event) -> None:
        if state.reset_boxes():
            session.changed("boxes")

    @undo.on_click
    def _(event) -> None:
        if state.undo_reset():
            session.changed("boxes")

    @upload.on_upload
    def _(event) -> None:
        file = upload.value
        if state.image is None:
            session.notify("Boxes not loaded", "choose or upload the photo first", error=True)
            return
        def read_and_use() -> BoxPair:
            boxes = read_boxes_upload(file.content, file.name, state.image.size)
            state.use_boxes(boxes)
            return boxes

        boxes = read_or_notify(session, file, "Boxes not loaded", read_and_use)
        if boxes is None:
            return
        session.changed("boxes")
        subject = "with a subject box" if boxes.subject is not None else "no subject box"
        session.notify("Boxes loaded", f"{safe_name(file.name)}: object box {subject}, on {state.image.name}.")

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
        note.content = boxes_note(state)
        undo.visible = state.can_undo_reset
        for which, box in (("subject", subject), ("object", obj)):
            for handle in fields[which]:
                handle.disabled = box is None
            # A box that is off shows what ticking it gives on this image, never an older image's numbers.
            shown = box if box is not None else (state.image_boxes(image)[which] or whole_image_box(image.size))
            for handle, value in zip(fields[which], shown):
                handle.value = round(float(value), 1)
        has_subject.value = subject is not None
        regions = object_regions(obj, image.size) if obj is not None and state.show_regions else None
        view.show_boxes(subject, obj, regions, state.selected_column if regions is not None else None)
