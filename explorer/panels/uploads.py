"""Uploads: an interaction image (JPEG, PNG, WebP) and a point cloud (any format iag-infer reads).

Uploads are capped (20 MB, 20 megapixels, 500k points before resampling).
A bad file gives a notification saying what is wrong and changes nothing
else. The uploaded file's name only labels it; it is never used as a path.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TypeVar

import viser

from iag.errors import IagError
from iag.data.io import CLOUD_SUFFIXES

from explorer.session import ClientSession
from explorer.inputs import CloudData, ImageData
from explorer.uploads import (
    MAX_UPLOAD_BYTES,
    MAX_UPLOAD_POINTS,
    UPLOAD_IMAGE_SUFFIXES,
    read_cloud_upload,
    read_image_upload,
    safe_name,
)

__all__ = ["build_uploads_panel", "read_or_notify", "image_from_upload", "image_loaded_text"]

log = logging.getLogger(__name__)

T = TypeVar("T")


def read_or_notify(session: ClientSession, upload, failure_title: str, read: Callable[[], T]) -> T | None:
    """``read()`` what ``upload`` holds; on failure notify the client with ``failure_title`` and return None.

    A project error says what is wrong with the file; any other failure of a reader is logged and named by
    its type, so that a file no check foresaw never ends the session.
    """
    try:
        return read()
    except IagError as exc:
        session.notify(failure_title, str(exc), error=True)
    except Exception as exc:
        log.exception("reading the uploaded file %s failed", safe_name(upload.name))
        session.notify(failure_title, f"{safe_name(upload.name)}: could not be read ({type(exc).__name__})", error=True)
    return None


def image_from_upload(session: ClientSession, upload, failure_title: str) -> ImageData | None:
    """Decode an uploaded image; on failure notify the client with ``failure_title`` and return None."""
    return read_or_notify(session, upload, failure_title, lambda: read_image_upload(upload.content, upload.name))


def image_loaded_text(image: ImageData) -> str:
    """What an upload notification says: the photo, where its boxes start, whether its affordance is known."""
    width, height = image.size
    known = (f"Its affordance, {image.affordance}, comes from its file name." if image.affordance is not None
             else "Its affordance is unknown: name it under Heatmap › Photo's affordance to compare with the ground truth.")
    return (f"{image.name} ({width}x{height}). Both boxes start on the whole photo: draw the subject (the person or "
            f"hand acting) and the object (the thing acted on) under Boxes, or upload its LabelMe boxes. {known}")


def build_uploads_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, context = session.state, session.context
    with gui.add_folder("Upload"):
        gui.add_markdown(
            f"Images: {', '.join(UPLOAD_IMAGE_SUFFIXES)}. Clouds: {', '.join(CLOUD_SUFFIXES)} "
            f"(PIAD point files keep their labels). At most {MAX_UPLOAD_BYTES // 1_000_000} MB, "
            f"20 megapixels, {MAX_UPLOAD_POINTS:,} points."
        )
        image_button = gui.add_upload_button("Upload image", icon=viser.Icon.PHOTO, mime_type="image/jpeg,image/png,image/webp")
        cloud_button = gui.add_upload_button("Upload point cloud", icon=viser.Icon.CUBE)

    @image_button.on_upload
    def _(event) -> None:
        image = image_from_upload(session, image_button.value, "Image not loaded")
        if image is None:
            return
        state.set_image(image)
        session.changed("image", "boxes", "photo_affordance")
        session.notify("Image loaded", image_loaded_text(image))

    @cloud_button.on_upload
    def _(event) -> None:
        upload = cloud_button.value

        def read_and_use() -> CloudData:
            cloud = read_cloud_upload(upload.content, upload.name, context.upload_key(safe_name(upload.name)))
            state.set_cloud(cloud)  # encodes it: a cloud the network cannot take fails here
            return cloud

        cloud = read_or_notify(session, upload, "Point cloud not loaded", read_and_use)
        if cloud is None:
            return
        session.changed("cloud")
        labels = "with ground truth" if cloud.labels is not None else "no ground truth"
        session.notify("Point cloud loaded", f"{cloud.name}: {cloud.num_points:,} points, {labels}.")
