"""One cloud, many images (the paper's Fig. 8): the current cloud grounded through several images.

The images are the test images (or all images) of the cloud's class, each
with its own boxes, or images chosen by hand: the current image with its
boxes as drawn, or uploads (the whole image as the object box). The cloud's
point branch runs once. Each copy of the cloud in the scene has its image
(with the boxes) beside it and is labelled with the predicted top-1
affordance and, where the cloud has ground truth for the image's
affordance, SIM.
"""

from __future__ import annotations

import logging

import viser

from iag.errors import IagError
from iag.io import BoxPair

from explorer.panels import escape_markdown, user_event
from explorer.panels.studies import IMAGE_SETS, MAX_CELLS, ManyImages, choose_images, follow_study_table, format_seconds, study_state
from explorer.session import ClientSession
from explorer.state import ImageData, read_image_upload, safe_name

__all__ = ["build_many_images_panel", "DEFAULT_COUNT"]

log = logging.getLogger(__name__)

DEFAULT_COUNT = 12


def _table(study) -> str:
    rows = []
    for shown in study.cells:
        cell = shown.cell
        sim = "n/a" if cell.sim is None else f"{cell.sim:.3f}"
        known = shown.image.affordance or "?"
        rows.append(f"| {escape_markdown(shown.name)} | {known} | {cell.affordance} {100 * cell.probability:.0f}% | {sim} |")
    head = (f"{len(study.cells)} images in **{format_seconds(study.seconds)}** "
            f"(server; grounding {format_seconds(study.ground_seconds)})")
    return head + "\n\n| image | its affordance | top-1 | SIM |\n|---|---|---|---|\n" + "\n".join(rows)


def build_many_images_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    studies, state, context = study_state(session), session.state, session.context
    catalog = context.catalog
    chosen: list[tuple[ImageData, BoxPair | None]] = []

    with gui.add_folder("One cloud, many images", expand_by_default=False):
        gui.add_markdown("The current cloud through several images, one copy per image with the image beside it.")
        how = gui.add_dropdown("Images", IMAGE_SETS if catalog is not None else IMAGE_SETS[2:])
        count = gui.add_slider("How many", 1, MAX_CELLS, 1, DEFAULT_COUNT)
        with gui.add_folder("Chosen by hand", expand_by_default=False):
            add_current = gui.add_button("Add the current image and boxes", icon=viser.Icon.PLUS)
            upload = gui.add_upload_button(
                "Add an uploaded image", icon=viser.Icon.UPLOAD, mime_type="image/jpeg,image/png,image/webp",
                hint="the whole image is the object box",
            )
            clear = gui.add_button("Clear the list", icon=viser.Icon.TRASH)
            listed = gui.add_markdown("No image chosen yet.")
        run = gui.add_button("Ground through these images", icon=viser.Icon.LAYOUT_GRID)
        result = gui.add_markdown("")

    def show_list() -> None:
        names = ", ".join(f"`{image.name}`" for image, _ in chosen)
        listed.content = f"{len(chosen)} chosen: {names}" if chosen else "No image chosen yet."

    def add_to_list(image: ImageData, boxes: BoxPair | None) -> None:
        if len(chosen) >= MAX_CELLS:
            session.notify("List full", f"at most {MAX_CELLS} images in a study")
            return
        chosen.append((image, boxes))
        show_list()

    @add_current.on_click
    def _(event) -> None:
        with state.lock:
            image, subject, obj = state.image, state.boxes["subject"], state.boxes["object"]
        if image is None or obj is None:
            session.notify("No image", "choose or upload an image with an object box first", error=True)
            return
        add_to_list(image, BoxPair(object=obj, subject=subject))

    @upload.on_upload
    def _(event) -> None:
        content = upload.value
        try:
            image = read_image_upload(content.content, content.name)
        except IagError as exc:
            session.notify("Image not added", str(exc), error=True)
            return
        except Exception as exc:  # a decoder failure we did not foresee must not end the session
            log.exception("reading an uploaded image failed")
            session.notify("Image not added", f"{safe_name(content.name)}: could not be read ({type(exc).__name__})", error=True)
            return
        add_to_list(image, None)

    @clear.on_click
    def _(event) -> None:
        chosen.clear()
        show_list()

    @run.on_click
    def _(event) -> None:
        if how.value == "chosen by hand":
            if not chosen:
                session.notify("No images", "add images to the list first (Chosen by hand)", error=True)
                return
            studies.ask(ManyImages(tuple(chosen), "chosen by hand"))
            return
        image, cloud = state.image, state.cloud
        object_class = (cloud.object_class if cloud is not None else None) or (image.object_class if image else None)
        try:
            items = choose_images(catalog, how.value, object_class, int(count.value))
            images = tuple((context.dataset_image(item), None) for item in items)
        except IagError as exc:
            session.notify("No images", str(exc), error=True)
            return
        studies.ask(ManyImages(images, how.value))

    @how.on_update
    def _(event) -> None:
        if user_event(event):
            count.disabled = how.value == "chosen by hand"

    def show(study) -> None:
        result.content = _table(study)

    follow_study_table(session, "one cloud, many images", show)
