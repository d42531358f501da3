"""The user's own input, kept while another panel shows something else in the main view, and put back.

Results › Open pair (and Open worst pair, the two models' list) shows a
dataset pair in the main view through the Input tab's own path, which
replaces the image, boxes and cloud. Before the first such pair,
:func:`save_input` keeps what the user had (the image with its boxes, the
cloud as read with its orientation, the class and affordance they named, the
model, the camera); :func:`restore_input` puts all of it back.
"""

from __future__ import annotations

import logging
from collections.abc import Hashable
from dataclasses import dataclass

from explorer.changes import Change
from explorer.inputs import CloudData, ImageData
from explorer.orientation import CloudOrientation, Orientation
from explorer.session import ClientSession
from explorer.state import Box

__all__ = ["SavedInput", "save_input", "restore_input"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SavedInput:
    """One tab's input as it was."""

    image: ImageData | None
    boxes: dict[str, Box | None]
    cloud: CloudData | None  # as read, before the orientation
    orientation: Orientation
    model: str
    object_class: tuple[Hashable, str | None] | None
    photo_affordance: str | None
    camera: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None  # position, look_at, up


def _camera(session: ClientSession):
    try:
        camera = session.client.camera
        if camera.update_timestamp <= 0:
            return None
        return tuple(camera.position), tuple(camera.look_at), tuple(camera.up_direction)
    except Exception:  # no browser camera yet (viser asserts) or a client without one
        return None


def save_input(session: ClientSession, orientation: CloudOrientation) -> SavedInput:
    """What the tab shows now, to put back with :func:`restore_input`."""
    state = session.state
    with state.lock:
        image, boxes, model = state.image, dict(state.boxes), state.model
        named_class = state.object_class_record
    return SavedInput(
        image=image, boxes=boxes, cloud=orientation.source, orientation=orientation.orientation, model=model,
        object_class=named_class, photo_affordance=state.photo_affordance if not state.photo_affordance_named else None,
        camera=_camera(session),
    )


def restore_input(session: ClientSession, orientation: CloudOrientation, saved: SavedInput) -> None:
    """Put ``saved`` back: model, image and boxes, cloud and orientation, the names given, the camera; then re-ground.

    Raises:
        IagError: the saved cloud can no longer be encoded (nothing is half restored: the image stays as it is).
    """
    state = session.state
    if saved.model != state.model and saved.model in session.context.model_names:
        state.set_model(saved.model)
    if saved.cloud is not None:
        orientation.restore(saved.cloud, saved.orientation)
    if saved.image is not None:
        state.set_image(saved.image)
        state.restore_boxes(saved.boxes)
        if saved.photo_affordance is not None:
            state.set_photo_affordance(saved.photo_affordance)
    state.restore_object_class(saved.object_class)
    if saved.camera is not None:
        try:
            camera = session.client.camera
            camera.position, camera.look_at, camera.up_direction = saved.camera
        except Exception:  # the tab closed meanwhile
            log.debug("camera not restored", exc_info=True)
    session.changed(Change.MODEL, Change.IMAGE, Change.BOXES, Change.CLOUD, Change.ORIENTATION, Change.COMPARE,
                    Change.PHOTO_AFFORDANCE, Change.OBJECT_CLASS, Change.DISPLAY)
